"""Demonstrations read from a LeRobot v3 dataset: decoded episodes and a TorchRL demo replay buffer."""
from __future__ import annotations

import functools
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
    open_lerobot_dataset,
    read_sidecar,
)

__all__ = ["DemoEpisode", "DemoReplayBuffer", "read_demo_episodes", "load_demo_buffer", "DEFAULT_BUFFER_KEY_MAP"]


@dataclass
class DemoEpisode:
    """One decoded demonstration.

    Args:
        episode_index: the episode's index in the dataset.
        success: ``[T]`` bool, the GT success after each step (``next.success``).
        images: image feature suffix (``"corner2"``) -> ``uint8 [T, H, W, 3]``.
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


def _image_features(meta_features: dict) -> dict[str, tuple]:
    return {
        k[len(IMAGE_PREFIX):]: tuple(v["shape"])
        for k, v in meta_features.items()
        if k.startswith(IMAGE_PREFIX) and v["dtype"] in ("video", "image")
    }


def read_demo_episodes(
    source: str | Path,
    *,
    cameras: Sequence[str] | None = None,
    image_size: int | None = None,
    success_key: str = SUCCESS_KEY,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> list[DemoEpisode]:
    """Reads and decodes demonstrations with lerobot's ``LeRobotDataset``.

    Args:
        source: a LeRobot dataset folder or a hub repo id.

    Keyword Args:
        cameras: image features to decode, by suffix after ``observation.images.`` (e.g.
            ``["corner2"]``). ``None``: every image feature; ``[]``: none.
        image_size: if given, every decoded camera must be ``image_size`` square.
        success_key: the per-frame success label.
        episodes: which episodes to read (default all), in this order.
        progress: show a progress bar.

    Raises:
        ValueError: an empty dataset, no success labels, a missing camera or a wrong image shape,
            each naming the feature and the fix.
    """
    ds = open_lerobot_dataset(source)
    feats = ds.meta.features
    if ds.meta.total_episodes == 0 or ds.meta.total_frames == 0:
        raise ValueError(f"{source}: the dataset is empty (0 episodes). Record demos first, e.g. `d2r collect`.")
    if success_key not in feats:
        raise ValueError(
            f"{source}: no success labels: the feature {success_key!r} is missing (features: {sorted(feats)}). "
            f"Demo2Reward needs a per-frame success label; record demos with `d2r collect` / "
            f"`d2r convert-robomimic`, or pass success_key=<your label feature>."
        )
    available = _image_features(feats)
    cams = list(available) if cameras is None else list(cameras)
    for cam in cams:
        if cam not in available:
            raise ValueError(
                f"{source}: missing camera feature {IMAGE_PREFIX + cam!r}. Available image features: "
                f"{[IMAGE_PREFIX + c for c in available] or 'none'}. Pass one of them as the camera."
            )
        shape = available[cam]
        if len(shape) != 3 or shape[-1] != 3 or (image_size is not None and shape[:2] != (image_size, image_size)):
            want = f"({image_size}, {image_size}, 3)" if image_size else "(H, W, 3)"
            raise ValueError(
                f"{source}: image feature {IMAGE_PREFIX + cam!r} has shape {shape}, expected {want}. "
                f"Record the critic camera at {image_size or 'the critic'} px (`d2r collect --critic-size`)."
            )
    hf = ds.hf_dataset.with_format("numpy")
    ep_col = np.asarray(hf["episode_index"])
    wanted = range(ds.meta.total_episodes) if episodes is None else episodes
    instruction = read_sidecar(ds.root).get("instruction")
    out: list[DemoEpisode] = []
    total = sum(int((ep_col == e).sum()) for e in wanted) if cams else 0
    bar = tqdm(total=total, desc="decoding demo frames", disable=not progress or not cams, leave=False)
    for e in wanted:
        rows = np.flatnonzero(ep_col == e)
        if len(rows) == 0:
            raise ValueError(f"{source}: episode {e} does not exist (the dataset has {ds.meta.total_episodes}).")
        # frame_index order, not storage order, defines time
        rows = rows[np.argsort(np.asarray(hf["frame_index"])[rows])]
        col = lambda key: np.asarray(hf[key])[rows] if key in feats else None  # noqa: E731
        success = col(success_key).reshape(len(rows), -1)[:, 0].astype(bool)
        images: dict[str, list[np.ndarray]] = {c: [] for c in cams}
        task = instruction or ""
        for i in rows if cams else ():
            try:
                item = ds[int(i)]
            except Exception as err:  # torchcodec/PyAV raise their own types for a damaged video
                videos = sorted({str(Path(ds.root) / ds.meta.get_video_file_path(int(e), IMAGE_PREFIX + c))
                                 for c in cams if feats[IMAGE_PREFIX + c]["dtype"] == "video"})
                where = ", ".join(videos) if videos else f"{source} (frame {int(i)})"
                raise ValueError(
                    f"{where}: could not decode frame {int(np.asarray(hf['frame_index'])[i])} of episode {e} "
                    f"({type(err).__name__}: {str(err)[:200]}). The video file is damaged or truncated; re-record "
                    "the dataset (`d2r collect`) or copy it again."
                ) from err
            task = task or item["task"]
            for c in cams:
                images[c].append(item[IMAGE_PREFIX + c].permute(1, 2, 0).numpy())  # CHW -> HWC
            bar.update(1)
        if not task:
            task = ds.meta.tasks.index[int(np.asarray(hf["task_index"])[rows[0]])]
        reward = col(REWARD_KEY)
        out.append(
            DemoEpisode(
                episode_index=int(e),
                success=success,
                images={c: np.stack(v) for c, v in images.items()},
                state=None if col(STATE_KEY) is None else col(STATE_KEY).astype(np.float32),
                action=None if col("action") is None else col("action").astype(np.float32),
                reward=None if reward is None else reward.reshape(len(rows), -1)[:, 0].astype(np.float32),
                task=task,
            )
        )
    bar.close()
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

    Args:
        source: a LeRobot dataset folder or hub repo id.

    Keyword Args:
        batch_size: sampling batch size.
        slice_len: sample whole slices of this many consecutive steps of one episode.
        critic_camera: image feature suffix to load as ``critic_pixels`` (e.g. ``"corner2"``).
        policy_camera: image feature suffix to load as ``pixels`` (e.g. ``"corner2_84"``).
        episodes: which episodes (default all).
        transform: a transform applied to every sample.
        progress: progress bar while decoding video.

    Returns:
        a :class:`DemoReplayBuffer`.
    """
    cams = {k: v for k, v in (("critic", critic_camera), ("policy", policy_camera)) if v is not None}
    demos = read_demo_episodes(source, cameras=list(dict.fromkeys(cams.values())), episodes=episodes, progress=progress)
    for d in demos:
        if d.state is None or d.action is None or d.reward is None:
            raise ValueError(
                f"{source}: a demo buffer needs {STATE_KEY!r}, 'action' and {REWARD_KEY!r} in every frame; "
                f"episode {d.episode_index} lacks one. Record demos with `d2r collect`."
            )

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
    return _demo_buffer_class().from_columns(
        columns, repo_id=str(source), key_map=key_map, batch_size=batch_size, slice_len=slice_len, transform=transform
    )
