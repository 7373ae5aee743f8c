"""torchrl_d2r: Demo2Reward — a frozen VLM as a reliable reward for robot RL, TorchRL-native.

Subpackages:

- :mod:`torchrl_d2r.envs` — MetaWorld and robosuite tasks as TorchRL environments.
- :mod:`torchrl_d2r.data` — LeRobot v3 demonstrations, demo replay buffers, and the prefix-clip
  dataset D_sub used to optimize the critic's instruction.
"""
from __future__ import annotations

import os

# Headless rendering for MuJoCo (MetaWorld, robosuite): EGL works with Mesa's llvmpipe on machines
# with no display or GPU. It must be set before mujoco is first imported, by any subpackage.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"

__all__ = ["__version__"]
