"""Confusion statistics of an instruction on D_sub, and Demo2Reward's objective TNR + λ·TPR."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Confusion", "objective"]


@dataclass(frozen=True)
class Confusion:
    """The full confusion matrix of binary decisions against labels.

    Args:
        tp, fp, tn, fn: counts.
    """

    tp: int
    fp: int
    tn: int
    fn: int

    @classmethod
    def from_decisions(cls, decisions: Sequence[bool], labels: Sequence[bool], *,
                       errors: Sequence[bool] | None = None) -> Confusion:
        """Decisions against labels.

        Args:
            decisions: the critic's decisions.
            labels: the ground truth.
            errors: clips that count as wrong whatever their decision (malformed answers under the official
                rule): a false positive on a negative clip, a false negative on a positive one.

        Examples:
            >>> Confusion.from_decisions([0, 0, 1], [0, 1, 1], errors=[True, False, False])
            Confusion(tp=1, fp=1, tn=0, fn=1)
        """
        d, y = np.asarray(decisions, bool), np.asarray(labels, bool)
        if d.shape != y.shape:
            raise ValueError(f"Confusion: {d.shape[0]} decisions for {y.shape[0]} labels.")
        if errors is not None:
            e = np.asarray(errors, bool)
            if e.shape != y.shape:
                raise ValueError(f"Confusion: {e.shape[0]} error flags for {y.shape[0]} labels.")
            d = np.where(e, ~y, d)  # wrong for both classes
        return cls(int((d & y).sum()), int((d & ~y).sum()), int((~d & ~y).sum()), int((~d & y).sum()))

    @property
    def positives(self) -> int:
        return self.tp + self.fn

    @property
    def negatives(self) -> int:
        return self.tn + self.fp

    @staticmethod
    def _rate(a: int, n: int) -> float:
        return a / n if n else 0.0

    @property
    def tpr(self) -> float:
        return self._rate(self.tp, self.positives)

    @property
    def tnr(self) -> float:
        return self._rate(self.tn, self.negatives)

    @property
    def fpr(self) -> float:
        return self._rate(self.fp, self.negatives)

    @property
    def fnr(self) -> float:
        return self._rate(self.fn, self.positives)

    def as_dict(self) -> dict[str, float]:
        """Counts and the four rates (fractions), for JSON."""
        return {"TP": self.tp, "FP": self.fp, "TN": self.tn, "FN": self.fn,
                "positives": self.positives, "negatives": self.negatives,
                "TPR": self.tpr, "TNR": self.tnr, "FPR": self.fpr, "FNR": self.fnr}

    def summary(self) -> str:
        """The four rates in percent with one decimal, as the meta-critic reads them."""
        return (f"True Positive Rate {100 * self.tpr:.1f}%\nTrue Negative Rate {100 * self.tnr:.1f}%\n"
                f"False Positive Rate {100 * self.fpr:.1f}%\nFalse Negative Rate {100 * self.fnr:.1f}%")


def objective(confusion: Confusion, lam: float = 0.01) -> float:
    """Ô(p) = TNR(p) + λ·TPR(p) (rates as fractions; λ = 0.01 mainly penalizes false positives).

    Examples:
        >>> objective(Confusion(tp=10, fp=5, tn=15, fn=10))
        0.755
    """
    return confusion.tnr + lam * confusion.tpr
