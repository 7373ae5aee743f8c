"""S3D-G with the HowTo100M text tower (MIL-NCE, Miech et al. 2020), the video–text model RoboCLIP uses.

Written for this project so that the original checkpoint files load into it unchanged: ``s3d_howto100m.pth``
(a state dict) and ``s3d_dict.npy`` (the word list of the text tower). Module names follow that checkpoint's
parameter names (``conv1.conv1.weight``, ``mixed_4b.conv_b1_b.bn2.running_mean``, ``text_module.fc2.bias``,
...). The network: a space-to-depth stem, separable 3-D convolutions with batch norm, Inception blocks with
self-gating, TF-style "SAME" max pooling, global average pooling and a 512-d projection; the text tower embeds
up to 16 known words (300-d), applies a 2048-d ReLU layer, max-pools over words and projects to 512-d. Videos
are ``float [B, 3, T, H, W]`` in [0, 1] (T = 32, H = W ≈ 224–250).
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["S3D", "SentenceEmbedding", "load_s3d"]


def _triple(x) -> tuple[int, int, int]:
    return tuple(x) if isinstance(x, (list, tuple)) else (x, x, x)


class STConv3D(nn.Module):
    """Conv3d (no bias) → BatchNorm → ReLU; ``separable`` splits a k×k×k kernel into 1×k×k then k×1×1."""

    def __init__(self, cin: int, cout: int, kernel, stride=1, padding=0, separable: bool = False) -> None:
        super().__init__()
        k, s, p = _triple(kernel), _triple(stride), _triple(padding)
        self.separable = separable
        if separable:
            self.conv1 = nn.Conv3d(cin, cout, (1, k[1], k[2]), (1, s[1], s[2]), (0, p[1], p[2]), bias=False)
            self.bn1 = nn.BatchNorm3d(cout)
            self.conv2 = nn.Conv3d(cout, cout, (k[0], 1, 1), (s[0], 1, 1), (p[0], 0, 0), bias=False)
            self.bn2 = nn.BatchNorm3d(cout)
        else:
            self.conv1 = nn.Conv3d(cin, cout, k, s, p, bias=False)
            self.bn1 = nn.BatchNorm3d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(x))) if self.separable else x


class SelfGating(nn.Module):
    """Channel gates from the spatio-temporal mean: x · σ(W mean(x))."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fc = nn.Linear(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.fc(x.mean(dim=(2, 3, 4))))
        return x * gate[:, :, None, None, None]


class SamePool3d(nn.Module):
    """Max pooling with TensorFlow's "SAME" padding (zeros, split low/high as TF does), ceil mode."""

    def __init__(self, kernel, stride) -> None:
        super().__init__()
        self.kernel, self.stride = _triple(kernel), _triple(stride)
        pads = []
        for k, s in zip(self.kernel[::-1], self.stride[::-1]):  # F.pad order: W, H, T
            total = max(k - s, 0)
            pads += [total // 2, total - total // 2]
        self.pads = tuple(pads)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.max_pool3d(F.pad(x, self.pads), self.kernel, self.stride, ceil_mode=True)


class InceptionBlock(nn.Module):
    """Four branches — 1×1×1; 1×1×1 → separable 3×3×3; 1×1×1 → separable 3×3×3; 3×3×3 max pool → 1×1×1 —
    each self-gated, concatenated on channels."""

    def __init__(self, cin: int, b0: int, b1a: int, b1b: int, b2a: int, b2b: int, b3: int) -> None:
        super().__init__()
        self.conv_b0 = STConv3D(cin, b0, 1)
        self.conv_b1_a = STConv3D(cin, b1a, 1)
        self.conv_b1_b = STConv3D(b1a, b1b, 3, padding=1, separable=True)
        self.conv_b2_a = STConv3D(cin, b2a, 1)
        self.conv_b2_b = STConv3D(b2a, b2b, 3, padding=1, separable=True)
        self.maxpool_b3 = nn.MaxPool3d(3, stride=1, padding=1)
        self.conv_b3_b = STConv3D(cin, b3, 1)
        self.gating_b0, self.gating_b1 = SelfGating(b0), SelfGating(b1b)
        self.gating_b2, self.gating_b3 = SelfGating(b2b), SelfGating(b3)
        self.output_dim = b0 + b1b + b2b + b3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([
            self.gating_b0(self.conv_b0(x)),
            self.gating_b1(self.conv_b1_b(self.conv_b1_a(x))),
            self.gating_b2(self.conv_b2_b(self.conv_b2_a(x))),
            self.gating_b3(self.conv_b3_b(self.maxpool_b3(x))),
        ], dim=1)


class SentenceEmbedding(nn.Module):
    """The text tower: lower-cased words (``[\\w']+``) → ids from the word list (unknown words dropped, 16 at
    most, zero-padded) → 300-d embeddings → ReLU(2048-d) → max over words → ``embed_dim``."""

    def __init__(self, words: Sequence[str], embed_dim: int = 512, *, num_embeddings: int = 66250,
                 word_dim: int = 300, hidden: int = 2048, max_words: int = 16) -> None:
        super().__init__()
        self.word_embd = nn.Embedding(num_embeddings, word_dim)
        self.fc1 = nn.Linear(word_dim, hidden)
        self.fc2 = nn.Linear(hidden, embed_dim)
        self.max_words = max_words
        self.vocab = {str(w): i + 1 for i, w in enumerate(words)}  # id 0 is padding

    def token_ids(self, sentences: Sequence[str]) -> torch.Tensor:
        rows = []
        for sentence in sentences:
            ids = [self.vocab[w] for w in re.findall(r"[\w']+", str(sentence).lower()) if w in self.vocab]
            ids = ids[: self.max_words]
            rows.append(ids + [0] * (self.max_words - len(ids)))
        return torch.tensor(rows, dtype=torch.long, device=self.word_embd.weight.device)

    def forward(self, sentences: Sequence[str]) -> torch.Tensor:
        x = F.relu(self.fc1(self.word_embd(self.token_ids(sentences))))
        return self.fc2(x.max(dim=1).values)


# (name, input channels, b0, b1a, b1b, b2a, b2b, b3) of the Inception blocks, in order
_BLOCKS = (
    ("mixed_3b", 192, 64, 96, 128, 16, 32, 32),
    ("mixed_3c", 256, 128, 128, 192, 32, 96, 64),
    ("mixed_4b", 480, 192, 96, 208, 16, 48, 64),
    ("mixed_4c", 512, 160, 112, 224, 24, 64, 64),
    ("mixed_4d", 512, 128, 128, 256, 24, 64, 64),
    ("mixed_4e", 512, 112, 144, 288, 32, 64, 64),
    ("mixed_4f", 528, 256, 160, 320, 32, 128, 128),
    ("mixed_5b", 832, 256, 160, 320, 32, 128, 128),
    ("mixed_5c", 832, 384, 192, 384, 48, 128, 128),
)
_POOL_BEFORE = {"mixed_3b": ("maxpool_3a", (1, 3, 3), (1, 2, 2)), "mixed_4b": ("maxpool_4a", 3, 2),
                "mixed_5b": ("maxpool_5a", 2, 2)}


class S3D(nn.Module):
    """S3D-G video tower plus the text tower; ``embed(video)`` and ``embed_text(sentences)`` live in one
    ``embed_dim``-d space whose dot product is the video–text similarity.

    Args:
        words: the text tower's word list (``np.load("s3d_dict.npy")``).
        embed_dim: the joint space (512).
    """

    def __init__(self, words: Sequence[str], embed_dim: int = 512) -> None:
        super().__init__()
        self.conv1 = STConv3D(24, 64, (2, 4, 4), stride=1, padding=(1, 2, 2))  # after space-to-depth (3·8 ch)
        self.maxpool_2a = SamePool3d((1, 3, 3), (1, 2, 2))
        self.conv_2b = STConv3D(64, 64, 1)
        self.conv_2c = STConv3D(64, 192, 3, padding=1, separable=True)
        self.gating = SelfGating(192)
        for name, *dims in _BLOCKS:
            if name in _POOL_BEFORE:
                pool, k, s = _POOL_BEFORE[name]
                setattr(self, pool, SamePool3d(k, s))
            setattr(self, name, InceptionBlock(*dims))
        self.fc = nn.Linear(1024, embed_dim)
        self.text_module = SentenceEmbedding(words, embed_dim)

    @staticmethod
    def space_to_depth(video: torch.Tensor) -> torch.Tensor:
        """[B, C, T, H, W] → [B, 8C, T/2, H/2, W/2], each 2×2×2 neighbourhood stacked on channels (offsets
        outermost, then colour)."""
        b, c, t, h, w = video.shape
        x = video.reshape(b, c, t // 2, 2, h // 2, 2, w // 2, 2)
        return x.permute(0, 3, 5, 7, 1, 2, 4, 6).reshape(b, 8 * c, t // 2, h // 2, w // 2)

    def features(self, video: torch.Tensor) -> torch.Tensor:
        """The 1024-d pooled ``mixed_5c`` features of ``float [B, 3, T, H, W]`` videos in [0, 1]."""
        x = self.conv1(self.space_to_depth(video))[:, :, 1:, 1:, 1:]  # TF "SAME" for the even kernel
        x = self.gating(self.conv_2c(self.conv_2b(self.maxpool_2a(x))))
        for name, *_ in _BLOCKS:
            if name in _POOL_BEFORE:
                x = getattr(self, _POOL_BEFORE[name][0])(x)
            x = getattr(self, name)(x)
        return x.mean(dim=(2, 3, 4))

    def embed(self, video: torch.Tensor) -> torch.Tensor:
        return self.fc(self.features(video))

    def embed_text(self, sentences: Sequence[str]) -> torch.Tensor:
        return self.text_module(sentences)


def load_s3d(weights: str | Path, words: str | Path, *, device: str | torch.device = "cpu") -> S3D:
    """The HowTo100M S3D from its original files (local paths: nothing is downloaded), in eval mode.

    Raises:
        ValueError: a file is missing or is not that checkpoint (the mismatching keys are named).
    """
    for path in (weights, words):
        if not Path(path).is_file():
            raise ValueError(f"load_s3d: {path} not found. RoboCLIP needs the HowTo100M S3D files "
                             "s3d_howto100m.pth and s3d_dict.npy (see docs/baselines/roboclip.md).")
    model = S3D(np.load(str(words), allow_pickle=True))
    state = torch.load(str(weights), map_location="cpu", weights_only=True)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"load_s3d: {weights} is not an S3D HowTo100M state dict (missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]}).")
    return model.to(device).eval()
