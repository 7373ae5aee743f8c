"""TOPReward (Chen et al. 2026, "Token Probabilities as Hidden Zero-Shot Rewards for Robotics") as a peer critic,
through LeRobot's own implementation (``lerobot.rewards.topreward``): its prompt, its encoder step and its
log-likelihood (``compute_log_probability`` from lerobot 0.7, ``compute_reward`` before), run on the VLM this
package already loaded.

TOPReward reads log P("True") — the likelihood of the last token of "… Decide whether the above statement is
True or not. The answer is: True" after a video of the episode and the task statement — as the episode's
progress. Here it scores a clip (the episode so far) and its P("True") is the critic's score, thresholded for a
decision (:attr:`TOPRewardCritic.threshold`, default 0.5, stated in its name). See ``docs/baselines/topreward.md``
for what differs from its paper.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torchrl._utils import implement_for

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, subsample_indices
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import ScoreResult, VLMBackend

__all__ = ["TOPRewardCritic", "TOPRewardCriticConfig"]

#: LeRobot's TOPReward reads its frames from this observation key (its config's default); the critic fills it.
IMAGE_KEY = "observation.images.top"


@implement_for("lerobot")
def lerobot_log_p_true(model: Any, batch: dict[str, Any]) -> torch.Tensor:
    """LeRobot's TOPReward log P("True") of one pre-processed batch, by the name the installed lerobot gives it.

    lerobot 0.7 renamed ``compute_reward`` to ``compute_log_probability`` (its base class's ``compute_reward``
    now raises); the number is the same.
    """
    raise NotImplementedError("no TOPReward log-likelihood for the installed lerobot version")


@lerobot_log_p_true.register(from_version=None, to_version="0.7.0")
def _(model: Any, batch: dict[str, Any]) -> torch.Tensor:
    return model.compute_reward(batch)


@lerobot_log_p_true.register(from_version="0.7.0")
def _(model: Any, batch: dict[str, Any]) -> torch.Tensor:
    return model.compute_log_probability(batch)


def _lerobot_topreward(backend: VLMBackend, *, num_frames: int, fps: float):
    """LeRobot's ``TOPRewardModel`` on ``backend``'s already loaded VLM, and LeRobot's pre-processor for it."""
    # lerobot's TOPReward pulls in its processor stack and huggingface_hub: imported when one is built
    from lerobot.rewards.pretrained import PreTrainedRewardModel
    from lerobot.rewards.topreward import TOPRewardConfig, TOPRewardModel
    from lerobot.rewards.topreward.processor_topreward import make_topreward_pre_post_processors

    model = getattr(backend, "model", None)
    if not isinstance(model, torch.nn.Module) or not hasattr(backend, "processor"):
        raise ValueError(f"the topreward reward model reads the log-likelihood of its prompt's last token, so it runs "
                         f"on a VLM in this process (a model folder or hub id as the critic), not on {backend.name!r}.")

    class _OnLoadedVLM(TOPRewardModel):
        """LeRobot's TOPReward with the VLM handed in instead of loaded a second time (its ``__init__`` only
        loads ``vlm_name``; its log-likelihood method is LeRobot's, unchanged)."""

        def __init__(self, config: TOPRewardConfig, vlm: torch.nn.Module) -> None:
            PreTrainedRewardModel.__init__(self, config)
            self.config = config
            self.model = vlm

    device = str(next(model.parameters()).device)
    config = TOPRewardConfig(vlm_name=backend.name, device=device, max_frames=num_frames, fps=fps)
    preprocessor, _ = make_topreward_pre_post_processors(config)
    return _OnLoadedVLM(config, model), preprocessor


class TOPRewardCritic(RewardModel):
    """TOPReward on episode clips: P("True") from LeRobot's log-likelihood on ``num_frames`` frames of the
    clip (uniformly, the last one kept: the rule D_sub's clips are cut by), thresholded.

    Args:
        backend: an in-process VLM (:class:`~torchrl_d2r.vlm.TransformersVLM`, a Qwen3-VL: LeRobot's TOPReward
            supports only that family); its model is shared, not loaded again.

    Keyword Args:
        instruction: the task statement TOPReward scores (its paper: the task description).
        num_frames: frames of the clip it sees (LeRobot's ``max_frames``, default 16; at least 2, as Qwen3-VL's
            video patches span 2 frames).
        fps: the frame rate the video is described with (LeRobot's default 2).
        threshold: the decision threshold on P("True").
        binary: the RL reward is the decision (``True``) rather than P("True") (default).

    Examples:
        >>> critic = TOPRewardCritic(TransformersVLM("Qwen/Qwen3-VL-8B-Instruct"),  # doctest: +SKIP
        ...                          instruction="close the box")
        >>> p_true, decision = critic([episode_frames])  # doctest: +SKIP
    """

    def __init__(self, backend: VLMBackend, *, instruction: str, num_frames: int = 16, fps: float = 2.0,
                 threshold: float = 0.5, binary: bool = False) -> None:
        if num_frames < 2:
            raise ValueError(f"TOPRewardCritic: num_frames must be >= 2 (Qwen3-VL's video patches span 2 frames), "
                             f"got {num_frames}.")
        if not 0.0 <= threshold <= 1.0:
            raise ValueError(f"TOPRewardCritic: threshold is a probability, in [0, 1]; got {threshold}.")
        self.backend = backend
        self.instruction = instruction
        self.num_frames = int(num_frames)
        self.threshold = float(threshold)
        self.binary = bool(binary)
        self.lerobot_model, self.preprocessor = _lerobot_topreward(backend, num_frames=self.num_frames, fps=fps)
        self.name = f"TOPReward (LeRobot's; P(True) > {self.threshold:g}, {self.num_frames} frames)"

    def __repr__(self) -> str:
        return f"{type(self).__name__}(backend={self.backend.name!r}, num_frames={self.num_frames}, " \
               f"threshold={self.threshold})"

    def batch(self, clip: np.ndarray, instruction: str | None = None, *, subsample: bool = True) -> dict[str, Any]:
        """The LeRobot-style batch one clip is scored from, before LeRobot's pre-processor: its frames
        ``uint8 [1, T, 3, H, W]`` under :data:`IMAGE_KEY` and the task statement under ``"task"``."""
        clip = as_clip(clip, "TOPRewardCritic")
        if subsample:
            clip = clip[list(subsample_indices(len(clip), self.num_frames))]
        elif len(clip) < 2:
            clip = clip[[0, 0]]  # a one-frame clip is a still video of two frames
        video = torch.from_numpy(np.ascontiguousarray(clip)).permute(0, 3, 1, 2).unsqueeze(0)
        return {IMAGE_KEY: video, "task": self._instruction(instruction)}

    @torch.no_grad()
    def log_p_true(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                   subsample: bool = True) -> torch.Tensor:
        """LeRobot's TOPReward reward, log P("True"), one clip at a time (clips differ in length)."""
        out = [lerobot_log_p_true(self.lerobot_model,
                                  self.preprocessor(self.batch(c, instruction, subsample=subsample)))
               for c in clips]
        return torch.cat(out).float().cpu() if out else torch.zeros(0)

    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        log_p = self.log_p_true(clips, instruction, subsample=subsample)
        p_true = log_p.exp()
        results = [ScoreResult(p1=float(p), answer=f"log P(True) {float(lp):.6g}", format_ok=True)
                   for p, lp in zip(p_true, log_p)]
        out = self._output(results)
        if not self.binary:
            out.reward = p_true.float()
        return out


@register_reward_model("topreward", description="TOPReward (LeRobot's implementation): P(\"True\") after the task "
                       "statement, on 16 frames of the clip; reward = P(True)")
@dataclass(kw_only=True)
class TOPRewardCriticConfig(RewardModelConfig):
    """:class:`TOPRewardCritic`'s options; it reads the task description, on an in-process Qwen3-VL.

    Keyword Args:
        threshold: the decision threshold on P("True") (default 0.5).
        num_frames: frames of the clip it sees (default 16, LeRobot's ``max_frames``).
        fps: the frame rate the video is described with (default 2.0, LeRobot's).
        binary: pay the decision in RL instead of P("True").
    """

    text: ClassVar[str] = "task"
    demos: ClassVar[str] = "none"
    needs_backend: ClassVar[bool] = True

    num_frames: int = 16
    fps: float = 2.0
    binary: bool = False

    def build(self, *, backend, instruction, demo=None, demos=None) -> TOPRewardCritic:
        return TOPRewardCritic(backend, instruction=instruction, num_frames=self.num_frames, fps=self.fps,
                               binary=self.binary, **self._kw())
