"""Scoring an instruction on D_sub: decisions, confusion matrix, and the clips it got wrong."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClip, PrefixClipDataset, Split
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.optim.prompts import FailureCase
from torchrl_d2r.vlm.base import VLMError

__all__ = ["Evaluation", "RaceRejection", "RewardModelReport", "evaluate_instruction", "evaluate_reward_model",
           "race_instruction", "roc_auc"]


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


def _score_cut_clips(critic: VLMSuccessDetector, d_sub: PrefixClipDataset, clips: list[PrefixClip],
                     instruction: str, who: str):
    """The critic on D_sub clips as cut (not subsampled again); an unscored clip is a VLMError naming ``who``."""
    out = critic([d_sub.frames(c) for c in clips], instruction, subsample=False)
    if not bool(out.scored.all()):
        bad = next(r.error for r in out.results if not r.scored)
        raise VLMError(f"{who}: a clip could not be scored: {bad}")
    return out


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

    Keyword Args:
        chunk: clips per critic call (the progress bar moves once per call).
        progress: show a progress bar counting clips.

    Raises:
        VLMError: a clip the backend could not score (its error named).
        ValueError: an empty split.
    """
    clips = d_sub.split(split)
    if not clips:
        raise ValueError(f"evaluate_instruction: the {split!r} split of D_sub is empty.")
    p, d, answers = [], [], []
    # the bar counts clips, not chunks, so it moves as soon as the first clips are scored
    with tqdm(total=len(clips), desc=f"scoring {split} clips", unit="clip", disable=not progress,
              leave=False) as bar:
        for start in range(0, len(clips), chunk):
            out = _score_cut_clips(critic, d_sub, clips[start:start + chunk], instruction, "evaluate_instruction")
            p.append(out.p_success.numpy())
            d.append(out.decision.numpy())
            answers += [r.answer for r in out.results]
            bar.update(len(out.results))
    decisions = np.concatenate(d)
    labels = [c.label for c in clips]
    return Evaluation(instruction, split, clips, np.concatenate(p), decisions, answers,
                      Confusion.from_decisions(decisions, labels))


@dataclass
class RaceRejection:
    """A candidate stopped early because it can no longer beat the incumbent.

    Args:
        instruction: the candidate.
        bound: the best objective it could still reach when stopped (every unscored clip right).
        incumbent_objective: the objective it had to beat strictly.
        clips_scored: clips scored before stopping.
        clips_total: clips in the split.
        confusion_so_far: its decisions on the scored clips.
    """

    instruction: str
    bound: float
    incumbent_objective: float
    clips_scored: int
    clips_total: int
    confusion_so_far: Confusion

    def as_dict(self) -> dict:
        return {"bound": self.bound, "incumbent_objective": self.incumbent_objective,
                "clips_scored": self.clips_scored, "clips_total": self.clips_total,
                "confusion_so_far": self.confusion_so_far.as_dict()}


def _race_order(incumbent: Evaluation) -> list[int]:
    """Negatives first (TNR dominates the objective), those the incumbent found most success-like first;
    then positives, the incumbent's least confident first."""
    labels = np.array([c.label for c in incumbent.clips], bool)
    p = np.nan_to_num(incumbent.p_success, nan=0.0)
    neg = np.flatnonzero(~labels)
    pos = np.flatnonzero(labels)
    return [*neg[np.argsort(-p[neg], kind="stable")].tolist(), *pos[np.argsort(p[pos], kind="stable")].tolist()]


def race_instruction(
    critic: VLMSuccessDetector,
    d_sub: PrefixClipDataset,
    instruction: str,
    incumbent: Evaluation,
    *,
    lam: float = 0.01,
    chunk: int = 16,
) -> Union[Evaluation, RaceRejection]:
    """Scores ``instruction`` only as far as needed to know whether it strictly beats ``incumbent``.

    Clips are scored in :func:`_race_order`, ``chunk`` at a time. After each chunk the best objective the
    candidate can still reach is ``(N_neg - FP)/N_neg + λ (N_pos - FN)/N_pos`` (every unscored clip
    decided right); once that is ≤ the incumbent's objective the candidate is rejected. A candidate that is
    never stopped is scored on every clip and returned as the same :class:`Evaluation` that
    :func:`evaluate_instruction` gives, so accepted prompts and the incumbent's statistics are those of the
    full evaluation.

    Args:
        incumbent: the incumbent's full evaluation on the same split (its clips set the order).
    """
    clips = incumbent.clips
    labels = np.array([c.label for c in clips], bool)
    n_neg, n_pos = int((~labels).sum()), int(labels.sum())
    target = incumbent.objective(lam)
    order = _race_order(incumbent)
    p = np.full(len(clips), np.nan)
    d = np.zeros(len(clips), bool)
    answers: list[str | None] = [None] * len(clips)
    fp = fn = done = 0
    for start in range(0, len(order), chunk):
        idx = order[start:start + chunk]
        out = _score_cut_clips(critic, d_sub, [clips[i] for i in idx], instruction, "race_instruction")
        for j, i in enumerate(idx):
            p[i], d[i], answers[i] = float(out.p_success[j]), bool(out.decision[j]), out.results[j].answer
            fp += int(d[i] and not labels[i])
            fn += int(labels[i] and not d[i])
        done += len(idx)
        bound = (1 - fp / n_neg if n_neg else 0.0) + lam * (1 - fn / n_pos if n_pos else 0.0)
        if bound <= target and done < len(order):
            seen = np.array(order[:done])
            return RaceRejection(instruction, bound, target, done, len(order),
                                 Confusion.from_decisions(d[seen], labels[seen]))
    return Evaluation(instruction, incumbent.split, clips, p.astype(np.float32), d, answers,
                      Confusion.from_decisions(d, labels))


@dataclass
class RewardModelReport:
    """A reward model's results on one split of D_sub: confusion at its threshold, and ROC AUC of its score."""

    name: str
    split: str
    confusion: Confusion
    auc: float
    unscored: int
    objective: float

    def as_dict(self) -> dict:
        return {"name": self.name, "split": self.split, "confusion": self.confusion.as_dict(), "auc": self.auc,
                "unscored": self.unscored, "objective": self.objective}


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC by the rank statistic (ties count one half); ``nan`` without both classes."""
    scores, labels = np.asarray(scores, float), np.asarray(labels, bool)
    pos, neg = scores[labels], scores[~labels]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def evaluate_reward_model(model, d_sub: PrefixClipDataset, split: Split = "optimize", *, lam: float = 0.01,
                          chunk: int = 16, stride: int = 1, progress: bool = False) -> RewardModelReport:
    """Any reward model (:class:`~torchrl_d2r.critics.RewardModel`) on D_sub: each clip is sent as the demo's
    frames 0..t, which the model subsamples its own way (VLM-SD's 5 frames are exactly D_sub's clip), so
    binary and continuous models, full-video and final-frame ones, are compared on the same clips. Unscored
    clips (malformed answers) count as "no success" in the confusion matrix and are reported. ``stride`` > 1
    evaluates every stride-th clip only (a quick look; the report says so in ``split``)."""
    clips = d_sub.split(split)[::stride]
    if not clips:
        raise ValueError(f"evaluate_reward_model: the {split!r} split of D_sub is empty.")
    p, d, scored = [], [], []
    with tqdm(total=len(clips), desc=f"{getattr(model, 'name', 'model')} on {split}", unit="clip",
              disable=not progress, leave=False) as bar:
        for start in range(0, len(clips), chunk):
            batch = clips[start:start + chunk]
            prefixes = [d_sub.demos[c.demo].images[d_sub.camera][: c.t + 1] for c in batch]
            out = model(prefixes, subsample=True)
            p.append(out.p_success.numpy())
            d.append(out.decision.numpy())
            scored.append(out.scored.numpy())
            bar.update(len(batch))
    p, d, scored = np.concatenate(p), np.concatenate(d), np.concatenate(scored)
    labels = np.array([c.label for c in clips], bool)
    confusion = Confusion.from_decisions(d, labels)
    where = split if stride == 1 else f"{split}[::{stride}]"
    return RewardModelReport(getattr(model, "name", type(model).__name__), where, confusion,
                             roc_auc(np.nan_to_num(p, nan=-1.0), labels), int((~scored).sum()),
                             objective(confusion, lam))
