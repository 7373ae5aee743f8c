"""TorchRL transforms: the VLM critic as a reward, confusion-model critics, the reward-hacking monitor, and the
time feature of fixed-length episodes."""
from __future__ import annotations

from torchrl_d2r.transforms._episode import REWARD_TIMINGS, RewardTiming
from torchrl_d2r.transforms.confusion import ConfusionModelReward, RewardHackingMonitor
from torchrl_d2r.transforms.seeding import SeedingTransformedEnv, seed_transforms
from torchrl_d2r.transforms.time_feature import TimeFeature
from torchrl_d2r.transforms.vlm_reward import VLMRewardTransform

__all__ = ["ConfusionModelReward", "RewardHackingMonitor", "SeedingTransformedEnv", "TimeFeature",
           "VLMRewardTransform", "REWARD_TIMINGS", "RewardTiming", "seed_transforms"]
