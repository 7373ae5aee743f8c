"""The ``d2r`` console script as a user runs it."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torchrl_d2r

D2R = str(Path(sys.executable).parent / "d2r")


def test_version_and_help():
    out = subprocess.run([D2R, "--version"], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"d2r {torchrl_d2r.__version__}"
    out = subprocess.run([D2R, "--help"], capture_output=True, text=True, check=True).stdout
    assert "collect" in out and "convert-robomimic" in out


def test_bad_task_is_a_clean_error(tmp_path):
    res = subprocess.run([D2R, "collect", "--task", "metaworld/nope", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert "Unknown task 'metaworld/nope'" in res.stderr and "Traceback" not in res.stderr


def test_overwrite_replaces_only_datasets(tmp_path, demo_dataset):
    not_a_dataset = tmp_path / "notes"
    not_a_dataset.mkdir()
    (not_a_dataset / "keep.txt").write_text("x")
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--out", str(not_a_dataset),
                          "--overwrite"], capture_output=True, text=True)
    assert res.returncode == 2 and "not a LeRobot dataset" in res.stderr
    assert (not_a_dataset / "keep.txt").exists()


def test_collect_end_to_end_prints_what_it_did(tmp_path):
    out = tmp_path / "demos"
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--episodes", "1", "--out", str(out),
                          "--no-shadows", "--max-steps", "40"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "wrote 1 demos of metaworld/coffee-push" in res.stdout and "0 of 1" in res.stdout
    res = subprocess.run([D2R, "collect", "--task", "metaworld/coffee-push", "--episodes", "1", "--out", str(out),
                          "--no-shadows", "--max-steps", "40", "--overwrite"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
