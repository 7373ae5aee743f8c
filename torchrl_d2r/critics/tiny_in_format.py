"""The tiny random-weight Qwen3-VL, in the critic's format: every answer to the critic prompt is "0" or "1".

:func:`build_in_format_tiny_model` builds the tiny model (:func:`~torchrl_d2r.vlm.tiny.build_tiny_qwen3_vl`) and
calibrates its digit rows on the critic's own prompts (:func:`~torchrl_d2r.vlm.in_format.make_answers_in_format`): the
clips of a D_sub (or seeded synthetic ones) under a few instructions, the first of which P("1") is centred on.
Its decisions still mean nothing; every path that reads the critic's answer (the official rule included) sees
real decisions.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchrl_d2r.critics.success_detector import VLMSuccessDetector
from torchrl_d2r.vlm.in_format import make_answers_in_format
from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl
from torchrl_d2r.vlm.transformers_backend import TransformersVLM

__all__ = ["CALIBRATION_INSTRUCTIONS", "build_in_format_tiny_model"]

#: Instructions the in-format readout is calibrated on: varied wording, so that the direction it reads moves with
#: the instruction as well as with the clip.
CALIBRATION_INSTRUCTIONS = (
    "Is the task completed in the last frame?",
    "Say 1 only if the lid is on the box.",
    "Has the robot finished closing the box? Answer 0 or 1.",
    "The task is box close. Did it succeed in the last frame?",
    "Evaluate the behavior of this simulated robot.",
    "Answer 1 if the gripper has released the object in its goal position, else 0.",
)


def _synthetic_clips(n: int, seed: int, size: int = 96, frames: int = 5) -> list[np.ndarray]:
    """Seeded synthetic clips: a moving bright block over a tinted background, different in every clip."""
    rng = np.random.default_rng(seed)
    clips = []
    for _ in range(n):
        base = rng.integers(0, 255, 3)
        clip = np.empty((frames, size, size, 3), np.uint8)
        x, y = rng.integers(0, size // 2, 2)
        dx, dy = rng.integers(-6, 7, 2)
        for t in range(frames):
            clip[t] = base
            clip[t, max(0, y + dy * t): y + dy * t + size // 3, max(0, x + dx * t): x + dx * t + size // 3] = 255
        clips.append(clip)
    return clips


def build_in_format_tiny_model(out: str | Path, *, clips: Sequence[np.ndarray] | None = None,
                               instruction: str | None = None, seed: int = 0, head_dim: int = 16) -> dict:
    """Builds the tiny random-weight model into ``out``, its critic answers always a digit.

    Args:
        out: the model folder.

    Keyword Args:
        clips: calibration clips (``uint8 [T, H, W, 3]``, e.g. a D_sub's); seeded synthetic ones when None.
            Calibrating on the clips it will score centres its P("1") there.
        instruction: the instruction P("1") is centred on (the optimizer's initial one,
            :func:`~torchrl_d2r.critics.generic_instruction` of the task); the first of
            :data:`CALIBRATION_INSTRUCTIONS` when None.
        seed: its random weights (and the synthetic clips).
        head_dim: attention head size (64 for vLLM's CPU attention).

    Returns:
        The calibration's measurements (:func:`~torchrl_d2r.vlm.in_format.make_answers_in_format`) and ``path``.

    Examples:
        >>> info = build_in_format_tiny_model("/tmp/tiny-in-format")  # doctest: +SKIP
        >>> info["margin"] > 0  # doctest: +SKIP
        True
    """

    path = build_tiny_qwen3_vl(out, seed=seed, head_dim=head_dim)
    clips = list(clips) if clips is not None else _synthetic_clips(8, seed)
    words = CALIBRATION_INSTRUCTIONS if instruction is None else (instruction, *CALIBRATION_INSTRUCTIONS)
    # the critic's own prompt builder (its system prompt, frames and answer turn); the backend only formats here
    critic = VLMSuccessDetector(TransformersVLM(path, device="cpu"), instruction=words[0])
    queries = [[critic.clip_query(c, w) for c in clips] for w in words]
    return {**make_answers_in_format(path, queries), "path": path}
