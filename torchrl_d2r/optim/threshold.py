"""A decision threshold chosen on the demos, and the ROC AUC of an instruction's P("1").

The critic decides "success" where P("1") > threshold; the default, 0.5, is P("1") > P("0") — greedy decoding.
Since P("1") does not change with the threshold, the paper's objective TNR + λ·TPR can pick one on the
optimization split from a single scoring pass: :func:`choose_threshold`. Malformed answers stay errors under the
official rule whatever the threshold (``wrong``), as in :class:`~torchrl_d2r.optim.objective.Confusion`.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchrl_d2r.optim.objective import Confusion, objective
from torchrl_d2r.vlm.base import decide_success

__all__ = ["roc_curve", "ThresholdChoice", "choose_threshold", "roc_auc"]


def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """The area under the ROC curve of ``scores`` against ``labels`` (ties count one half); ``nan`` without both
    classes or where a score is ``nan``.

    Examples:
        >>> roc_auc([0.9, 0.8, 0.3, 0.1], [True, False, True, False])
        0.75
        >>> roc_auc([0.5, 0.5], [True, False])
        0.5
    """
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    if np.isnan(s).any() or y.all() or not y.any():
        return float("nan")
    pos, neg = s[y], s[~y]
    greater = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(greater / (len(pos) * len(neg)))


def roc_curve(scores: Sequence[float], labels: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """The ROC curve of ``scores`` against ``labels``: ``(FPR, TPR)`` at every distinct threshold, from (0, 0)
    (nothing above it) to (1, 1); tied scores move both rates at once, so the trapezoids under it sum to
    :func:`roc_auc`. ``nan`` scores (unscored clips) rank below every score.

    Examples:
        >>> fpr, tpr = roc_curve([0.9, 0.8, 0.3, 0.1], [True, False, True, False])
        >>> fpr.tolist(), tpr.tolist()
        ([0.0, 0.0, 0.5, 0.5, 1.0], [0.0, 0.5, 0.5, 1.0, 1.0])
    """
    s, y = np.nan_to_num(np.asarray(scores, float), nan=-np.inf), np.asarray(labels, bool)
    if y.all() or not y.any():
        raise ValueError("roc_curve: the labels need both classes.")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last_of_tie = np.r_[s[1:] != s[:-1], True]
    tp, fp = np.cumsum(y)[last_of_tie], np.cumsum(~y)[last_of_tie]
    return np.r_[0.0, fp / (~y).sum()], np.r_[0.0, tp / y.sum()]


@dataclass(frozen=True)
class ThresholdChoice:
    """The chosen threshold ``tau`` (decide success where P("1") > tau), its ``objective`` and ``confusion`` on
    the clips it was chosen on, and their ``auc``."""

    tau: float
    objective: float
    confusion: Confusion
    auc: float


def choose_threshold(scores: Sequence[float], labels: Sequence[bool], *, lam: float = 0.01,
                     wrong: Sequence[bool] | None = None) -> ThresholdChoice:
    """The threshold that maximizes TNR + λ·TPR of ``P("1") > tau`` on these clips; among equal objectives the
    one nearest 0.5 (the default rule), so a threshold moves only where it helps.

    Args:
        scores: P("1") per clip (``nan`` where unknown: such a clip is never "success").
        labels: the clips' labels.

    Keyword Args:
        lam: the objective's λ.
        wrong: clips counted as errors whatever the threshold (malformed answers under the official rule).

    Examples:
        >>> c = choose_threshold([0.9, 0.7, 0.6, 0.2], [True, True, False, False])
        >>> round(c.tau, 2), c.confusion.tnr, c.confusion.tpr
        (0.65, 1.0, 1.0)
    """
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    errors = None if wrong is None else np.asarray(wrong, bool)
    known = np.unique(s[~np.isnan(s)])
    # every distinct decision set: below the lowest score, between neighbours, at the top (nothing is success)
    cuts = np.concatenate([[known[0] - 1e-6] if len(known) else [0.5], (known[:-1] + known[1:]) / 2,
                           [known[-1]] if len(known) else []])
    best = None
    for tau in sorted(set(cuts.tolist()) | {0.5}, key=lambda t: abs(t - 0.5)):
        conf = Confusion.from_decisions(decide_success(s, tau), y, errors=errors)
        value = objective(conf, lam)
        if best is None or value > best[1] + 1e-12:
            best = (tau, value, conf)
    tau, value, conf = best
    return ThresholdChoice(float(tau), float(value), conf, roc_auc(s, y))
