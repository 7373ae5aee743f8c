"""Frame selection and resizing for the critic."""
from __future__ import annotations

import numpy as np

from torchrl_d2r.data.prefix_clips import clip_frame_indices

__all__ = ["as_clip", "subsample_indices", "subsample_frames", "resize_frames"]


def subsample_indices(num_frames: int, k: int = 5) -> tuple[int, ...]:
    """Uniformly spaced indices of ``k`` frames out of ``num_frames``, the last one always included.

    The same rule that cuts D_sub's clips (the official code's ``past_frames``), so the critic sees
    episodes exactly as it saw the demos its instruction was optimized on: for 101 frames and k = 5,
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


def as_clip(clip, who: str, *, min_frames: int = 1, what: str = "a clip") -> np.ndarray:
    """``clip`` as a ``uint8 [T, H, W, 3]`` array with T >= ``min_frames``, or a ValueError naming ``who``."""
    arr = np.asarray(clip)
    if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3 or arr.shape[0] < min_frames:
        raise ValueError(f"{who}: {what} must be uint8 [T, H, W, 3] with T >= {min_frames}, got {arr.dtype} "
                         f"{arr.shape}.")
    return arr


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """``uint8 [k, H, W, 3]`` frames resized to ``size`` x ``size`` (no-op when they already are)."""
    import cv2

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [k, H, W, 3], got shape {frames.shape}.")
    if frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 images, got {frames.dtype}.")
    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def subsample_frames(frames: np.ndarray, k: int = 5, size: int | None = 224) -> np.ndarray:
    """The critic's view of an episode: :func:`subsample_indices` frames, resized."""
    frames = np.asarray(frames)
    picked = frames[list(subsample_indices(len(frames), k))]
    return resize_frames(picked, size) if size else picked
