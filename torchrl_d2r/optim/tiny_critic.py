"""The critic for smoke runs of ``d2r optimize``: the tiny random-weight Qwen3-VL answering in the critic's format,
its P("1") centred on the D_sub the optimizer builds from a demo dataset (``d2r tiny-vlm --in-format --calibrate-on
DEMOS``; the README's main job uses it where no real weights exist). Its decisions are meaningless; it exercises
every path of a real model.
"""
from __future__ import annotations

from pathlib import Path

from torchrl_d2r.critics import generic_instruction
from torchrl_d2r.critics.tiny_in_format import build_in_format_tiny_model
from torchrl_d2r.data.d_sub import load_d_sub

#: about this many clips, spread over every optimization demo, calibrate the model
CALIBRATION_CLIPS = 30


def build_tiny_model_calibrated_on(demos: str | Path, out: str | Path, *, seed: int = 0, head_dim: int = 16) -> dict:
    """The in-format tiny model (:func:`~torchrl_d2r.critics.tiny_in_format.build_in_format_tiny_model`) calibrated
    on the D_sub that ``d2r optimize`` builds from ``demos`` with its defaults: about :data:`CALIBRATION_CLIPS`
    of its optimization clips, spread over every demo, under the task's generic instruction.

    Args:
        demos: a LeRobot demo dataset (:func:`~torchrl_d2r.data.load_d_sub`).
        out: the model folder.

    Keyword Args:
        seed, head_dim: as :func:`~torchrl_d2r.critics.tiny_in_format.build_in_format_tiny_model`.

    Returns:
        the calibration's measurements and ``path``.

    Examples:
        >>> info = build_tiny_model_calibrated_on("outputs/demos/box-close", "/tmp/tiny")  # doctest: +SKIP
        >>> info["path"]  # doctest: +SKIP
    """
    chosen = load_d_sub(demos)
    cut = chosen.d_sub.split("optimize")
    clips = [chosen.d_sub.frames(c) for c in cut[:: max(1, len(cut) // CALIBRATION_CLIPS)]]
    return build_in_format_tiny_model(out, clips=clips, instruction=generic_instruction(chosen.task), seed=seed,
                                      head_dim=head_dim)
