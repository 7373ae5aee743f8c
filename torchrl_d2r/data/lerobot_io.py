"""Writing and reading demonstrations as LeRobot v3.0 datasets, with lerobot's own writer/reader.

Layout of a dataset written here (one row per policy step ``t`` of a fixed-length episode):

- ``observation.state``: the state vector at ``s_t`` (before the action).
- ``observation.images.<camera>``: the critic camera at ``s_t`` (224 px, video).
- ``observation.images.<camera>_<size>``: the policy camera at ``s_t``, if recorded (video).
- ``action``: ``a_t``.
- ``next.success``: the simulator's success signal after ``a_t`` (ground truth).
- ``next.reward``: the GT sparse reward after ``a_t`` (1 at the last step if solved then).
- ``next.done``: 1 at the last step of the episode.
- ``task``: the task's language instruction.

``meta/d2r.json`` beside lerobot's own metadata records the task name and how the data was made.
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "SUCCESS_KEY",
    "REWARD_KEY",
    "DONE_KEY",
    "STATE_KEY",
    "IMAGE_PREFIX",
    "SIDECAR",
    "demo_features",
    "write_lerobot_dataset",
    "open_lerobot_dataset",
    "read_sidecar",
    "write_sidecar",
]

SUCCESS_KEY = "next.success"
REWARD_KEY = "next.reward"
DONE_KEY = "next.done"
STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."
SIDECAR = "meta/d2r.json"

# SVT-AV1 (lerobot's default encoder) prints its whole configuration for every episode.
os.environ.setdefault("SVT_LOG", "1")


def demo_features(state_dim: int, action_dim: int, images: Mapping[str, int]) -> dict[str, dict]:
    """The lerobot ``features`` dict of a demo dataset.

    Args:
        state_dim: size of ``observation.state``.
        action_dim: size of ``action``.
        images: image feature suffix (``"corner2"``, ``"corner2_84"``) -> square size in pixels.
    """
    feats: dict[str, dict] = {
        STATE_KEY: {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
        SUCCESS_KEY: {"dtype": "bool", "shape": (1,), "names": None},
        REWARD_KEY: {"dtype": "float32", "shape": (1,), "names": None},
        DONE_KEY: {"dtype": "bool", "shape": (1,), "names": None},
    }
    for name, size in images.items():
        feats[IMAGE_PREFIX + name] = {
            "dtype": "video",
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        }
    return feats


def write_lerobot_dataset(
    out: str | Path,
    episodes: Iterable[Mapping[str, np.ndarray]],
    *,
    features: dict[str, dict],
    fps: int,
    instruction: str,
    robot_type: str | None = None,
    repo_id: str | None = None,
    rgb_encoder=None,
) -> Path:
    """Writes episodes into a new LeRobot v3.0 dataset with ``LeRobotDataset.create``.

    Args:
        out: the dataset folder; must not exist yet (lerobot refuses to overwrite).
        episodes: each a mapping from feature name to an array with one row per frame.

    Keyword Args:
        features: the lerobot features (see :func:`demo_features`).
        fps: frames per second of the recording.
        instruction: the language instruction stored as every frame's ``task``.
        robot_type: stored in ``meta/info.json``.
        repo_id: the dataset's repo id (default ``local/<folder name>``).
        rgb_encoder: a ``lerobot.configs.video.RGBEncoderConfig`` (lerobot's default: AV1, CRF 30).

    Returns:
        the dataset folder.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} already exists; LeRobot datasets are written into a new folder. Remove it first.")
    ds = LeRobotDataset.create(
        repo_id or f"local/{out.name}",
        fps=fps,
        features=features,
        root=out,
        robot_type=robot_type,
        use_videos=True,
        rgb_encoder=rgb_encoder,
    )
    n = 0
    for episode in episodes:
        lengths = {k: len(v) for k, v in episode.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"write_lerobot_dataset: episode {n} has columns of different lengths: {lengths}.")
        missing = set(features) - set(episode)
        if missing:
            raise ValueError(f"write_lerobot_dataset: episode {n} lacks the features {sorted(missing)}.")
        for t in range(next(iter(lengths.values()))):
            ds.add_frame({**{k: np.asarray(v[t]) for k, v in episode.items()}, "task": instruction})
        # lerobot's parallel encoding spawns a process pool, which re-imports the caller's __main__
        # (an unguarded script runs twice) and costs more than it saves on small clips.
        ds.save_episode(parallel_encoding=False)
        n += 1
    ds.finalize()
    return out


def write_sidecar(root: str | Path, provenance: Mapping[str, Any]) -> None:
    """Writes how a dataset was made to ``meta/d2r.json`` (lerobot ignores the file)."""
    (Path(root) / SIDECAR).write_text(json.dumps(dict(provenance), indent=2))


def open_lerobot_dataset(source: str | Path):
    """Opens a LeRobot dataset with lerobot's reader: a local folder, or a hub repo id.

    Args:
        source: a folder holding ``meta/info.json``, or ``"<user>/<name>"`` on the hub (read through
            lerobot's official API, which downloads into its cache).

    Raises:
        FileNotFoundError: a path that exists but is not a LeRobot dataset.
        ValueError: a dataset with no episodes.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(source)
    if path.exists():
        if not (path / "meta" / "info.json").is_file():
            raise FileNotFoundError(
                f"{path} is not a LeRobot dataset: meta/info.json is missing. Pass the dataset's root folder "
                "(the one holding meta/, data/ and videos/)."
            )
        # lerobot falls back to the hub when a local dataset has no data files: catch the empty case first
        if json.loads((path / "meta" / "info.json").read_text()).get("total_episodes", 0) == 0:
            raise ValueError(f"{path}: the dataset is empty (0 episodes). Record demos first, e.g. `d2r collect`.")
        return LeRobotDataset(f"local/{path.name}", root=path, return_uint8=True)
    if str(source).count("/") != 1 or str(source).startswith((".", "/")):
        raise FileNotFoundError(f"{source} is neither an existing folder nor a hub repo id '<user>/<name>'.")
    return LeRobotDataset(str(source), return_uint8=True)


def read_sidecar(root: str | Path) -> dict[str, Any]:
    """The provenance written by this project (``{}`` for datasets made elsewhere)."""
    path = Path(root) / SIDECAR
    return json.loads(path.read_text()) if path.is_file() else {}
