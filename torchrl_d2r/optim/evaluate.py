"""Scoring an instruction on D_sub: decisions, confusion matrix, and the clips it got wrong.

Racing a candidate against the incumbent is :mod:`torchrl_d2r.optim.race`; comparing reward models on D_sub,
:mod:`torchrl_d2r.optim.reward_model_report`."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClip, PrefixClipDataset, Split
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.optim.prompts import FailureCase
from torchrl_d2r.optim.threshold import ThresholdChoice, choose_threshold, roc_auc
from torchrl_d2r.vlm.base import AnswerRule, VLMError, decide_success

__all__ = ["Evaluation", "SplitEvaluations", "evaluate_instruction", "evaluate_splits", "fit_critic_caches",
           "refuse_unanswered"]

#: Failures quoted in the error when clips could not be scored.
_QUOTED = 3


@dataclass
class Evaluation:
    """An instruction's results on one split of D_sub.

    Args:
        instruction: the instruction.
        split: ``"optimize"`` or ``"test"``.
        clips: the clips, in D_sub order.
        p_success: P("1") per clip (``nan`` where the answer held no P("1")).
        decisions: the critic's decision per clip ("no success" where malformed: what an RL agent is paid).
        answers: the critic's raw (greedy) answer per clip.
        confusion: the clips' labels against the decisions, malformed answers counted by ``rule``.
        malformed: ``bool`` per clip: the answer is malformed under ``rule``.
        mass: p("0") + p("1") per clip under the full next-token distribution (``nan`` where unknown).
        rule: the critic's :class:`~torchrl_d2r.vlm.base.AnswerRule`.
        threshold: the threshold on P("1") the decisions were taken at (the critic's; :meth:`with_threshold`'s).
    """

    instruction: str
    split: str
    clips: list[PrefixClip]
    p_success: np.ndarray
    decisions: np.ndarray
    answers: list[str | None]
    confusion: Confusion
    malformed: np.ndarray | None = None
    mass: np.ndarray | None = None
    rule: AnswerRule = field(default_factory=AnswerRule)
    threshold: float = 0.5

    def __post_init__(self) -> None:
        if self.malformed is None:
            self.malformed = np.zeros(len(self.clips), bool)
        if self.mass is None:
            self.mass = np.full(len(self.clips), np.nan, np.float32)

    def objective(self, lam: float = 0.01) -> float:
        return objective(self.confusion, lam)

    @property
    def labels(self) -> np.ndarray:
        """``bool`` per clip: its D_sub label."""
        return np.array([c.label for c in self.clips], bool)

    @property
    def _errors(self) -> np.ndarray | None:
        """The clips counted as errors whatever the decision: malformed answers under ``official``."""
        return self.malformed if self.rule.errors_count_against else None

    def choose_threshold(self, lam: float = 0.01) -> ThresholdChoice:
        """The threshold on P("1") that maximizes this split's TNR + λ·TPR
        (:func:`~torchrl_d2r.optim.threshold.choose_threshold`; malformed answers stay errors under ``official``)."""
        return choose_threshold(self.p_success, self.labels, lam=lam, wrong=self._errors)

    def with_threshold(self, tau: float) -> Evaluation:
        """These scores decided at another threshold (success where P("1") > ``tau``): no clip is scored again."""
        decisions = decide_success(np.asarray(self.p_success, float), tau, valid=~np.asarray(self.malformed, bool))
        return replace(self, decisions=decisions, threshold=float(tau),
                       confusion=Confusion.from_decisions(decisions, self.labels, errors=self._errors))

    @property
    def auc(self) -> float:
        """The ROC AUC of P("1") against the labels (:func:`~torchrl_d2r.optim.threshold.roc_auc`)."""
        return roc_auc(self.p_success, self.labels)

    @property
    def n_malformed(self) -> int:
        """Malformed answers on this split."""
        return int(np.asarray(self.malformed).sum())

    @property
    def well_formed(self) -> np.ndarray:
        """``bool`` per clip: the answer is well formed under ``rule``."""
        return ~np.asarray(self.malformed, bool)

    def counted_decisions(self) -> np.ndarray:
        """The decisions the confusion matrix counts: under ``official`` a malformed answer is wrong for both
        classes (1 on a negative clip, 0 on a positive one); under ``renormalize`` the critic's decision."""
        return _counted(self.decisions, self.malformed, self.labels, self.rule)

    def failure_indices(self) -> list[int]:
        """Clips the critic got wrong (malformed answers included under ``official``): false negatives first, then
        false positives (as the official code)."""
        labels = self.labels
        d = self.counted_decisions()
        fn = np.flatnonzero(labels & ~d)
        fp = np.flatnonzero(~labels & d)
        return [*fn.tolist(), *fp.tolist()]

    def shown_answer(self, i: int) -> str:
        """What the meta-critic reads as the critic's output on clip ``i``: the raw answer (its first non-empty
        line, stripped, as the official code prints it) when it is malformed under ``official``, else the digit."""
        answer = self.answers[i]
        if answer is not None and answer.strip() in ("0", "1"):
            return answer.strip()
        if self.rule.errors_count_against and bool(self.malformed[i]) and answer is not None:
            return next((line.strip() for line in answer.strip().splitlines() if line.strip()), "")
        return str(int(self.decisions[i]))

    def failure_case(self, d_sub: PrefixClipDataset, i: int) -> FailureCase:
        return FailureCase(d_sub.frames(self.clips[i]), self.shown_answer(i), self.clips[i].label)

    def answer_stats(self) -> dict:
        """Malformed answers and the answer-token mass, for logs and reports."""
        mass = np.asarray(self.mass, float)
        known = mass[~np.isnan(mass)]
        return {"malformed": self.n_malformed, "clips": len(self.clips), "rule": self.rule.mode,
                "mean_answer_mass": float(known.mean()) if len(known) else None}


def _counted(decisions, malformed, labels, rule: AnswerRule) -> np.ndarray:
    d = np.asarray(decisions, bool)
    if rule.errors_count_against:
        d = np.where(np.asarray(malformed, bool), ~np.asarray(labels, bool), d)
    return d


def refuse_unanswered(out, who: str, what: str = "clips") -> None:
    """Raises :class:`VLMError` if the backend could not answer some of ``out``'s clips (a result computed from
    clips that were not scored would be a lie): the count and the first few failures, and what to do.

    Args:
        out: a :class:`~torchrl_d2r.critics.base.CriticOutput`.
        who: the caller, named in the error.
        what: what was scored.
    """
    bad = out.unanswered
    if bad:
        first = "; ".join(f"#{i}: {out.results[i].error}" for i in bad[:_QUOTED])
        raise VLMError(
            f"{who}: {len(bad)} of {len(out.results)} {what} could not be scored by the backend, so no confusion "
            f"matrix, objective or reward is computed from them (first failures: {first}). Check the server (its "
            "log, `curl BASE_URL/models`) and rerun: with a score cache, the clips already scored are not paid again."
        )


def fit_critic_caches(critic, d_sub: PrefixClipDataset):
    """Sizes the critic backend's ``"auto"`` prefix and vision stores for every clip of D_sub (both splits), within
    the backend's memory budget (:meth:`~torchrl_d2r.vlm.TransformersVLM.fit_caches`), once per D_sub. The
    optimizer and the evaluation functions call it, so the defaults keep every clip's prefix and every distinct
    frame's vision outputs; a backend without such stores (a server, a double) is left alone.

    Args:
        critic: the critic (any object with ``backend`` and ``clip_query``; wrappers such as
            :class:`~torchrl_d2r.vlm.CachedVLM` are looked through).
        d_sub: the prefix clips.

    Returns:
        The backend's :class:`~torchrl_d2r.vlm.prefix_scoring.CacheSizes`, or ``None`` (nothing to size, or
        already sized for this D_sub).

    Examples:
        >>> print(fit_critic_caches(critic, d_sub))  # doctest: +SKIP
        299/299 clip prefixes (0.22 MiB each), 286/286 frames' vision outputs (0.05 MiB each): 0.08 GiB of ...
    """
    backend, seen = getattr(critic, "backend", None), set()
    while backend is not None and not hasattr(backend, "fit_caches") and id(backend) not in seen:
        seen.add(id(backend))
        backend = getattr(backend, "backend", None)
    if backend is None or not hasattr(backend, "fit_caches") or not hasattr(critic, "clip_query"):
        return None
    mark = (id(d_sub), len(d_sub))
    if getattr(backend, "_fitted_for", None) == mark:
        return None
    backend._fitted_for = mark
    return backend.fit_caches([critic.clip_query(d_sub.frames(c), subsample=False) for c in d_sub])


def _score_cut_clips(critic: VLMSuccessDetector, d_sub: PrefixClipDataset, clips: list[PrefixClip],
                     instruction: str, who: str):
    """The critic on D_sub clips as cut (not subsampled again); clips the backend could not answer are a VLMError
    naming ``who`` (malformed answers are answers: the critic's rule judges them)."""
    out = critic([d_sub.frames(c) for c in clips], instruction, subsample=False)
    refuse_unanswered(out, who)
    return out


def _rule(critic) -> AnswerRule:
    return AnswerRule.of(getattr(critic, "answer_rule", None))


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
    Malformed answers are judged by the critic's ``answer_rule`` (``official``: an error for both classes).

    Args:
        critic: the critic (its ``answer_rule`` and ``threshold`` apply).
        d_sub: the prefix clips.
        instruction: the instruction scored.
        split: ``"optimize"`` or ``"test"``.

    Keyword Args:
        chunk: clips per critic call (the progress bar moves once per call).
        progress: show a progress bar counting clips.

    Raises:
        VLMError: clips the backend could not score (how many, and the first errors).
        ValueError: an empty split.

    Examples:
        >>> ev = evaluate_instruction(critic, d_sub, "Is the lid on the box?")  # doctest: +SKIP
        >>> ev.confusion.tnr, ev.n_malformed  # doctest: +SKIP
    """
    clips = d_sub.split(split)
    if not clips:
        raise ValueError(f"evaluate_instruction: the {split!r} split of D_sub is empty.")
    rule = _rule(critic)
    fit_critic_caches(critic, d_sub)
    p, d, answers, bad, mass = [], [], [], [], []
    # the bar counts clips, not chunks, so it moves as soon as the first clips are scored
    with tqdm(total=len(clips), desc=f"scoring {split} clips", unit="clip", disable=not progress,
              leave=False) as bar:
        for start in range(0, len(clips), chunk):
            out = _score_cut_clips(critic, d_sub, clips[start:start + chunk], instruction, "evaluate_instruction")
            p.append(out.p_success.numpy())
            d.append(out.decision.numpy())
            bad.append(out.malformed.numpy())
            answers += [r.answer for r in out.results]
            mass += [r.mass for r in out.results]
            bar.update(len(out.results))
    decisions, malformed = np.concatenate(d), np.concatenate(bad)
    labels = [c.label for c in clips]
    return Evaluation(instruction, split, clips, np.concatenate(p), decisions, answers,
                      Confusion.from_decisions(decisions, labels, errors=malformed if rule.errors_count_against
                                               else None),
                      malformed=malformed, mass=np.asarray(mass, np.float32), rule=rule,
                      threshold=float(getattr(critic, "threshold", 0.5)))


@dataclass
class SplitEvaluations:
    """One instruction evaluated on every non-empty split of D_sub (``d2r evaluate``'s library side).

    Args:
        instruction: the instruction.
        evaluations: ``{split: Evaluation}`` at the critic's threshold, in D_sub's split order.
        lam: λ of the objective TNR + λ·TPR.
        threshold: the threshold chosen on the optimization split (``threshold="auto"``), else ``None``.
    """

    instruction: str
    evaluations: dict[str, Evaluation]
    lam: float = 0.01
    threshold: ThresholdChoice | None = None

    def at_threshold(self) -> dict[str, Evaluation]:
        """Every split decided at the chosen threshold (no clip scored again); ``{}`` without one."""
        if self.threshold is None:
            return {}
        return {split: ev.with_threshold(self.threshold.tau) for split, ev in self.evaluations.items()}

    def report(self) -> dict:
        """The JSON record: per split its objective, confusion, ROC AUC of P("1") and answer statistics, and
        with a chosen threshold ``threshold`` and each split's ``at_threshold`` objective and confusion."""
        out: dict = {split: {"objective": ev.objective(self.lam), "confusion": ev.confusion.as_dict(),
                             "roc_auc": ev.auc, **ev.answer_stats()} for split, ev in self.evaluations.items()}
        if self.threshold is not None:
            out["threshold"] = {"mode": "auto", "tau": self.threshold.tau, "chosen_on": "optimize"}
            for split, ev in self.at_threshold().items():
                out[split]["at_threshold"] = {"objective": ev.objective(self.lam),
                                              "confusion": ev.confusion.as_dict()}
        return out


def evaluate_splits(
    critic: VLMSuccessDetector,
    d_sub: PrefixClipDataset,
    instruction: str,
    *,
    lam: float = 0.01,
    threshold: str | None = None,
    chunk: int = 64,
    progress: bool = False,
    on_split=None,
) -> SplitEvaluations:
    """Scores ``instruction`` on each non-empty split (optimization, then held-out test) and, with
    ``threshold="auto"``, chooses the threshold on the optimization split by the objective (the scores do not
    change with it, so nothing is scored twice).

    Args:
        critic: the critic (its ``answer_rule`` and ``threshold`` apply).
        d_sub: the prefix clips.
        instruction: the instruction scored.

    Keyword Args:
        lam: λ of the objective.
        threshold: ``"auto"`` to choose one, ``None`` to keep the critic's.
        chunk, progress: as :func:`evaluate_instruction`.
        on_split: called with ``(split, evaluation)`` as each split is scored (a caller that prints as it goes).

    Examples:
        >>> result = evaluate_splits(critic, d_sub, "Is the lid on the box?", threshold="auto")  # doctest: +SKIP
        >>> result.threshold.tau, result.report()["optimize"]["roc_auc"]  # doctest: +SKIP
    """
    if threshold not in (None, "auto"):
        raise ValueError(f"evaluate_splits: threshold is 'auto' or None (the critic's own), got {threshold!r}; a "
                         "fixed threshold belongs on the critic (VLMSuccessDetector(threshold=...)).")
    if not d_sub.split("optimize") and threshold == "auto":
        raise ValueError("evaluate_splits: threshold='auto' is chosen on the optimization split, which is empty.")
    evaluations = {}
    for split in ("optimize", "test"):
        if d_sub.split(split):
            evaluations[split] = evaluate_instruction(critic, d_sub, instruction, split, chunk=chunk,
                                                      progress=progress)
            if on_split is not None:
                on_split(split, evaluations[split])
    choice = evaluations["optimize"].choose_threshold(lam) if threshold == "auto" else None
    return SplitEvaluations(instruction, evaluations, lam=lam, threshold=choice)
