"""Demonstrations read from a LeRobot v3 dataset: decoded episodes (:class:`DemoEpisode`), their cameras and
success labels. The TorchRL demo replay buffer built from them is in :mod:`torchrl_d2r.data.demo_buffer`; episode
lists as a user writes them (``0-2,5``) in :mod:`torchrl_d2r.data.episode_lists`."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from torchrl_d2r.data.lerobot_io import (
    IMAGE_PREFIX,
    REWARD_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    dataset_features,
    open_lerobot_dataset,
    read_sidecar,
)

from torchrl_d2r.data.episode_lists import episode_ranges

__all__ = ["DemoEpisode", "read_demo_episodes", "camera_name", "resolve_camera", "success_rule_description"]


@dataclass
class DemoEpisode:
    """One decoded demonstration.

    Args:
        episode_index: the episode's index in the dataset.
        success: ``[T]`` bool, the success after each step with LeRobot's ``next.*`` meaning: row ``t`` is the
            success of the state after frame ``t``'s action (``next.success``, or a label rule's equivalent).
        images: camera name (``"corner2"``, the feature's suffix after ``observation.images.``) ->
            ``uint8 [T, H, W, 3]``.
        state: ``[T, D]`` float32, or ``None`` if the dataset has no state.
        action: ``[T, A]`` float32, or ``None``.
        reward: ``[T]`` float32 (``next.reward``), or ``None``.
        task: the episode's language instruction.
    """

    episode_index: int
    success: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    state: np.ndarray | None = None
    action: np.ndarray | None = None
    reward: np.ndarray | None = None
    task: str = ""

    def __len__(self) -> int:
        return len(self.success)


def _image_features(meta_features: dict) -> dict[str, str]:
    """Camera name -> image/video feature name. A camera is named by its feature's suffix after
    ``observation.images.`` (``"front"``), or by the whole name for features outside that prefix
    (``"observation.image"``, a common single-camera layout)."""
    return {
        camera_name(k): k for k, v in meta_features.items() if v.get("dtype") in ("video", "image")
    }


def camera_name(feature: str) -> str:
    """The camera name of an image feature: ``"observation.images.front"`` -> ``"front"``."""
    return feature[len(IMAGE_PREFIX):] if feature.startswith(IMAGE_PREFIX) else feature


def resolve_camera(source: str | Path, camera: str | None, *, argument: str = "camera") -> str:
    """The camera name of the dataset's image feature ``camera`` (full name or short), or of its only one.

    Args:
        source: a LeRobot dataset (folder or hub repo id).
        camera: ``"observation.images.front"``, ``"front"``, or ``None`` for the dataset's only image feature.

    Keyword Args:
        argument: the argument named in errors (the caller's name for ``camera``).

    Raises:
        ValueError: an unknown camera, or ``None`` with several (or no) image features; the message lists them.
    """
    return _resolve_camera(source, _image_features(dataset_features(source)), camera, argument)


def _resolve_camera(source, available: dict[str, str], camera: str | None, argument: str = "camera") -> str:
    listing = ", ".join(available.values()) or "none"
    if camera is None:
        if len(available) == 1:
            return next(iter(available))
        raise ValueError(
            f"{source}: the dataset has {len(available)} image features ({listing}); say which one the critic "
            f"reads with {argument}=NAME (the full feature name or the part after {IMAGE_PREFIX!r})."
        )
    if camera in available:
        return camera
    if camera_name(camera) in available:
        return camera_name(camera)
    raise ValueError(
        f"{source}: missing camera feature {IMAGE_PREFIX + camera_name(camera) if '.' not in camera else camera!r}. "
        f"Available image features: {listing}. Pass one of them as the camera (`{argument}`; the full name or the part "
        f"after {IMAGE_PREFIX!r})."
    )


def _resize_square(frame: np.ndarray, size: int) -> np.ndarray:
    # the critic's own resize (torchrl_d2r.critics.frames.resize_frames: cv2 INTER_AREA to size x size), so
    # frames resized here reach the model exactly as if the critic had resized them
    import cv2

    if frame.shape[:2] == (size, size):
        return frame
    return cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)


def success_rule_description(*, success_key: str = SUCCESS_KEY, success_last_k: int | None = None,
                             success_reward_above: float | None = None) -> str:
    """How the success labels are obtained, in words (for logs and reports)."""
    if success_last_k is not None:
        return (f"every episode is a successful demonstration whose last {success_last_k} frames show success "
                f"(success_last_k={success_last_k})")
    if success_reward_above is not None:
        return (f"success where {REWARD_KEY} > {success_reward_above:g} "
                f"(success_reward_above={success_reward_above:g})")
    return f"the dataset's {success_key!r} column"


def read_demo_episodes(
    source: str | Path,
    *,
    cameras: Sequence[str] | None = None,
    image_size: int | None = None,
    frame_size: int | None = None,
    success_key: str = SUCCESS_KEY,
    success_last_k: int | None = None,
    success_reward_above: float | None = None,
    episodes: Sequence[int] | None = None,
    frame_stride: int = 1,
    progress: bool = True,
) -> list[DemoEpisode]:
    """Reads and decodes demonstrations with lerobot's ``LeRobotDataset``, from any LeRobot v3 dataset.

    The table columns it needs are read once, as whole arrays, and each requested camera's video is decoded in
    batches of up to 256 consecutive frames of an episode (lerobot's ``decode_video_frames``): the frames are
    exactly those ``LeRobotDataset[i]`` gives one at a time, at a fraction of the cost.

    Datasets written by this project (``d2r collect``, ``d2r convert-robomimic``) carry ``next.success``;
    datasets recorded elsewhere (e.g. with LeRobot on a real robot) may not, and then a label rule must be
    chosen explicitly — labels are never guessed:

    - ``success_key``: a per-frame bool feature with LeRobot's ``next.*`` meaning (row ``t``: the success of
      the state after frame ``t``'s action). Default ``next.success``.
    - ``success_last_k=K``: every episode is a successful demonstration and its last ``K`` frames show
      success. Stored as ``next.*`` labels, ``success[t] = t >= T - K - 1``, so that the frame-aligned labels
      of D_sub (:func:`~torchrl_d2r.data.frame_labels`) are exactly the last ``K`` frames.
    - ``success_reward_above=X``: success where ``next.reward > X`` (e.g. a recorded sparse reward).

    Args:
        source: a LeRobot dataset folder or a hub repo id.

    Keyword Args:
        cameras: image features to decode: full names (``"observation.images.front"``) or the part after
            ``observation.images.`` (``"front"``); ``None``: every image feature; ``[]``: none. Decoded frames
            are keyed by the short name.
        image_size: if given, every decoded camera must be ``image_size`` square (our own datasets).
        frame_size: if given, decoded frames of any resolution are resized to ``frame_size`` square as the
            critic resizes them (224 in the paper); saves memory on high-resolution recordings.
        success_key: the per-frame success label feature (``next.*`` meaning).
        success_last_k: label rule for datasets without labels (see above).
        success_reward_above: label rule from ``next.reward`` (see above).
        episodes: which episodes to read (default all), in this order.
        frame_stride: keep every ``frame_stride``-th frame (0, N, 2N, ...) of a high-fps recording, so that
            D_sub has fewer clips and the meta-critic's reference demo fewer images. Labels stay aligned:
            row ``j`` becomes the success of the state the next kept frame shows, so a kept frame's
            frame-aligned label is the success of its own state (the last-K rule counts recorded frames).
            ``action`` and ``reward`` are dropped (``None``: they do not compose over skipped steps).
        progress: show a progress bar.

    Raises:
        ValueError: an empty dataset, no success labels (naming both label rules and their arguments), a missing
            camera or a wrong image shape, an unknown episode, each naming the feature and the fix.

    Examples:
        >>> demos = read_demo_episodes("outputs/demos/lid", cameras=["front"], frame_size=224,  # doctest: +SKIP
        ...                            success_last_k=10, episodes=[0, 2, 5])
    """
    if success_last_k is not None and success_reward_above is not None:
        raise ValueError("read_demo_episodes: give one label rule, success_last_k or success_reward_above, "
                         "not both.")
    if frame_stride < 1:
        raise ValueError(f"read_demo_episodes: frame_stride must be >= 1, got {frame_stride}.")
    if success_last_k is not None and success_last_k < 1:
        raise ValueError(f"read_demo_episodes: success_last_k must be >= 1, got {success_last_k}.")
    ds = open_lerobot_dataset(source)
    feats = ds.meta.features
    if ds.meta.total_episodes == 0 or ds.meta.total_frames == 0:
        raise ValueError(f"{source}: the dataset is empty (0 episodes). Record demos first, e.g. `d2r collect`.")
    if success_last_k is None:
        label_key = REWARD_KEY if success_reward_above is not None else success_key
        if label_key not in feats:
            what = ("no rewards to threshold" if success_reward_above is not None else "no success labels")
            raise ValueError(
                f"{source}: {what}: the feature {label_key!r} is missing (features: {sorted(feats)}). "
                "Demo2Reward needs a per-frame success label. Choose one explicitly: "
                "success_last_k=K (every episode is a successful demonstration whose last K frames show "
                "success), or success_reward_above=X (success where next.reward > X), or success_key=FEATURE for "
                "a label column under another name. Datasets from `d2r collect` / `d2r convert-robomimic` have "
                "next.success."
            )
    available = _image_features(feats)
    cams = list(available) if cameras is None else [_resolve_camera(source, available, c) for c in cameras]
    for cam in cams:
        shape = tuple(feats[available[cam]]["shape"])
        names = feats[available[cam]].get("names") or []
        hw = shape[1:] if len(shape) == 3 and "channels" in names[:1] else shape[:2]
        if len(shape) != 3 or 3 not in (shape[0], shape[-1]) or (image_size is not None and hw != (image_size,
                                                                                                  image_size)):
            want = f"({image_size}, {image_size}, 3)" if image_size else "(H, W, 3)"
            raise ValueError(
                f"{source}: image feature {available[cam]!r} has shape {shape}, expected {want}. "
                f"Record the critic camera at {image_size or 'the critic'} px (`d2r collect --critic-size`)."
            )
    # the columns this needs, each read once as a whole array (datasets' batch formatting: iterating a column
    # formats it row by row, which costs more than decoding the videos); images stay in their files
    hf = ds.hf_dataset
    wanted_columns = [k for k in ("episode_index", "frame_index", "task_index", "timestamp", success_key, REWARD_KEY,
                                  STATE_KEY, "action") if k in hf.column_names]
    columns = hf.select_columns(list(dict.fromkeys(wanted_columns))).with_format("numpy")[:]
    ep_col = columns["episode_index"]
    # every episode's rows in frame_index order (time, not storage order), from one sort of the columns
    order = np.lexsort((columns["frame_index"], ep_col))
    present, starts = np.unique(ep_col[order], return_index=True)
    episode_rows = dict(zip(present.tolist(), np.split(order, starts[1:])))
    wanted = [int(e) for e in present] if episodes is None else [int(e) for e in episodes]
    missing = [e for e in wanted if e not in episode_rows]
    if missing:
        raise ValueError(f"{source}: episode(s) {missing} do not exist; the dataset has episodes "
                         f"{episode_ranges(present.tolist())} (`episodes`).")
    instruction = read_sidecar(ds.root).get("instruction")
    out: list[DemoEpisode] = []
    total = sum(-(-len(episode_rows[e]) // frame_stride) for e in wanted) if cams else 0
    bar = tqdm(total=total, desc="decoding demo frames", disable=not progress or not cams, leave=False)
    for e in wanted:
        rows = episode_rows[e]
        T = len(rows)
        col = lambda key: columns[key][rows] if key in columns else None  # noqa: E731
        reward = col(REWARD_KEY)
        reward = None if reward is None else reward.reshape(T, -1)[:, 0].astype(np.float32)
        if success_last_k is not None:
            if success_last_k >= T:
                raise ValueError(f"{source}: episode {e} has {T} frames; success_last_k={success_last_k} would "
                                 "label every frame a success. Pass a K smaller than the shortest episode.")
            success = np.arange(T) >= T - success_last_k - 1
        elif success_reward_above is not None:
            success = reward > success_reward_above
        else:
            success = col(success_key).reshape(T, -1)[:, 0].astype(bool)
        state = None if col(STATE_KEY) is None else col(STATE_KEY).astype(np.float32)
        action = None if col("action") is None else col("action").astype(np.float32)
        if frame_stride > 1:
            kept = np.arange(0, T, frame_stride)
            # the success of the state the next kept frame shows (frame kept + N), as next.* rows mean
            success = success[np.minimum(kept + frame_stride - 1, T - 1)]
            rows, state, action, reward = rows[kept], None if state is None else state[kept], None, None
        images: dict[str, list[np.ndarray]] = {c: [] for c in cams}
        # in chunks of consecutive frames: one decoder call per chunk and camera (lerobot's batch decoding)
        # instead of one lerobot item (every camera of the dataset, and the row's columns) per frame
        for start in range(0, len(rows) if cams else 0, _DECODE_CHUNK):
            chunk = rows[start:start + _DECODE_CHUNK]
            for c in cams:
                frames = _decode_frames(ds, source, int(e), available[c], chunk, columns)
                frames = frames.permute(0, 2, 3, 1).contiguous().numpy()  # lerobot returns NCHW
                images[c].append(frames if frame_size is None else np.stack([_resize_square(f, frame_size)
                                                                              for f in frames]))
            bar.update(len(chunk))
        # the episode's first kept row names its task, as lerobot's item does
        task = instruction or ds.meta.tasks.index[int(columns["task_index"][rows[0]])]
        out.append(
            DemoEpisode(
                episode_index=int(e),
                success=success,
                images={c: np.concatenate(v) for c, v in images.items()},
                state=state,
                action=action,
                reward=reward,
                task=task,
            )
        )
    bar.close()
    return out


# frames per decoder call: long enough that the per-call cost vanishes, short enough that a chunk of
# high-resolution frames stays small in memory (256 x 480 x 640 x 3 bytes = 236 MB) before any resize
_DECODE_CHUNK = 256


def _decode_frames(ds, source, episode: int, feature: str, rows: np.ndarray, columns: dict) -> torch.Tensor:
    """The frames of ``feature`` at the dataset rows ``rows`` (all of ``episode``), ``[n, C, H, W]``, as
    ``ds[row][feature]`` gives them one at a time: video through lerobot's ``decode_video_frames`` at the rows'
    timestamps (one batched call), image features from the rows of lerobot's table."""
    if ds.meta.features[feature]["dtype"] != "video":
        table = ds.hf_dataset.select_columns([feature])  # lerobot's torch transform: CHW float in [0, 1]
        return torch.stack(table[rows.tolist()][feature])
    from lerobot.datasets.video_utils import decode_video_frames

    # lerobot's reader: the episode's offset in its video file plus each frame's timestamp (Python floats, as
    # the reader's ``item["timestamp"].item()``: float32 arithmetic would move the query)
    start = ds.meta.episodes[episode][f"videos/{feature}/from_timestamp"]
    query = [start + t for t in columns["timestamp"][rows].tolist()]
    video = Path(ds.root) / ds.meta.get_video_file_path(episode, feature)
    try:
        return decode_video_frames(video, query, ds.tolerance_s, return_uint8=True)
    except Exception as err:  # torchcodec/PyAV raise their own types for a damaged video
        frames = columns["frame_index"][rows]
        raise ValueError(
            f"{video}: could not decode frame {int(frames[0])} of episode {episode} (frames {int(frames[0])}-"
            f"{int(frames[-1])} were read together; {type(err).__name__}: {str(err)[:200]}). The video file is "
            "damaged or truncated; re-record the dataset (`d2r collect`) or copy it again."
        ) from err
