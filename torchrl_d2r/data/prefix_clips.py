"""The prefix-clip dataset D_sub of Demo2Reward, built exactly as the official code builds it.

For frame ``t`` of a demo, the clip is the frames at ``round(j * t / 4)`` for
``j = 0 ... min(t + 1, 4) - 1`` (Python's ``round``: halves go to even), then frame ``t``
itself: 5 frames for ``t >= 3``, fewer with repeats before (``t = 0`` gives ``[0, 0]``). The clip
is labelled with the success of the state frame ``t`` shows; "success once is enough" (on by default)
keeps the label at 1 after a demo's first success, since the simulators' own success flag is not sticky.
The first ``num_demos`` demos are the optimization set; the next ``num_test`` are a held-out test
split.

**Label alignment.** A demo's success labels are LeRobot ``next.success`` columns: row ``t`` holds
frame ``t`` (the state ``s_t``) and the success of ``s_{t+1}``, the state *after* the frame's action.
The frame that shows ``s_t`` is therefore labelled with row ``t - 1``'s ``next.success``
(``alignment="frame"``, the default; frame 0 is labelled 0). The official code instead pairs image
``t`` with reward ``t`` of its files (``alignment="official"``), which labels the last frame *before*
the success a success; use it to reproduce the paper's D_sub exactly.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from torchrl_d2r.data.demos import DemoEpisode
from torchrl_d2r.frame_indices import clip_frame_indices  # the rule's one home; re-exported here

__all__ = ["clip_frame_indices", "sticky_labels", "frame_labels", "PrefixClip", "PrefixClipDataset", "Split",
           "LabelAlignment", "LABEL_ALIGNMENTS"]

Split = Literal["optimize", "test"]
LabelAlignment = Literal["frame", "official"]
LABEL_ALIGNMENTS = ("frame", "official")


def sticky_labels(success: np.ndarray) -> np.ndarray:
    """Success once is enough: 1 from the first success on."""
    return np.maximum.accumulate(np.asarray(success, dtype=bool))


def frame_labels(next_success: np.ndarray, alignment: LabelAlignment = "frame") -> np.ndarray:
    """The success label of each frame of a demo, from its ``next.success`` column.

    Args:
        next_success: ``[T]`` bool, row ``t``: the success of the state after frame ``t``'s action.
        alignment: ``"frame"``: the label of the state the frame itself shows (row ``t - 1``; frame 0
            gets 0); ``"official"``: row ``t`` as is, the official Demo2Reward code's pairing.

    Examples:
        >>> frame_labels(np.array([0, 0, 1, 1], bool)).tolist()
        [False, False, False, True]
        >>> frame_labels(np.array([0, 0, 1, 1], bool), "official").tolist()
        [False, False, True, True]
    """
    success = np.asarray(next_success, dtype=bool)
    if alignment == "official":
        return success.copy()
    if alignment != "frame":
        raise ValueError(f"label alignment must be one of {LABEL_ALIGNMENTS}, got {alignment!r}.")
    return np.concatenate([[False], success[:-1]]) if len(success) else success.copy()


@dataclass(frozen=True)
class PrefixClip:
    """One labelled clip of D_sub and where it came from.

    Args:
        split: ``"optimize"`` or ``"test"``.
        demo: position of the demo in the list given to :class:`PrefixClipDataset`.
        episode_index: the demo's episode index in its LeRobot dataset.
        t: the clip's last frame.
        frame_indices: the demo frames that make up the clip, in order.
        label: the success label of frame ``t`` (see the module's note on alignment).
    """

    split: Split
    demo: int
    episode_index: int
    t: int
    frame_indices: tuple[int, ...]
    label: bool


class PrefixClipDataset(Sequence[PrefixClip]):
    """D_sub: one labelled clip per frame of every demo, split into optimization and test sets.

    Args:
        demos: decoded demos (:func:`~torchrl_d2r.data.read_demo_episodes`), in dataset order.

    Keyword Args:
        camera: the image feature the clips are cut from (e.g. ``"corner2"``).
        num_demos: demos in the optimization set (the first ones; official default 3).
        num_test: demos in the held-out test set (the next ones; official defaults 5 for MetaWorld,
            10 for Square, 0 for Can). Fewer are used, with no error, if the dataset has fewer.
        success_once_is_enough: sticky labels (official default ``True``).
        past_len: earlier frames per clip (official default 4).
        alignment: ``"frame"`` (default): a frame is labelled with the success of the state it shows;
            ``"official"``: with the ``next.success`` of its row, as the official code does
            (:func:`frame_labels`).

    Examples:
        >>> import numpy as np
        >>> from torchrl_d2r.data import DemoEpisode
        >>> demo = DemoEpisode(0, np.array([0, 1, 0, 0], bool), {"cam": np.zeros((4, 8, 8, 3), np.uint8)})
        >>> d_sub = PrefixClipDataset([demo], camera="cam", num_demos=1, num_test=0)
        >>> [c.label for c in d_sub]
        [False, False, True, True]
        >>> [c.label for c in PrefixClipDataset([demo], camera="cam", num_demos=1, alignment="official")]
        [False, True, True, True]
        >>> d_sub.frames(d_sub[3]).shape
        (5, 8, 8, 3)
    """

    def __init__(
        self,
        demos: Sequence[DemoEpisode],
        *,
        camera: str,
        num_demos: int = 3,
        num_test: int = 0,
        success_once_is_enough: bool = True,
        past_len: int = 4,
        alignment: LabelAlignment = "frame",
    ) -> None:
        if not demos:
            raise ValueError("PrefixClipDataset: no demos given.")
        if num_demos < 1 or num_demos > len(demos):
            raise ValueError(
                f"PrefixClipDataset: num_demos={num_demos} but {len(demos)} demos were given; the optimization "
                "set needs between 1 and len(demos) demos (`--num-demos` on the command line)."
            )
        if alignment not in LABEL_ALIGNMENTS:
            raise ValueError(f"PrefixClipDataset: alignment must be one of {LABEL_ALIGNMENTS}, got {alignment!r}.")
        for d in demos:
            if camera not in d.images:
                raise ValueError(
                    f"PrefixClipDataset: demo {d.episode_index} has no camera {camera!r} (it has "
                    f"{sorted(d.images)}). Read the demos with cameras=[{camera!r}]."
                )
        self.demos = list(demos)
        self.camera = camera
        self.num_demos = num_demos
        self.num_test = max(0, min(num_test, len(demos) - num_demos))
        self.success_once_is_enough = success_once_is_enough
        self.past_len = past_len
        self.alignment = alignment
        clips: list[PrefixClip] = []
        for i, d in enumerate(self.demos[: num_demos + self.num_test]):
            labels = self.frame_labels(i)
            split: Split = "optimize" if i < num_demos else "test"
            for t in range(len(d)):
                clips.append(PrefixClip(split, i, d.episode_index, t, clip_frame_indices(t, past_len), bool(labels[t])))
        self._clips = clips

    def __len__(self) -> int:
        return len(self._clips)

    def frame_labels(self, demo: int) -> np.ndarray:
        """The labels of every frame of ``self.demos[demo]`` (alignment and stickiness applied)."""
        labels = frame_labels(self.demos[demo].success, self.alignment)
        return sticky_labels(labels) if self.success_once_is_enough else labels

    def __getitem__(self, i):  # type: ignore[override]
        return self._clips[i]

    def split(self, split: Split) -> list[PrefixClip]:
        """The clips of one split, in order."""
        return [c for c in self._clips if c.split == split]

    def frames(self, clip: PrefixClip) -> np.ndarray:
        """The clip's images, ``uint8 [k, H, W, 3]``."""
        return self.demos[clip.demo].images[self.camera][list(clip.frame_indices)]

    def labels(self, split: Split | None = None) -> np.ndarray:
        """The clips' labels (one split or all)."""
        return np.array([c.label for c in self._clips if split is None or c.split == split], dtype=bool)

    def __iter__(self) -> Iterator[PrefixClip]:
        return iter(self._clips)

    def __repr__(self) -> str:
        opt, test = self.split("optimize"), self.split("test")
        pos = lambda cs: sum(c.label for c in cs)  # noqa: E731
        return (
            f"{type(self).__name__}(camera={self.camera!r}, optimize={len(opt)} clips ({pos(opt)} positive) from "
            f"{self.num_demos} demos, test={len(test)} clips ({pos(test)} positive) from {self.num_test} demos, "
            f"labels: {self.alignment} alignment{', success once is enough' if self.success_once_is_enough else ''})"
        )
