"""Scoring an instruction on D_sub: decisions, confusion matrix, and the clips it got wrong."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClip, PrefixClipDataset, Split
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.optim.prompts import FailureCase
from torchrl_d2r.vlm.base import VLMError

__all__ = ["Evaluation", "evaluate_instruction"]


@dataclass
class Evaluation:
    """An instruction's results on one split of D_sub.

    Args:
        instruction: the instruction.
        split: ``"optimize"`` or ``"test"``.
        clips: the clips, in D_sub order.
        p_success: P("1") per clip.
        decisions: the critic's decision per clip.
        answers: the critic's raw answer per clip.
        confusion: decisions against the clips' labels.
    """

    instruction: str
    split: str
    clips: list[PrefixClip]
    p_success: np.ndarray
    decisions: np.ndarray
    answers: list[str | None]
    confusion: Confusion

    def objective(self, lam: float = 0.01) -> float:
        return objective(self.confusion, lam)

    def failure_indices(self) -> list[int]:
        """Clips the critic got wrong: false negatives first, then false positives (as the official code)."""
        labels = np.array([c.label for c in self.clips], bool)
        fn = np.flatnonzero(labels & ~self.decisions)
        fp = np.flatnonzero(~labels & self.decisions)
        return [*fn.tolist(), *fp.tolist()]

    def failure_case(self, d_sub: PrefixClipDataset, i: int) -> FailureCase:
        answer = self.answers[i]
        shown = answer.strip() if answer is not None and answer.strip() in ("0", "1") else str(int(self.decisions[i]))
        return FailureCase(d_sub.frames(self.clips[i]), shown, self.clips[i].label)


def evaluate_instruction(
    critic: VLMSuccessDetector,
    d_sub: PrefixClipDataset,
    instruction: str,
    split: Split = "optimize",
    *,
    chunk: int = 64,
    progress: bool = False,
) -> Evaluation:
    """Scores ``instruction`` on every clip of one split of D_sub.

    The clips are already cut (``clip_frame_indices``), so they are sent as they are, not subsampled again.

    Raises:
        VLMError: a clip the backend could not score (its error named).
        ValueError: an empty split.
    """
    clips = d_sub.split(split)
    if not clips:
        raise ValueError(f"evaluate_instruction: the {split!r} split of D_sub is empty.")
    p, d, answers = [], [], []
    for start in tqdm(range(0, len(clips), chunk), desc=f"scoring {split} clips", disable=not progress, leave=False):
        batch = clips[start:start + chunk]
        out = critic([d_sub.frames(c) for c in batch], instruction, subsample=False)
        if not bool(out.scored.all()):
            bad = next(r.error for r in out.results if not r.scored)
            raise VLMError(f"evaluate_instruction: a clip could not be scored: {bad}")
        p.append(out.p_success.numpy())
        d.append(out.decision.numpy())
        answers += [r.answer for r in out.results]
    decisions = np.concatenate(d)
    labels = [c.label for c in clips]
    return Evaluation(instruction, split, clips, np.concatenate(p), decisions, answers,
                      Confusion.from_decisions(decisions, labels))
