"""The paper's instructions as presets: checked against the paper's LaTeX, and usable everywhere an instruction is."""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from torchrl_d2r.cli import main
from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.critics.presets import get_preset, list_presets, preset, resolve_instruction
from torchrl_d2r.critics.registry import make_reward_model
from torchrl_d2r.testing import LastFrameBrightnessBackend
from torchrl_d2r.transforms import VLMRewardTransform

# the paper's source (the project keeps it in ../shared/paper/ beside the checkouts); D2R_PAPER_TEX overrides
PAPER = Path(os.environ.get("D2R_PAPER_TEX", Path(__file__).resolve().parents[2] / "shared/paper/demo2reward.tex"))


def _paper_boxes() -> dict[tuple[str, str], str]:
    """(heading, "before"/"after") -> box text, read from the supplementary section "Discovered Instructions".

    A box's text is what follows its ``\\ttfamily`` line; whitespace runs are collapsed to one space (how LaTeX
    typesets the source's indentation and line breaks), the rule presets.json states.
    """
    lines = PAPER.read_text(encoding="utf-8").splitlines()
    start = lines.index("\\subsection{Discovered Instructions}")
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("\\subsection{"))
    boxes: dict[tuple[str, str], str] = {}
    heading, phase, body = None, "after", None
    for line in lines[start:end]:
        s = line.strip()
        m = re.fullmatch(r"\\textbf\{\\texttt\{([^}]*)\}(-\d)?\}", s)
        if m:  # e.g. \textbf{\texttt{Box-Close}-2}: the alternatives have no "Before/After" lines
            heading, phase = m.group(1) + (m.group(2) or ""), "after"
        elif s.startswith("Before \\demoreward"):
            phase = "before"
        elif s.startswith("After \\demoreward"):
            phase = "after"
        elif s.startswith("\\begin{tcolorbox}"):
            body = []
        elif s.startswith("\\end{tcolorbox}"):
            assert (heading, phase) not in boxes, (heading, phase)
            boxes[(heading, phase)] = " ".join(" ".join(body).split())
            body = None
        elif body is not None and s != "\\ttfamily":
            body.append(line)
    return boxes


needs_paper = pytest.mark.skipif(not PAPER.is_file(), reason=f"the paper's LaTeX is not at {PAPER}")


@needs_paper
def test_every_preset_is_the_papers_text_byte_for_byte():
    boxes = _paper_boxes()
    presets = list_presets()
    # 7 tasks x (before, after) + 2 alternatives each for box-close and coffee-push
    assert len(boxes) == 18
    assert sorted((p.paper_box["heading"], p.paper_box["box"]) for p in presets) == sorted(boxes)
    for p in presets:
        paper = boxes[(p.paper_box["heading"], p.paper_box["box"])]
        assert p.text.encode("utf-8") == paper.encode("utf-8"), p.name
        assert p.text == p.text.strip() and "  " not in p.text and "\n" not in p.text


def test_the_issues_names_and_what_they_hold():
    names = [p.name for p in list_presets()]
    assert len(names) == len(set(names)) == 18
    for task in ("metaworld/assembly", "metaworld/box-close", "metaworld/coffee-push", "metaworld/stick-pull",
                 "robosuite/can", "robosuite/square", "real/lid-on-pot"):
        assert get_preset(task).which == "discovered" and get_preset(task).task == task
        assert preset(f"{task}#initial").startswith("Evaluate the behavior of this simulated robot.")
        assert not preset(task).startswith("Evaluate the behavior")
    for task in ("metaworld/box-close", "metaworld/coffee-push"):
        texts = {preset(task), preset(f"{task}#2"), preset(f"{task}#3")}
        assert len(texts) == 3
    assert "white mug" in preset("metaworld/coffee-push") and "spout" in preset("metaworld/coffee-push#2")
    assert "lid" in preset("real/lid-on-pot")


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown instruction preset 'metaworld/coffee-pull'") as err:
        resolve_instruction("preset:metaworld/coffee-pull")
    for p in list_presets():
        assert p.name in str(err.value)
    assert resolve_instruction("push the mug") == "push the mug" and resolve_instruction(None) is None
    assert resolve_instruction("preset:metaworld/coffee-push#2") == preset("metaworld/coffee-push#2")


def test_presets_reach_the_critic_the_transform_and_the_reward_factory():
    text = preset("metaworld/coffee-push")
    backend = LastFrameBrightnessBackend()
    assert VLMSuccessDetector(backend, instruction="preset:metaworld/coffee-push").instruction == text
    critic = VLMSuccessDetector(backend, image_size=16)
    assert VLMRewardTransform(critic, instruction=preset("metaworld/coffee-push")).instruction == text
    t = VLMRewardTransform(critic, instruction="preset:metaworld/coffee-push")
    assert t.instruction == text
    # the text the backend receives is the preset's
    t._score([np.full((3, 16, 16, 3), 200, np.uint8)])
    assert f"Instruction: {text}\n" in backend.queries[-1].content[-1]
    # the recipes' reward factory builds its model with make_reward_model: reward.instruction=preset:NAME
    model = make_reward_model("vlm-sd", backend, instruction="preset:robosuite/can")
    assert model.instruction == preset("robosuite/can")
    with pytest.raises(ValueError, match="Known presets"):
        VLMRewardTransform(critic, instruction="preset:nope")


def test_d2r_presets_lists_and_prints(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    for p in list_presets():
        row = next(line for line in out.splitlines() if line.startswith(p.name + " "))
        assert p.which in row and p.paper_task in row and " ".join(p.text.split()[:5]) in row
    assert main(["presets", "metaworld/box-close#3"]) == 0
    assert preset("metaworld/box-close#3") in capsys.readouterr().out
    assert main(["presets", "box-close"]) == 2
    assert "Known presets: metaworld/assembly#initial" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_and_optimize_take_presets(demo_dataset, tiny_vlm_path, tmp_path, capsys):
    report = tmp_path / "eval.json"
    base = ["--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "1", "--num-test", "0"]
    assert main(["evaluate", *base, "--instruction", "preset:metaworld/coffee-push", "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    assert got["instruction"] == preset("metaworld/coffee-push") and "optimize" in got
    # a preset of another task is allowed, with a note (the demos are coffee-push)
    assert main(["evaluate", *base, "--instruction", "preset:metaworld/box-close", "--json", str(report)]) == 0
    assert "discovered for metaworld/box-close, but these demos are metaworld/coffee-push" in capsys.readouterr().out
    run = tmp_path / "run"
    assert main(["optimize", *base, "--meta", str(tiny_vlm_path), "--steps", "1", "--restarts", "1",
                 "--max-new-tokens", "4", "--initial-instruction", "preset:metaworld/coffee-push#3",
                 "--out", str(run)]) == 0
    best = json.loads((run / "best.json").read_text())
    assert best["initial"]["instruction"] == preset("metaworld/coffee-push#3")
    assert main(["evaluate", *base, "--instruction", "preset:metaworld/unknown"]) == 2
    assert "unknown instruction preset" in capsys.readouterr().err


def test_recipe_reward_config_takes_a_preset(tiny_vlm_path, tmp_path):
    """``reward.instruction=preset:NAME`` in a recipe: its reward factory hands the string to make_reward_model;
    ``reward.best_json`` (a run directory or its best.json) is read by ``read_best_instruction``."""
    import warnings

    from torchrl_d2r.rl.reward_sources import vlm_reward_transform

    (tmp_path / "best.json").write_text(json.dumps({"instruction": "Is the mug under the machine?"}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tiny model's random-weights warning
        t = vlm_reward_transform({"critic": str(tiny_vlm_path), "instruction": "preset:metaworld/coffee-push#2"},
                                 task="metaworld/coffee-push")
        from_run = vlm_reward_transform({"critic": str(tiny_vlm_path), "best_json": str(tmp_path)},
                                        task="metaworld/coffee-push")
    assert t.instruction == preset("metaworld/coffee-push#2")
    assert from_run.instruction == "Is the mug under the machine?"


def test_run_instruction_reads_best_json(tmp_path):
    """``instruction="run:PATH"`` is the optimized prompt of a run, wherever ``preset:`` is accepted."""
    import json

    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.critics.presets import resolve_instruction
    from torchrl_d2r.testing import LastFrameBrightnessBackend

    (tmp_path / "best.json").write_text(json.dumps({"instruction": "Output 1 if the lid is on the box."}))
    assert resolve_instruction(f"run:{tmp_path}") == "Output 1 if the lid is on the box."
    assert resolve_instruction(f"run:{tmp_path / 'best.json'}") == "Output 1 if the lid is on the box."
    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction=f"run:{tmp_path}")
    assert critic.instruction == "Output 1 if the lid is on the box."
    with pytest.raises(FileNotFoundError, match="best.json does not exist"):
        resolve_instruction(f"run:{tmp_path / 'elsewhere'}")
    with pytest.raises(ValueError, match="names no run"):
        resolve_instruction("run:")
