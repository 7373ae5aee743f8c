"""A full short Demo2Reward run on the tiny real-architecture Qwen3-VL, through the real backends and CLI."""
from __future__ import annotations

import json

from torchrl_d2r.cli import main


def test_optimize_and_evaluate_on_real_demos_with_the_tiny_model(demo_dataset, tiny_vlm_path, served_tiny, tmp_path,
                                                                    capsys):
    run = tmp_path / "run"
    args = ["optimize", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--meta", served_tiny,
            "--num-demos", "1", "--num-test", "1", "--steps", "2", "--restarts", "1", "--max-new-tokens", "12",
            "--out", str(run)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "RANDOM-WEIGHT" in out and "before (optimization set)" in out and "after  (held-out test)" in out
    best = json.loads((run / "best.json").read_text())
    assert best["settings"]["steps"] == 2 and best["meta_critics"] == [f"{tiny_vlm_path}@{served_tiny}"]
    for key in ("TP", "FP", "TN", "FN", "TPR", "TNR", "FPR", "FNR"):
        assert key in best["confusion"] and key in best["initial"]["confusion"]
    assert best["initial"]["confusion"]["positives"] + best["initial"]["confusion"]["negatives"] == 100
    steps = [json.loads(x) for x in (run / "runs" / "meta0_restart0" / "steps.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [0, 1, 2] and "test_objective" in steps[0]
    assert all(s["meta_tokens"] >= 1 for s in steps[1:])
    for png in ("objective.png", "confusion.png", "demo_decisions.png"):
        assert (run / "plots" / png).stat().st_size > 5000
    # resuming a finished run changes nothing
    assert main(args) == 0
    assert json.loads((run / "best.json").read_text())["instruction"] == best["instruction"]
    # evaluate: the run's best instruction, confusion matrix as JSON
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--run", str(run),
                 "--num-demos", "1", "--num-test", "1", "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    assert got["instruction"] == best["instruction"]
    assert got["optimize"]["confusion"] == best["confusion"]
    assert got["scores_from_cache"] == 200  # both splits from the finished run's score cache: nothing scored twice
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path)]) == 2
