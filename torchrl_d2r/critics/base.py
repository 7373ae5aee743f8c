"""The interface every reward model on a clip offers (VLM-SD and the baselines), and its output."""
from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchrl_d2r.vlm.base import AnswerRule, ScoreResult, decide_success

__all__ = ["CriticOutput", "RewardModel"]


@dataclass
class CriticOutput:
    """A reward model's verdict on a batch of clips.

    Args:
        p_success: ``float32 [B]``: P("1") for binary critics, the model's reward mapped to [0, 1] for continuous
            ones (the score thresholded for ``decision`` and ranked for ROC AUC); ``nan`` where unscored.
        decision: ``bool [B]``, ``p_success > threshold`` and well formed: "no success" where unscored or
            malformed (see ``scored`` and ``malformed``).
        scored: ``bool [B]``, whether the model produced a score.
        results: the backend's raw results (answer text, raw probabilities, errors).
        reward: ``float32 [B]``, the reward an RL agent receives: ``decision`` for binary critics, the model's
            reward (e.g. RoboReward's raw 1–5) for continuous ones. Defaults to ``decision``.
        answered: ``bool [B]``, whether the model answered at all; ``False`` only where the backend produced
            nothing (a server failing after its retries): such a clip must be refused, never counted.
            Defaults to ``scored``.
        malformed: ``bool [B]``, an answer that is not in the asked format under the model's
            :class:`~torchrl_d2r.vlm.base.AnswerRule` (``official``: any greedy answer but exactly "0"/"1").
            Defaults to answered but unscored.

    Unpacking gives the two fields most callers want, and only those: ``p_success, decision = critic(clips)``
    (``iter`` yields exactly them); the others are read as attributes (``out.malformed``, ``out.reward``, ...).
    """

    p_success: torch.Tensor
    decision: torch.Tensor
    scored: torch.Tensor
    results: list[ScoreResult]
    reward: torch.Tensor | None = None
    answered: torch.Tensor | None = None
    malformed: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.reward is None:
            self.reward = self.decision.float()
        if self.answered is None:
            self.answered = self.scored.clone()
        if self.malformed is None:
            self.malformed = self.answered & ~self.scored

    def decided_at(self, threshold: float) -> torch.Tensor:
        """The decisions at another ``threshold`` on the same scores: ``p_success > threshold``, and "no success"
        where unscored or malformed (as ``decision`` is at the model's own threshold)."""
        return decide_success(self.p_success, threshold, valid=self.scored & ~self.malformed)

    @property
    def unanswered(self) -> list[int]:
        """Indices of the clips the backend could not answer."""
        return torch.nonzero(~self.answered).flatten().tolist()

    def __iter__(self):
        """``p_success, decision = out``: the two fields, not all seven (see the class docstring)."""
        return iter((self.p_success, self.decision))


class RewardModel(abc.ABC):
    """A reward model on episode clips, usable wherever the VLM-SD critic is: in
    :class:`~torchrl_d2r.transforms.VLMRewardTransform`, in ``d2r evaluate --reward-model``, and as the
    recipes' ``vlm`` reward source.

    Subclasses implement :meth:`__call__`. Attributes read by the callers:

    - ``name``: what the model is, for reports;
    - ``binary``: the reward is a decision (0/1) rather than a continuous value;
    - ``num_frames``: how many frames of an episode it reads with ``subsample=True`` (uniformly, the last one
      kept: :func:`~torchrl_d2r.critics.frames.subsample_indices`), or ``None`` for every frame — an env may
      then render the critic camera only at those frames;
    - ``backend``: the VLM backend (its counters are logged), or ``None``;
    - ``instruction``: the default instruction / task description;
    - ``reward_range``: the bounds of ``CriticOutput.reward`` (the reward spec the transform writes);
    - ``answer_rule``: what a malformed answer means (:class:`~torchrl_d2r.vlm.base.AnswerRule`; default
      ``official``: an error for evaluation, "no success" in RL).
    """

    name: str = "reward model"
    binary: bool = True
    num_frames: int | None = 5
    backend = None
    instruction: str | None = None
    threshold: float = 0.5
    reward_range: tuple[float, float] = (0.0, 1.0)
    answer_rule: AnswerRule = AnswerRule()

    @abc.abstractmethod
    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        """Scores a batch of clips (``uint8 [T, H, W, 3]`` each, the episode so far)."""

    def _instruction(self, instruction: str | None) -> str:
        instruction = instruction if instruction is not None else self.instruction
        if not instruction:
            raise ValueError(f"{type(self).__name__}: no instruction; pass one here or at construction.")
        return instruction

    def _parsed_results(self, texts: Sequence[str], values: Sequence[float | None], *,
                        p1: Callable[[float], float] = float, error: str | Callable[[int], str]) -> list[ScoreResult]:
        """Free-text answers as scores, by the one rule every generating reward model follows: a parsed value
        gives ``ScoreResult(p1=p1(value))``; an answer without one (``None``) is malformed — no P("1"),
        ``format_ok=False``, ``error`` (a text, or a function of the answer's index) — and counted in
        ``backend.stats.malformed``, never a silent 0.

        Args:
            texts: the answers.
            values: what the model's parser read from each (``None``: nothing in the asked format).

        Keyword Args:
            p1: the parsed value mapped to [0, 1].
            error: why an unparsed answer is malformed.
        """
        out = []
        for i, (text, value) in enumerate(zip(texts, values, strict=True)):
            if value is None:
                self.backend.stats.malformed += 1
                out.append(ScoreResult(p1=float("nan"), answer=text, format_ok=False,
                                       error=error(i) if callable(error) else error))
            else:
                out.append(ScoreResult(p1=p1(value), answer=text, format_ok=True))
        return out

    def _output(self, results: list[ScoreResult], reward: torch.Tensor | None = None) -> CriticOutput:
        rule = AnswerRule.of(self.answer_rule)
        p = torch.tensor([r.p1 for r in results], dtype=torch.float32)
        scored = torch.tensor([r.scored for r in results], dtype=torch.bool)
        answered = torch.tensor([r.answered for r in results], dtype=torch.bool)
        malformed = torch.tensor([rule.malformed(r) for r in results], dtype=torch.bool)
        decision = decide_success(p, self.threshold, valid=scored & ~malformed)
        return CriticOutput(p, decision, scored, results, reward, answered=answered, malformed=malformed)
