"""One resolver for instruction specs (issue 39): every command reads ``run:PATH`` and ``preset:NAME`` as the
library does, and bad specs and addresses end in one line and exit 2."""
from __future__ import annotations

import json

import pytest

from torchrl_d2r.cli import main


@pytest.fixture()
def run_dir(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.json").write_text(json.dumps({"instruction": "Say 1 only if the mug is under the machine."}))
    return run


def test_evaluate_scores_a_runs_best_instruction(demo_dataset, tiny_vlm_path, run_dir, tmp_path):
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "1",
                 "--num-test", "0", "--instruction", f"run:{run_dir}", "--json", str(report)]) == 0
    assert json.loads(report.read_text())["instruction"] == "Say 1 only if the mug is under the machine."


def test_optimize_starts_from_a_runs_best_instruction(demo_dataset, tiny_vlm_path, run_dir, tmp_path):
    out = tmp_path / "opt"
    assert main(["optimize", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--meta",
                 "preset-edits", "--steps", "1", "--restarts", "1", "--num-demos", "1", "--num-test", "0",
                 "--initial-instruction", f"run:{run_dir}", "--out", str(out)]) == 0
    best = json.loads((out / "best.json").read_text())
    assert best["initial"]["instruction"] == "Say 1 only if the mug is under the machine."


@pytest.mark.parametrize("argv,says", [
    (["evaluate", "--instruction", "run:/no/such/run"], "best.json"),
    (["evaluate", "--instruction", "preset:no-such-preset"], "preset"),
    (["evaluate", "--instruction", "x", "--critic", "http://127.0.0.1:notaport/v1"], "not a server address"),
])
def test_bad_specs_end_in_one_line_and_exit_2(argv, says, demo_dataset, tiny_vlm_path, capsys):
    command, *rest = argv
    critic = [] if "--critic" in rest else ["--critic", str(tiny_vlm_path)]
    assert main([command, "--demos", str(demo_dataset), "--num-demos", "1", "--num-test", "0", *critic, *rest]) == 2
    err = capsys.readouterr().err
    (line,) = [x for x in err.splitlines() if x.startswith(f"d2r {command}: error: ")]
    assert "Traceback" not in err and says in line


def test_optimize_into_a_file_is_an_error_before_any_work(demo_dataset, tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("not a run")
    assert main(["optimize", "--demos", str(demo_dataset), "--critic", "never-loaded", "--meta", "preset-edits",
                 "--num-demos", "1", "--num-test", "0", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "is a file, not a directory" in err


def test_optimize_on_a_held_run_directory_is_refused_before_anything_loads(tmp_path, monkeypatch, capsys):
    """Issue 39 §2: the run lock comes first. With another run holding the directory, `d2r optimize` ends in one
    line and exit 2 without reading the demos or loading a model (it used to load both first, 16-32 s)."""
    import time

    import torchrl_d2r.data
    import torchrl_d2r.vlm
    from torchrl_d2r.optim.run_lock import RunDirectoryLock

    loaded = []

    def never(*args, **kwargs):
        loaded.append(args)
        raise AssertionError("loaded before the lock was taken")

    monkeypatch.setattr(torchrl_d2r.vlm, "make_backend", never)
    monkeypatch.setattr(torchrl_d2r.data, "load_d_sub", never)
    run = tmp_path / "run"
    argv = ["optimize", "--demos", str(tmp_path / "demos"), "--critic", "model", "--meta", "model", "--out", str(run)]
    with RunDirectoryLock(run):  # what a running `d2r optimize` holds (the lock is not reentrant)
        start = time.perf_counter()
        assert main(argv) == 2
        elapsed = time.perf_counter() - start
    err = capsys.readouterr().err.strip().splitlines()
    assert loaded == [] and elapsed < 5
    assert len(err) == 1 and err[0].startswith("d2r optimize: error: ") and "is in use by process" in err[0]
    # once it is free, the same command gets as far as the demos (the lock taken, then the loading)
    with pytest.raises(AssertionError, match="loaded before the lock"):
        main(argv)
    assert len(loaded) == 1

