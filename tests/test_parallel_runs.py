"""Parallel optimization runs (issue 20 §1): the same logs and result as one after another, resumable, and with a
server backend all runs' requests in flight together within the client's concurrency."""
from __future__ import annotations

import json
import re
import threading

import pytest
from torchrl_d2r.testing.doubles import KeywordThresholdCritic, ListMetaCritic
from torchrl_d2r.testing.latency_server import (ConcurrentKeywordCritic, LatencySlotServer, SeededMetaCritic,
                                                distinct_progress_demos)

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings
from torchrl_d2r.vlm import CachedVLM, OpenAIVLM

VAGUE = "Evaluate the behavior of this simulated robot."
# the keyword critic's thresholds: 0.3 vague, 0.5 one keyword, 0.7 two (matches the labels), 0.9+ too strict
PROPOSALS = ["Evaluate the robot.", "Is the lid on?", "Say 1 only if the lid is closed.", "Check the lid.",
             "Say 1 only if the lid is fully closed.", "Never say 1 unless the lid is fully closed.",
             "The lid is closed.", "Is the box closed?"]
RUNS = ("meta0_restart0", "meta0_restart1", "meta1_restart0", "meta1_restart1")
SECONDS = re.compile(r'"seconds": [0-9.e+-]+')


def _metas(delay=0.0, **kwargs):
    return [SeededMetaCritic(PROPOSALS, name="seeded-A", delay=delay, **kwargs),
            SeededMetaCritic(PROPOSALS[::-1], name="seeded-B", delay=delay, **kwargs)]


def _optimizer(run_dir, critic_backend, metas, *, parallel_runs, steps=6, **kwargs):
    critic = VLMSuccessDetector(critic_backend, image_size=8)
    d_sub = PrefixClipDataset(distinct_progress_demos(4), camera="cam", num_demos=3, num_test=1)
    settings = OptimizerSettings(steps=steps, restarts=2, reference="random", test_every=3)
    return Demo2RewardOptimizer(critic, metas, d_sub, VAGUE, run_dir, progress=False, settings=settings,
                                parallel_runs=parallel_runs, **kwargs)


def _logs(run_dir, *, backend: bool = True) -> dict[str, str]:
    """Every run's steps.jsonl and best.json, as bytes (text), with only the steps' wall times blanked.
    ``backend=False`` also drops best.json's critic-backend counters, which count one process's calls (a resumed
    process asks the score cache for what the killed one had scored)."""
    out = {run: SECONDS.sub('"seconds": T', (run_dir / "runs" / run / "steps.jsonl").read_text()) for run in RUNS}
    out["best.json"] = (run_dir / "best.json").read_text()
    if not backend:
        best = json.loads(out["best.json"])
        assert set(best.pop("backend")) == {"malformed", "retries", "unscored", "queries_scored", "cache_hits",
                                           "label_path"}
        out["best.json"] = json.dumps(best, indent=2)
    return out


def test_parallel_runs_write_the_logs_and_result_of_sequential_runs(tmp_path):
    seq = _optimizer(tmp_path / "seq", ConcurrentKeywordCritic(), _metas(), parallel_runs=1)
    metas = _metas(delay=0.01)
    par = _optimizer(tmp_path / "par", ConcurrentKeywordCritic(), metas, parallel_runs=4)
    want, got = seq.run(), par.run()
    assert got == want
    a, b = _logs(seq.run_dir), _logs(par.run_dir)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    # the runs did overlap: two replies of one meta-critic (its two restarts) were being generated at once
    assert max(m.max_in_flight for m in metas) >= 2
    # and the check is not empty: the runs raced, accepted and tested candidates, and differ from each other
    steps = [json.loads(x) for run in RUNS for x in (seq.run_dir / "runs" / run / "steps.jsonl").open()]
    assert any("race" in s for s in steps) and any(s["accepted"] and s["step"] > 0 for s in steps)
    assert any("test_objective" in s for s in steps if s["step"] > 0)
    assert len({a[run] for run in RUNS}) == 4
    best = json.loads(a["best.json"])
    assert best["backend"]["cache_hits"] > 0 and best["backend"]["queries_scored"] > 0


def test_a_killed_parallel_optimization_resumes_to_the_sequential_result(tmp_path):
    want = _optimizer(tmp_path / "seq", ConcurrentKeywordCritic(), _metas(), parallel_runs=1)
    want.run()
    killed = _optimizer(tmp_path / "par", ConcurrentKeywordCritic(), _metas(delay=0.01, fail_after=7),
                        parallel_runs=4)
    with pytest.raises(KeyboardInterrupt):
        killed.run()
    assert not (killed.run_dir / "best.json").exists()
    partial = [len((killed.run_dir / "runs" / r / "steps.jsonl").read_text().splitlines()) for r in RUNS]
    assert sum(partial) < 4 * 7  # stopped part-way (each log: step 0 and the steps done)
    # a new process resumes it, in parallel again; then once more with the runs one after another (finished: no
    # work left, the same files)
    resumed = _optimizer(tmp_path / "par", ConcurrentKeywordCritic(), _metas(delay=0.01), parallel_runs=4)
    resumed.run()
    assert _logs(resumed.run_dir, backend=False) == _logs(want.run_dir, backend=False)
    _optimizer(tmp_path / "par", ConcurrentKeywordCritic(), _metas(), parallel_runs=1).run()
    assert _logs(resumed.run_dir, backend=False) == _logs(want.run_dir, backend=False)


def test_server_backend_keeps_every_runs_requests_in_flight_within_the_clients_concurrency(tmp_path):
    srv = LatencySlotServer(ConcurrentKeywordCritic(), SeededMetaCritic(PROPOSALS), slots=8, latency=0.005,
                            generate_latency=0.03)
    try:
        phases = {}
        for n in (1, 4):
            srv.reset()
            vlm = OpenAIVLM(srv.url, concurrency=4)
            opt = _optimizer(tmp_path / f"n{n}", vlm, [vlm, vlm], parallel_runs=n, steps=3)
            opt.run()
            phases[n] = srv.occupancy()
            vlm.close()
        assert _logs(tmp_path / "n1") == _logs(tmp_path / "n4")
        for occ in phases.values():
            assert occ["max_in_flight"] <= 4  # the client's concurrency bounds all runs together
        assert phases[4]["max_in_flight"] == 4
        # one after another, one meta-critic reply is ever in flight; in parallel the runs' replies overlap
        assert phases[1]["max_generating"] == 1 and phases[4]["max_generating"] >= 2
        assert phases[1]["generate"] == phases[4]["generate"] == 4 * 3
    finally:
        srv.close()


def test_one_client_shared_by_threads_bounds_their_requests_together():
    srv = LatencySlotServer(ConcurrentKeywordCritic(), slots=16, latency=0.02)
    try:
        vlm = OpenAIVLM(srv.url, concurrency=3)
        from torchrl_d2r.testing.latency_server import distinct_progress_demos as demos

        critic = VLMSuccessDetector(vlm, image_size=8, instruction="Is the lid closed?")
        clips = [d.images["cam"][:5] for d in demos(4, T=6)]
        threads = [threading.Thread(target=critic, args=(clips,)) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        occ = srv.occupancy()
        assert occ["score"] == 16 and occ["max_in_flight"] == 3  # 4 threads × a pool of 3 each: still 3 at once
        assert vlm.stats.queries_scored == 16 and vlm.stats.calls == 4
    finally:
        srv.close()


def test_a_score_cache_shared_by_threads_scores_each_key_once(tmp_path):
    srv = LatencySlotServer(ConcurrentKeywordCritic(), slots=8, latency=0.02)
    try:
        inner = OpenAIVLM(srv.url, concurrency=8)
        cached = CachedVLM(inner, tmp_path / "c.sqlite")
        critic = VLMSuccessDetector(cached, image_size=8, instruction="Is the lid closed?")
        clips = [d.images["cam"][:5] for d in distinct_progress_demos(6, T=6)]
        outs = [None] * 4
        threads = [threading.Thread(target=lambda i=i: outs.__setitem__(i, critic(clips))) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # four threads asked for the same 6 clips at once: the server scored each once; the rest were hits
        assert srv.occupancy()["score"] == 6 and inner.stats.queries_scored == 6
        assert cached.stats.cache_hits == 4 * 6 - 6
        assert all(o.p_success.tolist() == outs[0].p_success.tolist() for o in outs)
    finally:
        srv.close()


def test_in_process_backends_are_refused_with_parallel_runs(tmp_path):
    from torchrl_d2r.vlm import TransformersVLM

    assert TransformersVLM.concurrent_calls is False and OpenAIVLM.concurrent_calls is True
    with pytest.raises(ValueError, match=r"critic .*in-process model.*d2r serve --model MODEL.*parallel_runs=1"):
        _optimizer(tmp_path / "a", KeywordThresholdCritic(), _metas(), parallel_runs=2)
    with pytest.raises(ValueError, match=r"meta-critic 'list meta-critic \(test double\)'"):
        _optimizer(tmp_path / "b", ConcurrentKeywordCritic(), [ListMetaCritic(["x"])], parallel_runs=2)
    with pytest.raises(ValueError, match="parallel_runs must be an integer >= 1"):
        _optimizer(tmp_path / "c", ConcurrentKeywordCritic(), _metas(), parallel_runs=0)
    # one at a time is always allowed, on any backend
    _optimizer(tmp_path / "d", KeywordThresholdCritic(), [ListMetaCritic(["x"])], parallel_runs=1, steps=1)


@pytest.mark.slow
def test_cli_parallel_runs_on_the_served_tiny_model_match_sequential(demo_dataset, served_tiny, tiny_vlm_path,
                                                                     tmp_path, capsys):
    """`d2r optimize --parallel-runs 2` with the tiny RANDOM-WEIGHT Qwen3-VL behind `d2r serve` as critic and
    meta-critic (seeded sampling): the same files as `--parallel-runs 1` (the numbers themselves mean nothing)."""
    from torchrl_d2r.cli import main

    def optimize(out, n):
        # a long timeout: `d2r serve` runs one forward at a time, and on a loaded machine a queued request must
        # not be retried (best.json counts retries, which are timing, not results)
        args = ["optimize", "--demos", str(demo_dataset), "--critic", served_tiny, "--meta", served_tiny,
                "--num-demos", "1", "--num-test", "1", "--steps", "1", "--restarts", "2", "--max-new-tokens", "8",
                "--reference", "random", "--concurrency", "4", "--timeout", "600", "--out", str(out),
                "--parallel-runs", str(n)]
        assert main(args) == 0, capsys.readouterr().err

    optimize(tmp_path / "seq", 1)
    optimize(tmp_path / "par", 2)
    for run in ("meta0_restart0", "meta0_restart1"):
        a, b = (SECONDS.sub("T", (tmp_path / d / "runs" / run / "steps.jsonl").read_text()) for d in ("seq", "par"))
        assert a == b and len(a.splitlines()) == 2
    assert (tmp_path / "seq" / "best.json").read_text() == (tmp_path / "par" / "best.json").read_text()
    # an in-process critic is refused with the reason and what to use instead
    capsys.readouterr()
    assert main(["optimize", "--demos", str(demo_dataset), "--critic", str(tiny_vlm_path), "--meta", served_tiny,
                 "--num-demos", "1", "--out", str(tmp_path / "x"), "--parallel-runs", "2"]) == 2
    err = capsys.readouterr().err
    # the library's parameter, as the command's flag
    assert "--parallel-runs 2 needs backends that serve several callers at once" in err and "d2r serve" in err
    assert "or use --parallel-runs 1." in err and "parallel_runs=" not in err
