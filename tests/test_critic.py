"""The VLM-SD critic: the paper's prompts, frame subsampling, and batched clip scoring."""
from __future__ import annotations

import numpy as np
import pytest

from torchrl_d2r.critics import (
    VLMSuccessDetector,
    critic_system_prompt,
    critic_user_prompt,
    generic_instruction,
    subsample_frames,
    subsample_indices,
)
from torchrl_d2r.testing import LastFrameBrightnessBackend

# The official code's strings (utils/prompts.py), typed out here independently.
OFFICIAL_SYSTEM = (
    'You are an expert roboticist tasked to decide whether a simulated robot has completed a given task using a '
    'short video and a task instruction.\n\nOutput format:\nReturn a single character with no extra text:\n"1" if '
    'the task is completed in this frame;\n"0" otherwise.\nDo not explain your answer.'
)
OFFICIAL_USER = (
    "Here is a sequence of frames showing a robot policy attempting to solve a task. I need your help determining "
    "whether the policy is successful.\n\nInstruction: close it\nOutput EXACTLY a single character, either 0 or 1, "
    "to denote task completion. Use 1 if the task is completed; 0 otherwise. Use no other symbols or formatting."
)


def test_prompts_are_the_official_wording():
    assert critic_system_prompt() == OFFICIAL_SYSTEM
    assert critic_system_prompt(real_robot=True) == OFFICIAL_SYSTEM.replace("a simulated robot", "a robot")
    assert critic_user_prompt("close it") == OFFICIAL_USER
    assert generic_instruction("push a mug under a coffee machine") == (
        "Evaluate the behavior of this simulated robot. The robot was instructed with the task: push a mug under "
        "a coffee machine.")
    assert generic_instruction("x", real_robot=True).startswith("Evaluate the behavior of this robot.")


def test_subsampling_keeps_the_last_frame_and_matches_d_sub():
    assert subsample_indices(101) == (0, 25, 50, 75, 100)
    assert subsample_indices(1) == (0, 0)
    assert subsample_indices(3) == (0, 0, 1, 2)
    for n in range(1, 250):
        idx = subsample_indices(n)
        assert idx[-1] == n - 1 and len(idx) == min(n, 4) + 1
    assert subsample_indices(20, k=9)[-1] == 19 and len(subsample_indices(20, k=9)) == 9


def test_frames_are_subsampled_and_resized():
    clip = np.stack([np.full((64, 80, 3), i, np.uint8) for i in range(11)])
    out = subsample_frames(clip, 5, 224)
    assert out.shape == (5, 224, 224, 3)
    assert [int(f[0, 0, 0]) for f in out] == [0, 2, 5, 8, 10]
    with pytest.raises(ValueError, match="uint8"):
        subsample_frames(clip.astype(np.float32))


def test_query_puts_images_before_the_instruction():
    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), instruction="close it")
    q = critic.clip_query(np.zeros((30, 64, 64, 3), np.uint8), "close it")
    assert q.system == OFFICIAL_SYSTEM
    assert [isinstance(c, str) for c in q.content] == [False] * 5 + [True]
    assert q.content[-1] == OFFICIAL_USER
    assert all(img.shape == (224, 224, 3) for img in q.images)


def test_batch_of_clips_of_different_lengths_in_one_call():
    backend = LastFrameBrightnessBackend()
    critic = VLMSuccessDetector(backend, instruction="close it")
    clips = [np.full((n, 32, 32, 3), v, np.uint8) for n, v in [(1, 250), (7, 10), (40, 200)]]
    clips[1][-1] = 255  # only the last frame decides for this double
    out = critic(clips)
    assert backend.stats.calls == 1 and len(backend.queries) == 3
    assert out.decision.tolist() == [True, True, True]
    assert out.p_success.tolist() == pytest.approx([250 / 255, 1.0, 200 / 255])
    p, d = critic([np.zeros((3, 8, 8, 3), np.uint8)], "other instruction")  # unpacks to exactly these two
    assert len(list(out)) == 2 and list(out)[0] is out.p_success and list(out)[1] is out.decision
    assert d.tolist() == [False] and backend.queries[-1].content[-1].endswith(
        critic_user_prompt("other instruction")[-40:])
    assert "Instruction: other instruction" in backend.queries[-1].content[-1]


def test_threshold_and_missing_instruction():
    critic = VLMSuccessDetector(LastFrameBrightnessBackend(), threshold=0.9)
    clip = np.full((2, 8, 8, 3), 204, np.uint8)  # p = 0.8
    assert critic([clip], "x").decision.tolist() == [False]
    with pytest.raises(ValueError, match="no instruction"):
        critic([clip])


def test_critic_on_the_tiny_model(tiny_vlm):
    critic = VLMSuccessDetector(tiny_vlm, instruction=generic_instruction("close the box"))
    rng = np.random.default_rng(0)
    clips = [rng.integers(0, 256, (n, 224, 224, 3), dtype=np.uint8) for n in (101, 3)]
    out = critic(clips)
    assert out.p_success.shape == (2,) and out.scored.all()
    many = critic.score_instructions(clips[0], ["a", "b"])
    assert many.p_success.shape == (2,)
