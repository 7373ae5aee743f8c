"""VLM-SD: the paper's zero-shot success detector, on any backend."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, resize_frames, subsample_indices
from torchrl_d2r.critics.presets import resolve_instruction
from torchrl_d2r.critics.prompts import (
    critic_system_prompt,
    critic_user_prompt,
    generic_instruction,
    parse_final_binary,
)
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import INSTRUCTION_SLOT, AnswerRule, Query, SamplingParams, ScoreResult, VLMBackend

__all__ = ["CriticOutput", "VLMSuccessDetector", "VLMSDConfig"]


class VLMSuccessDetector(RewardModel):
    """Decides "task completed in the last frame?" from a clip and an instruction.

    Each clip is uniformly subsampled to ``num_frames`` frames (the last one always kept), resized to
    ``image_size``, and sent as the paper's VLM-SD prompt: the system prompt, then the frames, then
    the episode text around the instruction. The decision is ``P("1") > threshold``, and "no success" for a
    malformed answer — one that is not exactly "0"/"1" under ``answer_rule="official"`` (the default and the
    official Demo2Reward code's rule; evaluation then counts it as an error for both classes), or only one
    without the two digits at all under ``"renormalize"`` (P("1") renormalized over the two answer tokens).

    The paper's ablations of VLM-SD (supplementary "Ablation of VLM-SD") are options: ``num_frames=None``
    (Full Video: every frame), ``num_frames=1`` (Final Frame), ``reasoning=True`` (Descr.: the critic describes
    the clip and explains itself before answering; the decision is read from its final 0/1, see
    :data:`~torchrl_d2r.critics.prompts.REASONING_USER_SUFFIX`), and a different critic model is another backend.

    Args:
        backend: a :class:`~torchrl_d2r.vlm.base.VLMBackend`.

    Keyword Args:
        instruction: the default instruction (e.g. an optimized prompt, or ``"preset:NAME"`` for one of the
            paper's); can be overridden per call.
        real_robot: drop "simulated" from the system prompt.
        num_frames: frames per clip (5 in the paper); ``None`` sends every frame.
        image_size: frames are resized to this square size (224 in the paper).
        threshold: decision threshold on P("1"); 0.5 reproduces greedy decoding.
        reasoning: the Descr. ablation (free text, then the answer; greedy decoding).
        reasoning_tokens: the token budget of that answer.
        answer_rule: what a malformed answer means: ``"official"``, ``"renormalize"`` or an
            :class:`~torchrl_d2r.vlm.base.AnswerRule` (e.g. with a ``min_mass`` threshold on p("0") + p("1")).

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
        num_frames: int | None = 5,
        image_size: int = 224,
        threshold: float = 0.5,
        reasoning: bool = False,
        reasoning_tokens: int = 256,
        answer_rule: AnswerRule | str | None = None,
    ) -> None:
        self.answer_rule = AnswerRule.of(answer_rule)
        self.backend = backend
        self.reasoning = reasoning
        self.reasoning_tokens = reasoning_tokens
        self.binary = True
        self.name = f"VLM-SD ({backend.name}" + (", Descr." if reasoning else "") + (
            ", full video" if num_frames is None else f", {num_frames} frames") + ")"
        self.instruction = resolve_instruction(instruction)
        self.real_robot = real_robot
        self.num_frames = num_frames
        self.image_size = image_size
        self.threshold = threshold
        self.system_prompt = critic_system_prompt(real_robot, reasoning=reasoning)

    def clip_query(self, clip: np.ndarray, instruction: str = INSTRUCTION_SLOT, *, subsample: bool = True) -> Query:
        """The query for one clip (``uint8 [T, H, W, 3]``). With ``subsample=False`` the clip's
        frames are used as given (D_sub clips are already cut)."""
        clip = as_clip(clip, type(self).__name__)
        if subsample and self.num_frames is not None:
            clip = clip[list(subsample_indices(len(clip), self.num_frames))]
        frames = resize_frames(clip, self.image_size)
        return Query(self.system_prompt, (*frames, critic_user_prompt(instruction, reasoning=self.reasoning)))

    def __call__(
        self, clips: Sequence[np.ndarray], instruction: str | None = None, *, subsample: bool = True
    ) -> CriticOutput:
        """Scores a batch of clips (of any lengths) under one instruction, in one backend call."""
        instruction = self._instruction(instruction)
        if self.reasoning:
            return self._output(self._reason([self.clip_query(c, instruction, subsample=subsample) for c in clips]))
        # slot queries: a backend that keeps clips' image prefixes reuses them across instructions
        queries = [self.clip_query(c, INSTRUCTION_SLOT, subsample=subsample) for c in clips]
        return self._output(self.backend.score_clips(queries, instruction))

    def _reason(self, queries: list[Query]) -> list[ScoreResult]:
        """Descr.: greedy free text; the decision is its final "0"/"1" (P = 1 or 0). An answer without one is
        malformed (no P("1"); ``format_ok=False``) and counted in ``backend.stats.malformed``."""
        texts = self.backend.generate(queries, SamplingParams(max_new_tokens=self.reasoning_tokens, temperature=0.0))
        return self._parsed_results(texts, [parse_final_binary(t) for t in texts],
                                    error="no final 0/1 answer in the reasoning")

    def score_instructions(
        self, clip: np.ndarray, instructions: Sequence[str], *, subsample: bool = True
    ) -> CriticOutput:
        """Scores one clip under many instructions (they share the clip's image prefix)."""
        query = self.clip_query(clip, INSTRUCTION_SLOT, subsample=subsample)
        return self._output(self.backend.score_instructions(query, instructions))


# decorators apply bottom-up: the paper's VLM-SD is registered (and listed) first
@register_reward_model("vlm-sd-descr", description="VLM-SD ablation: a description and reasoning before the answer "
                       "(Descr.)", reasoning=True)
@register_reward_model("vlm-sd-final-frame", description="VLM-SD ablation: the final frame only", num_frames=1)
@register_reward_model("vlm-sd-full-video", description="VLM-SD ablation: every frame of the clip", num_frames=None)
@register_reward_model("vlm-sd", description="VLM-SD: 5 subsampled frames, binary answer from the logits (the "
                       "paper's reward model)")
@dataclass(kw_only=True)
class VLMSDConfig(RewardModelConfig):
    """:class:`VLMSuccessDetector`'s options; it reads an instruction (default: the paper's generic one) on a VLM.

    Keyword Args:
        threshold: the decision threshold on P("1") (default 0.5).
        num_frames: frames per clip (``None``: every frame).
        reasoning: the Descr. ablation.
        real_robot: drop "simulated" from the system prompt.
    """

    text: ClassVar[str] = "instruction"
    demos: ClassVar[str] = "none"
    needs_backend: ClassVar[bool] = True

    num_frames: int | None = 5
    reasoning: bool = False
    real_robot: bool = False

    def default_text(self, task_text: str) -> str:
        return generic_instruction(task_text)

    def build(self, *, backend, instruction, demo=None, demos=None) -> VLMSuccessDetector:
        return VLMSuccessDetector(backend, instruction=instruction, real_robot=self.real_robot,
                                  num_frames=self.num_frames, reasoning=self.reasoning, **self._kw())
