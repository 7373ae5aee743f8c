"""Reward models on a clip: the VLM success detector (VLM-SD) of the paper, its ablations, and the baselines.

The baselines: :class:`ICLSuccessDetector` (a demonstration in context), :class:`GVLRewardModel` (completion
percentages of shuffled frames), :class:`RoboRewardModel` (a 1-5 progress score) and :class:`RoboCLIPRewardModel`
(S3D video-text similarity), and :class:`TOPRewardCritic` (LeRobot's TOPReward: P("True") after the task
statement). :data:`REWARD_MODELS` names them all, ablations included, and
:func:`make_reward_model` builds one by name (``d2r evaluate --reward-model``, the recipes' ``reward.model``).
"""
from __future__ import annotations

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import resize_frames, subsample_frames, subsample_indices
from torchrl_d2r.critics.gvl import GVLRewardModel
from torchrl_d2r.critics.icl import ICLSuccessDetector
from torchrl_d2r.critics.prompts import (critic_system_prompt, critic_user_prompt, generic_instruction,
                                        parse_final_binary)
from torchrl_d2r.critics.presets import list_presets, preset, resolve_instruction
from torchrl_d2r.critics.registry import (REWARD_MODELS, RewardModelConfig, get_reward_model, make_reward_model,
                                         register_reward_model, reward_model_names)
from torchrl_d2r.critics.roboclip import RoboCLIPRewardModel
from torchrl_d2r.critics.roboreward import RoboRewardModel
from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.critics.topreward import TOPRewardCritic

__all__ = [
    "RewardModelConfig",
    "get_reward_model",
    "register_reward_model",
    "reward_model_names",
    "CriticOutput",
    "GVLRewardModel",
    "ICLSuccessDetector",
    "REWARD_MODELS",
    "RewardModel",
    "RoboCLIPRewardModel",
    "RoboRewardModel",
    "TOPRewardCritic",
    "VLMSuccessDetector",
    "critic_system_prompt",
    "critic_user_prompt",
    "generic_instruction",
    "list_presets",
    "make_reward_model",
    "preset",
    "resolve_instruction",
    "parse_final_binary",
    "resize_frames",
    "subsample_frames",
    "subsample_indices",
]
