"""Long learning checks (``pytest -m slow``): the loss modules solve Pendulum-v1 from scratch, a dense-reward
task apart from MetaWorld's sparse rewards (recipes/experiments/loss_sanity.py; ~7 min each on one core)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes" / "experiments"))


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["rlpd", "td3"])
def test_loss_learns_pendulum(loss):
    from loss_sanity import run

    curve = run(loss, frames=6000, seed=0)
    assert curve[0][1] < -900  # the untrained policy
    assert max(r for _, r in curve[-2:]) > -400  # solved (~-150) within 6k frames (measured 2026-12-12)
