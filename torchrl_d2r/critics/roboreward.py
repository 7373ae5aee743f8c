"""RoboReward (a Qwen3-VL-8B fine-tuned as a 1–5 progress reward model) behind the critic interface."""
from __future__ import annotations

from typing import ClassVar

from dataclasses import dataclass
import re
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, resize_frames
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import Query, SamplingParams, VLMBackend, Video

__all__ = ["RoboRewardConfig", "RoboRewardModel", "ROBOREWARD_PROMPT", "ROBOREWARD_MODEL_ID", "parse_roboreward_answer"]

ROBOREWARD_MODEL_ID = "teetone/RoboReward-8B"

# Its training prompt, verbatim from the paper's supplementary ("RoboReward"); the video precedes it.
ROBOREWARD_PROMPT = (
    "Given the task, assign a discrete progress score reward (1,2,3,4,5) for the robot in the video in the "
    "format: ANSWER: <score>\n\n"
    "Rubric for end-of-episode progress (judge only the final state without time limits):\n\n"
    "1 - No Success: Final state shows no goal-relevant change for the command.\n\n"
    "2 - Minimal Progress: Final state shows a small but insufficient change toward the goal.\n\n"
    "3 - Partial Completion: The final state shows good progress toward the goal but violates more than one "
    "requirement or a major requirement.\n\n"
    "4 - Near Completion: Final state is correct in region and intent but misses a single minor requirement.\n\n"
    "5 - Perfect Completion: Final state satisfies all requirements.\n\n"
    "Task: {instruction}"
)

_ANSWER_RE = re.compile(r"ANSWER\s*:\s*\**\s*([1-5])\b", re.IGNORECASE)

Mode = Literal["raw", "normalized", "binary"]


def parse_roboreward_answer(text: str | None) -> int | None:
    """The score of the last "ANSWER: <1-5>" in the reply, or ``None``.

    Examples:
        >>> parse_roboreward_answer("ANSWER: 4")
        4
        >>> parse_roboreward_answer("ANSWER: 7") is None
        True
    """
    matches = _ANSWER_RE.findall(text or "")
    return int(matches[-1]) if matches else None


class RoboRewardModel(RewardModel):
    """RoboReward's end-of-episode progress score on the full episode video (not subsampled, as it was
    fine-tuned), with its training prompt, greedy decoding and ``ANSWER: <score>`` parsing.

    Three reward modes (the paper's RoboReward ablation): ``"raw"`` (1–5), ``"normalized"`` ((s − 1) / 4 in
    [0, 1], the paper's default), ``"binary"`` (4 and 5 → 1, else 0). In every mode ``p_success`` is the
    normalized score, and the decision is score ≥ 4 (``threshold`` 0.625 on it) — the binarized rule — so
    confusion matrices agree across modes. A reply without a valid score is counted in
    ``backend.stats.malformed`` and returned unscored.

    Args:
        backend: the VLM (``TransformersVLM("teetone/RoboReward-8B")``; video needs the in-process backend).

    Keyword Args:
        instruction: the task description.
        mode: the reward mode.
        fps: the video's frame rate (timestamps in the prompt).
        image_size: frames are resized to this square size (``None``: as given).
        max_new_tokens: answer budget.
        threshold: decision threshold on the normalized score.
    """

    def __init__(self, backend: VLMBackend, *, instruction: str | None = None, mode: Mode = "normalized",
                 fps: float = 10.0, image_size: int | None = 224, max_new_tokens: int = 32,
                 threshold: float = 0.625) -> None:
        if mode not in ("raw", "normalized", "binary"):
            raise ValueError(f"RoboRewardModel: mode must be 'raw', 'normalized' or 'binary', got {mode!r}.")
        self.backend = backend
        self.instruction = instruction
        self.mode = mode
        self.fps = fps
        self.image_size = image_size
        self.max_new_tokens = max_new_tokens
        self.threshold = threshold
        self.num_frames = None  # the full video
        self.binary = mode == "binary"
        self.reward_range = (1.0, 5.0) if mode == "raw" else (0.0, 1.0)
        self.name = f"RoboReward ({backend.name}, {mode})"

    def clip_query(self, clip: np.ndarray, instruction: str) -> Query:
        clip = as_clip(clip, "RoboRewardModel")
        frames = resize_frames(clip, self.image_size) if self.image_size else clip
        if len(frames) < 2:  # Qwen3-VL's video patches span 2 frames (it pads odd counts itself, not a single one)
            frames = np.concatenate([frames, frames[-1:]])
        # no system prompt: the paper gives only this user prompt, the one RoboReward was trained on
        return Query("", (Video(frames, self.fps),
                                                      ROBOREWARD_PROMPT.format(instruction=instruction)))

    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        instruction = self._instruction(instruction)
        queries = [self.clip_query(c, instruction) for c in clips]  # always the full video
        texts = self.backend.generate(queries, SamplingParams(max_new_tokens=self.max_new_tokens, temperature=0.0))
        parsed = [parse_roboreward_answer(t) for t in texts]
        out = self._output(self._parsed_results(texts, parsed, p1=lambda score: (score - 1) / 4.0,
                                                error="no 'ANSWER: <1-5>' in the reply"))
        s = torch.tensor([float("nan") if v is None else float(v) for v in parsed], dtype=torch.float32)
        if self.mode == "raw":
            reward = s
        elif self.mode == "normalized":
            reward = (s - 1) / 4
        else:
            reward = (s >= 4).float()
        out.reward = torch.nan_to_num(reward, nan=0.0) * out.scored
        return out


# decorators apply bottom-up: the plain name is registered (and listed) first
@register_reward_model("roboreward-binary", description="RoboReward, binarized (4 and 5 -> 1)", scale="binary")
@register_reward_model("roboreward-raw", description="RoboReward, raw 1-5 reward", scale="raw")
@register_reward_model("roboreward", description="RoboReward: 1-5 progress score on the full video, normalized to "
                       "[0, 1]")
@dataclass(kw_only=True)
class RoboRewardConfig(RewardModelConfig):
    """:class:`RoboRewardModel`'s options; it reads the task description on a VLM (``teetone/RoboReward-8B``).

    Keyword Args:
        threshold: the decision threshold on the normalized score (default 0.625).
        scale: the reward :class:`RoboRewardModel` pays (its ``mode``): ``"normalized"``, ``"raw"`` or
            ``"binary"`` (not named ``mode``, which a recipe's ``reward`` config uses for the reward timing).
    """

    text: ClassVar[str] = "task"
    demos: ClassVar[str] = "none"
    needs_backend: ClassVar[bool] = True

    scale: Mode = "normalized"

    def build(self, *, backend, instruction, demo=None, demos=None) -> RoboRewardModel:
        return RoboRewardModel(backend, instruction=instruction, mode=self.scale, **self._kw())
