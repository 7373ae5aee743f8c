"""VLM-SD: the paper's zero-shot success detector, on any backend."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchrl_d2r.critics.frames import resize_frames, subsample_indices
from torchrl_d2r.critics.prompts import critic_system_prompt, critic_user_prompt
from torchrl_d2r.vlm.base import INSTRUCTION_SLOT, Query, ScoreResult, VLMBackend

__all__ = ["CriticOutput", "VLMSuccessDetector"]


@dataclass
class CriticOutput:
    """The critic's verdict on a batch of clips.

    Args:
        p_success: ``float32 [B]``, P("1") (``nan`` where unscored).
        decision: ``bool [B]``, ``p_success > threshold`` (``False`` where unscored; see ``scored``).
        scored: ``bool [B]``, whether the backend produced a score.
        results: the backend's raw results (answer text, raw probabilities, errors).
    """

    p_success: torch.Tensor
    decision: torch.Tensor
    scored: torch.Tensor
    results: list[ScoreResult]

    def __iter__(self):  # ``p, d = critic(clips, instruction)``
        return iter((self.p_success, self.decision))


class VLMSuccessDetector:
    """Decides "task completed in the last frame?" from a clip and an instruction.

    Each clip is uniformly subsampled to ``num_frames`` frames (the last one always kept), resized to
    ``image_size``, and sent as the paper's VLM-SD prompt: the system prompt, then the frames, then
    the episode text around the instruction. The decision is ``P("1") > threshold``.

    Args:
        backend: a :class:`~torchrl_d2r.vlm.base.VLMBackend`.

    Keyword Args:
        instruction: the default instruction (e.g. an optimized prompt); can be overridden per call.
        real_robot: drop "simulated" from the system prompt.
        num_frames: frames per clip (5 in the paper).
        image_size: frames are resized to this square size (224 in the paper).
        threshold: decision threshold on P("1"); 0.5 reproduces greedy decoding.

    Examples:
        >>> critic = VLMSuccessDetector(backend, instruction="Evaluate ...")  # doctest: +SKIP
        >>> p_success, decision = critic([clip_a, clip_b])  # doctest: +SKIP
    """

    def __init__(
        self,
        backend: VLMBackend,
        *,
        instruction: str | None = None,
        real_robot: bool = False,
        num_frames: int = 5,
        image_size: int = 224,
        threshold: float = 0.5,
    ) -> None:
        self.backend = backend
        self.instruction = instruction
        self.real_robot = real_robot
        self.num_frames = num_frames
        self.image_size = image_size
        self.threshold = threshold
        self.system_prompt = critic_system_prompt(real_robot)

    def clip_query(self, clip: np.ndarray, instruction: str = INSTRUCTION_SLOT, *, subsample: bool = True) -> Query:
        """The query for one clip (``uint8 [T, H, W, 3]``). With ``subsample=False`` the clip's
        frames are used as given (D_sub clips are already cut)."""
        clip = np.asarray(clip)
        if clip.ndim != 4 or clip.shape[0] == 0:
            raise ValueError(f"{type(self).__name__}: a clip must be uint8 [T, H, W, 3] with T >= 1, got {clip.shape}.")
        frames = clip[list(subsample_indices(len(clip), self.num_frames))] if subsample else clip
        frames = resize_frames(frames, self.image_size)
        return Query(self.system_prompt, (*frames, critic_user_prompt(instruction)))

    def _instruction(self, instruction: str | None) -> str:
        instruction = instruction if instruction is not None else self.instruction
        if not instruction:
            raise ValueError(f"{type(self).__name__}: no instruction; pass one here or at construction.")
        return instruction

    def _output(self, results: list[ScoreResult]) -> CriticOutput:
        p = torch.tensor([r.p1 for r in results], dtype=torch.float32)
        scored = torch.tensor([r.scored for r in results], dtype=torch.bool)
        decision = torch.nan_to_num(p, nan=0.0) > self.threshold
        return CriticOutput(p, decision & scored, scored, results)

    def __call__(
        self, clips: Sequence[np.ndarray], instruction: str | None = None, *, subsample: bool = True
    ) -> CriticOutput:
        """Scores a batch of clips (of any lengths) under one instruction, in one backend call."""
        instruction = self._instruction(instruction)
        # slot queries: a backend that keeps clips' image prefixes reuses them across instructions
        queries = [self.clip_query(c, INSTRUCTION_SLOT, subsample=subsample) for c in clips]
        return self._output(self.backend.score_clips(queries, instruction))

    def score_instructions(
        self, clip: np.ndarray, instructions: Sequence[str], *, subsample: bool = True
    ) -> CriticOutput:
        """Scores one clip under many instructions (they share the clip's image prefix)."""
        query = self.clip_query(clip, INSTRUCTION_SLOT, subsample=subsample)
        return self._output(self.backend.score_instructions(query, instructions))
