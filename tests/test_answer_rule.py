"""Malformed critic answers (issue 21): the official rule makes them errors, ``renormalize`` decides from the two
answer tokens anyway. With clearly named doubles (torchrl_d2r.testing): a critic that answers in prose for one
instruction, the keyword-threshold critic for the others."""
from __future__ import annotations

import json

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings, evaluate_instruction
from torchrl_d2r.optim.race import RaceRejection, race_instruction
from torchrl_d2r.optim.reward_model_report import evaluate_reward_model
from torchrl_d2r.testing import ListMetaCritic, ProseAnswerCritic, UnscoredBackend, progress_demos
from torchrl_d2r.vlm import AnswerRule, ScoreResult, VLMError

VAGUE = "Evaluate the behavior of this simulated robot."        # false positives on almost-done clips
PROSE = "Describe the scene, then say whether the lid is closed."  # the critic answers "The ..."
STRICT = "Say 1 only if the lid is fully closed."
GOOD = "Say 1 only if the lid is closed."                       # matches the labels


def _critic(rule="official", **kwargs):
    return VLMSuccessDetector(ProseAnswerCritic(**kwargs), image_size=8, answer_rule=rule)


def _d_sub(num_test=0):
    # 3 demos of 20 frames, success from t = 14: 18 positive and 42 negative clips
    return PrefixClipDataset(progress_demos(3 + num_test), camera="cam", num_demos=3, num_test=num_test)


def _optimizer(tmp_path, rule, proposals, *, initial=VAGUE, steps=2, racing=False, run="run", **kwargs):
    meta = ListMetaCritic(proposals)
    opt = Demo2RewardOptimizer(_critic(rule, **kwargs), [meta], _d_sub(), initial, tmp_path / run, progress=False,
                               racing=racing, settings=OptimizerSettings(steps=steps, restarts=1))
    return opt, meta


def _steps(opt):
    return [json.loads(x) for x in (opt.run_dir / "runs" / "meta0_restart0" / "steps.jsonl").read_text().splitlines()]


# ---- the rule itself -------------------------------------------------------------------------------------

def test_answer_rule_judges_text_mass_and_missing_digits():
    prose = ScoreResult(p1=0.09, p0_raw=0.10, p1_raw=0.01, answer="The")
    digit = ScoreResult(p1=0.9, p0_raw=0.05, p1_raw=0.45, answer="1")
    no_digits = ScoreResult(p1=float("nan"), answer="Yes", format_ok=False, error="neither digit")
    failed = ScoreResult(p1=float("nan"), error="HTTP 500")
    official, renorm = AnswerRule("official"), AnswerRule("renormalize")
    assert official.malformed(prose) and not renorm.malformed(prose)
    assert not official.malformed(digit) and not renorm.malformed(digit)
    assert official.malformed(no_digits) and renorm.malformed(no_digits)  # no P("1") to renormalize
    assert not official.malformed(failed) and not failed.answered  # a backend failure is refused, not judged
    assert prose.mass == pytest.approx(0.11) and digit.mass == pytest.approx(0.5)
    # the mass threshold, for logit-only backends (no answer text)
    logits_only = ScoreResult(p1=0.09, p0_raw=0.10, p1_raw=0.01)
    assert not official.malformed(logits_only)
    assert AnswerRule("official", min_mass=0.5).malformed(logits_only)
    assert AnswerRule("renormalize", min_mass=0.5).malformed(logits_only)
    assert not AnswerRule("renormalize", min_mass=0.5).malformed(digit)  # 0.5 is not below 0.5
    with pytest.raises(ValueError, match="mode must be one of"):
        AnswerRule("lenient")
    with pytest.raises(ValueError, match="min_mass"):
        AnswerRule(min_mass=2.0)
    assert VLMSuccessDetector(ProseAnswerCritic()).answer_rule == AnswerRule("official")  # the default


def test_the_measured_case_perfect_tnr_under_renormalize_all_errors_under_official():
    d_sub = _d_sub()
    official = evaluate_instruction(_critic("official"), d_sub, PROSE)
    renorm = evaluate_instruction(_critic("renormalize"), d_sub, PROSE)
    c, r = official.confusion, renorm.confusion
    assert (c.tp, c.fp, c.tn, c.fn) == (0, 42, 0, 18)  # every answer an error: FP on negatives, FN on positives
    assert (r.tp, r.fp, r.tn, r.fn) == (0, 0, 42, 18)  # renormalized 0.09 < 0.5: a perfect TNR
    assert official.n_malformed == 60 and renorm.n_malformed == 0
    assert np.allclose(official.mass, 0.11) and official.answers[0] == "The"
    # the critic's decision (what RL pays) is "no success" under official, whatever the label
    assert not official.decisions.any()
    # failure cases: every clip, the raw answer shown under official, the decision's digit under renormalize
    assert sorted(official.failure_indices()) == list(range(60))
    assert {official.shown_answer(i) for i in official.failure_indices()} == {"The"}
    assert {renorm.shown_answer(i) for i in renorm.failure_indices()} == {"0"}
    assert len(renorm.failure_indices()) == 18
    # the other instructions are well formed: both rules agree
    a, b = (evaluate_instruction(_critic(rule), d_sub, GOOD).confusion for rule in ("official", "renormalize"))
    assert a == b and a.fp == 0 and a.fn == 0


@pytest.mark.parametrize("racing", [False, True])
def test_prose_instruction_is_rejected_under_official_and_wins_under_renormalize(tmp_path, racing):
    official, _ = _optimizer(tmp_path, "official", [PROSE], racing=racing, run="official")
    renorm, _ = _optimizer(tmp_path, "renormalize", [PROSE], racing=racing, run="renorm")
    a, b = official.run(), renorm.run()
    assert a.instruction == VAGUE and b.instruction == PROSE  # reward hacking of the optimizer itself, opted in
    assert b.objective == pytest.approx(1.0) and b.confusion["TNR"] == 1.0 and b.confusion["TPR"] == 0.0
    step = _steps(official)[1]
    assert step["accepted"] is False and step["malformed"] > 0
    if racing:  # a malformed negative is a false positive: against VAGUE's 0.4386 the race ends once 25 negatives
        # are malformed (bound 1 - 25/42 + 0.01 < 0.4386): at the check after 32 clips (1, 2, 4, 8, 16, 32), all
        # of them negatives
        assert step["race"]["clips_scored"] == 32 and step["race"]["malformed_so_far"] == 32
    else:
        assert step["objective"] == 0.0 and step["malformed"] == 60
    assert _steps(renorm)[1]["accepted"] is True and _steps(renorm)[1]["malformed"] == 0
    # the run directory and best.json report the rule and the malformed answers
    best = json.loads((official.run_dir / "best.json").read_text())
    assert best["answer_rule"] == {"mode": "official", "min_mass": 0.0} and best["malformed"] == {"optimize": 0}
    assert best["runs"][0]["malformed_answers"] == step["malformed"] * 2  # the same candidate proposed twice
    # the backend counts each distinct query once (the synthetic demos repeat frames; the score cache dedups)
    assert best["backend"]["malformed"] > 0 and best["backend"]["unscored"] == 0
    assert json.loads((renorm.run_dir / "best.json").read_text())["answer_rule"]["mode"] == "renormalize"


def test_meta_critic_sees_the_raw_malformed_answer(tmp_path):
    opt, meta = _optimizer(tmp_path, "official", [GOOD], initial=PROSE, steps=1)
    opt.run()
    shown = [c for c in meta.queries[0].content if isinstance(c, str) and c.startswith("Incorrect Critic output:")]
    assert shown and set(shown) == {"Incorrect Critic output: The"}
    renorm, meta = _optimizer(tmp_path, "renormalize", [GOOD], initial=PROSE, steps=1, run="renorm")
    renorm.run()
    shown = [c for c in meta.queries[0].content if isinstance(c, str) and c.startswith("Incorrect Critic output:")]
    assert shown and set(shown) == {"Incorrect Critic output: 0"}  # false negatives, decided 0


def test_a_malformed_negative_ends_a_race_like_a_false_positive():
    d_sub = _d_sub()
    results = {}
    for rule in ("official", "renormalize"):
        critic = _critic(rule)
        incumbent = evaluate_instruction(critic, d_sub, STRICT)  # TNR 1, TPR 1/3: 1.0033
        results[rule] = out = race_instruction(critic, d_sub, PROSE, incumbent, chunk=16)
        full = evaluate_instruction(critic, d_sub, PROSE)
        if isinstance(out, RaceRejection):
            assert full.objective() <= out.bound + 1e-12 and out.bound <= incumbent.objective()
        else:
            assert out.confusion == full.confusion
    # official: the first negative is malformed, a false positive (bound 1 - 1/42 + 0.01 < 1.0033): stopped at
    # the first check, after one clip; checking every 16 clips instead stops it after 16
    assert isinstance(results["official"], RaceRejection) and results["official"].clips_scored == 1
    assert results["official"].confusion_so_far.fp == 1 and results["official"].malformed_so_far == 1
    critic = _critic("official")
    incumbent = evaluate_instruction(critic, d_sub, STRICT)
    late = race_instruction(critic, d_sub, PROSE, incumbent, chunk=16, first=16)
    assert isinstance(late, RaceRejection) and late.clips_scored == 16 and late.malformed_so_far == 16
    # renormalize: every negative is a clean 0, so it runs through all 42 negatives into the positives
    out = results["renormalize"]
    assert not isinstance(out, RaceRejection) or out.clips_scored > 42


@pytest.mark.parametrize("rule", ["official", "renormalize"])
def test_racing_and_full_evaluation_agree_under_both_rules(tmp_path, rule):
    proposals = [PROSE, STRICT, "Describe the lid.", "Check the lid.", GOOD, "describe it: is the lid closed?",
                 VAGUE, "Say 1 if the lid is fully closed, never otherwise."]
    full, _ = _optimizer(tmp_path, rule, proposals, steps=8, run="full")
    raced, _ = _optimizer(tmp_path, rule, proposals, steps=8, racing=True, run="raced")
    want, got = full.run(), raced.run()
    assert got.instruction == want.instruction and got.confusion == want.confusion
    assert [r.accepted_steps for r in got.runs] == [r.accepted_steps for r in want.runs]
    for a, b in zip(_steps(full), _steps(raced)):
        assert a["accepted"] == b["accepted"] and a.get("incumbent_objective") == b.get("incumbent_objective")
        if "race" in b:
            assert a["objective"] <= b["race"]["bound"] + 1e-12
    races = [b["race"] for b in _steps(raced) if "race" in b]
    assert races and (rule == "renormalize" or any(r["malformed_so_far"] > 0 for r in races))
    # direct: a race that is not stopped is the full evaluation
    critic, d_sub = _critic(rule), _d_sub()
    incumbent = evaluate_instruction(critic, d_sub, VAGUE)
    for cand in proposals:
        out = race_instruction(critic, d_sub, cand, incumbent, chunk=16)
        full_ev = evaluate_instruction(critic, d_sub, cand)
        if isinstance(out, RaceRejection):
            assert full_ev.objective() <= incumbent.objective()
        else:
            assert out.confusion == full_ev.confusion and out.n_malformed == full_ev.n_malformed


def test_a_mass_threshold_for_logit_only_backends():
    d_sub = _d_sub()
    # no answer text: the official rule cannot tell a prose answer, the mass threshold can (0.11 < 0.5)
    plain = evaluate_instruction(_critic("official", answer_text=False), d_sub, PROSE)
    massed = evaluate_instruction(_critic(AnswerRule("official", min_mass=0.5), answer_text=False), d_sub, PROSE)
    assert plain.n_malformed == 0 and plain.confusion.tnr == 1.0
    assert massed.n_malformed == 60 and massed.confusion.tnr == 0.0 and massed.confusion.tpr == 0.0
    # the well-formed instructions keep their mass (0.98 + 0.02 ... = 1) and are untouched
    good = evaluate_instruction(_critic(AnswerRule("official", min_mass=0.5), answer_text=False), d_sub, GOOD)
    assert good.n_malformed == 0 and good.confusion.fp == 0


# ---- never a result from clips that were not scored --------------------------------------------------------

def test_unscored_clips_are_refused_with_the_count_and_first_failures():
    d_sub = _d_sub()
    critic = VLMSuccessDetector(UnscoredBackend(), image_size=8)
    with pytest.raises(VLMError, match=r"60 of 60 clips could not be scored.*#0: scripted server failure; #1"):
        evaluate_instruction(critic, d_sub, GOOD)
    with pytest.raises(VLMError, match="could not be scored"):
        evaluate_reward_model(VLMSuccessDetector(UnscoredBackend(), image_size=8, instruction=GOOD), d_sub)


def test_empty_proposals_are_skipped_and_counted_and_all_unparsed_is_flagged(tmp_path):
    opt, _ = _optimizer(tmp_path, "official", ["RAW:", "RAW:just a sentence"], steps=2)
    result = opt.run()
    steps = _steps(opt)
    assert steps[1]["empty_proposal"] is True and steps[1]["objective"] is None
    assert result.runs[0].empty_proposals == 1 and result.runs[0].parse_failures == 2
    assert result.all_proposals_unparsed
    ok, _ = _optimizer(tmp_path, "official", [GOOD], steps=2, run="ok")
    assert not ok.run().all_proposals_unparsed


def test_the_doubling_race_stops_hopeless_candidates_after_a_clip_and_accepts_the_same_prompts(tmp_path):
    """Against GOOD (TNR 1, TPR 1) a prose candidate errs on its first clip: the doubling race (checks after 1, 2,
    4, 8, 16, then every 16 clips) and the default "needed" one stop it there, the fixed one after 16; the
    accepted prompts, the incumbents and the result are those of the unraced evaluation under all of them, and the
    "needed" schedule never scores more clips than the doubling one."""
    proposals = [PROSE, STRICT, "Describe the lid, then answer.", VAGUE, "Check the lid.", PROSE]
    runs = {}
    for name, racing, first, schedule in (("full", False, 1, "needed"), ("doubling", True, 1, "doubling"),
                                          ("fixed", True, 16, "doubling"), ("needed", True, 1, "needed")):
        opt = Demo2RewardOptimizer(_critic("official"), [ListMetaCritic(proposals)], _d_sub(),
                                   GOOD, tmp_path / name, progress=False, racing=racing, race_first=first,
                                   race_schedule=schedule, score_cache=False,
                                   settings=OptimizerSettings(steps=len(proposals), restarts=1))
        runs[name] = (opt.run(), _steps(opt))
    (want, full), (_, doubling), (_, fixed), (_, needed) = (runs["full"], runs["doubling"], runs["fixed"],
                                                             runs["needed"])
    for result, steps in (runs["doubling"], runs["fixed"], runs["needed"]):
        assert result.instruction == want.instruction and result.confusion == want.confusion
        assert [r.accepted_steps for r in result.runs] == [r.accepted_steps for r in want.runs]
        assert [s["accepted"] for s in steps] == [s["accepted"] for s in full]
        assert [s.get("incumbent_objective") for s in steps] == [s.get("incumbent_objective") for s in full]
    prose = [i for i, s in enumerate(full) if s["step"] > 0 and "Describe" in s["candidate"]]
    assert len(prose) == 3
    for i in prose:
        assert doubling[i]["race"]["clips_scored"] == 1 and fixed[i]["race"]["clips_scored"] == 16
        assert needed[i]["race"]["clips_scored"] == 1
        assert full[i]["objective"] <= doubling[i]["race"]["bound"] + 1e-12
    # every raced candidate scored no more clips than under the fixed schedule, and fewer in all
    scored = lambda steps: [s["clips_scored"] for s in steps[1:]]  # noqa: E731
    assert all(a <= b for a, b in zip(scored(doubling), scored(fixed))) and sum(scored(doubling)) < sum(scored(fixed))
    assert all(a <= b for a, b in zip(scored(needed), scored(doubling)))
