"""Reward models on a clip: the VLM success detector (VLM-SD) of the paper, its ablations, and the baselines."""
from __future__ import annotations

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import resize_frames, subsample_frames, subsample_indices
from torchrl_d2r.critics.prompts import (critic_system_prompt, critic_user_prompt, generic_instruction,
                                        parse_final_binary)
from torchrl_d2r.critics.presets import list_presets, preset, resolve_instruction
from torchrl_d2r.critics.success_detector import VLMSuccessDetector

__all__ = [
    "CriticOutput",
    "RewardModel",
    "VLMSuccessDetector",
    "critic_system_prompt",
    "critic_user_prompt",
    "generic_instruction",
    "list_presets",
    "preset",
    "resolve_instruction",
    "parse_final_binary",
    "resize_frames",
    "subsample_frames",
    "subsample_indices",
]
