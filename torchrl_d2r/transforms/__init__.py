"""TorchRL transforms: the VLM critic as a reward, confusion-model critics, the reward-hacking monitor, and the
time feature of fixed-length episodes.

The names are loaded on first use (PEP 562), so that a module needing only the light ones — the demo
transitions read :data:`REWARD_TIMINGS` and :class:`TimeFeature` — does not import the VLM reward transform and,
with it, every reward model and the VLM backends.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_WHERE = {"REWARD_TIMINGS": "_episode", "RewardTiming": "_episode", "ConfusionModelReward": "confusion",
          "RewardHackingMonitor": "confusion", "SeedingTransformedEnv": "seeding", "seed_transforms": "seeding",
          "TimeFeature": "time_feature", "VLMRewardTransform": "vlm_reward"}

__all__ = ["ConfusionModelReward", "RewardHackingMonitor", "SeedingTransformedEnv", "TimeFeature",
           "VLMRewardTransform", "REWARD_TIMINGS", "RewardTiming", "seed_transforms"]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load on first use
    from torchrl_d2r.transforms._episode import REWARD_TIMINGS, RewardTiming
    from torchrl_d2r.transforms.confusion import ConfusionModelReward, RewardHackingMonitor
    from torchrl_d2r.transforms.seeding import SeedingTransformedEnv, seed_transforms
    from torchrl_d2r.transforms.time_feature import TimeFeature
    from torchrl_d2r.transforms.vlm_reward import VLMRewardTransform


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
