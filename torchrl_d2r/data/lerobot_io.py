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
    "dataset_features",
    "check_lerobot_files",
    "check_demos_source",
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
        raise FileExistsError(f"{out} already exists; LeRobot datasets are written into a new folder. Choose "
                              "another folder, or remove it (`d2r collect --overwrite` and "
                              "`d2r convert-robomimic --overwrite` replace a dataset).")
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


_FIX_CORRUPT = "Re-record the dataset (`d2r collect`, `d2r convert-robomimic`) or copy/download it again."


def _is_hub_id(source: str | Path) -> bool:
    text = str(source)
    return text.count("/") == 1 and not text.startswith((".", "/", "~")) and not Path(text).exists()


def _check_parquet(path: Path) -> None:
    import pyarrow.parquet as pq

    try:
        pq.ParquetFile(path)  # reads the footer: a truncated or foreign file fails here, not deep in `datasets`
    except Exception as err:  # pyarrow raises ArrowInvalid / OSError subclasses for every kind of damage
        raise ValueError(f"{path}: not a readable parquet file ({err}). It is probably truncated (an interrupted "
                         f"write or copy). {_FIX_CORRUPT}") from None


def check_lerobot_files(root: str | Path) -> dict:
    """Checks that a local folder holds a LeRobot v3 dataset whose metadata and tables can be read, naming the
    first file that is missing or damaged (instead of a traceback from deep inside ``datasets`` or lerobot).

    Checks ``meta/info.json`` (JSON with ``features`` and ``total_episodes``), every parquet file under
    ``meta/`` and ``data/`` (their footers: truncated files fail), and that every feature stored as video has
    its files. Video contents are checked when frames are decoded (:func:`~torchrl_d2r.data.read_demo_episodes`
    names the file then).

    Args:
        root: the dataset folder (the one holding ``meta/``, ``data/`` and ``videos/``).

    Returns:
        the parsed ``meta/info.json``.

    Raises:
        FileNotFoundError: the folder does not exist, or holds no LeRobot dataset.
        ValueError: a damaged file (named), or a dataset with no episodes.

    Examples:
        >>> check_lerobot_files("outputs/demos")  # doctest: +SKIP
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: the folder does not exist (or is not a folder). Pass the folder of a "
                                "LeRobot dataset, e.g. one written by `d2r collect --out`.")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        what = "is empty" if not any(root.iterdir()) else "holds no LeRobot dataset (no meta/info.json)"
        raise FileNotFoundError(f"{root} {what}. Pass the dataset's root folder (the one holding meta/, data/ and "
                                "videos/), e.g. one written by `d2r collect --out`.")
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{info_path}: not valid JSON ({err}); the dataset's metadata is damaged. "
                         f"{_FIX_CORRUPT}") from None
    missing = [k for k in ("features", "total_episodes") if not isinstance(info, dict) or k not in info]
    if missing:
        raise ValueError(f"{info_path}: not LeRobot metadata (no {', '.join(map(repr, missing))}). {_FIX_CORRUPT}")
    # lerobot falls back to the hub when a local dataset has no data files: catch the empty case first
    if not info["total_episodes"]:
        raise ValueError(f"{root}: the dataset is empty (0 episodes). Record demos first, e.g. `d2r collect`.")
    for sub in ("meta/episodes", "data"):
        files = sorted((root / sub).rglob("*.parquet")) if (root / sub).is_dir() else []
        if not files:
            raise ValueError(f"{root}: {sub}/ holds no parquet files, but meta/info.json lists "
                             f"{info['total_episodes']} episodes. {_FIX_CORRUPT}")
        for f in files:
            _check_parquet(f)
    if (root / "meta" / "tasks.parquet").is_file():
        _check_parquet(root / "meta" / "tasks.parquet")
    for key, feat in info["features"].items():
        if isinstance(feat, dict) and feat.get("dtype") == "video":
            folder = root / "videos" / key
            if not folder.is_dir() or not any(folder.rglob("*.mp4")):
                raise ValueError(f"{root}: the video feature {key!r} has no files under {folder}. {_FIX_CORRUPT}")
    return info


def check_demos_source(source: str | Path) -> None:
    """Checks a ``--demos`` value before anything reads it: a local folder with :func:`check_lerobot_files`; a
    hub id only for whether the hub can be reached at all (offline: a clear error, not a traceback).

    Args:
        source: a dataset folder or a hub repo id ``"<user>/<name>"``.

    Raises:
        FileNotFoundError: a missing or empty folder, one with no dataset, or a hub id while offline.
        ValueError: a damaged file (named).
    """
    if not str(source).strip():
        raise ValueError("`demos` is empty: give a LeRobot dataset folder (e.g. outputs/demos/metaworld_box-close, "
                         "from `d2r collect`) or a hub repo id <user>/<name>; an empty path is not taken to mean "
                         "the current directory.")
    if not _is_hub_id(source):
        check_lerobot_files(source)
        return
    from huggingface_hub import constants

    if constants.HF_HUB_OFFLINE:
        _open_hub_dataset(str(source))  # raises the offline error


def open_lerobot_dataset(source: str | Path):
    """Opens a LeRobot dataset with lerobot's reader: a local folder, or a hub repo id.

    Args:
        source: a folder holding ``meta/info.json``, or ``"<user>/<name>"`` on the hub (read through
            lerobot's official API, which downloads into its cache).

    Raises:
        FileNotFoundError: a folder that does not exist or is not a LeRobot dataset; a hub id that cannot be
            read (offline, or no such dataset).
        ValueError: a damaged file (named, see :func:`check_lerobot_files`), or a dataset with no episodes.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(source)
    if not _is_hub_id(source):
        check_lerobot_files(path)
        try:
            return LeRobotDataset(f"local/{path.name}", root=path, return_uint8=True)
        except (OSError, ValueError) as err:  # damage the checks above do not see (pyarrow, datasets errors)
            if isinstance(err, FileNotFoundError):
                raise
            raise ValueError(f"{path}: lerobot could not read the dataset ({type(err).__name__}: "
                             f"{str(err)[:300]}). {_FIX_CORRUPT}") from err
    return _open_hub_dataset(str(source))


def dataset_features(source: str | Path) -> dict[str, dict]:
    """The lerobot ``features`` of a dataset (``ds.meta.features``) without opening it: a local folder's
    ``meta/info.json`` (checked by :func:`check_lerobot_files`, read by lerobot's ``load_info``), or a hub
    dataset's metadata through lerobot.

    Opening a dataset (:func:`open_lerobot_dataset`) loads its episode table and data files (about a second for
    20 episodes), which a question about its cameras does not need.

    Args:
        source: a dataset folder or a hub repo id ``"<user>/<name>"``.

    Raises:
        FileNotFoundError, ValueError: as :func:`open_lerobot_dataset`.
    """
    if _is_hub_id(source):
        return open_lerobot_dataset(source).meta.features
    from lerobot.datasets.io_utils import load_info

    check_lerobot_files(source)
    return load_info(Path(source)).features  # lerobot's own parse (shapes as tuples), as ``ds.meta.features``


def _open_hub_dataset(repo_id: str):
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError, OfflineModeIsEnabled, RepositoryNotFoundError
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    local = "If it is a local folder, check the path (it does not exist here)."
    if constants.HF_HUB_OFFLINE:
        raise FileNotFoundError(
            f"{repo_id}: not a local folder, so it was taken as a Hugging Face hub dataset id, but the hub is "
            "offline here (HF_HUB_OFFLINE is set). Download it where there is network (`hf download "
            f"{repo_id} --repo-type dataset --local-dir DIR`) and pass DIR. {local}")
    try:
        return LeRobotDataset(repo_id, return_uint8=True)
    except RepositoryNotFoundError:
        raise FileNotFoundError(f"{repo_id}: no such dataset on the Hugging Face hub (or it is private). "
                                f"{local}") from None
    except (OfflineModeIsEnabled, HfHubHTTPError, OSError) as err:
        raise FileNotFoundError(f"{repo_id}: not a local folder, and reading it from the Hugging Face hub failed "
                                f"({type(err).__name__}: {str(err)[:200]}). {local}") from None


def read_sidecar(root: str | Path) -> dict[str, Any]:
    """The provenance written by this project (``{}`` for datasets made elsewhere)."""
    path = Path(root) / SIDECAR
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err}). It only records how the dataset was made: fix it, or "
                         "delete it and pass the `camera` (and the task's settings) yourself.") from None
