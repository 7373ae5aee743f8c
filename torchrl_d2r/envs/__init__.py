"""Simulated tasks as TorchRL environments (MetaWorld v3, robosuite/RoboMimic)."""
from __future__ import annotations

from torchrl_d2r.envs._base import CameraConfig, FixedLengthSimEnv, REWARD_MODES, RewardMode
from torchrl_d2r.envs.factory import make_batched_env, make_env
from torchrl_d2r.envs.tasks import TaskInfo, get_task_info, list_tasks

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
