"""Scoring an instruction on D_sub: decisions, confusion matrix, and the clips it got wrong."""
from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np
from tqdm.auto import tqdm

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.data.prefix_clips import PrefixClip, PrefixClipDataset, Split
from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.optim.prompts import FailureCase
from torchrl_d2r.vlm.base import AnswerRule, VLMBackend, VLMError

__all__ = ["Evaluation", "RaceRejection", "RewardModelReport", "evaluate_instruction", "evaluate_reward_model",
           "fit_critic_caches", "race_checkpoints", "race_instruction", "RaceHistory", "race_order", "roc_auc",
           "refuse_unanswered", "compare_reward_models", "format_reward_model_table"]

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

    def __post_init__(self) -> None:
        if self.malformed is None:
            self.malformed = np.zeros(len(self.clips), bool)
        if self.mass is None:
            self.mass = np.full(len(self.clips), np.nan, np.float32)

    def objective(self, lam: float = 0.01) -> float:
        return objective(self.confusion, lam)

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
        labels = np.array([c.label for c in self.clips], bool)
        return _counted(self.decisions, self.malformed, labels, self.rule)

    def failure_indices(self) -> list[int]:
        """Clips the critic got wrong (malformed answers included under ``official``): false negatives first, then
        false positives (as the official code)."""
        labels = np.array([c.label for c in self.clips], bool)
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
                      malformed=malformed, mass=np.asarray(mass, np.float32), rule=rule)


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
    them), for :func:`race_order`. One per optimization, shared by its parallel runs (thread-safe); it decides
    only the order in which a race scores clips, never what is accepted.

    Examples:
        >>> import numpy as np
        >>> h = RaceHistory()
        >>> h.record("optimize", 4, np.array([0, 2]), np.array([True, False]))
        >>> h.counts("optimize", 4)
        (array([1., 0., 0., 0.]), array([1., 0., 1., 0.]))
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._wrong: dict[str, np.ndarray] = {}
        self._seen: dict[str, np.ndarray] = {}

    def record(self, split: str, n: int, idx: np.ndarray, wrong: np.ndarray) -> None:
        """Adds the candidate's verdicts on the clips ``idx`` (of ``n``): ``wrong`` where it erred."""
        with self._lock:
            w = self._wrong.setdefault(split, np.zeros(n))
            seen = self._seen.setdefault(split, np.zeros(n))
            np.add.at(w, np.asarray(idx, int), np.asarray(wrong, float))
            np.add.at(seen, np.asarray(idx, int), 1.0)

    def record_evaluation(self, ev: "Evaluation") -> None:
        """Adds a full evaluation's verdicts on every clip."""
        labels = np.array([c.label for c in ev.clips], bool)
        self.record(ev.split, len(ev.clips), np.arange(len(ev.clips)), ev.counted_decisions() != labels)

    def record_logged(self, split: str, n: int, scored: Sequence[int], wrong: Sequence[int]) -> None:
        """Adds verdicts as a run's log keeps them: the clips scored and those it got wrong."""
        scored = np.asarray(scored, int)
        self.record(split, n, scored, np.isin(scored, np.asarray(wrong, int)))

    def counts(self, split: str, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Per clip: how many candidates erred there, and how many were scored there."""
        with self._lock:
            return (self._wrong.get(split, np.zeros(n)).copy(), self._seen.get(split, np.zeros(n)).copy())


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
) -> Union[Evaluation, RaceRejection]:
    """Scores ``instruction`` only as far as needed to know whether it strictly beats ``incumbent``.

    Clips are scored in :func:`race_order` (with ``history``; the incumbent's order, :func:`_race_order`,
    without) and the bound is checked after each of :func:`race_checkpoints`
    (1, 2, 4, 8, 16 clips, then every ``chunk``): the best objective the candidate can still reach is
    ``(N_neg - FP)/N_neg + λ (N_pos - FN)/N_pos`` (every clip not yet scored decided right); once that is ≤ the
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
        first: clips scored before the first check (``first=chunk``: a check every ``chunk`` clips, the schedule
            before the doubling one). Any schedule accepts exactly the same candidates.
        history: the run's :class:`RaceHistory`: it orders the clips, and this race's verdicts are added to it.
            Any order accepts exactly the same candidates.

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
    fp = fn = done = 0
    for stop in race_checkpoints(len(order), first=first, chunk=chunk):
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
                      malformed=bad, mass=mass.astype(np.float32), rule=rule)


@dataclass
class RewardModelReport:
    """A reward model's results on one split of D_sub: confusion at its threshold, and ROC AUC of its score.

    Args:
        name: the model.
        split: the split (``"optimize[::K]"`` with a stride).
        confusion: decisions against labels, malformed answers counted by the model's answer rule.
        auc: ROC AUC of its score (clips without a score rank lowest).
        malformed: clips whose answer was malformed under the model's rule.
        objective: TNR + λ·TPR.
        rule: the answer rule's name.
    """

    name: str
    split: str
    confusion: Confusion
    auc: float
    malformed: int
    objective: float
    rule: str = "official"

    def as_dict(self) -> dict:
        return {"name": self.name, "split": self.split, "confusion": self.confusion.as_dict(), "auc": self.auc,
                "malformed": self.malformed, "answer_rule": self.rule, "objective": self.objective}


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
    binary and continuous models, full-video and final-frame ones, are compared on the same clips. Malformed
    answers follow the model's answer rule (``official``: an error for both classes; ``renormalize``: "no
    success") and are reported; clips the backend could not answer at all are refused (:class:`VLMError`), never
    counted. ``stride`` > 1 evaluates every stride-th clip only (a quick look; the report says so in ``split``).

    Args:
        model: the reward model.
        d_sub: the prefix clips.
        split: ``"optimize"`` or ``"test"``.

    Keyword Args:
        lam: λ of the objective.
        chunk: clips per call.
        stride: every ``stride``-th clip.
        progress: a progress bar.

    Examples:
        >>> evaluate_reward_model(VLMSuccessDetector(vlm, instruction=prompt), d_sub).as_dict()  # doctest: +SKIP
    """
    clips = d_sub.split(split)[::stride]
    if not clips:
        raise ValueError(f"evaluate_reward_model: the {split!r} split of D_sub is empty.")
    name = getattr(model, "name", type(model).__name__)
    rule = _rule(model)
    fit_critic_caches(model, d_sub)
    p, d, bad = [], [], []
    with tqdm(total=len(clips), desc=f"{name} on {split}", unit="clip", disable=not progress, leave=False) as bar:
        for start in range(0, len(clips), chunk):
            batch = clips[start:start + chunk]
            prefixes = [d_sub.demos[c.demo].images[d_sub.camera][: c.t + 1] for c in batch]
            out = model(prefixes, subsample=True)
            refuse_unanswered(out, f"evaluate_reward_model ({name})")
            p.append(out.p_success.numpy())
            d.append(out.decision.numpy())
            bad.append(out.malformed.numpy())
            bar.update(len(batch))
    p, d, bad = np.concatenate(p), np.concatenate(d), np.concatenate(bad)
    labels = np.array([c.label for c in clips], bool)
    confusion = Confusion.from_decisions(d, labels, errors=bad if rule.errors_count_against else None)
    where = split if stride == 1 else f"{split}[::{stride}]"
    return RewardModelReport(name, where, confusion, roc_auc(np.nan_to_num(p, nan=-1.0), labels), int(bad.sum()),
                             objective(confusion, lam), rule.mode)


def compare_reward_models(
    names: Sequence[str],
    backend: VLMBackend | None,
    d_sub: PrefixClipDataset,
    *,
    instruction: str,
    task: str,
    answer_rule: AnswerRule | str | None = None,
    real_robot: bool = False,
    seed: int = 0,
    lam: float = 0.01,
    stride: int = 1,
    s3d_files: tuple[str, str] | None = None,
    progress: bool = True,
) -> list[RewardModelReport]:
    """Reward models of :data:`~torchrl_d2r.critics.REWARD_MODELS` by name, on the same D_sub clips, under one answer
    rule (``d2r evaluate --reward-model A --reward-model B ...``).

    The models that read an instruction (VLM-SD and its ablations; the registry says which) get ``instruction``, the
    others the task description ``task``. ICL and GVL show one
    optimization demo in context, drawn with ``seed`` (RoboCLIP's target video), and RoboCLIP normalizes its
    similarity on all of them.

    Args:
        names: the reward models, in table order.
        backend: the VLM they run on (``None`` only for ``roboclip``).
        d_sub: the clips; each model is evaluated on every non-empty split.

    Keyword Args:
        instruction: the VLM-SD instruction.
        task: the task in words.
        answer_rule: how every model's malformed answers count (default ``official``).
        real_robot: the VLM-SD prompts' robot wording.
        seed: which demo is in context, and GVL's shuffles.
        lam: λ of the objective.
        stride: every ``stride``-th clip only (a quick look).
        s3d_files: RoboCLIP's ``(s3d_howto100m.pth, s3d_dict.npy)``.
        progress: a progress bar per model and split.

    Returns:
        one :class:`RewardModelReport` per model and split, in that order (:func:`format_reward_model_table`
        prints them).

    Examples:
        >>> reports = compare_reward_models(["vlm-sd", "gvl"], vlm, d_sub, instruction=prompt,  # doctest: +SKIP
        ...                                 task="close the box")
        >>> print(format_reward_model_table(reports))  # doctest: +SKIP
    """
    from torchrl_d2r.critics.registry import get_reward_model, make_reward_model

    rule = AnswerRule.of(answer_rule)
    rng = np.random.default_rng(seed)
    opt_demos = sorted({c.demo for c in d_sub.split("optimize")})
    demo = d_sub.demos[int(rng.choice(opt_demos))].images[d_sub.camera]
    demos = [d_sub.demos[i].images[d_sub.camera] for i in opt_demos]  # RoboCLIP's normalization
    rows = []
    for name in names:
        # a model that reads an instruction (VLM-SD and its ablations) gets the (optimized) one; the others read
        # the task description (each model's registered config says which)
        text = instruction if get_reward_model(name).config_class.text == "instruction" else task
        model = make_reward_model(name, backend, instruction=text, demo=demo, real_robot=real_robot, seed=seed,
                                  s3d_files=s3d_files, calibration_demos=demos)
        model.answer_rule = rule  # one rule for every model in the table
        for split in ("optimize", "test"):
            if d_sub.split(split):
                rows.append(evaluate_reward_model(model, d_sub, split, lam=lam, stride=stride, progress=progress))
    return rows


def format_reward_model_table(reports: Sequence[RewardModelReport]) -> str:
    """The reports of :func:`compare_reward_models` as a text table: confusion counts, TPR, TNR, FPR, AUC and
    malformed answers, one row per model and split."""
    lines = [f"{'reward model':<44}{'split':<14}{'TP':>5}{'FP':>5}{'TN':>5}{'FN':>5}{'TPR':>7}{'TNR':>7}{'FPR':>7}"
             f"{'AUC':>7}{'malformed':>10}"]
    for r in reports:
        c = r.confusion
        lines.append(f"{r.name[:43]:<44}{r.split:<14}{c.tp:>5}{c.fp:>5}{c.tn:>5}{c.fn:>5}{c.tpr:>7.3f}{c.tnr:>7.3f}"
                     f"{c.fpr:>7.3f}{r.auc:>7.3f}{r.malformed:>10}")
    return "\n".join(lines)
