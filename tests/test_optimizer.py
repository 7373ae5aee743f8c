"""The Demo2Reward optimizer's mechanics, with clearly named test doubles (torchrl_d2r.testing)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import (
    Confusion,
    Demo2RewardOptimizer,
    OptimizerSettings,
    evaluate_instruction,
    objective,
    parse_meta_answer,
    read_best_instruction,
)
from torchrl_d2r.testing import KeywordThresholdCritic, ListMetaCritic, progress_demos

VAGUE = "Evaluate the behavior of this simulated robot."       # threshold 0.3: false positives
GOOD = "Say 1 only if the lid is closed."                       # 0.7: matches the labels
STRICT = "Say 1 only if the lid is fully closed."               # 0.9: misses successes
NEVER = "Never say 1 unless the lid is fully closed."           # 1.1: the degenerate always-0 prompt


def _setup(tmp_path, proposals, *, steps=4, restarts=1, metas=None, num_test=0, racing=False, score_cache=True,
           run="run", **settings):
    # racing off by default: these tests read every candidate's full confusion matrix from the log
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    d_sub = PrefixClipDataset(progress_demos(3 + num_test), camera="cam", num_demos=3, num_test=num_test)
    metas = metas or [ListMetaCritic(proposals)]
    opt = Demo2RewardOptimizer(critic, metas, d_sub, VAGUE, tmp_path / run, progress=False, racing=racing,
                               score_cache=score_cache,
                               settings=OptimizerSettings(steps=steps, restarts=restarts, **settings))
    return opt, metas


def _steps(opt, run="meta0_restart0"):
    return [json.loads(x) for x in (opt.run_dir / "runs" / run / "steps.jsonl").read_text().splitlines()]


def test_objective_arithmetic():
    c = Confusion.from_decisions([1, 1, 0, 0, 1, 0], [1, 0, 0, 1, 1, 0])
    assert (c.tp, c.fp, c.tn, c.fn) == (2, 1, 2, 1)
    assert c.tpr == pytest.approx(2 / 3) and c.tnr == pytest.approx(2 / 3)
    assert c.fpr == pytest.approx(1 / 3) and c.fnr == pytest.approx(1 / 3)
    assert objective(c) == pytest.approx(2 / 3 + 0.01 * 2 / 3)
    assert objective(c, lam=1.0) == pytest.approx(4 / 3)
    assert c.summary().splitlines() == ["True Positive Rate 66.7%", "True Negative Rate 66.7%",
                                        "False Positive Rate 33.3%", "False Negative Rate 33.3%"]
    assert Confusion(0, 0, 0, 0).tpr == 0.0  # no positives: defined as 0, not a crash


def test_evaluation_on_d_sub_matches_the_double(tmp_path):
    opt, _ = _setup(tmp_path, [GOOD])
    ev = evaluate_instruction(opt.critic, opt.d_sub, VAGUE)
    # 20 frames per demo, labels from t >= 14; the vague prompt fires for progress > 0.3 (t >= 6)
    assert ev.confusion.as_dict()["positives"] == 3 * 6 and ev.confusion.negatives == 3 * 14
    assert ev.confusion.fp == 3 * 8 and ev.confusion.tp == 18
    good = evaluate_instruction(opt.critic, opt.d_sub, GOOD).confusion
    assert (good.fp, good.fn) == (0, 0)


def test_acceptance_is_strict_improvement_only(tmp_path):
    # equal (the same vague idea reworded), worse-TPR strict, better, equal-objective again, then STRICT
    opt, _ = _setup(tmp_path, ["Evaluate the robot.", STRICT, GOOD, "Check if the lid is closed.", NEVER],
                    steps=5)
    result = opt.run()
    steps = _steps(opt)
    assert [s["accepted"] for s in steps[1:]] == [False, True, True, False, False]
    assert result.instruction == GOOD and result.runs[0].accepted_steps == [2, 3]
    # each logged step carries the candidate's full confusion matrix and objective
    assert steps[2]["confusion"]["FN"] > 0 and steps[2]["confusion"]["FP"] == 0
    assert steps[3]["objective"] == pytest.approx(1.01)
    assert all(s["meta_tokens"] > 0 and s["seconds"] >= 0 for s in steps[1:])
    assert steps[4]["objective"] == pytest.approx(steps[3]["objective"])  # a tie is not accepted


def test_failure_examples_are_real_mistakes_at_most_five(tmp_path):
    opt, (meta,) = _setup(tmp_path, [STRICT, STRICT], steps=2)
    opt.run()
    steps = _steps(opt)
    ev0 = evaluate_instruction(opt.critic, opt.d_sub, VAGUE)
    wrong0 = {(c.episode_index, c.t) for c, d in zip(ev0.clips, ev0.decisions) if d != c.label}
    shown = steps[1]["failures_shown"]
    assert len(shown) == 5 and {tuple(x) for x in shown} <= wrong0
    # step 2 shows the (new) incumbent's mistakes: false negatives of the strict prompt
    ev1 = evaluate_instruction(opt.critic, opt.d_sub, STRICT)
    wrong1 = {(c.episode_index, c.t) for c, d in zip(ev1.clips, ev1.decisions) if d != c.label}
    assert {tuple(x) for x in steps[2]["failures_shown"]} <= wrong1
    # in the query: each failure's frames, then "Incorrect Critic output: <answer>"
    texts = [c for c in meta.queries[0].content if isinstance(c, str)]
    outputs = [t for t in texts if t.startswith("Incorrect Critic output:")]
    assert outputs == ["Incorrect Critic output: 1"] * 5  # the vague prompt's mistakes are false positives


def test_meta_query_has_reference_demo_summary_and_instruction(tmp_path):
    opt, (meta,) = _setup(tmp_path, [GOOD], steps=1)
    opt.run()
    q = meta.queries[0]
    assert "You are the Meta-Critic" in q.system and "a simulated robot" in q.system
    texts = [c for c in q.content if isinstance(c, str)]
    assert texts[0].startswith("Rewrite the instruction that will be given to a separate AI model")
    assert f"Current Critic instruction:\n{VAGUE}" in texts
    summary = next(t for t in texts if t.startswith("Performance summary"))
    assert "False Positive Rate 57.1%" in summary and "False Negative Rate 0.0%" in summary
    # the reference demo: every 3rd frame from the logged offset, each image followed by its label
    offset = _steps(opt)[1]["offset"]
    start = q.content.index("Ground-truth reference demonstration (each is an image followed by its ground-truth "
                            "labels):") + 1
    n = len(range(offset, 20, 3))
    pairs = q.content[start:start + 2 * n]
    labels = [int(p) for p in pairs[1::2]]
    assert labels == [int(t >= 14) for t in range(offset, 20, 3)]
    assert all(not isinstance(img, str) for img in pairs[0::2])


def test_parse_failures_are_counted_and_the_step_continues(tmp_path):
    opt, _ = _setup(tmp_path, ["RAW:\n\nI think it matters", "RAW:   ", GOOD], steps=3)
    result = opt.run()
    steps = _steps(opt)
    assert [s["parsed"] for s in steps[1:]] == [False, False, True]
    assert steps[1]["candidate"] == "I think it matters"  # the official fallback: first line
    assert steps[2]["candidate"] == "" and steps[2]["accepted"] is False and steps[2]["objective"] is None
    assert result.runs[0].parse_failures == 2 and result.instruction == GOOD
    assert parse_meta_answer("Reasoning: a\nFinal Instruction: b\nFinal Instruction: c").instruction == "c"


def test_restarts_and_several_meta_critics_keep_the_best(tmp_path):
    metas = [ListMetaCritic([STRICT], name="meta-A"), ListMetaCritic([GOOD], name="meta-B")]
    opt, _ = _setup(tmp_path, None, metas=metas, steps=2, restarts=2)
    result = opt.run()
    assert [r.run for r in result.runs] == ["meta0_restart0", "meta0_restart1", "meta1_restart0", "meta1_restart1"]
    assert result.instruction == GOOD and result.best_run == "meta1_restart0"
    best = json.loads((opt.run_dir / "best.json").read_text())
    assert best["instruction"] == GOOD and best["confusion"]["FP"] == 0
    assert best["initial"]["confusion"]["FP"] == 24 and best["settings"]["restarts"] == 2
    assert metas[0].count == 4 and metas[1].count == 4
    # the one reader of best.json: from the run directory or the file itself
    assert read_best_instruction(opt.run_dir) == read_best_instruction(opt.run_dir / "best.json") == GOOD


def test_read_best_instruction_names_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"run/best.json does not exist: give a `d2r optimize` run directory"):
        read_best_instruction(tmp_path / "run")
    bad = tmp_path / "best.json"
    bad.write_text('{"instruction": ')
    with pytest.raises(ValueError, match="best.json: not valid JSON"):
        read_best_instruction(bad)
    bad.write_text('{"objective": 0.5}')
    with pytest.raises(ValueError, match='holds no "instruction" text'):
        read_best_instruction(tmp_path)


def test_degenerate_always_zero_prompt_is_detected(tmp_path):
    opt, _ = _setup(tmp_path, [NEVER, GOOD], steps=2)
    result = opt.run()
    # NEVER removes every false positive, so it is accepted (TNR 1, TPR 0) and GOOD then beats it
    assert result.runs[0].accepted_steps == [1, 2] and not result.degenerate
    opt2, _ = _setup(tmp_path / "b", [NEVER], steps=1)
    result2 = opt2.run()
    assert result2.degenerate and result2.confusion["TPR"] == 0.0


def test_held_out_test_split_is_scored_every_20_steps_and_at_the_end(tmp_path):
    opt, _ = _setup(tmp_path, [STRICT] + [VAGUE] * 20 + [GOOD] + [VAGUE] * 30, steps=45, num_test=2)
    result = opt.run()
    tested = [s["step"] for s in _steps(opt) if "test_objective" in s]
    # step 0, step 20 (the incumbent changed at step 1), step 40 (changed at step 22), not step 45 (same)
    assert tested == [0, 20, 40]
    assert result.test_confusion["FP"] == 0 and result.test_confusion["positives"] == 2 * 6


def test_select_by_test_objective(tmp_path):
    with pytest.raises(ValueError, match="needs a held-out test split"):
        _setup(tmp_path, [GOOD], select_by="test")
    metas = [ListMetaCritic([GOOD], name="A"), ListMetaCritic([STRICT], name="B")]
    opt, _ = _setup(tmp_path / "t", None, metas=metas, steps=1, num_test=1, select_by="test")
    assert opt.run().instruction == GOOD


def test_resume_reaches_the_same_result(tmp_path):
    proposals = [STRICT, VAGUE, GOOD, NEVER, "Check if the lid is closed."]
    full, _ = _setup(tmp_path / "full", proposals, steps=5, restarts=2, reference="random")
    want = full.run()
    killed, (meta,) = _setup(tmp_path / "resumed", proposals, steps=5, restarts=2, reference="random")
    meta.fail_after = 7  # dies in the second run's third step
    with pytest.raises(KeyboardInterrupt):
        killed.run()
    # a fresh process: new optimizer, new meta-critic whose list continues where it stopped
    resumed, (meta2,) = _setup(tmp_path / "resumed", proposals, steps=5, restarts=2, reference="random")
    meta2.count = 7
    got = resumed.run()
    assert got.instruction == want.instruction and got.objective == want.objective
    # issue 16: a resumed run's accepted steps are those of the uninterrupted run (step 0, the initial
    # instruction, is not an accepted proposal in either)
    assert [r.accepted_steps for r in got.runs] == [r.accepted_steps for r in want.runs]
    assert all(0 not in r.accepted_steps for r in got.runs)
    best = lambda o: json.loads((o.run_dir / "best.json").read_text())["runs"]  # noqa: E731
    assert [r["accepted_steps"] for r in best(resumed)] == [r["accepted_steps"] for r in best(full)]
    for run in ("meta0_restart0", "meta0_restart1"):
        # time and clips scored are cost, not results: the resumed process scores from the disk cache
        a = [{k: v for k, v in s.items() if k not in ("seconds", "clips_scored")} for s in _steps(full, run)]
        b = [{k: v for k, v in s.items() if k not in ("seconds", "clips_scored")} for s in _steps(resumed, run)]
        assert a == b


def test_same_seeds_same_run_different_seeds_differ(tmp_path):
    a, _ = _setup(tmp_path / "a", [STRICT, GOOD], steps=2, reference="random", seed=1)
    b, _ = _setup(tmp_path / "b", [STRICT, GOOD], steps=2, reference="random", seed=1)
    c, _ = _setup(tmp_path / "c", [STRICT, GOOD], steps=2, reference="random", seed=2)
    for o in (a, b, c):
        o.run()
    key = lambda o: [(s.get("offset"), s.get("failures_shown")) for s in _steps(o)]  # noqa: E731
    assert key(a) == key(b) and key(a) != key(c)


def test_a_run_directory_refuses_other_settings(tmp_path):
    opt, _ = _setup(tmp_path, [GOOD], steps=1)
    opt.run()
    other, _ = _setup(tmp_path, [GOOD], steps=2)
    with pytest.raises(ValueError, match="other settings"):
        other.run()


def test_a_run_directory_belongs_to_one_process(tmp_path):
    """A second optimizer on a run directory that is being written is refused, naming the holder; the lock goes
    with the run, so the next process may resume."""
    from torchrl_d2r.optim.run_lock import RunDirectoryBusy, RunDirectoryLock

    opt, _ = _setup(tmp_path, [GOOD, STRICT], steps=2)
    with RunDirectoryLock(opt.run_dir):  # what a running `d2r optimize` holds
        with pytest.raises(RunDirectoryBusy, match=r"is in use by process \d+ on .* wait for it"):
            opt.run()
    assert not (opt.run_dir / "runs" / "meta0_restart0" / "steps.jsonl").exists()  # it wrote nothing
    opt.run()
    assert [x["step"] for x in _steps(opt)] == [0, 1, 2]


def test_the_optimizer_runs_under_a_lock_its_caller_holds(tmp_path):
    """Demo2RewardOptimizer.run(lock=...) runs under the caller's lock; a lock on another directory, or one not
    taken, is refused before anything is written."""
    from torchrl_d2r.optim.run_lock import RunDirectoryLock

    opt, _ = _setup(tmp_path, [GOOD, STRICT], steps=1)
    with pytest.raises(ValueError, match="lock must be a taken lock on"):
        opt.run(lock=RunDirectoryLock(opt.run_dir))  # not taken
    with RunDirectoryLock(tmp_path / "elsewhere") as other, pytest.raises(ValueError, match="on .*elsewhere, taken"):
        opt.run(lock=other)
    assert not (opt.run_dir / "settings.json").exists()
    with RunDirectoryLock(opt.run_dir) as lock:
        opt.run(lock=lock)
        assert RunDirectoryLock.is_held(opt.run_dir)
    assert [x["step"] for x in _steps(opt)] == [0, 1]


def test_resume_refuses_a_damaged_step_log_and_says_where_it_resumes(tmp_path, capsys):
    opt, (meta,) = _setup(tmp_path, [GOOD, STRICT, NEVER], steps=3)
    meta.fail_after = 2
    with pytest.raises(KeyboardInterrupt):
        opt.run()
    log = opt.run_dir / "runs" / "meta0_restart0" / "steps.jsonl"
    good = log.read_text()
    again, (meta2,) = _setup(tmp_path, [GOOD, STRICT, NEVER], steps=3)
    meta2.count = 2
    again.run()
    assert f"resuming {opt.run_dir / 'runs' / 'meta0_restart0'} from step 3" in capsys.readouterr().out
    lines = good.splitlines()
    log.write_text("\n".join([lines[0], lines[0], *lines[1:]]) + "\n")  # two writers: step 0 twice
    with pytest.raises(ValueError, match=r"damaged .* duplicated: \[0\], missing: none"):
        _setup(tmp_path, [GOOD], steps=3)[0].run()
    log.write_text("\n".join([lines[0], lines[2]]) + "\n")  # step 1 lost
    with pytest.raises(ValueError, match=r"duplicated: none, missing: \[1\]"):
        _setup(tmp_path, [GOOD], steps=3)[0].run()


def test_evaluation_cost_is_counted(tmp_path):
    opt, _ = _setup(tmp_path, [STRICT, GOOD], steps=2)
    opt.run()
    backend = opt.critic.backend.backend  # the model behind the score cache
    # initial + two distinct candidates, each once per distinct clip (the synthetic demos repeat each other's
    # frames, and the score cache scores identical queries once)
    assert backend.stats.queries_scored == 3 * _distinct_clips(opt)
    assert np.isclose(objective(Confusion(1, 0, 1, 0)), 1.01)


RACE_PROPOSALS = ["Evaluate the robot.", STRICT, "Check the lid.", GOOD, NEVER, "The lid is closed.", VAGUE,
                  "Say 1 if the lid is fully closed, never otherwise.", "Check if the lid is closed."]


def test_racing_gives_the_whole_trajectory_of_full_evaluation(tmp_path):
    full, _ = _setup(tmp_path, RACE_PROPOSALS, steps=9, restarts=2, num_test=1, reference="random", run="full",
                     score_cache=False)
    raced, _ = _setup(tmp_path, RACE_PROPOSALS, steps=9, restarts=2, num_test=1, reference="random", run="raced",
                      racing=True, score_cache=False)
    want, got = full.run(), raced.run()
    assert got.instruction == want.instruction and got.confusion == want.confusion
    assert got.test_confusion == want.test_confusion
    assert [r.accepted_steps for r in got.runs] == [r.accepted_steps for r in want.runs]
    rejected = 0
    for run in ("meta0_restart0", "meta0_restart1"):
        for a, b in zip(_steps(full, run), _steps(raced, run)):
            assert a["accepted"] == b["accepted"] and a.get("incumbent_objective") == b.get("incumbent_objective")
            assert a.get("failures_shown") == b.get("failures_shown") and a.get("offset") == b.get("offset")
            if b["accepted"]:  # accepted candidates were scored on every clip: the same statistics
                assert b["confusion"] == a["confusion"] and b["objective"] == a["objective"]
            elif "race" in b:
                rejected += 1
                race = b["race"]
                # the bound is a true upper bound of the full objective, and it could not beat the incumbent
                assert a["objective"] <= race["bound"] + 1e-12 and race["bound"] <= race["incumbent_objective"]
                assert race["clips_scored"] < race["clips_total"] == 60 and b["clips_scored"] >= race["clips_scored"]
    assert rejected >= 4
    scored = lambda o: sum(s.get("clips_scored", 0) for r in ("meta0_restart0", "meta0_restart1")  # noqa: E731
                           for s in _steps(o, r))
    assert scored(raced) < scored(full)


def test_race_order_puts_the_incumbents_hardest_negatives_first(tmp_path):
    from torchrl_d2r.optim.race import _race_order

    opt, _ = _setup(tmp_path, [GOOD])
    inc = evaluate_instruction(opt.critic, opt.d_sub, VAGUE)
    order = _race_order(inc)
    labels = [inc.clips[i].label for i in order]
    n_neg = labels.count(False)
    assert labels == [False] * n_neg + [True] * (len(labels) - n_neg)
    p = inc.p_success[order[:n_neg]]
    assert (np.diff(p) <= 0).all() and p[0] > 0.5  # the incumbent's false positives come first


def test_the_score_cache_answers_a_resumed_run_and_repeated_candidates(tmp_path):
    opt, _ = _setup(tmp_path, [STRICT, STRICT, GOOD], steps=3)
    opt.run()
    inner = opt.critic.backend.backend
    scored = inner.stats.queries_scored
    assert (opt.run_dir / "score_cache.sqlite").is_file()
    again, _ = _setup(tmp_path, [STRICT, STRICT, GOOD], steps=3, run="run")
    again.evaluate(STRICT)  # a new optimizer on the same run directory: nothing is scored
    assert again.critic.backend.backend.stats.queries_scored == 0 and again.critic.backend.stats.cache_hits == 60
    assert scored == 3 * _distinct_clips(opt)  # VAGUE, STRICT and GOOD once each, though STRICT came twice


def _distinct_clips(opt):
    return len({b"".join(f.tobytes() for f in opt.d_sub.frames(c)) for c in opt.d_sub.split("optimize")})


@pytest.mark.parametrize("field,value", [("steps", -1), ("steps", 0), ("restarts", 0), ("lam", -0.5), ("seed", -1),
                                         ("test_every", 0), ("reference", "last")])
def test_settings_out_of_range_are_refused(field, value):
    """Issue 16 §4: ``steps=-1`` used to 'succeed' with no steps, ``restarts=0`` died in max() of no runs."""
    with pytest.raises(ValueError, match=f"OptimizerSettings: {field} must be"):
        OptimizerSettings(**{field: value})


def test_race_checkpoints_double_up_to_the_chunk_and_end_at_the_split():
    from torchrl_d2r.optim.race import race_checkpoints

    assert race_checkpoints(60) == [1, 2, 4, 8, 16, 32, 48, 60]
    assert race_checkpoints(60, first=16) == [16, 32, 48, 60]  # the fixed schedule
    assert race_checkpoints(3) == [1, 2, 3] and race_checkpoints(1) == [1] and race_checkpoints(0) == []
    assert race_checkpoints(100, first=3, chunk=10) == [3, 6, 12, 22, 32, 42, 52, 62, 72, 82, 92, 100]
    with pytest.raises(ValueError, match="first and chunk must be >= 1"):
        race_checkpoints(10, first=0)


TIES = ["Never say 1 unless the lid is fully closed now.", "Never say 1 unless the lid is fully closed please.",
        "Answer 1 never unless the lid is fully closed."]  # all four keywords: NEVER's decisions, a tie


def _race_runs(tmp_path, order, run=None, racing=True, fail_after=None, count=0, proposals=None):
    proposals = proposals or [TIES[0], TIES[1], STRICT, TIES[2]]
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    d_sub = PrefixClipDataset(progress_demos(3), camera="cam", num_demos=3)
    meta = ListMetaCritic(proposals, fail_after=fail_after)
    meta.count = count
    opt = Demo2RewardOptimizer(critic, [meta], d_sub, NEVER, tmp_path / (run or order),
                               progress=False, racing=racing, race_order=order, score_cache=False,
                               settings=OptimizerSettings(steps=4, restarts=1))
    return opt.run(), _steps(opt)


def test_history_race_order_scores_the_positives_first_against_an_always_0_incumbent(tmp_path):
    """Against NEVER (TNR 1, TPR 0) only a positive can decide a race. The incumbent's order scores every negative
    first, so a candidate that ties is scored on all 60 clips; the history order, seeing that every candidate so
    far missed the positives, scores them first and stops the tie at the check after its 18th clip. Both accept
    the same prompts, with the same confusions, as scoring every candidate in full."""
    (full, full_steps), (inc, inc_steps), (hist, hist_steps) = (
        _race_runs(tmp_path, "incumbent", racing=False, run="full"), _race_runs(tmp_path, "incumbent"),
        _race_runs(tmp_path, "history"))
    for result, steps in ((inc, inc_steps), (hist, hist_steps)):
        assert result.instruction == full.instruction == STRICT and result.confusion == full.confusion
        assert [s["accepted"] for s in steps] == [s["accepted"] for s in full_steps]
        assert [s.get("incumbent_objective") for s in steps] == [s.get("incumbent_objective") for s in full_steps]
        accepted = [s for s in steps if s["step"] > 0 and s["accepted"]]
        assert [s["confusion"] for s in accepted] == [s["confusion"] for s in full_steps if s["step"] == 3]
    ties = [1, 2]  # against NEVER; step 4's tie races STRICT, whose false negatives end it either way
    assert [inc_steps[i]["clips_scored"] for i in ties] == [60, 60]
    assert [hist_steps[i]["clips_scored"] for i in ties] == [32, 32]  # 18 positives, checked at 32 clips
    first = hist_steps[1]["race"]["scored_clips"]
    labels = [c.label for c in PrefixClipDataset(progress_demos(3), camera="cam", num_demos=3).split("optimize")]
    assert all(labels[i] for i in first[:18])
    assert sum(s.get("clips_scored", 0) for s in hist_steps) < sum(s.get("clips_scored", 0) for s in inc_steps)


def test_a_resumed_run_races_in_the_order_of_the_uninterrupted_one(tmp_path):
    """The race order reads the run's history, which a resumed run rebuilds from its log: killed in step 3 and
    resumed, the run writes the log of the uninterrupted one (wall times aside), race orders included."""
    # two vague prompts (no keyword: false positives from t >= 6): the second's race starts on the negatives the
    # first got wrong, and stops at its first clip
    proposals = ["Evaluate the robot.", TIES[0], "Evaluate this robot arm.", STRICT]
    _, whole = _race_runs(tmp_path, "history", run="whole", proposals=proposals)
    assert whole[1]["race"]["clips_scored"] > 1 and whole[3]["race"]["clips_scored"] == 1
    with pytest.raises(KeyboardInterrupt):
        _race_runs(tmp_path, "history", run="resumed", fail_after=2, proposals=proposals)  # killed in step 3
    _, resumed = _race_runs(tmp_path, "history", run="resumed", count=2, proposals=proposals)  # a new process
    strip = lambda steps: [{k: v for k, v in s.items() if k != "seconds"} for s in steps]  # noqa: E731
    assert strip(resumed) == strip(whole)


def test_race_order_is_refused_when_unknown(tmp_path):
    with pytest.raises(ValueError, match="race_order='random'.*history"):
        _race_runs(tmp_path, "random")


def test_the_needed_schedule_stops_a_race_after_the_clips_a_check_after_every_clip_would(tmp_path):
    """``schedule="needed"`` checks the bound only once the candidate could have been stopped: every race ends
    after exactly the clips of checking after every clip (the doubling schedule with chunk 1), with the same
    outcome."""
    from torchrl_d2r.optim.race import RaceRejection, race_instruction

    opt, _ = _setup(tmp_path, [GOOD])
    prompts = [VAGUE, GOOD, STRICT, NEVER, "Evaluate the robot.", TIES[0]]
    stopped = 0
    for incumbent in prompts:
        inc = evaluate_instruction(opt.critic, opt.d_sub, incumbent)
        for candidate in prompts:
            needed = race_instruction(opt.critic, opt.d_sub, candidate, inc, schedule="needed")
            each = race_instruction(opt.critic, opt.d_sub, candidate, inc, schedule="doubling", chunk=1)
            assert type(needed) is type(each)
            if isinstance(each, RaceRejection):
                stopped += 1
                assert needed.clips_scored == each.clips_scored and needed.scored_clips == each.scored_clips
                assert needed.confusion_so_far == each.confusion_so_far
            else:
                assert needed.confusion == each.confusion
    assert stopped >= 10
