"""benchmarks/learning_checks.py (run by CI as its own step) fails on a curve that did not learn."""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import learning_checks  # noqa: E402
import loss_sanity  # noqa: E402  (learning_checks puts recipes/experiments on the path)


def test_the_checks_pass_a_solved_curve_and_fail_the_others(monkeypatch):
    curves = {"solved": [(1000, -1200.0), (5000, -600.0), (6000, -180.0)],
              "flat": [(1000, -1200.0), (5000, -1100.0), (6000, -1000.0)],
              "pretrained": [(1000, -200.0), (5000, -150.0), (6000, -150.0)]}
    monkeypatch.setattr(loss_sanity, "run", lambda loss, frames, seed: curves[loss])
    assert learning_checks.check("solved")[3] == []
    (flat,) = learning_checks.check("flat")[3]
    assert "not above -400" in flat
    (untrained,) = learning_checks.check("pretrained")[3]
    assert "not below -900" in untrained
