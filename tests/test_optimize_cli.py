"""A full short Demo2Reward run on the tiny real-architecture Qwen3-VL, through the real backends and CLI."""
from __future__ import annotations

import json
import re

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
    # resuming a finished run changes nothing
    assert main(args) == 0
    assert json.loads((run / "best.json").read_text())["instruction"] == best["instruction"]
    # evaluate: the run's best instruction, confusion matrix as JSON
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--run", str(run),
                 "--num-demos", "1", "--num-test", "1", "--json", str(report)]) == 0
    got = json.loads(report.read_text())
    assert got["instruction"] == best["instruction"] and got["optimize"]["malformed"] == best["malformed"]["optimize"]
    assert got["backend"]["cache_hits"] == 200 and "critic backend:" in capsys.readouterr().out
    assert json.loads((run / "evaluations.jsonl").read_text().splitlines()[-1])["optimize"] == got["optimize"]
    assert got["optimize"]["confusion"] == best["confusion"]
    assert got["scores_from_cache"] == 200  # both splits from the finished run's score cache: nothing scored twice
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path)]) == 2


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
