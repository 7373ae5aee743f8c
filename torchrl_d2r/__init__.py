"""torchrl_d2r: Demo2Reward — a frozen VLM as a reliable reward for robot RL, TorchRL-native.

Subpackages:

- :mod:`torchrl_d2r.envs` — MetaWorld and robosuite tasks as TorchRL environments.
- :mod:`torchrl_d2r.data` — LeRobot v3 demonstrations, demo replay buffers, and the prefix-clip
  dataset D_sub used to optimize the critic's instruction.
"""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
