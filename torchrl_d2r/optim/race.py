"""Racing a candidate instruction against the incumbent: score its clips only until it can no longer win.

The bound is exact, so a race accepts exactly what scoring every clip accepts; the schedule of bound checks
(:func:`race_checkpoints`) and the order of the clips (:func:`race_order`, a run's :class:`RaceHistory`) only
decide how many clips a loser costs.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClipDataset
from torchrl_d2r.optim.evaluate import Evaluation, _counted, _rule, _score_cut_clips
from torchrl_d2r.optim.objective import Confusion

__all__ = ["RACE_SCHEDULES", "RaceHistory", "RaceRejection", "clips_needed", "race_checkpoints", "race_instruction",
           "race_order"]


@dataclass
class RaceRejection:
    """A candidate stopped early because it can no longer beat the incumbent.

    Args:
        instruction: the candidate.
        bound: the best objective it could still reach when stopped (every clip not yet scored right).
        incumbent_objective: the objective it had to beat strictly.
        clips_scored: clips scored before stopping.
        clips_total: clips in the split.
        confusion_so_far: its decisions on the scored clips (malformed answers counted by the rule).
        malformed_so_far: malformed answers among the scored clips.
        scored_clips: the scored clips' indices in the split, in the order scored.
        wrong_clips: those it got wrong (errors as the answer rule counts them).
    """

    instruction: str
    bound: float
    incumbent_objective: float
    clips_scored: int
    clips_total: int
    confusion_so_far: Confusion
    malformed_so_far: int = 0
    scored_clips: list[int] = field(default_factory=list)
    wrong_clips: list[int] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"bound": self.bound, "incumbent_objective": self.incumbent_objective,
                "clips_scored": self.clips_scored, "clips_total": self.clips_total,
                "confusion_so_far": self.confusion_so_far.as_dict(), "malformed_so_far": self.malformed_so_far,
                "scored_clips": self.scored_clips, "wrong_clips": self.wrong_clips}


def _race_order(incumbent: Evaluation) -> list[int]:
    """Negatives first (TNR dominates the objective), those the incumbent found most success-like first;
    then positives, the incumbent's least confident first."""
    labels = np.array([c.label for c in incumbent.clips], bool)
    p = np.nan_to_num(incumbent.p_success, nan=0.0)
    neg = np.flatnonzero(~labels)
    pos = np.flatnonzero(labels)
    return [*neg[np.argsort(-p[neg], kind="stable")].tolist(), *pos[np.argsort(p[pos], kind="stable")].tolist()]


class RaceHistory:
    """How often the candidates scored so far were wrong on each clip of a split (errors as the answer rule counts
    them), for :func:`race_order`. One per run (``_RunView``, so parallel runs race as they would one after
    another); it decides only the order in which a race scores clips, never what is accepted.

    Examples:
        >>> import numpy as np
        >>> h = RaceHistory()
        >>> h.record("optimize", 4, np.array([0, 2]), np.array([True, False]))
        >>> h.counts("optimize", 4)
        (array([1., 0., 0., 0.]), array([1., 0., 1., 0.]))
    """

    def __init__(self) -> None:
        self._wrong: dict[str, np.ndarray] = {}
        self._seen: dict[str, np.ndarray] = {}

    def record(self, split: str, n: int, idx: np.ndarray, wrong: np.ndarray) -> None:
        """Adds the candidate's verdicts on the clips ``idx`` (of ``n``): ``wrong`` where it erred."""
        w = self._wrong.setdefault(split, np.zeros(n))
        seen = self._seen.setdefault(split, np.zeros(n))
        np.add.at(w, np.asarray(idx, int), np.asarray(wrong, float))
        np.add.at(seen, np.asarray(idx, int), 1.0)

    def record_evaluation(self, ev: "Evaluation") -> None:
        """Adds a full evaluation's verdicts on every clip."""
        self.record_logged(ev.split, len(ev.clips), range(len(ev.clips)), ev.failure_indices())

    def record_logged(self, split: str, n: int, scored: Sequence[int], wrong: Sequence[int]) -> None:
        """Adds verdicts as a run's log keeps them: the clips scored and those it got wrong."""
        scored = np.asarray(scored, int)
        self.record(split, n, scored, np.isin(scored, np.asarray(wrong, int)))

    def counts(self, split: str, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Per clip: how many candidates erred there, and how many were scored there."""
        return self._wrong.get(split, np.zeros(n)).copy(), self._seen.get(split, np.zeros(n)).copy()


def race_order(incumbent: Evaluation, *, lam: float = 0.01, history: RaceHistory | None = None) -> list[int]:
    """The order in which a race scores a candidate's clips: the clips it is most likely to get wrong, weighted by
    what an error there takes off its bound, first.

    A clip's chance of an error is estimated from the candidates scored before (``history``) with the
    incumbent's own P(success) as one more observation (a negative it found success-like, a positive it found
    failure-like); an error costs ``1 / N_neg`` on a negative and ``λ / N_pos`` on a positive. So negatives that
    earlier candidates got wrong come first, and when every candidate misses the positives (an incumbent that
    says "0" everywhere, which only a positive can beat) the positives come before the negatives nobody gets
    wrong. Ties keep :func:`_race_order`'s order. Without history the estimate is the incumbent's P alone.

    Any order gives the same race outcome (the bound is exact): only the clips scored before a loser is
    stopped change.
    """
    clips = incumbent.clips
    labels = np.array([c.label for c in clips], bool)
    n_neg, n_pos = int((~labels).sum()), int(labels.sum())
    p = np.nan_to_num(np.asarray(incumbent.p_success, float), nan=0.0)
    prior = np.where(labels, 1.0 - p, p)
    wrong, seen = history.counts(incumbent.split, len(clips)) if history is not None else (0.0, 0.0)
    p_err = (wrong + prior) / (seen + 1.0)
    cost = np.where(labels, lam / max(n_pos, 1), 1.0 / max(n_neg, 1))
    base = _race_order(incumbent)
    rank = np.empty(len(clips), int)
    rank[base] = np.arange(len(clips))
    return sorted(range(len(clips)), key=lambda i: (-cost[i] * p_err[i], rank[i]))


def race_checkpoints(n: int, *, first: int = 1, chunk: int = 16) -> list[int]:
    """How many clips a race has scored at each of its bound checks: ``first``, then doubling while that is below
    ``chunk``, then every ``chunk`` clips, and ``n`` last. ``first=1, chunk=16``: 1, 2, 4, 8, 16, 32, 48, …
    (a hopeless candidate is stopped after its first clips); ``first=chunk``: every ``chunk`` clips. The checks
    only decide when to stop, never what is accepted (the bound is exact), so every schedule accepts the same
    candidates.

    Args:
        n: clips in the split.

    Keyword Args:
        first: clips scored before the first check (>= 1).
        chunk: the largest number of clips scored between two checks (>= 1).

    Examples:
        >>> race_checkpoints(40)
        [1, 2, 4, 8, 16, 32, 40]
        >>> race_checkpoints(40, first=16)
        [16, 32, 40]
    """
    if first < 1 or chunk < 1:
        raise ValueError(f"race_checkpoints: first and chunk must be >= 1, got first={first}, chunk={chunk}.")
    out, done = [], int(first)
    while done < n:
        out.append(done)
        done += min(done, chunk)  # doubling while below chunk, then chunk at a time
    return [*out, n] if n > 0 else []


#: When a race checks its bound (``race_instruction(schedule=...)``).
RACE_SCHEDULES = ("needed", "doubling")


def clips_needed(slack: float, *, n_neg: int, n_pos: int, lam: float, negatives_left: bool = True) -> int:
    """The fewest clips a candidate must still get wrong before its bound can fall to the incumbent's objective:
    ``slack`` (bound − target) over the most one error takes off the bound (``1/N_neg`` while unscored negatives
    remain, else ``λ/N_pos``); at least 1. Scoring fewer can never stop the race.

    Examples:
        >>> clips_needed(0.05, n_neg=100, n_pos=50, lam=0.01)  # 5 false positives (0.01 each) at least
        5
        >>> clips_needed(0.001, n_neg=100, n_pos=50, lam=0.01, negatives_left=False)  # 0.0002 per false negative
        5
    """
    step = 1.0 / n_neg if (negatives_left and n_neg) else (lam / n_pos if n_pos else 1.0)
    return max(1, math.ceil(slack / step - 1e-9))


def race_instruction(
    critic: VLMSuccessDetector,
    d_sub: PrefixClipDataset,
    instruction: str,
    incumbent: Evaluation,
    *,
    lam: float = 0.01,
    chunk: int = 16,
    first: int = 1,
    history: RaceHistory | None = None,
    schedule: str = "doubling",
) -> Union[Evaluation, RaceRejection]:
    """Scores ``instruction`` only as far as needed to know whether it strictly beats ``incumbent``.

    Clips are scored in :func:`race_order` (with ``history``; the incumbent's order, :func:`_race_order`,
    without). The bound is checked, with ``schedule="doubling"`` (the default), after each of
    :func:`race_checkpoints` (1, 2, 4, 8, 16 clips, then every ``chunk``); with ``"needed"``, after as many clips
    as the candidate needs to get wrong before it could be stopped (:func:`clips_needed`, at most ``chunk`` at
    a time): since no check in between could stop it, the race stops after exactly the clips a check after
    every clip would, in more (smaller) critic calls than the doubling checks. The best objective the
    candidate can still reach is ``(N_neg - FP)/N_neg + λ (N_pos - FN)/N_pos`` (every clip not yet scored
    decided right); once that is ≤ the
    incumbent's objective the candidate is rejected. The bound never rises as clips are scored, and after the
    last clip it is the objective, so checking it more often only stops a loser sooner. FP and FN follow the
    critic's answer rule, as in :func:`evaluate_instruction`: under ``official`` a malformed answer on a negative
    clip is a false positive (it can end a race), on a positive one a false negative. A candidate that is
    never stopped is scored on every clip and returned as the same :class:`Evaluation` that
    :func:`evaluate_instruction` gives, so accepted prompts and the incumbent's statistics are those of the
    full evaluation.

    Args:
        critic: the critic (its ``answer_rule`` and ``threshold`` apply).
        d_sub: the prefix clips.
        instruction: the candidate.
        incumbent: the incumbent's full evaluation on the same split (its clips set the order).

    Keyword Args:
        lam: λ of the objective.
        chunk: the most clips scored between two bound checks (one critic call).
        first: ``"doubling"`` only: clips scored before the first check (``first=chunk``: a check every
            ``chunk`` clips). Any schedule accepts exactly the same candidates.
        history: the run's :class:`RaceHistory`: it orders the clips, and this race's verdicts are added to it.
            Any order accepts exactly the same candidates.
        schedule: ``"needed"`` or ``"doubling"`` (:data:`RACE_SCHEDULES`).

    Examples:
        >>> out = race_instruction(critic, d_sub, "Is the lid on?", incumbent)  # doctest: +SKIP
        >>> (isinstance(out, RaceRejection)  # doctest: +SKIP
        ...  or out.confusion == evaluate_instruction(critic, d_sub, out.instruction).confusion)
    """
    clips = incumbent.clips
    labels = np.array([c.label for c in clips], bool)
    n_neg, n_pos = int((~labels).sum()), int(labels.sum())
    target = incumbent.objective(lam)
    order = race_order(incumbent, lam=lam, history=history) if history is not None else _race_order(incumbent)
    rule = _rule(critic)
    p = np.full(len(clips), np.nan)
    mass = np.full(len(clips), np.nan)
    d = np.zeros(len(clips), bool)
    bad = np.zeros(len(clips), bool)
    answers: list[str | None] = [None] * len(clips)
    if schedule not in RACE_SCHEDULES:
        raise ValueError(f"race_instruction: schedule={schedule!r}; use one of {RACE_SCHEDULES}.")
    checks = iter(race_checkpoints(len(order), first=first, chunk=chunk)) if schedule == "doubling" else None
    fp = fn = done = 0
    bound = (1.0 if n_neg else 0.0) + (lam if n_pos else 0.0)
    while done < len(order):
        if checks is not None:
            stop = next(checks)
        else:
            unscored = labels[order[done:]]
            stop = done + min(chunk, clips_needed(bound - target, n_neg=n_neg, n_pos=n_pos, lam=lam,
                                                  negatives_left=bool((~unscored).any())))
        idx = order[done:stop]
        out = _score_cut_clips(critic, d_sub, [clips[i] for i in idx], instruction, "race_instruction")
        for j, i in enumerate(idx):
            p[i], d[i], answers[i] = float(out.p_success[j]), bool(out.decision[j]), out.results[j].answer
            bad[i], mass[i] = bool(out.malformed[j]), out.results[j].mass
            counted = bool(_counted(d[i:i + 1], bad[i:i + 1], labels[i:i + 1], rule)[0])
            fp += int(counted and not labels[i])
            fn += int(labels[i] and not counted)
        done += len(idx)
        if history is not None:
            counted = _counted(d[idx], bad[idx], labels[idx], rule)
            history.record(incumbent.split, len(clips), np.asarray(idx), counted != labels[idx])
        bound = (1 - fp / n_neg if n_neg else 0.0) + lam * (1 - fn / n_pos if n_pos else 0.0)
        if bound <= target and done < len(order):
            seen = np.array(order[:done])
            errors = bad[seen] if rule.errors_count_against else None
            wrong = seen[_counted(d[seen], bad[seen], labels[seen], rule) != labels[seen]]
            return RaceRejection(instruction, bound, target, done, len(order),
                                 Confusion.from_decisions(d[seen], labels[seen], errors=errors),
                                 malformed_so_far=int(bad[seen].sum()), scored_clips=seen.tolist(),
                                 wrong_clips=wrong.tolist())
    return Evaluation(instruction, incumbent.split, clips, p.astype(np.float32), d, answers,
                      Confusion.from_decisions(d, labels, errors=bad if rule.errors_count_against else None),
                      malformed=bad, mass=mass.astype(np.float32), rule=rule, threshold=incumbent.threshold)
