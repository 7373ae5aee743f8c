"""The OpenAI-compatible client: against a real server process, and against scripted faults."""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.testing import FaultServer
from torchrl_d2r.vlm import INSTRUCTION_SLOT, OpenAIVLM, Query, SamplingParams, VLMError
from torchrl_d2r.vlm.openai_backend import TransientError

rng = np.random.default_rng(1)


def _query(i=0):
    frames = tuple(rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for _ in range(5))
    return Query("You are an expert roboticist.", (*frames, f"Instruction: task {i}"))


# ---- a real server process serving the tiny model --------------------------------------------

def test_server_decisions_equal_in_process(served_tiny, tiny_vlm):
    remote = OpenAIVLM(served_tiny, concurrency=4)
    queries = [_query(i) for i in range(8)]
    a, b = remote.score(queries), tiny_vlm.score(queries)
    for x, y in zip(a, b):
        assert x.scored and x.p1 == pytest.approx(y.p1, abs=1e-5)
        assert x.decision() == y.decision() and x.answer == y.answer
    # through the critic too
    clips = [np.stack(q.images) for q in queries[:3]]
    for rule in ("official", "renormalize"):
        remote_critic = VLMSuccessDetector(remote, instruction="close the box", answer_rule=rule)
        local_critic = VLMSuccessDetector(tiny_vlm, instruction="close the box", answer_rule=rule)
        r, loc = remote_critic(clips), local_critic(clips)
        assert r.decision.tolist() == loc.decision.tolist() and r.malformed.tolist() == loc.malformed.tolist()
    assert remote.generate([queries[0]], SamplingParams(max_new_tokens=4, temperature=1.0, seed=0))[0]
    remote.close()


def test_server_model_name_checked_at_construction(served_tiny):
    with pytest.raises(ValueError, match="does not serve 'other-model'; it serves"):
        OpenAIVLM(served_tiny, "other-model")


def test_unreachable_server_is_a_clear_error_at_construction():
    with pytest.raises(ValueError, match="cannot reach an OpenAI-compatible server at http://127.0.0.1:9/v1"):
        OpenAIVLM("http://127.0.0.1:9/v1", timeout=2)


# ---- scripted faults ------------------------------------------------------------------------

@pytest.fixture
def faults():
    servers = []

    def make(script, **kwargs):
        srv = FaultServer(script)
        servers.append(srv)
        kwargs = {"retries": 2, "backoff": 0.01, "timeout": 1.0, "concurrency": 1, **kwargs}
        return srv, OpenAIVLM(srv.url, **kwargs)

    yield make
    for s in servers:
        s.close()


# "not01" (no digit among the top logprobs) was retried here before issue 21: it is an answer, not a fault
@pytest.mark.parametrize("fault", ["http:500", "http:503", "http:429", "sleep", "truncated", "no_choices",
                                   "no_logprobs", "empty", "drop"])
def test_transient_faults_are_retried_then_succeed(faults, fault):
    srv, vlm = faults([fault, "ok:0.8"])
    r = vlm.score([_query()])[0]
    assert r.scored and r.p1 == pytest.approx(0.8)
    assert vlm.stats.retries == 1 and len(srv.requests) == 2


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["http:500", "sleep", "truncated", "no_choices", "no_logprobs", "empty", "drop"])
def test_persistent_faults_give_an_explicit_unscored_marker(faults, fault):
    srv, vlm = faults([fault] * 3)
    r = vlm.score([_query()])[0]
    assert not r.scored and math.isnan(r.p1) and "after 3 tries" in r.error
    assert vlm.stats.unscored == 1 and vlm.stats.retries == 2
    with pytest.raises(VLMError, match="unscored"):
        r.decision()


def test_a_non_binary_answer_is_scored_from_logprobs_and_counted_malformed(faults):
    _, vlm = faults(["answer2"])
    r = vlm.score([_query()])[0]
    assert r.scored and r.p1 == pytest.approx(0.3) and r.answer == "2" and not r.well_formed
    assert vlm.stats.malformed == 1 and vlm.stats.retries == 0


def test_the_answer_is_the_first_generated_token_as_in_process(faults):
    """Content "1." whose first token is "1": the answer "1", well formed under the default rule."""
    _, vlm = faults(["one_dot"])
    r = vlm.score([_query()])[0]
    assert r.answer == "1" and r.well_formed and r.p1 == pytest.approx(0.8)
    assert vlm.stats.malformed == 0
    out = VLMSuccessDetector(vlm, instruction="x", image_size=16)([np.zeros((2, 16, 16, 3), np.uint8)])
    assert not out.malformed.any()


def test_an_answer_without_either_digit_is_one_malformed_answer_not_a_fault(faults):
    srv, vlm = faults(["not01"])
    r = vlm.score([_query()])[0]
    assert r.answered and not r.scored and r.format_ok is False and r.answer == "Yes" and math.isnan(r.p1)
    assert len(srv.requests) == 1 and vlm.stats.retries == 0  # the same greedy answer again: not retried
    assert vlm.stats.malformed == 1 and vlm.stats.unscored == 0
    # the critic: malformed under both rules; "no success" in RL; never an abort
    for rule in ("official", "renormalize"):
        srv.script = ["not01", "ok:0.9"]
        out = VLMSuccessDetector(vlm, instruction="x", image_size=16, answer_rule=rule)(
            [np.zeros((2, 16, 16, 3), np.uint8)] * 2)
        assert out.malformed.tolist() == [True, False] and out.decision.tolist() == [False, True]
        assert out.answered.all() and out.unanswered == []


def test_top_logprobs_without_digits_are_errors_under_both_rules(faults):
    from torchrl_d2r.testing import progress_demos

    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.optim import evaluate_instruction

    d_sub = PrefixClipDataset(progress_demos(1, T=10), camera="cam", num_demos=1)  # 10 clips, 3 positive
    labels = [c.label for c in d_sub.split("optimize")]
    got = {}
    for rule in ("official", "renormalize"):
        # every clip answers "Yes" with no digit in its top logprobs
        srv, vlm = faults(["not01"] * 10)
        got[rule] = evaluate_instruction(VLMSuccessDetector(vlm, image_size=8, answer_rule=rule), d_sub, "x")
        assert got[rule].n_malformed == 10 and vlm.stats.retries == 0 and len(srv.requests) == 10
    c, r = got["official"].confusion, got["renormalize"].confusion
    # all errors under both rules: never a score from answers without digits (issue 26: decided 0, they once gave
    # TNR 1.0 and a perfect-looking objective)
    assert (c.tp, c.fp, c.tn, c.fn) == (0, labels.count(False), 0, labels.count(True))
    assert (r.tp, r.fp, r.tn, r.fn) == (c.tp, c.fp, c.tn, c.fn)
    assert got["official"].shown_answer(0) == "Yes" and got["renormalize"].shown_answer(0) == "Yes"


def test_an_empty_answer_is_malformed_whatever_finish_reason_says(faults):
    srv, vlm = faults(["empty_length"])
    r = vlm.score([_query()])[0]
    assert r.scored and r.p1 == pytest.approx(0.7) and r.answer == "" and not r.well_formed
    assert vlm.stats.malformed == 1 and vlm.stats.retries == 0
    srv.script = ["empty_length", "ok:0.9"]
    out = VLMSuccessDetector(vlm, instruction="x", image_size=16)([np.zeros((2, 16, 16, 3), np.uint8)] * 2)
    assert out.malformed.tolist() == [True, False] and out.decision.tolist() == [False, True]


def test_a_server_dying_mid_evaluation_keeps_what_was_scored_in_the_cache(faults, tmp_path):
    from torchrl_d2r.testing import progress_demos

    from torchrl_d2r.data import PrefixClipDataset
    from torchrl_d2r.optim import evaluate_instruction
    from torchrl_d2r.vlm import CachedVLM

    # 10 distinct clips: the first 6 answered, then the server answers HTTP 500 to every try of the others
    d_sub = PrefixClipDataset(progress_demos(1, T=10), camera="cam", num_demos=1)
    srv, vlm = faults(["ok:0.9"] * 6 + ["http:500"] * 12)
    cached = CachedVLM(vlm, tmp_path / "scores.sqlite")
    critic = VLMSuccessDetector(cached, image_size=8)
    with pytest.raises(VLMError, match=r"4 of 10 clips could not be scored .*#6: HTTP 500 .*after 3 tries"):
        evaluate_instruction(critic, d_sub, "x")
    assert len(cached) == 6 and vlm.stats.unscored == 4
    asked = len(srv.requests)
    ev = evaluate_instruction(critic, d_sub, "x")  # the server is back ("ok:0.9" once the script is spent)
    assert len(srv.requests) - asked == 4 and cached.stats.cache_hits == 6 and len(ev.clips) == 10


@pytest.mark.parametrize("code", [400, 401, 404])
def test_errors_a_retry_cannot_fix_raise_at_once(faults, code, monkeypatch):
    monkeypatch.setenv("D2R_TEST_KEY", "sk-secret-123")
    srv, vlm = faults([f"http:{code}"], api_key_env="D2R_TEST_KEY")
    with pytest.raises(VLMError) as err:
        vlm.score([_query()])
    assert len(srv.requests) == 1 and vlm.stats.retries == 0
    assert "sk-secret-123" not in str(err.value) and "sk-secret-123" not in repr(vlm)
    if code == 401:
        assert "$D2R_TEST_KEY" in str(err.value)
    assert srv.auth[0] == "Bearer sk-secret-123"  # the key is sent, not logged


def test_requests_carry_images_as_data_urls_before_the_text(faults):
    srv, vlm = faults(["ok:0.6"])
    vlm.score([_query()])
    req = srv.requests[0]
    assert req["max_tokens"] == 1 and req["temperature"] == 0.0 and req["logprobs"] is True
    user = req["messages"][1]["content"]
    assert [c["type"] for c in user] == ["image_url"] * 5 + ["text"]
    assert user[0]["image_url"]["url"].startswith("data:image/png;base64,")
    # the same frame is the same bytes every time (server-side prefix caching keys on it)
    srv.script = ["ok:0.6"]
    q = _query()
    vlm.score([q])
    vlm.score([q])
    assert srv.requests[-1]["messages"] == srv.requests[-2]["messages"]


def test_candidates_on_one_clip_share_a_byte_identical_prefix_with_image_uuids(faults):
    """Issue 7 §1 (server path): everything before the instruction is the same bytes in every request, and
    each image carries a stable content id (vLLM's multimodal ``uuid``)."""
    import json

    srv, vlm = faults(["ok:0.6", "ok:0.4", "ok:0.6"], image_uuids=True)
    frames = tuple(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(5))
    clip = Query("You are an expert roboticist.", (*frames, f"Instruction: {INSTRUCTION_SLOT}\nAnswer 0 or 1."))
    vlm.score_instructions(clip, ["close the box", "is the lid on?", "x"])
    bodies = [json.dumps(r["messages"]) for r in srv.requests]
    texts = [r["messages"][1]["content"][-1]["text"] for r in srv.requests]
    cut = min(b.index(t.replace("\n", "\\n")) for b, t in zip(bodies, texts))
    assert len({b[:cut] for b in bodies}) == 1 and cut > 1000  # system prompt + 5 images, byte for byte
    uuids = [[c["uuid"] for c in r["messages"][1]["content"][:5]] for r in srv.requests]
    assert uuids[0] == uuids[1] == uuids[2] and len(set(uuids[0])) == 5
    changed = frames[0].copy()
    changed[0, 0, 0] ^= 1
    srv.script = ["ok:0.6"]
    vlm.score([Query("s", (changed, "x"))])
    assert srv.requests[-1]["messages"][1]["content"][0]["uuid"] != uuids[0][0]


def test_generation_path_and_concurrency(faults):
    srv, vlm = faults(["gen", "gen"], concurrency=2)
    out = vlm.generate([_query(), _query()], SamplingParams(max_new_tokens=50, temperature=1.3, top_p=0.97,
                                                           top_k=50, seed=0))
    assert out == ["Reasoning: x\nFinal Instruction: y"] * 2
    assert srv.requests[0]["top_k"] == 50 and srv.requests[0]["seed"] == 0


def test_many_queries_run_concurrently(faults):
    srv, vlm = faults(["sleep"] * 4, concurrency=4, timeout=5.0)
    start = time.perf_counter()
    results = vlm.score([_query(i) for i in range(4)])
    assert all(r.scored for r in results)
    assert time.perf_counter() - start < 4 * 1.5  # not one after another


def test_api_key_is_never_in_the_environment_dump(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-xyz")
    srv = FaultServer([])
    try:
        vlm = OpenAIVLM(srv.url)
        assert "sk-xyz" not in repr(vlm) and "sk-xyz" not in vlm.name
    finally:
        srv.close()
    assert os.environ["OPENAI_API_KEY"] == "sk-xyz"


# ---- time limits: a server that accepts connections and never answers ------------------------------------

def test_a_server_that_never_answers_fails_after_one_round_of_timeouts(faults):
    """Issue 16 §2: once ``stall_limit`` clips in a row time out on every try, the server is stuck: a clear error
    after about ``timeout × tries``, and the queued clips are never sent (not 33 minutes of waiting)."""
    srv, vlm = faults(["hang"] * 100, timeout=0.3, retries=1, concurrency=4)
    assert vlm.stall_limit == 4
    start = time.perf_counter()
    with pytest.raises(VLMError, match=r"answered none of the last 4 clips within 0.3 s per try \(2 tries each\)"):
        vlm.score([_query(i) for i in range(40)])
    assert time.perf_counter() - start < 3.0  # 2 tries of 0.3 s, plus backoff; not 40 clips' worth
    assert len(srv.requests) <= 4 * 2 + 4  # one round (and at most a few already in flight), not 40 clips
    with pytest.raises(VLMError, match=r"raise the `timeout` \(or \$D2R_TIMEOUT\)"):  # the CLI: --timeout
        vlm.score([_query(i) for i in range(4)])


def test_one_slow_clip_is_unscored_not_a_stuck_server(faults):
    srv, vlm = faults(["hang", "hang", "ok:0.7", "ok:0.2"], timeout=0.3, retries=1, concurrency=1)
    first, second, third = vlm.score([_query(i) for i in range(3)])
    assert not first.scored and "no answer within 0.3 s" in first.error and "after 2 tries" in first.error
    assert second.p1 == pytest.approx(0.7) and third.p1 == pytest.approx(0.2)


def test_the_deadline_bounds_all_requests_together(faults):
    srv, vlm = faults(["sleep"] * 20, timeout=5.0, retries=0, concurrency=2, deadline=2.0)
    start = time.perf_counter()
    with pytest.raises(VLMError, match=r"deadline of 2 s .*`deadline` or \$D2R_DEADLINE"):
        vlm.score([_query(i) for i in range(20)])  # 10 rounds of 1.5 s would take 15 s
    assert time.perf_counter() - start < 4.0
    assert len(srv.requests) <= 6


def test_client_settings_come_from_arguments_then_environment(monkeypatch):
    from torchrl_d2r.vlm.openai_backend import client_setting

    srv = FaultServer([])
    try:
        monkeypatch.setenv("D2R_TIMEOUT", "7.5")
        monkeypatch.setenv("D2R_RETRIES", "0")
        monkeypatch.setenv("D2R_CONCURRENCY", "3")
        monkeypatch.setenv("D2R_DEADLINE", "90")
        vlm = OpenAIVLM(srv.url)
        assert (vlm.timeout, vlm.retries, vlm.concurrency, vlm.deadline) == (7.5, 0, 3, 90.0)
        vlm = OpenAIVLM(srv.url, timeout=2, retries=1, concurrency=5, deadline=0)
        assert (vlm.timeout, vlm.retries, vlm.concurrency, vlm.deadline) == (2.0, 1, 5, None)
        for var in ("D2R_TIMEOUT", "D2R_RETRIES", "D2R_CONCURRENCY", "D2R_DEADLINE"):
            monkeypatch.delenv(var)
        vlm = OpenAIVLM(srv.url)
        assert (vlm.timeout, vlm.retries, vlm.concurrency, vlm.deadline) == (20.0, 2, 8, None)
        assert vlm.timeout * (vlm.retries + 1) <= 60  # a clip that takes more than a minute is an error
    finally:
        srv.close()
    monkeypatch.setenv("D2R_RETRIES", "three")
    with pytest.raises(ValueError, match=r"\$D2R_RETRIES must be an integer, got 'three'"):
        client_setting("retries")
    monkeypatch.setenv("D2R_TIMEOUT", "0")
    with pytest.raises(ValueError, match=r"\$D2R_TIMEOUT must be > 0"):
        client_setting("timeout")
    with pytest.raises(ValueError, match="concurrency= must be >= 1, got 0"):
        client_setting("concurrency", 0)


def test_generation_has_its_own_longer_timeout(faults):
    """A meta-critic reply of up to 1000 tokens takes far longer than a one-token score: its tries wait
    ``generate_timeout``, not the clip timeout."""
    srv, vlm = faults(["sleep"], timeout=0.5, generate_timeout=5.0, retries=0)
    assert vlm.generate([_query()], SamplingParams(max_new_tokens=8))[0] == "1"  # 1.5 s > timeout: still answered
    srv, vlm = faults(["hang"], timeout=5.0, generate_timeout=0.3, retries=0)
    start = time.perf_counter()
    with pytest.raises(VLMError, match=r"generation failed: no answer within 0.3 s"):
        vlm.generate([_query()], SamplingParams(max_new_tokens=8))
    assert time.perf_counter() - start < 2.0


def test_a_server_that_stops_after_answering_is_named_as_stopped_or_crashed(faults):
    """A refused connection after answers (a crashed vLLM engine takes its port with it) says so, and where the
    log is; before any answer it stays a plain connection error."""
    srv, vlm = faults(["ok:0.9"])
    assert vlm.score([_query(0)])[0].scored
    srv.close()
    with pytest.raises(TransientError, match=r"answered 1 request\(s\) before and now refuses connections: the "
                                             r"server has stopped or crashed, see its log"):
        vlm._post({"messages": []}, lambda choice: choice)
    srv2, never_answered = faults(["ok:0.9"])
    srv2.close()
    with pytest.raises(TransientError) as err:
        never_answered._post({"messages": []}, lambda choice: choice)
    assert "Connect" in str(err.value) and "stopped or crashed" not in str(err.value)


def test_a_constrained_answer_needs_the_label_ids_and_says_so(faults):
    """``constrain_answer=True`` on a server without /tokenize (no label ids to allow): one clear error, no request
    sent with a guessed id; unconstrained, the same server scores on the top path and the CLI reports that path."""
    from torchrl_d2r.vlm.base import backend_counters

    srv, vlm = faults(["ok:0.7"], constrain_answer=True)
    with pytest.raises(VLMError, match="constrain_answer=True needs the label tokens' ids"):
        vlm.score([_query()])
    assert srv.requests == []
    srv, free = faults(["ok:0.7"])
    with pytest.warns(UserWarning, match="top 20 alternatives"):
        assert free.score([_query()])[0].p1 == pytest.approx(0.7)
    assert "allowed_token_ids" not in srv.requests[0] and backend_counters(free)["label_path"] == "top"
