"""A full short Demo2Reward run on the tiny real-architecture Qwen3-VL, through the real backends and CLI."""
from __future__ import annotations

import json
import re

import pytest

from torchrl_d2r.cli import main


@pytest.mark.slow
def test_optimize_and_evaluate_on_real_demos_with_the_tiny_model(demo_dataset, tiny_vlm_path, served_tiny, tmp_path,
                                                                    capsys):
    run = tmp_path / "run"
    args = ["optimize", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--meta", served_tiny,
            "--num-demos", "1", "--num-test", "1", "--steps", "2", "--restarts", "1", "--max-new-tokens", "12",
            "--out", str(run)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "RANDOM-WEIGHT" in out and "before (optimization set)" in out and "after  (held-out test)" in out
    # the malformed answers and the backend's counters are reported; a 12-token random meta-critic never writes
    # "Final Instruction:", which is warned about
    assert "malformed critic answers (official rule)" in out and "critic backend:" in out and "retries" in out
    assert "every proposal failed to parse" in out
    best = json.loads((run / "best.json").read_text())
    assert best["answer_rule"]["mode"] == "official" and set(best["malformed"]) == {"optimize", "test"}
    assert best["backend"]["unscored"] == 0 and {"malformed", "retries", "cache_hits"} <= set(best["backend"])
    assert best["demo_episodes"] == [0, 1]
    assert best["settings"]["steps"] == 2 and best["meta_critics"] == [f"{tiny_vlm_path}@{served_tiny}"]
    for key in ("TP", "FP", "TN", "FN", "TPR", "TNR", "FPR", "FNR"):
        assert key in best["confusion"] and key in best["initial"]["confusion"]
    assert best["initial"]["confusion"]["positives"] + best["initial"]["confusion"]["negatives"] == 100
    steps = [json.loads(x) for x in (run / "runs" / "meta0_restart0" / "steps.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [0, 1, 2] and "test_objective" in steps[0]
    assert all(s["meta_tokens"] >= 1 for s in steps[1:])
    for png in ("objective.png", "confusion.png", "demo_decisions.png"):
        assert (run / "plots" / png).stat().st_size > 5000
    # every clip's score under both instructions, for `d2r report`, whose path it prints
    scores = json.loads((run / "clip_scores.json").read_text())
    assert len(scores["splits"]["optimize"]["best"]) == len(scores["splits"]["test"]["initial"]) == 100
    assert f"d2r report {run}" in out
    assert main(["report", str(run)]) == 0 and (run / "report.html").stat().st_size > 1000
    # resuming a finished run changes nothing
    assert main(args) == 0
    assert json.loads((run / "best.json").read_text())["instruction"] == best["instruction"]
    # the run recorded its split and decision settings
    data = json.loads((run / "data.json").read_text())
    assert data["demos"] == str(demo_dataset.resolve()) and data["episodes"] == best["demo_episodes"]
    assert (data["optimize_episodes"], data["test_episodes"], data["num_demos"], data["num_test"]) == ([0], [1], 1, 1)
    assert data["camera"] == "corner2" and data["lam"] == 0.01 and data["answer_rule"] == "official"
    # its settings under the library's parameter names, not the CLI's flags
    assert (data["alignment"], data["success_once_is_enough"]) == ("frame", True) and "raw_labels" not in data
    # resuming it on another split or threshold is refused before any model is loaded
    capsys.readouterr()
    assert main([*args[:-2], "--threshold", "0.7", "--out", str(run)]) == 2
    assert "holds a run on other demos or settings" in capsys.readouterr().err
    # evaluate: the run's best instruction on the run's own split (no split flags: the dataset's 3 episodes
    # would otherwise give 3 optimization demos and no test split), confusion matrix as JSON
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--run", str(run),
                 "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    assert got["demo_episodes"] == best["demo_episodes"] == [0, 1]
    assert got["instruction"] == best["instruction"] and got["optimize"]["malformed"] == best["malformed"]["optimize"]
    out = capsys.readouterr().out
    assert f"split and settings from the run ({run / 'data.json'})" in out and "test episodes [1]" in out
    assert got["backend"]["cache_hits"] == 200 and "critic backend:" in out
    assert json.loads((run / "evaluations.jsonl").read_text().splitlines()[-1])["optimize"] == got["optimize"]
    assert got["optimize"]["confusion"] == best["confusion"]
    assert got["scores_from_cache"] == 200  # both splits from the finished run's score cache: nothing scored twice
    # a split flag given with another value than the run's is an error naming it
    evaluate = ["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--run", str(run)]
    assert main([*evaluate, "--num-test", "0"]) == 2
    err = capsys.readouterr().err
    assert "--num-test 0 differs from the run's 1" in err and "drop --num-test to reuse the run's split" in err
    assert "evaluate without --run" in err
    assert main([*evaluate, "--num-test", "1", "--num-demos", "1", "--json", str(report)]) == 0  # the same: fine
    assert json.loads(report.read_text())["demo_episodes"] == [0, 1]
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path)]) == 2
    # a run directory from before data.json: the command's own flags, with a NOTE
    (run / "data.json").unlink()
    capsys.readouterr()
    assert main([*evaluate, "--num-demos", "1", "--num-test", "0", "--json", str(report)]) == 0
    assert "has no data.json" in capsys.readouterr().out and json.loads(report.read_text())["demo_episodes"] == [0]


def _fake_run(tmp_path, demo_dataset, old_keys: bool = False, **changes):
    """A run directory with a best.json and a data.json as `d2r optimize` writes them (no optimization); with
    ``old_keys`` as it wrote them before the settings took their parameters' names (the CLI's flags)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.json").write_text(json.dumps({"instruction": "Is it done?"}))
    labels = ({"label_alignment": "frame", "raw_labels": False} if old_keys
              else {"alignment": "frame", "success_once_is_enough": True})
    data = {"demos": str(demo_dataset.resolve()), "camera": "corner2", "episodes": [1, 2],
            "optimize_episodes": [1], "test_episodes": [2], "num_demos": 1, "num_test": 1,
            "task_description": "push the mug", **labels, "frame_size": 224,
            "frame_stride": 1, "success_key": "next.success", "success_last_k": None, "success_reward_above": None,
            "threshold": 0.5, "lam": 0.01, "answer_rule": "official", "min_answer_mass": 0.0, "real_robot": False}
    (run / "data.json").write_text(json.dumps({**data, **changes}))
    return run


@pytest.mark.parametrize("flags,message", [
    (["--num-demos", "2"], "--num-demos 2 differs from the run's 1"),
    (["--episodes", "0-2"], "--episodes 0-2 differs from the run's 1,2"),
    (["--first-demo", "0"], "--first-demo 0 differs from the run's episodes 1,2"),
    (["--camera", "corner2_84"], "--camera corner2_84 differs from the run's corner2"),
    (["--lam", "0.5"], "--lam 0.5 differs from the run's 0.01"),
    (["--threshold", "0.7"], "--threshold 0.7 differs from the run's 0.5"),
    (["--answer-rule", "renormalize"], "--answer-rule renormalize differs from the run's official"),
    (["--success-last-k", "5"], "--success-last-k 5 differs from the run's (not set)"),
    (["--raw-labels"], "--raw-labels differs from the run's no --raw-labels"),  # a switch: shown as switches
    (["--label-alignment", "official"], "--label-alignment official differs from the run's frame"),
    (["--real-robot"], "--real-robot differs from the run's no --real-robot"),
    (["--frame-stride", "2"], "--frame-stride 2 differs from the run's 1"),
    (["--task-description", "close the box"], "--task-description 'close the box' differs"),
])
@pytest.mark.parametrize("old_keys", [False, True])
def test_evaluate_run_refuses_a_flag_that_changes_the_runs_split(flags, message, old_keys, demo_dataset, tmp_path,
                                                                  capsys):
    """Each refusal names the flag, for a data.json of today and one with the old flag-named keys."""
    run = _fake_run(tmp_path, demo_dataset, old_keys=old_keys)
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", "unused", "--run", str(run), *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and f"drop {flags[0]} to reuse the run's split" in err, err
    assert "alignment=" not in err and "success_once_is_enough" not in err


def test_a_data_json_with_the_old_flag_named_keys_is_read_as_its_settings(demo_dataset, tmp_path):
    """A run written before data.json's settings took their parameters' names: read, reused and resumed as it
    was (its --raw-labels is success_once_is_enough=False)."""
    from torchrl_d2r.optim.run_data import RunData

    run = _fake_run(tmp_path, demo_dataset, old_keys=True, raw_labels=True, label_alignment="official")
    data = RunData.load(run)
    assert (data.settings["alignment"], data.settings["success_once_is_enough"]) == ("official", False)
    data.save(run, check_only=True)  # a resume on the same settings: no difference
    data.save(run)
    other = RunData(**{**data.__dict__, "settings": {**data.settings, "success_once_is_enough": True}})
    with pytest.raises(ValueError, match="success_once_is_enough False, now True"):
        other.save(run, check_only=True)
    given = {"demos": str(demo_dataset), "episodes": None, "first_demo": None, "num_demos": None, "num_test": None,
             "camera": None, "task_description": None, **data.settings}
    reused = data.settings_for(given, {**data.settings, "alignment": "frame", "success_once_is_enough": True},
                               source=run / "data.json")
    assert (reused["alignment"], reused["success_once_is_enough"], reused["episodes"]) == ("official", False, "1,2")


def test_evaluate_run_needs_the_runs_dataset(demo_dataset, tmp_path, capsys):
    run = _fake_run(tmp_path, demo_dataset, demos="/somewhere/else")
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", "unused", "--run", str(run)]) == 2
    assert "is not the run's dataset /somewhere/else" in capsys.readouterr().err


def test_evaluate_refuses_when_the_server_answers_http_500(demo_dataset, monkeypatch, capsys):
    """A server failing every request gives no confusion matrix (it printed TNR 1.000 before issue 21)."""
    from test_server_backend import FaultServer

    monkeypatch.setattr("torchrl_d2r.vlm.openai_backend.time.sleep", lambda s: None)  # no backoff waits
    srv = FaultServer(["http:500"] * 10_000)
    try:
        rc = main(["evaluate", "--demos", str(demo_dataset), "--critic", srv.url, "--num-demos", "1", "--num-test",
                   "0", "--instruction", "generic"])
    finally:
        srv.close()
    captured = capsys.readouterr()
    assert rc == 2 and "TNR" not in captured.out
    # evaluation stops at the first chunk of clips that fails (d2r evaluate scores in rounds of --concurrency)
    failed = re.search(r"(\d+) of \1 clips could not be scored .*#0: HTTP 500", captured.err)
    assert failed
    unscored = int(re.search(r"(\d+) unscored", captured.out).group(1))
    assert unscored == int(failed.group(1)) > 0 and "retries" in captured.out


@pytest.mark.slow
def test_evaluate_first_demo_offset_and_renormalize_rule(demo_dataset, tiny_vlm_path, tmp_path, capsys):
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "1",
                 "--num-test", "0", "--first-demo", "2", "--answer-rule", "renormalize", "--instruction", "generic",
                 "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    assert got["demo_episodes"] == [2] and got["answer_rule"]["mode"] == "renormalize"
    assert got["optimize"]["malformed"] == 0  # renormalized: only an answer without the digits would be
    assert "malformed answers (renormalize rule): 0 of" in capsys.readouterr().out
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--first-demo", "3",
                 "--num-demos", "1", "--instruction", "generic"]) == 2
    assert "--first-demo 3 leaves 0" in capsys.readouterr().err
