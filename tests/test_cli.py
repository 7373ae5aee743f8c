"""The ``d2r`` console script as a user runs it."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

import torchrl_d2r

D2R = str(Path(sys.executable).parent / "d2r")


def test_version_and_help():
    out = subprocess.run([D2R, "--version"], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"d2r {torchrl_d2r.__version__}"
    out = subprocess.run([D2R, "--help"], capture_output=True, text=True, check=True).stdout
    assert "collect" in out and "convert-robomimic" in out


@pytest.mark.slow
def test_bad_task_is_a_clean_error(tmp_path):
    res = subprocess.run([D2R, "collect", "--task", "metaworld/nope", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert "Unknown task 'metaworld/nope'" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
def test_overwrite_replaces_only_datasets(tmp_path, demo_dataset):
    not_a_dataset = tmp_path / "notes"
    not_a_dataset.mkdir()
    (not_a_dataset / "keep.txt").write_text("x")
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--out", str(not_a_dataset),
                          "--overwrite"], capture_output=True, text=True)
    assert res.returncode == 2 and "not a LeRobot dataset" in res.stderr
    assert (not_a_dataset / "keep.txt").exists()


@pytest.mark.slow
def test_collect_end_to_end_prints_what_it_did(tmp_path):
    out = tmp_path / "demos"
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--episodes", "1", "--out", str(out),
                          "--no-shadows", "--max-steps", "40"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "wrote 1 demos of metaworld/coffee-push" in res.stdout and "0 of 1" in res.stdout
    from torchrl_d2r.data import read_demo_episodes

    (episode,) = read_demo_episodes(out, progress=False)  # what it wrote, read back by lerobot
    assert len(episode) == 40 and episode.success[-1] and episode.action.shape == (40, 4)
    assert episode.images and all(v.shape[0] == 40 and v.dtype.name == "uint8" for v in episode.images.values())
    assert episode.task  # the language instruction is stored with the episode
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--episodes", "1", "--out", str(out),
                          "--no-shadows", "--max-steps", "40", "--overwrite"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


# ---- issue 16: numeric flags are checked before any work, naming the flag --------------------------------

@pytest.mark.parametrize("argv,flag,why", [
    (["optimize", "--steps", "-1"], "--steps", "must be >= 1, got -1"),
    (["optimize", "--restarts", "0"], "--restarts", "must be >= 1, got 0"),
    (["optimize", "--max-new-tokens", "0"], "--max-new-tokens", "must be >= 1"),
    (["optimize", "--num-demos", "0"], "--num-demos", "must be >= 1"),
    (["optimize", "--num-test", "-2"], "--num-test", "must be >= 0"),
    (["optimize", "--threshold", "1.5"], "--threshold", "must be >= 0 and <= 1, got 1.5"),
    (["optimize", "--lam", "-0.1"], "--lam", "must be >= 0"),
    (["optimize", "--threads", "0"], "--threads", "must be >= 1"),
    (["optimize", "--seed", "-3"], "--seed", "must be >= 0"),
    (["optimize", "--timeout", "0"], "--timeout", "must be > 0"),
    (["optimize", "--retries", "-1"], "--retries", "must be >= 0"),
    (["optimize", "--concurrency", "0"], "--concurrency", "must be >= 1"),
    (["optimize", "--deadline", "-5"], "--deadline", "must be >= 0"),
    (["optimize", "--steps", "ten"], "--steps", "must be an integer, got 'ten'"),
    (["evaluate", "--clip-stride", "0"], "--clip-stride", "must be >= 1"),
    (["evaluate", "--prefix-cache", "-1"], "--prefix-cache", "must be >= 0"),
    (["evaluate", "--vision-cache", "lots"], "--vision-cache", "must be an integer, got 'lots'"),
    (["optimize", "--cache-memory", "-1"], "--cache-memory", "must be >= 0"),
    (["collect", "--episodes", "0"], "--episodes", "must be >= 1"),
    (["collect", "--max-steps", "-1"], "--max-steps", "must be >= 1"),
    (["collect", "--critic-size", "0"], "--critic-size", "must be >= 8"),
    (["convert-robomimic", "f.hdf5", "--max-demos", "0"], "--max-demos", "must be >= 1"),
    (["serve", "--port", "70000"], "--port", "must be a TCP port, 0 to 65535, got 70000"),
])
def test_numeric_flags_are_validated(argv, flag, why, capsys, tmp_path):
    from torchrl_d2r.cli import main

    required = {"optimize": ["--demos", "d", "--critic", "c", "--meta", "m", "--out", str(tmp_path / "run")],
                "evaluate": ["--demos", "d", "--critic", "c"], "collect": ["--task", "metaworld/coffee-push",
                                                                          "--out", str(tmp_path / "x")],
                "convert-robomimic": ["--out", str(tmp_path / "x")], "serve": ["--model", "m"]}[argv[0]]
    with pytest.raises(SystemExit) as exit_:
        main([*argv, *required])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: {why}" in err and "Traceback" not in err
    assert not (tmp_path / "run" / "best.json").exists()


@pytest.mark.slow
def test_an_existing_out_is_refused_before_any_rollout_and_names_overwrite(tmp_path):
    out = tmp_path / "demos"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    start = time.perf_counter()
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--episodes", "1", "--out", str(out),
                          "--no-shadows", "--max-steps", "40"], capture_output=True, text=True)
    assert res.returncode == 2 and "already exists" in res.stderr and "--overwrite" in res.stderr
    assert time.perf_counter() - start < 30  # no episode was rolled out (an import of the CLI only)
    assert (out / "keep.txt").exists()
    # an empty folder is free to write into
    empty = tmp_path / "empty"
    empty.mkdir()
    from torchrl_d2r.cli import _prepare_out

    _prepare_out(str(empty), overwrite=False)
    assert not empty.exists()


@pytest.mark.slow
def test_evaluate_against_a_server_that_never_answers_stops_at_the_timeout(demo_dataset, capsys):
    """Issue 16 §2: `d2r evaluate` on a server that accepts the connection and never answers used to hold the
    command for 33 minutes; with --timeout/--retries it is a clear error within one round of timeouts."""
    from torchrl_d2r.cli import main
    from torchrl_d2r.testing import NeverAnsweringServer

    srv = NeverAnsweringServer()
    try:
        start = time.perf_counter()
        rc = main(["evaluate", "--demos", str(demo_dataset), "--critic", srv.url, "--instruction", "generic",
                   "--num-demos", "1", "--num-test", "0", "--timeout", "0.5", "--retries", "1",
                   "--concurrency", "2"])
        elapsed = time.perf_counter() - start
    finally:
        srv.close()
    err = capsys.readouterr().err
    assert rc == 2 and "answered none of the last 3 clips" in err and "--timeout" in err
    assert elapsed < 20  # reading the demos plus ~2 rounds of 2 × 0.5 s, not 100 clips × 1 s
    assert srv.posts <= 3 * 2 + 2  # the queued clips were never sent


def test_server_flags_come_from_the_environment(monkeypatch):
    from torchrl_d2r.cli import build_parser
    from torchrl_d2r.vlm.openai_backend import client_setting

    args = build_parser().parse_args(["evaluate", "--demos", "d", "--critic", "http://x/v1", "--retries", "5"])
    monkeypatch.setenv("D2R_RETRIES", "1")
    monkeypatch.setenv("D2R_TIMEOUT", "3")
    assert client_setting("retries", args.retries) == 5  # the flag wins
    assert client_setting("timeout", args.timeout) == 3.0  # no flag: the variable


# ---- errors: one clear line with their causes; an error from another library keeps its traceback ----------

def test_an_error_of_ours_is_one_line_with_the_message_of_its_cause(monkeypatch, capsys):
    from torchrl_d2r import cli
    from torchrl_d2r.vlm import OpenAIVLM

    monkeypatch.setattr(cli, "_cmd_presets", lambda args: OpenAIVLM("http://127.0.0.1:9/v1", timeout=2))
    assert cli.main(["presets"]) == 2
    err = capsys.readouterr().err
    assert "d2r presets: error: OpenAIVLM: cannot reach an OpenAI-compatible server at http://127.0.0.1:9/v1 " \
           "(ConnectError: " in err and "Traceback" not in err
    monkeypatch.setenv("D2R_TRACEBACK", "1")  # asked for: the traceback too
    assert cli.main(["presets"]) == 2
    assert "Traceback" in capsys.readouterr().err
    try:  # a cause the message does not quote is added below it
        try:
            raise OSError("disk full")
        except OSError as inner:
            raise ValueError("could not write the report") from inner
    except ValueError as outer:
        assert cli._error_text(outer) == "could not write the report\n  caused by OSError: disk full"


def test_a_runtime_error_from_another_library_keeps_its_traceback_and_message(monkeypatch, capsys):
    import torch

    from torchrl_d2r import cli

    monkeypatch.setattr(cli, "_cmd_presets", lambda args: torch.zeros(2) @ torch.zeros(3))
    assert cli.main(["presets"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError" in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("d2r presets: error: ") and "inconsistent tensor size" in last, err
