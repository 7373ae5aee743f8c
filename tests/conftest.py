"""Shared fixtures. Everything here is real: MetaWorld/robosuite simulation, lerobot's writer/reader."""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

import torchrl_d2r  # noqa: E402,F401  (sets MUJOCO_GL before mujoco is imported)

torch.set_num_threads(1)

DEMO_TASK = "metaworld/coffee-push"  # the scripted policy solves it at every seed tried, in ~30 steps
DEMO_SEED = 3


@pytest.fixture(scope="session")
def demo_dataset(tmp_path_factory):
    """3 scripted coffee-push demos with the policy view, written by ``d2r collect`` (in-process)."""
    from torchrl_d2r.cli import main

    out = tmp_path_factory.mktemp("demos") / "coffee-push"
    rc = main(["collect", "--task", DEMO_TASK, "--episodes", "3", "--seed", str(DEMO_SEED), "--out", str(out),
               "--policy-pixels", "--no-shadows"])
    assert rc == 0
    return out


@pytest.fixture(scope="session")
def demo_episodes(demo_dataset):
    from torchrl_d2r.data import read_demo_episodes

    return read_demo_episodes(demo_dataset, progress=False)


@pytest.fixture(scope="session")
def tiny_vlm_path(tmp_path_factory):
    """The tiny random-weight Qwen3-VL, built offline by the project (never downloaded)."""
    from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

    return build_tiny_qwen3_vl(tmp_path_factory.mktemp("models") / "tiny-qwen3-vl")


@pytest.fixture(scope="session")
def tiny_vlm(tiny_vlm_path):
    import warnings

    from torchrl_d2r.vlm import TransformersVLM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return TransformersVLM(tiny_vlm_path, device="cpu")


@pytest.fixture(scope="session")
def served_tiny(tiny_vlm_path):
    """A real HTTP server process (`d2r serve`) serving the tiny model; yields its /v1 URL."""
    import subprocess
    import sys
    from pathlib import Path

    d2r = str(Path(sys.executable).parent / "d2r")
    proc = subprocess.Popen([d2r, "serve", "--model", str(tiny_vlm_path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline()
        assert "serving" in line, line
        yield line.split(" on ")[1].strip()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
