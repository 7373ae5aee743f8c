"""TorchRL transforms: the VLM critic as a reward."""
from __future__ import annotations

from torchrl_d2r.transforms.vlm_reward import VLMRewardTransform

__all__ = ["VLMRewardTransform"]
