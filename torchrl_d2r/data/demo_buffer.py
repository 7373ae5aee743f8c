"""The demos as TorchRL transitions: a replay buffer (torchrl's ``LeRobotExperienceReplay``) or one flat
TensorDict, with the keys the project's envs write."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_d2r.data.demos import camera_name, read_demo_episodes
from torchrl_d2r.data.lerobot_io import STATE_KEY, SUCCESS_KEY

__all__ = ["DEFAULT_BUFFER_KEY_MAP", "load_demo_buffer", "read_demo_transitions"]


# LeRobot feature -> the key our envs (torchrl_d2r.envs) write, so demo samples and online samples
# share one layout.
DEFAULT_BUFFER_KEY_MAP = {"state": "observation", "critic": "critic_pixels", "policy": "pixels"}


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
        a :class:`~torchrl_d2r.data.demo_replay_buffer.DemoReplayBuffer`.
    """
    # torchrl.data.datasets takes seconds to import (2.8 s measured on 2 busy cores): loaded when a buffer is built
    from torchrl_d2r.data.demo_replay_buffer import DemoReplayBuffer

    columns, key_map = _demo_columns(
        source, critic_camera=critic_camera, policy_camera=policy_camera, episodes=episodes, progress=progress,
        frame_size=frame_size, success_key=success_key, success_last_k=success_last_k,
        success_reward_above=success_reward_above)
    return DemoReplayBuffer.from_columns(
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
