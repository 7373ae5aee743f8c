"""Demonstrations read from a LeRobot v3 dataset: decoded episodes and a TorchRL demo replay buffer."""
from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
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

# DemoReplayBuffer is defined lazily by the module's __getattr__ (importing torchrl.data.datasets is slow)
__all__ = ["DemoEpisode", "DemoReplayBuffer", "read_demo_episodes", "load_demo_buffer",  # noqa: F822
           "read_demo_transitions", "DEFAULT_BUFFER_KEY_MAP",
           "camera_name", "resolve_camera", "parse_episodes", "success_rule_description"]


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


def resolve_camera(source: str | Path, camera: str | None, *, flag: str = "--camera") -> str:
    """The camera name of the dataset's image feature ``camera`` (full name or short), or of its only one.

    Args:
        source: a LeRobot dataset (folder or hub repo id).
        camera: ``"observation.images.front"``, ``"front"``, or ``None`` for the dataset's only image feature.

    Keyword Args:
        flag: the option named in errors.

    Raises:
        ValueError: an unknown camera, or ``None`` with several (or no) image features; the message lists them.
    """
    return _resolve_camera(source, _image_features(dataset_features(source)), camera, flag)


def _resolve_camera(source, available: dict[str, str], camera: str | None, flag: str = "--camera") -> str:
    listing = ", ".join(available.values()) or "none"
    if camera is None:
        if len(available) == 1:
            return next(iter(available))
        raise ValueError(
            f"{source}: the dataset has {len(available)} image features ({listing}); say which one the critic "
            f"reads with {flag} NAME (the full feature name or the part after {IMAGE_PREFIX!r})."
        )
    if camera in available:
        return camera
    if camera_name(camera) in available:
        return camera_name(camera)
    raise ValueError(
        f"{source}: missing camera feature {IMAGE_PREFIX + camera_name(camera) if '.' not in camera else camera!r}. "
        f"Available image features: {listing}. Pass one of them as the camera ({flag}; the full name or the part "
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
                f"(--success-last-k {success_last_k})")
    if success_reward_above is not None:
        return (f"success where {REWARD_KEY} > {success_reward_above:g} "
                f"(--success-reward-above {success_reward_above:g})")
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
        ValueError: an empty dataset, no success labels (naming both label rules and their flags), a missing
            camera or a wrong image shape, an unknown episode, each naming the feature and the fix.

    Examples:
        >>> demos = read_demo_episodes("outputs/demos/lid", cameras=["front"], frame_size=224,  # doctest: +SKIP
        ...                            success_last_k=10, episodes=[0, 2, 5])
    """
    if success_last_k is not None and success_reward_above is not None:
        raise ValueError("read_demo_episodes: give one label rule, success_last_k or success_reward_above, "
                         "not both (--success-last-k / --success-reward-above).")
    if frame_stride < 1:
        raise ValueError(f"read_demo_episodes: frame_stride must be >= 1 (--frame-stride), got {frame_stride}.")
    if success_last_k is not None and success_last_k < 1:
        raise ValueError(f"read_demo_episodes: success_last_k must be >= 1 (--success-last-k), got {success_last_k}.")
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
                "--success-last-k K (every episode is a successful demonstration whose last K frames show "
                "success; Python: success_last_k=K), or --success-reward-above X (success where next.reward > X; "
                "success_reward_above=X), or --success-key FEATURE for a label column under another name "
                "(success_key=FEATURE). Datasets from `d2r collect` / `d2r convert-robomimic` have next.success."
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
                         f"{_ranges(present.tolist())} (--episodes).")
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
                raise ValueError(f"{source}: episode {e} has {T} frames; --success-last-k {success_last_k} would "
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


def _ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    parts, run = [], []
    for v in sorted(values):
        if run and v == run[-1] + 1:
            run.append(v)
            continue
        if run:
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [v]
    if run:
        parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(parts)


def parse_episodes(text: str) -> list[int]:
    """``"0-2,5"`` -> ``[0, 1, 2, 5]``: episode indices as a user writes them (``--episodes``).

    Examples:
        >>> parse_episodes("0-2,5")
        [0, 1, 2, 5]
    """
    out: list[int] = []
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            out.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
        except ValueError:
            raise ValueError(f"--episodes: {part!r} is not an episode index or a range like 0-4 (got {text!r}).")
    if not out:
        raise ValueError(f"--episodes: no episode indices in {text!r}; write e.g. 0,2,5 or 0-9.")
    if len(set(out)) != len(out):
        raise ValueError(f"--episodes: an episode is listed twice in {text!r}.")
    return out


# LeRobot feature -> the key our envs (torchrl_d2r.envs) write, so demo samples and online samples
# share one layout.
DEFAULT_BUFFER_KEY_MAP = {"state": "observation", "critic": "critic_pixels", "policy": "pixels"}


@functools.cache  # one class, so isinstance checks hold across calls
def _demo_buffer_class():
    from torchrl.data.datasets import LeRobotExperienceReplay

    class DemoReplayBuffer(LeRobotExperienceReplay):
        """:class:`~torchrl.data.datasets.LeRobotExperienceReplay` whose samples carry no ``"index"`` entry.

        ``TensorDictReplayBuffer`` writes the sampled storage indices into every sample, while the
        online half of :class:`~torchrl.data.OfflineToOnlineReplayBuffer` is a plain
        ``ReplayBuffer`` that does not, so the two batches could not be concatenated. The indices
        stay available through ``sample(return_info=True)``.
        """

        def sample(self, batch_size: int | None = None, return_info: bool = False, include_info=None):
            out = super().sample(batch_size, return_info=return_info, include_info=include_info)
            data = out[0] if return_info else out
            data.pop("index", None)
            return out

    return DemoReplayBuffer


def __getattr__(name: str):  # DemoReplayBuffer is built lazily: importing torchrl.data.datasets is slow
    if name == "DemoReplayBuffer":
        return _demo_buffer_class()
    raise AttributeError(name)


def load_demo_buffer(
    source: str | Path,
    *,
    batch_size: int | None = None,
    slice_len: int | None = None,
    critic_camera: str | None = None,
    policy_camera: str | None = None,
    episodes: Sequence[int] | None = None,
    transform=None,
    progress: bool = True,
    frame_size: int | None = None,
    success_key: str = SUCCESS_KEY,
    success_last_k: int | None = None,
    success_reward_above: float | None = None,
):
    """A LeRobot demo dataset as a TorchRL replay buffer of TED transitions.

    Built with torchrl's :class:`~torchrl.data.datasets.LeRobotExperienceReplay` (``from_columns``)
    on frames read by lerobot's own reader. Keys match :func:`~torchrl_d2r.envs.make_env`:
    ``observation``, ``action``, ``success``, ``pixels`` / ``critic_pixels`` (HWC ``uint8``) at the
    root with ``step_count`` and ``done``/``terminated``/``truncated`` (``False``), and
    ``("next", ...)`` for the same observations at ``t + 1`` plus ``reward``, ``success``, ``done``,
    ``terminated`` (always ``False``: episodes are fixed length) and ``truncated``. The
    last step of an episode has no recorded next observation: its ``next`` observation repeats the
    last one and ``("next", "truncated")`` is set — never bootstrap from it. ``episode`` and
    ``frame`` make the buffer episode-aware (``SliceSampler(traj_key="episode")`` when
    ``slice_len`` is given; torchrl's slice sampler then also marks slice ends ``done``/``truncated``).
    It serves as the offline half of :class:`~torchrl.data.OfflineToOnlineReplayBuffer` once both
    halves have the same keys (drop ``episode``, ``frame`` and ``language_instruction`` with
    ``transform=ExcludeTransform(...)`` when the online data comes straight from the env).

    Datasets recorded elsewhere (e.g. with LeRobot on a real robot) work too: cameras by full or short name,
    any resolution (``frame_size`` resizes), episodes of different lengths, and a label rule where there is no
    ``next.success`` (as in :func:`read_demo_episodes`). Without ``next.reward`` the reward is derived from the
    labels the way ``d2r collect`` records it and the paper's critic pays it: 1 at an episode's last step if
    the episode ends in success, else 0.

    Args:
        source: a LeRobot dataset folder or hub repo id.

    Keyword Args:
        batch_size: sampling batch size.
        slice_len: sample whole slices of this many consecutive steps of one episode.
        critic_camera: image feature to load as ``critic_pixels`` (e.g. ``"corner2"`` or
            ``"observation.images.corner2"``).
        policy_camera: image feature to load as ``pixels`` (e.g. ``"corner2_84"``).
        episodes: which episodes (default all).
        transform: a transform applied to every sample.
        progress: progress bar while decoding video.
        frame_size: resize decoded frames to this square size.
        success_key, success_last_k, success_reward_above: the success labels (:func:`read_demo_episodes`).

    Returns:
        a :class:`DemoReplayBuffer`.
    """
    columns, key_map = _demo_columns(
        source, critic_camera=critic_camera, policy_camera=policy_camera, episodes=episodes, progress=progress,
        frame_size=frame_size, success_key=success_key, success_last_k=success_last_k,
        success_reward_above=success_reward_above)
    return _demo_buffer_class().from_columns(
        columns, repo_id=str(source), key_map=key_map, batch_size=batch_size, slice_len=slice_len, transform=transform
    )


def read_demo_transitions(
    source: str | Path,
    *,
    critic_camera: str | None = None,
    policy_camera: str | None = None,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
    frame_size: int | None = None,
    success_key: str = SUCCESS_KEY,
    success_last_k: int | None = None,
    success_reward_above: float | None = None,
) -> TensorDictBase:
    """The TED transitions of :func:`load_demo_buffer` as one flat ``[N]`` TensorDict, without a replay buffer.

    The same entries, in the same (episode, frame) order, as ``load_demo_buffer(source, ...)[:]``, built by
    torchrl's :func:`~torchrl.data.datasets.lerobot.lerobot_columns_to_tensordict` (what the buffer's
    ``from_columns`` stores). For code that post-processes the demos and stores them in a buffer of its own
    (the recipes: n-step returns, then the offline half of their 50/50 buffer), so that the demos are not
    stored in a buffer, read back and copied again.

    Args:
        source: a LeRobot dataset folder or hub repo id.

    Keyword Args:
        critic_camera, policy_camera, episodes, progress, frame_size, success_key, success_last_k,
        success_reward_above: as in :func:`load_demo_buffer`.

    Examples:
        >>> from torchrl.data import ReplayBuffer, TensorStorage
        >>> demos = read_demo_transitions("outputs/demos/box-close", policy_camera="corner2_84")  # doctest: +SKIP
        >>> rb = ReplayBuffer(storage=TensorStorage(demos), batch_size=256)  # doctest: +SKIP
    """
    from torchrl.data.datasets.lerobot import lerobot_columns_to_tensordict

    columns, key_map = _demo_columns(
        source, critic_camera=critic_camera, policy_camera=policy_camera, episodes=episodes, progress=progress,
        frame_size=frame_size, success_key=success_key, success_last_k=success_last_k,
        success_reward_above=success_reward_above)
    return lerobot_columns_to_tensordict(columns, key_map=key_map)


def _demo_columns(source, *, critic_camera, policy_camera, episodes, progress, frame_size, success_key,
                  success_last_k, success_reward_above) -> tuple[dict, dict]:
    """The LeRobot-style columns of the demo transitions and their TorchRL keys (see :func:`load_demo_buffer`)."""
    cams = {k: camera_name(v) for k, v in (("critic", critic_camera), ("policy", policy_camera)) if v is not None}
    demos = read_demo_episodes(source, cameras=list(dict.fromkeys(cams.values())), episodes=episodes,
                               progress=progress, frame_size=frame_size, success_key=success_key,
                               success_last_k=success_last_k, success_reward_above=success_reward_above)
    for d in demos:
        if d.state is None or d.action is None:
            raise ValueError(
                f"{source}: a demo buffer needs {STATE_KEY!r} and 'action' in every frame; episode "
                f"{d.episode_index} lacks one (a policy learns from them). Record demos with `d2r collect`, or with "
                "LeRobot's recorder, which writes both."
            )
        if d.reward is None:  # the sparse episode-end reward the critic pays, from the labels
            d.reward = np.zeros(len(d), np.float32)
            d.reward[-1] = float(d.success[-1])

    def shifted(x: np.ndarray) -> np.ndarray:  # row t -> row t+1 within the episode, last row repeated
        return np.concatenate([x[1:], x[-1:]], axis=0)

    cols: dict[str, list] = {}

    def add(name: str, value) -> None:
        cols.setdefault(name, []).append(value)

    for d in demos:
        T = len(d)
        last = np.zeros(T, dtype=bool)
        last[-1] = True
        prev_success = np.concatenate([[False], d.success[:-1]])
        add("observation", d.state)
        add("next.observation", shifted(d.state))
        add("action", d.action)
        add("success", prev_success)
        add("step_count", np.arange(T))
        add("next.step_count", np.arange(1, T + 1))
        for flag in ("done", "terminated", "truncated"):
            add(flag, np.zeros(T, dtype=bool))
        add("next.success", d.success)
        add("next.reward", d.reward)
        add("next.done", last)
        add("next.truncated", last)
        add("next.terminated", np.zeros(T, dtype=bool))
        add("episode_index", np.full(T, d.episode_index))
        add("frame_index", np.arange(T))
        for role, cam in cams.items():
            key = DEFAULT_BUFFER_KEY_MAP[role]
            add(key, d.images[cam])
            add(f"next.{key}", shifted(d.images[cam]))
        cols.setdefault("task", []).extend([d.task] * T)

    columns: dict = {}
    for name, parts in cols.items():
        if name == "task":
            columns[name] = parts
            continue
        arr = torch.as_tensor(np.concatenate(parts))
        flags = ("success", "done", "terminated", "truncated")
        if name.removeprefix("next.") in flags:
            arr = arr.bool()
        if name.removeprefix("next.") in flags + ("reward", "step_count"):
            arr = arr.reshape(-1, 1)
        columns[name] = arr
    key_map = {name: tuple(name.split(".")) if name.startswith("next.") else name for name in columns}
    key_map.update({"episode_index": "episode", "frame_index": "frame", "task": "language_instruction"})
    return columns, key_map
