"""Headless rendering works in any import order (isort puts torchrl, mujoco, metaworld, robosuite first), and a
GL setting that cannot work fails at env construction with the fix in its message."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

SCRIPT = """
{first}
from torchrl_d2r.envs import make_env
env = make_env("metaworld/box-close", critic_pixels=True, critic_size=48)
frame = env.reset()["critic_pixels"]
print(int(frame.sum()), float(frame.float().std()))
"""


def _run(first: str, **env_vars) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                            "WAYLAND_DISPLAY")}
    env.update(env_vars, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", SCRIPT.format(first=first)], capture_output=True, text=True,
                          env=env, timeout=300)


@pytest.mark.slow
def test_every_import_order_renders_the_same_real_frame():
    frames = {}
    for first in ("import torchrl_d2r", "import torchrl.envs", "import mujoco", "import metaworld",
                  "import robosuite"):
        res = _run(first)
        assert res.returncode == 0, f"{first}: {res.stderr[-2000:]}"
        total, std = res.stdout.split()[-2:]
        assert float(std) > 10, f"{first}: a flat (black or blank) frame"
        frames[first] = int(total)
    assert len(set(frames.values())) == 1, frames  # the same pixels whatever came first


def test_glfw_without_a_display_fails_at_construction_naming_the_fix():
    res = _run("", MUJOCO_GL="glfw")
    assert res.returncode != 0
    assert "MUJOCO_GL='glfw' needs a display" in res.stderr and "set MUJOCO_GL=egl" in res.stderr
    assert "gladLoadGL" not in res.stderr  # the check runs before any context is made
