"""The ``"demo2reward"`` LeRobot reward model: it asks the critic about each clip of a batch.

``predict_reward(batch, threshold)`` is lerobot 0.7's name (its reward classifier's: 0 or 1 per sample, what its
reward-classifier processor step calls); ``compute_reward(batch)`` is the name before 0.7, paying
``config.output``."""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.rewards.pretrained import PreTrainedRewardModel

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.lerobot_plugin.configuration_demo2reward import Demo2RewardConfig
from torchrl_d2r.vlm import make_backend

__all__ = ["Demo2RewardRewardModel", "clips_from_batch"]


def clips_from_batch(frames: torch.Tensor) -> list[np.ndarray]:
    """A LeRobot batch's clips, ``[B, T, C, H, W]`` (float in [0, 1] or ``uint8``), as ``uint8 [T, H, W, 3]``.

    Examples:
        >>> clips_from_batch(torch.ones(2, 3, 3, 4, 4))[0].shape, clips_from_batch(torch.ones(2, 3, 3, 4, 4))[0].max()
        ((3, 4, 4, 3), np.uint8(255))
    """
    if frames.ndim != 5 or frames.shape[2] != 3:
        raise ValueError(f"demo2reward: the clips must be [B, T, 3, H, W] (a batch of frame sequences), got shape "
                         f"{tuple(frames.shape)}; stack each sample's frames along dim 1.")
    x = frames.detach().cpu()
    if x.dtype != torch.uint8:
        x = (x.float().clamp(0, 1) * 255).round().to(torch.uint8)
    return list(x.permute(0, 1, 3, 4, 2).numpy())


class Demo2RewardRewardModel(PreTrainedRewardModel):
    """Demo2Reward's critic behind LeRobot's reward-model interface (config: :class:`Demo2RewardConfig`)."""

    config_class = Demo2RewardConfig
    name = "demo2reward"

    def __init__(self, config: Demo2RewardConfig, **kwargs: Any) -> None:
        super().__init__(config)
        self.config = config
        self.critic = VLMSuccessDetector(make_backend(config.critic), instruction=config.instruction,
                                         num_frames=config.num_frames, threshold=config.threshold,
                                         answer_rule=config.answer_rule)

    def _critic_output(self, batch: dict[str, Any]):
        if self.config.image_key not in batch:
            raise KeyError(f"demo2reward: the batch has no {self.config.image_key!r} (config.image_key); its keys: "
                           f"{sorted(batch)}.")
        return self.critic(clips_from_batch(batch[self.config.image_key]))

    def predict_reward(self, batch: dict[str, Any], threshold: float | None = None) -> torch.Tensor:
        """0 or 1 per sample: P("1") > ``threshold`` on the sample's clip ``batch[image_key]`` (default:
        ``config.threshold``), 0 where the answer is malformed or missing, as lerobot 0.7's reward classifier
        answers its ``predict_reward``."""
        out = self._critic_output(batch)
        decision = out.decision if threshold is None else out.decided_at(float(threshold))
        return decision.float().to(self.config.device or "cpu")

    def compute_reward(self, batch: dict[str, Any]) -> torch.Tensor:
        """One reward per sample: the critic's decision (or P("1"), ``config.output``) on the sample's clip
        ``batch[image_key]`` (lerobot before 0.7 calls reward models by this name)."""
        out = self._critic_output(batch)
        value = out.decision.float() if self.config.output == "decision" else out.p_success.float()
        return value.to(self.config.device or "cpu")

    def _save_pretrained(self, save_directory) -> None:
        self.config._save_pretrained(save_directory)
