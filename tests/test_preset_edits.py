"""The no-LLM meta-critic (the ablation "does the meta-critic's reasoning matter?"): one random edit of the current
instruction per step, with the sentences of the paper's optimized prompts."""
from __future__ import annotations

import json

import numpy as np
import pytest

from torchrl_d2r.optim.preset_edits import PresetEditProposer, sentences
from torchrl_d2r.optim.prompts import build_meta_query, parse_meta_answer
from torchrl_d2r.vlm import SamplingParams, VLMError

CURRENT = "Is the box closed? Output 1 if it is."


def _query(instruction: str = CURRENT):
    from torchrl_d2r.optim.objective import Confusion

    frames = np.zeros((2, 8, 8, 3), np.uint8)
    return build_meta_query(instruction=instruction, confusion=Confusion(tp=1, fp=1, tn=1, fn=1),
                            reference_frames=frames, reference_labels=[False, True], failures=[])


def test_each_reply_is_one_edit_of_the_current_instruction_with_a_presets_sentence():
    proposer = PresetEditProposer(task="metaworld/box-close")
    assert proposer.task == "metaworld/box-close" and proposer.pool
    own, ops = sentences(CURRENT), set()
    for seed in range(40):
        reply = proposer.generate([_query()], SamplingParams(seed=seed))[0]
        answer = parse_meta_answer(reply)
        assert answer.parsed and "a random edit, no language model" in reply
        new = sentences(answer.instruction)
        added = [s for s in new if s not in own]
        if len(new) == len(own) + 1:
            ops.add("append")
            assert new[:-1] == own and new[-1] in proposer.pool
        elif len(new) == len(own):
            ops.add("replace")
            assert len(added) == 1 and added[0] in proposer.pool
        else:
            ops.add("drop")
            assert len(new) == len(own) - 1 and not added
        # seeded: the same request gets the same edit
        assert proposer.generate([_query()], SamplingParams(seed=seed))[0] == reply
    assert ops == {"append", "replace", "drop"}


def test_it_proposes_only():
    proposer = PresetEditProposer(task="no/such-task")  # no presets for it: every preset's sentences
    assert proposer.task is None and len(proposer.pool) > 50
    with pytest.raises(VLMError, match="not a critic"):
        proposer.score([_query()])
    from torchrl_d2r.vlm import Query

    with pytest.raises(VLMError, match="no 'Current Critic instruction:' part"):
        proposer.generate([Query("system", ("hello",))], SamplingParams(seed=0))


@pytest.mark.slow
def test_d2r_optimize_with_the_no_llm_meta_critic(demo_dataset, tiny_vlm_path, tmp_path):
    """`d2r optimize --meta preset-edits`: every step's proposal is a parsed random edit; the run finishes."""
    from torchrl_d2r.cli import main

    run = tmp_path / "run"
    assert main(["optimize", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--meta", "preset-edits",
                 "--num-demos", "1", "--num-test", "1", "--steps", "3", "--restarts", "1", "--out", str(run)]) == 0
    steps = [json.loads(x) for x in (run / "runs" / "meta0_restart0" / "steps.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [0, 1, 2, 3]
    assert all(s["parsed"] and "random edit" in s["reasoning"] for s in steps[1:])
    settings = json.loads((run / "settings.json").read_text())
    assert settings["meta_critics"] == ["preset-edits (metaworld/coffee-push; random edits, no language model)"]
    assert json.loads((run / "best.json").read_text())["instruction"]
