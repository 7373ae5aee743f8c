"""The on-disk (model, clip, instruction) -> score cache (issue 7 §3)."""
from __future__ import annotations

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.testing import LastFrameBrightnessBackend, UnscoredBackend
from torchrl_d2r.vlm import INSTRUCTION_SLOT, CachedVLM, Query, score_key


def _clips(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8) for _ in range(n)]


def test_nothing_is_scored_twice_and_the_cache_survives_a_restart(tmp_path):
    inner = LastFrameBrightnessBackend()
    critic = VLMSuccessDetector(CachedVLM(inner, tmp_path / "cache.sqlite"), image_size=16)
    clips = _clips(6)
    first = critic(clips, "close the box")
    assert len(inner.queries) == 6
    again = critic(clips[:4], "close the box")
    assert len(inner.queries) == 6 and critic.backend.stats.cache_hits == 4
    assert again.p_success.tolist() == first.p_success[:4].tolist()
    critic(clips[:2], "another instruction")  # a new instruction is a new score
    assert len(inner.queries) == 8
    critic.backend.close()

    # a new process (here: a new wrapper on the same file) reads the stored scores
    inner2 = LastFrameBrightnessBackend()
    reopened = VLMSuccessDetector(CachedVLM(inner2, tmp_path / "cache.sqlite"), image_size=16)
    out = reopened(clips, "close the box")
    assert inner2.queries == [] and out.p_success.tolist() == first.p_success.tolist()
    assert [r.answer for r in out.results] == [r.answer for r in first.results]
    assert len(reopened.backend) == 8


def test_keys_name_the_model_the_frames_and_the_instruction():
    clip = _clips(1)[0]
    q = Query("sys", (*clip, f"Instruction: {INSTRUCTION_SLOT}"))
    base = score_key("m", q, "a")
    assert score_key("m", q, "a") == base
    assert score_key("other-model", q, "a") != base
    assert score_key("m", q, "b") != base
    changed = clip.copy()
    changed[-1, 0, 0, 0] ^= 1  # one pixel of the last frame
    assert score_key("m", Query("sys", (*changed, f"Instruction: {INSTRUCTION_SLOT}")), "a") != base


def test_repeated_clips_in_one_call_are_scored_once(tmp_path):
    inner = LastFrameBrightnessBackend()
    critic = VLMSuccessDetector(CachedVLM(inner, tmp_path / "c.sqlite"), image_size=16)
    clip = _clips(1)[0]
    out = critic([clip, clip, clip], "x")
    assert len(inner.queries) == 1 and len(set(out.p_success.tolist())) == 1


def test_unscored_answers_are_not_stored(tmp_path):
    cached = CachedVLM(UnscoredBackend(), tmp_path / "c.sqlite")
    critic = VLMSuccessDetector(cached, image_size=16, instruction="x")
    out = critic(_clips(2))
    assert not bool(out.scored.any()) and len(cached) == 0
    assert out.results[0].error == "scripted server failure"


def test_generation_passes_through(tmp_path):
    cached = CachedVLM(LastFrameBrightnessBackend(), tmp_path / "c.sqlite")
    assert cached.generate([Query("s", ("hi",))]) == [""]
    with pytest.raises(ValueError, match="must be text holding"):
        cached.score_instructions(Query("s", ("no slot",)), ["a"])
