"""The library side of ``d2r optimize`` and ``d2r evaluate`` (torchrl_d2r.optim.workflows), called from Python as
a user with a critic, meta-critics and D_sub would: the run directory gets the files the CLI's runs have."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import OptimizerSettings
from torchrl_d2r.optim.workflows import evaluate_on_demos, optimize_on_demos
from torchrl_d2r.run_files import RunFiles
from torchrl_d2r.testing import KeywordThresholdCritic, ListMetaCritic, progress_demos
from torchrl_d2r.vlm import decide_success

VAGUE = "Evaluate the behavior of this simulated robot."  # the double's threshold 0.3: false positives
GOOD = "Say 1 only if the lid is closed."  # 0.7: matches the labels


def _d_sub():
    return PrefixClipDataset(progress_demos(5), camera="cam", num_demos=3, num_test=2)


def test_optimize_then_evaluate_from_python(tmp_path):
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    d_sub = _d_sub()
    run = optimize_on_demos(critic, [ListMetaCritic([GOOD])], d_sub, VAGUE, tmp_path / "run",
                            settings=OptimizerSettings(steps=2), racing=False)
    files = RunFiles(tmp_path / "run")
    assert run.result.instruction == GOOD and run.result.confusion["FP"] == 0
    assert files.best.is_file() and files.clip_scores.is_file() and files.data.is_file() is False  # no run_data
    assert [p.name for p in run.plots][:2] == ["objective.png", "confusion.png"] and all(p.is_file() for p in run.plots)
    scores = json.loads(files.clip_scores.read_text())
    assert {"initial", "best"} <= set(json.dumps(scores).replace('"', " ").split())  # both instructions' scores

    before = files.clip_scores.read_bytes()
    ev = evaluate_on_demos(critic, d_sub, GOOD, run=tmp_path / "run", threshold="auto")
    # the run's score cache answered every clip: the optimizer scored this instruction on both splits already
    assert ev.record["scores_from_cache"] == len(d_sub.split("optimize")) + len(d_sub.split("test")) > 0
    assert ev.record["optimize"]["confusion"] == run.result.confusion
    logged = [json.loads(x) for x in files.evaluations.read_text().splitlines()]
    assert logged == [json.loads(json.dumps(ev.record))]
    assert files.clip_scores.read_bytes() == before  # the same two instructions, the same scores
    assert ev.result.threshold is not None and "threshold" in ev.record


def test_evaluate_without_a_run_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    ev = evaluate_on_demos(critic, _d_sub(), VAGUE)
    assert ev.record["optimize"]["confusion"]["FP"] > 0 and ev.record["scores_from_cache"] == 0
    assert list(tmp_path.iterdir()) == []


def test_one_decision_rule_for_floats_arrays_and_tensors():
    p = [0.7, 0.5, float("nan"), 0.9, 0.2]
    valid = [True, True, True, False, True]
    expected = [True, False, False, False, False]  # strictly above; NaN (unscored) and invalid never succeed
    assert decide_success(np.array(p), 0.5, valid=np.array(valid)).tolist() == expected
    assert decide_success(torch.tensor(p), 0.5, valid=torch.tensor(valid)).tolist() == expected
    assert [decide_success(x, 0.5) for x in p] == [True, False, False, True, False]
    # a negative threshold still never pays an unscored clip
    assert decide_success(torch.tensor(p), -1.0, valid=torch.tensor(valid)).tolist() == [True, True, False, False,
                                                                                           True]


@pytest.mark.parametrize("tau", [0.25, 0.5, 0.75])
def test_a_critics_output_and_an_evaluation_decide_alike_at_any_threshold(tmp_path, tau):
    """CriticOutput.decided_at and Evaluation.with_threshold are the same rule on the same scores."""
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    d_sub = _d_sub()
    ev = evaluate_on_demos(critic, d_sub, VAGUE).result.evaluations["optimize"]
    clips = d_sub.split("optimize")
    out = critic([d_sub.frames(c) for c in clips], VAGUE)
    assert out.decided_at(tau).tolist() == ev.with_threshold(tau).decisions.tolist()


def test_the_tiny_model_calibrated_on_demos_answers_in_format_on_their_clips(demo_dataset, tmp_path):
    """`d2r tiny-vlm --in-format --calibrate-on DEMOS`'s library side: the model answers the critic's prompt on
    those demos' clips with a digit, every one scored."""
    from torchrl_d2r.critics import generic_instruction
    from torchrl_d2r.data import load_d_sub
    from torchrl_d2r.optim.tiny_critic import build_tiny_model_calibrated_on
    from torchrl_d2r.vlm import TransformersVLM

    path = build_tiny_model_calibrated_on(demo_dataset, tmp_path / "tiny")["path"]
    chosen = load_d_sub(demo_dataset)
    critic = VLMSuccessDetector(TransformersVLM(path, device="cpu"))
    clips = chosen.d_sub.split("optimize")[::8]
    out = critic([chosen.d_sub.frames(c) for c in clips], generic_instruction(chosen.task))
    assert len(clips) >= 3 and bool(out.scored.all()) and not bool(out.malformed.any())
    assert bool(torch.isfinite(out.p_success).all())
