"""Frame selection and resizing for the reward models (the frame-index rule: :mod:`torchrl_d2r.frame_indices`)."""
from __future__ import annotations

import numpy as np

from torchrl_d2r.frame_indices import subsample_indices  # the rule's one home; re-exported here

__all__ = ["as_clip", "subsample_indices", "subsample_frames", "resize_frames"]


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
