"""A threshold chosen on the demos (issue 40): the objective picks it from one scoring pass; evaluate prints it,
the ROC AUC, and every split decided with it; deciding the same scores at that threshold equals scoring again
with a critic set to it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from torchrl_d2r.cli import main
from torchrl_d2r.optim.objective import objective
from torchrl_d2r.optim.threshold import choose_threshold, roc_auc


def test_the_chosen_threshold_is_the_best_of_every_cut():
    rng = np.random.default_rng(0)
    labels = rng.random(60) < 0.4
    scores = np.clip(0.3 * labels + rng.normal(0.4, 0.2, 60), 0, 1)
    choice = choose_threshold(scores, labels, lam=0.01)
    from torchrl_d2r.optim.objective import Confusion

    every = [objective(Confusion.from_decisions(scores > t, labels), 0.01) for t in np.linspace(-0.01, 1.01, 400)]
    assert choice.objective >= max(every) - 1e-12
    assert choice.objective >= objective(Confusion.from_decisions(scores > 0.5, labels), 0.01)
    assert choice.auc == pytest.approx(roc_auc(scores, labels)) and 0.5 < choice.auc <= 1


def test_malformed_answers_stay_errors_at_any_threshold():
    choice = choose_threshold([0.9, 0.1, 0.8], [True, False, False], wrong=[False, True, False])
    assert choice.confusion.fp >= 1  # the malformed negative counts against, whatever tau


@pytest.mark.slow
def test_evaluate_threshold_auto(demo_dataset, tiny_vlm_path, tmp_path, capsys):
    report = tmp_path / "auto.json"
    common = ["evaluate", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--num-demos", "2",
              "--num-test", "1", "--instruction", "generic", "--answer-rule", "renormalize"]
    assert main([*common, "--threshold", "auto", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    got = json.loads(report.read_text())
    tau = got["threshold"]["tau"]
    assert "threshold auto: P(1) >" in out and "ROC AUC of P(1)" in out
    assert got["optimize"]["at_threshold"]["objective"] >= got["optimize"]["objective"]
    fixed = tmp_path / "fixed.json"
    assert main([*common, "--threshold", repr(tau), "--json", str(fixed)]) == 0
    again = json.loads(fixed.read_text())
    for split in ("optimize", "test"):  # the same scores decided at tau, or scored again by a critic set to tau
        assert again[split]["confusion"] == got[split]["at_threshold"]["confusion"]
    assert main(["optimize", "--demos", str(demo_dataset), "--critic", "never-loaded", "--meta", "preset-edits",
                 "--threshold", "auto", "--out", str(tmp_path / "o")]) == 2


def test_the_roc_curve_runs_corner_to_corner_and_its_area_is_the_auc():
    from torchrl_d2r.optim.threshold import roc_auc, roc_curve

    rng = np.random.default_rng(3)
    labels = rng.random(60) < 0.4
    scores = np.round(np.where(labels, 0.6, 0.4) + rng.normal(0, 0.25, 60), 1)  # rounded: ties across classes
    fpr, tpr = roc_curve(scores, labels)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert (np.diff(fpr) >= 0).all() and (np.diff(tpr) >= 0).all()
    assert np.trapezoid(tpr, fpr) == pytest.approx(roc_auc(scores, labels), abs=1e-12)
    unscored = scores.copy()
    unscored[0] = np.nan  # ranks below every score: the curve still ends at (1, 1)
    assert roc_curve(unscored, labels)[0][-1] == 1.0
    with pytest.raises(ValueError, match="both classes"):
        roc_curve([0.2, 0.3], [True, True])


def test_evaluate_splits_is_the_library_side_of_d2r_evaluate():
    """Each non-empty split scored once, in order, reported as ``d2r evaluate --json`` writes it; ``"auto"`` picks
    the threshold on the optimization split and decides every split at it without scoring again."""
    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.optim import evaluate_instruction, evaluate_splits
    from torchrl_d2r.testing import LastFrameBrightnessBackend
    from torchrl_d2r.testing.doubles import progress_demos

    d_sub = PrefixClipDataset(progress_demos(4), camera="cam", num_demos=3, num_test=1)
    backend = LastFrameBrightnessBackend()
    critic = VLMSuccessDetector(backend, image_size=8)
    seen = []
    result = evaluate_splits(critic, d_sub, "Is it done?", threshold="auto", on_split=lambda s, ev: seen.append(s))
    scored = backend.stats.queries_scored
    assert seen == ["optimize", "test"] and scored == len(d_sub.split("optimize")) + len(d_sub.split("test"))
    report = result.report()
    for split in seen:
        alone = evaluate_instruction(critic, d_sub, "Is it done?", split)
        assert report[split]["confusion"] == alone.confusion.as_dict() and report[split]["roc_auc"] == alone.auc
        at = alone.with_threshold(result.threshold.tau)
        assert report[split]["at_threshold"]["confusion"] == at.confusion.as_dict()
    assert report["threshold"] == {"mode": "auto", "tau": result.threshold.tau, "chosen_on": "optimize"}
    assert report["optimize"]["at_threshold"]["objective"] >= report["optimize"]["objective"]
    fixed = evaluate_splits(critic, d_sub, "Is it done?")
    assert fixed.threshold is None and "threshold" not in fixed.report() and fixed.at_threshold() == {}
    with pytest.raises(ValueError, match="'auto' or None"):
        evaluate_splits(critic, d_sub, "Is it done?", threshold=0.3)
