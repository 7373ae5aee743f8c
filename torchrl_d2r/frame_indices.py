"""The frame-index rule shared by D_sub's clips, the reward models and the envs' on-demand rendering.

One rule decides which frames of an episode a reward model reads: D_sub's clips are cut by it (the official
code's ``past_frames``), the reward models subsample episodes by it, and an env renders its reward-model camera
only at the steps it picks. It lives here, importing nothing of the package, so that ``data``, ``critics`` and
``envs`` can all use it without importing one another.
"""
from __future__ import annotations

__all__ = ["clip_frame_indices", "subsample_indices"]


def clip_frame_indices(t: int, past_len: int = 4) -> tuple[int, ...]:
    """The demo frame indices of the clip that ends at frame ``t`` (official ``past_frames``).

    Args:
        t: the clip's last frame.
        past_len: how many earlier frames are sampled (the official default is 4, so a clip has 5).

    Examples:
        >>> clip_frame_indices(0), clip_frame_indices(2), clip_frame_indices(10)
        ((0, 0), (0, 0, 1, 2), (0, 2, 5, 8, 10))
    """
    if t < 0:
        raise ValueError(f"clip_frame_indices: t must be >= 0, got {t}.")
    n = min(t + 1, past_len)
    past = [0] if n == 1 else [round(k * (t / past_len)) for k in range(n)]
    return (*past, t)


def subsample_indices(num_frames: int, k: int = 5) -> tuple[int, ...]:
    """Uniformly spaced indices of ``k`` frames out of ``num_frames``, the last one always included.

    The same rule that cuts D_sub's clips (:func:`clip_frame_indices`), so the reward model sees episodes
    exactly as it saw the demos its instruction was optimized on: for 101 frames and k = 5,
    ``(0, 25, 50, 75, 100)``; shorter episodes repeat frames (1 frame gives ``(0, 0)``).

    Args:
        num_frames: frames in the episode so far.
        k: frames to keep (for ``num_frames >= k``).

    Examples:
        >>> subsample_indices(101)
        (0, 25, 50, 75, 100)
    """
    if num_frames < 1:
        raise ValueError("subsample_indices: an episode needs at least one frame.")
    if k < 2:
        return (num_frames - 1,)
    return clip_frame_indices(num_frames - 1, past_len=k - 1)
