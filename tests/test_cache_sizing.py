"""The critic's prefix and vision caches sized from D_sub by default, bounded by a memory budget, and a prompt
scored without a cached prefix still taking its frames from the vision cache (issue 20 §3). Real MetaWorld clips
and the tiny random-weight Qwen3-VL (its scores mean nothing; the counts and the equality with the plain path do)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim.evaluate import evaluate_instruction, fit_critic_caches
from torchrl_d2r.vlm import TransformersVLM
from torchrl_d2r.vlm.prefix_scoring import kv_bytes_per_token, vision_bytes_per_token

INSTRUCTION = "Evaluate whether the robot pushed the mug under the coffee machine."


def _vlm(path, **kwargs) -> TransformersVLM:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return TransformersVLM(path, device="cpu", **kwargs)


@pytest.fixture(scope="module")
def d_sub(demo_episodes):
    # one real coffee-push demo, every 4th prefix clip: the early clips repeat frames (t < 3) and later clips share
    # four of their five frames with their neighbours
    full = PrefixClipDataset(demo_episodes[:1], camera="corner2", num_demos=1, num_test=0)
    small = PrefixClipDataset(demo_episodes[:1], camera="corner2", num_demos=1, num_test=0)
    small._clips = full.split("optimize")[::4]  # a smaller D_sub of the same clips (keeps the test short)
    return small


def _distinct(critic, d_sub):
    queries = [critic.clip_query(d_sub.frames(c), subsample=False) for c in d_sub]
    frames = {f.tobytes() for q in queries for f in q.images}
    prefixes = {b"".join(f.tobytes() for f in q.images) for q in queries}
    return queries, len(prefixes), len(frames)


def test_default_caches_are_sized_from_d_sub_and_the_estimate_is_the_stored_bytes(tiny_vlm_path, d_sub):
    vlm = _vlm(tiny_vlm_path)  # the defaults: "auto" stores, empty until sized
    assert vlm._prefix.prefixes.capacity == 0 and vlm._prefix.vision.capacity == 0
    critic = VLMSuccessDetector(vlm)
    queries, n_prefixes, n_frames = _distinct(critic, d_sub)
    assert n_frames < sum(len(q.images) for q in queries)  # the clips do share frames
    sizes = fit_critic_caches(critic, d_sub)
    assert (sizes.prefixes, sizes.frames) == (n_prefixes, n_frames) and sizes.complete
    assert (vlm._prefix.prefixes.capacity, vlm._prefix.vision.capacity) == (n_prefixes, n_frames)
    assert fit_critic_caches(critic, d_sub) is None  # once per D_sub
    # scoring D_sub fills both stores: each distinct frame encoded once, each prefix kept
    evaluate_instruction(critic, d_sub, INSTRUCTION)
    assert vlm.stats.vision_images == n_frames and len(vlm._prefix.prefixes) == n_prefixes
    # the estimate from the config is what a stored 5-frame prefix and a stored frame really take
    dtype = next(vlm.model.parameters()).dtype
    longest = max(vlm._prefix.prefixes.values(), key=lambda p: p.length)
    stored = sum(t.nelement() * t.element_size() for t in (*longest.keys, *longest.values))
    assert sizes.prefix_bytes == stored == longest.length * kv_bytes_per_token(vlm.model.config, dtype)
    pooled, deep = next(iter(vlm._prefix.vision.values()))
    stored = sum(t.nelement() * t.element_size() for t in (pooled, *deep))
    assert sizes.frame_bytes == stored == pooled.shape[0] * vision_bytes_per_token(vlm.model.config, dtype)
    # a second instruction runs only suffixes: no image encoded again, no prefix recomputed
    before = vlm.stats.vision_images, vlm.stats.prefix_hits
    evaluate_instruction(critic, d_sub, "Is the mug under the machine?")
    assert vlm.stats.vision_images == before[0] and vlm.stats.prefix_hits - before[1] == len(d_sub)


def test_the_memory_budget_bounds_the_sizes_frames_first(tiny_vlm_path, d_sub):
    probe = _vlm(tiny_vlm_path)
    critic = VLMSuccessDetector(probe)
    queries, n_prefixes, n_frames = _distinct(critic, d_sub)
    full = probe.fit_caches(queries)
    gib = 2.0**30
    # room for every frame and three prefixes (and a little): the rest of the prefixes fall back
    budget = n_frames * full.frame_bytes + 3 * full.prefix_bytes + full.prefix_bytes // 2
    vlm = _vlm(tiny_vlm_path, cache_memory_gib=budget / gib)
    sizes = vlm.fit_caches(queries)
    assert (sizes.frames, sizes.prefixes) == (n_frames, 3) and not sizes.complete
    assert sizes.bytes <= budget == sizes.budget_bytes
    # less than the frames need: part of the frames, no prefix
    vlm = _vlm(tiny_vlm_path, cache_memory_gib=(n_frames // 2) * full.frame_bytes / gib)
    sizes = vlm.fit_caches(queries)
    assert (sizes.frames, sizes.prefixes) == (n_frames // 2, 0)
    # an explicit size is kept and its estimate counts against the budget first: two prefixes leave room for
    # fewer frames than D_sub has
    budget = n_frames * full.frame_bytes + full.prefix_bytes
    vlm = _vlm(tiny_vlm_path, prefix_cache_size=2, cache_memory_gib=budget / gib)
    sizes = vlm.fit_caches(queries)
    assert sizes.prefixes == 2 and sizes.frames == (budget - 2 * full.prefix_bytes) // full.frame_bytes < n_frames
    with pytest.raises(ValueError, match="cache_memory_gib must be >= 0"):
        _vlm(tiny_vlm_path, cache_memory_gib=-1)


@pytest.mark.slow
def test_a_prompt_without_a_cached_prefix_still_reuses_the_cached_frames(tiny_vlm_path, d_sub):
    """The store holds 2 prefixes: the other clips are scored in full (one instruction, no prefix kept), and those
    full prompts take their frames' features from the vision store: one vision pass per distinct frame over
    several instructions, with the plain path's P("1")."""
    plain = _vlm(tiny_vlm_path, shared_prefix=False)
    vlm = _vlm(tiny_vlm_path, prefix_cache_size=2)
    p_critic, critic = VLMSuccessDetector(plain), VLMSuccessDetector(vlm)
    queries, _, n_frames = _distinct(critic, d_sub)
    vlm.fit_caches(queries)
    assert vlm._prefix.vision.capacity == n_frames and vlm._prefix.prefixes.capacity == 2
    clips = [d_sub.frames(c) for c in d_sub]
    for instruction in (INSTRUCTION, "Is the mug under the machine?", "x"):
        a = p_critic(clips, instruction, subsample=False)
        b = critic(clips, instruction, subsample=False)
        np.testing.assert_allclose(b.p_success.numpy(), a.p_success.numpy(), atol=1e-4, rtol=0)
        assert b.decision.tolist() == a.decision.tolist()
        assert [r.answer for r in b.results] == [r.answer for r in a.results]
    assert len(vlm._prefix.prefixes) == 2  # the other clips did fall back to full prompts
    assert vlm.stats.vision_images == n_frames  # ... and encoded no frame twice
    assert plain.stats.vision_images == 3 * sum(len(q.images) for q in queries)
    # without a vision store the full prompts encode every image, as before
    bare = _vlm(tiny_vlm_path, prefix_cache_size=0, vision_cache_size=0)
    VLMSuccessDetector(bare)(clips, INSTRUCTION, subsample=False)
    assert bare.stats.vision_images == sum(len(q.images) for q in queries)
