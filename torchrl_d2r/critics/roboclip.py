"""RoboCLIP (Sontakke et al. 2023): the episode's S3D video embedding against a demo video's (or a text's),
with the paper's per-task percentile normalization."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchrl_d2r.critics.base import CriticOutput, RewardModel
from torchrl_d2r.critics.frames import as_clip, resize_frames
from torchrl_d2r.critics.s3d import S3D, load_s3d
from torchrl_d2r.critics.registry import RewardModelConfig, register_reward_model
from torchrl_d2r.vlm.base import ScoreResult

__all__ = ["RoboCLIPConfig", "RoboCLIPRewardModel"]


class RoboCLIPRewardModel(RewardModel):
    """RoboCLIP's episode-end reward: ``target · embed(episode)``, the target being a demonstration video's
    S3D embedding (the paper's choice) or a text's, normalized per task as in the paper's supplementary: the
    5th and 95th percentiles of the similarities between the target and every ``num_frames``-frame subclip of
    the demos (:meth:`calibrate`) map to 0 and 1, clipped.

    Videos are ``num_frames`` frames (32) spread uniformly over the episode (first and last kept; short
    episodes repeat frames), resized to ``size`` (250, the S3D HowTo100M preprocessing), in [0, 1].

    Args:
        s3d: the network (:func:`~torchrl_d2r.critics.s3d.load_s3d`, or :meth:`from_files`).

    Keyword Args:
        target_video: the demo video the episode is compared with, ``uint8 [T, H, W, 3]``.
        target_text: or a text (RoboCLIP's language-conditioned variant).
        num_frames, size: the video preprocessing.
        threshold: decision threshold on the normalized reward.
        device: where S3D runs.

    Examples:
        >>> model = RoboCLIPRewardModel.from_files("s3d_howto100m.pth", "s3d_dict.npy",
        ...                                        target_video=demo)  # doctest: +SKIP
        >>> model.calibrate([demo_a, demo_b, demo_c])  # doctest: +SKIP
    """

    def __init__(self, s3d: S3D, *, target_video: np.ndarray | None = None, target_text: str | None = None,
                 num_frames: int = 32, size: int = 250, threshold: float = 0.5,
                 device: str | torch.device = "cpu") -> None:
        if (target_video is None) == (target_text is None):
            raise ValueError("RoboCLIPRewardModel: give exactly one of target_video or target_text.")
        if num_frames % 2 or size % 2:
            raise ValueError(f"RoboCLIPRewardModel: S3D's space-to-depth stem needs an even frame count and size, "
                             f"got {num_frames} frames of {size} px.")
        self.s3d = s3d.to(device).eval()
        self.device = torch.device(device)
        self.video_frames = num_frames
        # its frames (np.linspace, always exactly video_frames) are not subsample_indices': an env renders all
        self.num_frames = None
        self.size = size
        self.threshold = threshold
        self.binary = False
        self.backend = None
        self.instruction = target_text or "demo video"
        self.name = "RoboCLIP (S3D HowTo100M, " + ("demo video" if target_text is None else "text") + " target)"
        with torch.no_grad():
            self.target = (self.embed([target_video])[0] if target_video is not None
                           else self.s3d.embed_text([target_text])[0].to(self.device))
        self.low: float | None = None
        self.high: float | None = None

    @classmethod
    def from_files(cls, weights: str | Path, words: str | Path, **kwargs) -> RoboCLIPRewardModel:
        """From the original ``s3d_howto100m.pth`` and ``s3d_dict.npy`` (local paths)."""
        return cls(load_s3d(weights, words, device=kwargs.get("device", "cpu")), **kwargs)

    def video_tensor(self, clips: Sequence[np.ndarray], *, subsample: bool = True) -> torch.Tensor:
        out = []
        for clip in clips:
            clip = as_clip(clip, "RoboCLIPRewardModel")
            if subsample:  # exactly video_frames frames, uniformly spread, first and last kept
                clip = clip[np.linspace(0, len(clip) - 1, self.video_frames).round().astype(int)]
            out.append(torch.from_numpy(resize_frames(clip, self.size)))
        video = torch.stack(out).to(self.device).float() / 255.0  # [B, T, H, W, 3]
        return video.permute(0, 4, 1, 2, 3)  # [B, 3, T, H, W]

    @torch.no_grad()
    def embed(self, clips: Sequence[np.ndarray], *, subsample: bool = True) -> torch.Tensor:
        return self.s3d.embed(self.video_tensor(clips, subsample=subsample))

    @torch.no_grad()
    def similarity(self, clips: Sequence[np.ndarray], *, subsample: bool = True) -> torch.Tensor:
        """The raw RoboCLIP reward: target · episode embedding."""
        return (self.embed(clips, subsample=subsample) @ self.target).cpu()

    def calibrate(self, demos: Sequence[np.ndarray], *, batch: int = 8, percentiles=(5.0, 95.0),
                  progress: bool = True) -> tuple[float, float]:
        """The paper's normalization: similarities of the target with every ``num_frames``-frame window of the
        demos; their ``percentiles`` become the 0 and 1 of the reward. Returns (low, high)."""
        n = self.video_frames
        windows = [np.asarray(d)[s:s + n] for d in demos for s in range(max(1, len(d) - n + 1))]
        # a demo shorter than num_frames gives one window, brought to num_frames frames like an episode
        from tqdm.auto import tqdm

        starts = tqdm(range(0, len(windows), batch), desc="RoboCLIP calibration", disable=not progress, leave=False)
        sims = torch.cat([self.similarity(windows[i:i + batch]) for i in starts])
        low, high = np.percentile(sims.numpy(), percentiles)
        if not high > low:
            raise ValueError(f"RoboCLIPRewardModel.calibrate: the demos' similarities do not spread ({low}, {high}).")
        self.low, self.high = float(low), float(high)
        return self.low, self.high

    def __call__(self, clips: Sequence[np.ndarray], instruction: str | None = None, *,
                 subsample: bool = True) -> CriticOutput:
        if self.low is None:
            raise ValueError("RoboCLIPRewardModel: call calibrate(demos) first (the paper's per-task normalization).")
        raw = self.similarity(clips, subsample=subsample)
        reward = ((raw - self.low) / (self.high - self.low)).clamp(0.0, 1.0)
        results = [ScoreResult(p1=float(r), answer=f"similarity {float(s):.6g}", format_ok=True)
                   for r, s in zip(reward, raw)]
        out = self._output(results, reward.float())
        return out


@register_reward_model("roboclip", description="RoboCLIP: S3D (HowTo100M) similarity of the episode to a demo "
                       "video, percentile-normalized")
@dataclass(kw_only=True)
class RoboCLIPConfig(RewardModelConfig):
    """:class:`RoboCLIPRewardModel`'s options; it reads a target demo and the demos its normalization is
    calibrated on (no VLM backend: its own S3D network).

    Keyword Args:
        threshold: the decision threshold on the normalized reward (default 0.5).
        s3d_weights: ``s3d_howto100m.pth`` (a local path).
        s3d_dict: ``s3d_dict.npy`` (a local path).
    """

    text: ClassVar[str] = "task"
    demos: ClassVar[str] = "all"
    needs_backend: ClassVar[bool] = False

    s3d_weights: str | None = None
    s3d_dict: str | None = None

    def build(self, *, backend, instruction, demo=None, demos=None) -> RoboCLIPRewardModel:
        if not (self.s3d_weights and self.s3d_dict) or demo is None:
            raise ValueError("the roboclip reward model needs its S3D files (s3d_files=(s3d_howto100m.pth, "
                             "s3d_dict.npy); reward.s3d_weights / reward.s3d_dict in a recipe) and a demo (its "
                             "target video); see docs/baselines/roboclip.md.")
        model = RoboCLIPRewardModel.from_files(self.s3d_weights, self.s3d_dict, target_video=demo, **self._kw())
        model.calibrate(list(demos) if demos else [demo])
        return model
