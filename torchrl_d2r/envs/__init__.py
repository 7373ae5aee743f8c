"""Simulated tasks as TorchRL environments (MetaWorld v3, robosuite/RoboMimic)."""
from __future__ import annotations

import os

# Headless rendering: EGL works with Mesa's llvmpipe on machines without a display or GPU. Must
# be set before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from torchrl_d2r.envs._base import CameraConfig, FixedLengthSimEnv, REWARD_MODES, RewardMode  # noqa: E402
from torchrl_d2r.envs.factory import make_batched_env, make_env  # noqa: E402
from torchrl_d2r.envs.tasks import TaskInfo, get_task_info, list_tasks  # noqa: E402

__all__ = [
    "CameraConfig",
    "FixedLengthSimEnv",
    "REWARD_MODES",
    "RewardMode",
    "TaskInfo",
    "get_task_info",
    "list_tasks",
    "make_batched_env",
    "make_env",
]
