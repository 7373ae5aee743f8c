"""Reward models on a clip: the VLM success detector (VLM-SD) of the paper."""
from __future__ import annotations

from torchrl_d2r.critics.frames import resize_frames, subsample_frames, subsample_indices
from torchrl_d2r.critics.prompts import critic_system_prompt, critic_user_prompt, generic_instruction
from torchrl_d2r.critics.success_detector import CriticOutput, VLMSuccessDetector

__all__ = [
    "CriticOutput",
    "VLMSuccessDetector",
    "critic_system_prompt",
    "critic_user_prompt",
    "generic_instruction",
    "resize_frames",
    "subsample_frames",
    "subsample_indices",
]
