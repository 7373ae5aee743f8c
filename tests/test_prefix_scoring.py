"""Shared-prefix scoring (issue 7 §1): equal to the plain path on real D_sub clips, with fewer tokens and images."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.vlm import INSTRUCTION_SLOT, Query, TransformersVLM
from torchrl_d2r.vlm.prefix_scoring import SplitPrompt

INSTRUCTIONS = [
    "Evaluate whether the robot pushed the mug under the coffee machine.",
    "Is the mug exactly below the nozzle? Answer 1 only if it is fully under it.",
    "x",
    "  leading and trailing spaces  ",
    "Ünïcode – dashes “quotes” 数字 1",
    "0",
    "Instruction: nested",
]


@pytest.fixture(scope="module")
def backends(tiny_vlm_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = TransformersVLM(tiny_vlm_path, device="cpu", shared_prefix=False)
        fast = TransformersVLM(tiny_vlm_path, device="cpu", prefix_cache_size=1000, vision_cache_size=1000)
    return plain, fast


@pytest.fixture(scope="module")
def clips(demo_episodes):
    d_sub = PrefixClipDataset(demo_episodes[:1], camera="corner2", num_demos=1, num_test=0)
    chosen = d_sub.split("optimize")[::9]  # every 9th prefix clip of one real MetaWorld demo: 12 clips, shared frames
    return [d_sub.frames(c) for c in chosen]


def test_shared_prefix_equals_the_plain_path_over_many_clips_and_instructions(backends, clips):
    plain, fast = backends
    p_critic, f_critic = VLMSuccessDetector(plain), VLMSuccessDetector(fast)
    for clip in clips:
        a = p_critic.score_instructions(clip, INSTRUCTIONS, subsample=False)
        b = f_critic.score_instructions(clip, INSTRUCTIONS, subsample=False)
        np.testing.assert_allclose(b.p_success.numpy(), a.p_success.numpy(), atol=1e-4, rtol=0)
        assert b.decision.tolist() == a.decision.tolist()
        assert [r.answer for r in b.results] == [r.answer for r in a.results]
    # many clips under one instruction, the path the optimizer takes, from the cached prefixes
    hits = fast.stats.prefix_hits
    for instruction in INSTRUCTIONS[:3]:
        a = p_critic(clips, instruction, subsample=False)
        b = f_critic(clips, instruction, subsample=False)
        np.testing.assert_allclose(b.p_success.numpy(), a.p_success.numpy(), atol=1e-4, rtol=0)
        assert b.decision.tolist() == a.decision.tolist()
    assert fast.stats.prefix_hits - hits == 3 * len(clips)


def test_shared_prefix_runs_fewer_tokens_and_encodes_each_frame_once(tiny_vlm_path, clips):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = TransformersVLM(tiny_vlm_path, device="cpu", shared_prefix=False)
        fast = TransformersVLM(tiny_vlm_path, device="cpu", prefix_cache_size=1000, vision_cache_size=1000)
    tokens = {}
    for backend in (plain, fast):
        critic = VLMSuccessDetector(backend)
        for instruction in INSTRUCTIONS[:4]:
            before = backend.stats.prefill_tokens
            critic(clips, instruction, subsample=False)
            tokens.setdefault(id(backend), []).append(backend.stats.prefill_tokens - before)
    images = [f.tobytes() for clip in clips for f in VLMSuccessDetector(fast).clip_query(clip, subsample=False).images]
    assert plain.stats.vision_images == 4 * len(images)
    assert fast.stats.vision_images == len(set(images)) < len(images)
    # the first instruction pays for the prefixes; every later one runs only its suffix (>= 5x fewer tokens)
    plain_tokens, fast_tokens = tokens[id(plain)], tokens[id(fast)]
    assert fast_tokens[0] == pytest.approx(plain_tokens[0], rel=0.02)
    assert all(5 * f < p for f, p in zip(fast_tokens[1:], plain_tokens[1:]))


def test_a_cut_that_changes_the_tokens_falls_back_to_the_plain_path(backends):
    plain, fast = backends
    frames = tuple(np.full((64, 64, 3), v, np.uint8) for v in (10, 200))
    # "Evalu{instruction}" glues the instruction to the word before it: " Evaluate" is one token across the cut
    q = Query("sys", (*frames, f"Task: Evalu{INSTRUCTION_SLOT} whether"))
    split = fast._split(q)
    assert split is not None and not fast._prefix.boundary_ok(split, "ate")
    before = fast.stats.prefix_hits, fast.stats.vision_images
    got = fast.score_instructions(q, ["ate"])[0].p1
    assert got == pytest.approx(plain.score([q.with_instruction("ate")])[0].p1, abs=1e-6)
    assert fast.stats.vision_images == before[1] + 2  # the plain path ran the images


def test_split_prompt_moves_the_space_before_the_slot_into_the_suffix():
    s = SplitPrompt.of(f"<sys> frames Instruction: {INSTRUCTION_SLOT}\nOutput 0 or 1.")
    assert s.prefix == "<sys> frames Instruction:"
    assert s.suffix("close it") == " close it\nOutput 0 or 1."
    assert SplitPrompt.of("no slot") is None
    assert SplitPrompt.of(f"{INSTRUCTION_SLOT} twice {INSTRUCTION_SLOT}") is None


def test_one_instruction_on_clips_never_seen_again_takes_one_batched_forward(tiny_vlm_path, clips):
    """The reward transform's case (no prefix store, one instruction per clip): the prefix path would only add
    forwards, so the plain batched path runs; several instructions per clip still share the prefix."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vlm = TransformersVLM(tiny_vlm_path, device="cpu")  # prefix_cache_size=0
    critic = VLMSuccessDetector(vlm)
    critic(clips[:4], "close the box", subsample=False)
    n_images = sum(len(critic.clip_query(c, subsample=False).images) for c in clips[:4])
    assert vlm.stats.vision_images == n_images
    before = vlm.stats.prefill_tokens
    critic.score_instructions(clips[0], INSTRUCTIONS[:3], subsample=False)
    one_plain = vlm.stats.prefill_tokens - before
    before = vlm.stats.prefill_tokens
    vlm.score([critic.clip_query(clips[0], i, subsample=False) for i in INSTRUCTIONS[:3]])
    assert one_plain < 0.6 * (vlm.stats.prefill_tokens - before)
