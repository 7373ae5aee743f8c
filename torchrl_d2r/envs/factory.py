"""``make_env``: a task name to a TorchRL environment."""
from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Literal

import torch
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv

from torchrl_d2r.envs._base import CameraConfig, RewardMode
from torchrl_d2r.envs.metaworld import MetaWorldEnv
from torchrl_d2r.envs.robosuite import RobosuiteEnv
from torchrl_d2r.envs.tasks import get_task_info
from torchrl_d2r.frame_indices import subsample_indices

__all__ = ["make_env", "make_batched_env"]


def make_env(
    task: str,
    *,
    reward_mode: RewardMode = "none",
    max_steps: int | None = None,
    action_repeat: int | None = None,
    pixels: bool = False,
    policy_camera: str | None = None,
    policy_size: int = 84,
    critic_pixels: bool = False,
    critic_camera: str | None = None,
    critic_size: int = 224,
    shadows: bool = True,
    reflections: bool = True,
    info_keys: tuple[str, ...] = (),
    critic_frames: Literal["all"] | Sequence[int] = "all",
    critic_num_frames: int | None = None,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> EnvBase:
    """Builds a task as a fixed-length TorchRL environment.

    Args:
        task: ``"metaworld/<name>"`` (``assembly``, ``box-close``, ``coffee-push``, ``stick-pull``
            or any other MetaWorld v3 task) or ``"robosuite/can"`` / ``"robosuite/square"``.

    Keyword Args:
        reward_mode: ``"none"`` (0, for a reward transform to fill in), ``"gt_sparse"`` (1 at the
            last step if solved then) or ``"gt_step"`` (the success signal at every step).
        max_steps: episode length in policy steps (default: MetaWorld 100, can 200, square 300).
        action_repeat: simulator steps per policy step (default: MetaWorld 2, robosuite 1).
        pixels: add the policy image ``"pixels"``.
        policy_camera: its camera (default: the critic camera of the task).
        policy_size: its size (84 or 96 in IBRL).
        critic_pixels: add the critic image ``"critic_pixels"``.
        critic_camera: its camera (default ``corner2`` for MetaWorld, ``agentview`` for robosuite,
            as in the official Demo2Reward code).
        critic_size: its size (224 in the paper).
        shadows: render shadows (on by default: turning them off changes what a VLM sees).
        reflections: render reflections (on by default, same reason).
        info_keys: MetaWorld diagnostics exposed as ``("info", key)`` (e.g. ``("grasp_success",)``, which the
            ``premature`` confusion-model reward reads).
        critic_frames: ``"all"`` renders the reward-model camera at every step; step counts (frame indices of
            the ``max_steps + 1`` frames of an episode) render it only there (zeros elsewhere) — for an
            episode-end reward model that reads k frames,
            :func:`~torchrl_d2r.frame_indices.subsample_indices` ``(max_steps + 1, k)`` gives the same reward
            with much faster collection (:func:`~torchrl_d2r.rl.reward_sources.make_reward_env` computes them from
            its reward model). ``"episode_end"`` is a deprecated spelling of those indices for
            ``critic_num_frames`` (default 5) frames.
        critic_num_frames: deprecated, with ``critic_frames="episode_end"`` only.
        seed: seeds the task's initial-state sampling.
        device: output device.

    Raises:
        ValueError: for an unknown task or camera, listing the valid ones.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = make_env("metaworld/box-close", reward_mode="gt_sparse", seed=0)
        >>> check_env_specs(env)
        >>> env.close()
    """
    info = get_task_info(task)
    critic_cam = critic_camera or info.critic_camera
    policy_cam = CameraConfig(policy_camera or critic_cam, policy_size) if pixels else None
    critic = CameraConfig(critic_cam, critic_size) if critic_pixels else None
    if not pixels and policy_camera is not None:
        raise ValueError("make_env: policy_camera was given but pixels=False; pass pixels=True to add the policy "
                         "image.")
    if not critic_pixels and critic_camera is not None:
        raise ValueError(
            "make_env: critic_camera was given but critic_pixels=False; pass critic_pixels=True to add it."
        )
    common = dict(
        reward_mode=reward_mode,
        max_steps=max_steps or info.max_steps,
        action_repeat=action_repeat or info.action_repeat,
        policy_camera=policy_cam,
        critic_camera=critic,
        shadows=shadows,
        reflections=reflections,
        device=device,
    )
    if info.suite == "metaworld":
        env = MetaWorldEnv(info.scene, seed=seed, info_keys=tuple(info_keys), **common)
    else:
        if info_keys:
            raise ValueError(f"make_env: info_keys are only available for MetaWorld tasks, not {task!r}.")

        env = RobosuiteEnv(info.scene, seed=seed, **common)
    env.task = info.name
    env.instruction = info.instruction
    if critic_num_frames is not None and critic_frames != "episode_end":
        raise ValueError("make_env: critic_num_frames only goes with the deprecated critic_frames='episode_end'; "
                         "pass the frame indices instead, critic_frames=subsample_indices(max_steps + 1, k) "
                         "(torchrl_d2r.frame_indices).")
    if isinstance(critic_frames, str):
        if critic_frames not in ("all", "episode_end"):
            raise ValueError(f"make_env: critic_frames must be 'all' or step counts (e.g. "
                             f"torchrl_d2r.frame_indices.subsample_indices(max_steps + 1, 5)), got {critic_frames!r}.")
        if critic_frames == "episode_end":
            # the env does not know which reward model reads it: the caller (make_reward_env) does
            warnings.warn("make_env(critic_frames='episode_end') is deprecated: pass the reward model's frame "
                          "indices, critic_frames=torchrl_d2r.frame_indices.subsample_indices(max_steps + 1, k).",
                          DeprecationWarning, stacklevel=2)
            env.render_critic_only_at(subsample_indices(env.max_steps + 1, critic_num_frames or 5))
    else:
        env.render_critic_only_at(critic_frames)
    return env


def make_batched_env(task: str, num_envs: int, *, parallel: bool = True, seed: int | None = None, **kwargs) -> EnvBase:
    """``num_envs`` copies of :func:`make_env` in a :class:`~torchrl.envs.ParallelEnv` or
    :class:`~torchrl.envs.SerialEnv`.

    Worker ``i`` is seeded with ``seed + i``. Parallel workers are started with ``spawn``: with
    ``fork`` a worker hangs if the parent already holds an EGL context.

    Args:
        task: see :func:`make_env`.
        num_envs: number of environments.

    Keyword Args:
        parallel: one process per env (``ParallelEnv``) or all in this process (``SerialEnv``).
        seed: base seed.
        **kwargs: passed to :func:`make_env`.
    """
    fns = [
        functools.partial(make_env, task, seed=None if seed is None else seed + i, **kwargs) for i in range(num_envs)
    ]
    if parallel:
        return ParallelEnv(num_envs, fns, mp_start_method="spawn")
    return SerialEnv(num_envs, fns)
