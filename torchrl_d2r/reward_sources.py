"""Reward sources by name, and the training env that carries one with its :class:`RewardHackingMonitor`.

A reward source is what pays the RL agent: ``gt`` (the simulator's sparse success), ``vlm`` (a registered reward
model, :mod:`torchrl_d2r.critics.registry`, on a VLM backend), ``premature`` / ``strict`` (confusion-model rewards
with known error rates). :func:`make_reward_env` builds the env of any of them from a recipe's ``reward`` config
(a mapping: a hydra ``DictConfig`` or a ``dict``); the ``vlm`` source builds its reward model through the registry,
so a newly registered model is usable here by name with no change to this module.

This module sits above ``envs``, ``transforms``, ``critics``, ``data`` and ``vlm``: it is the one place that
knows both the reward model and the env, so it computes the frames the env renders for it
(:func:`~torchrl_d2r.frame_indices.subsample_indices`) and hands them to :func:`~torchrl_d2r.envs.make_env`.
"""
from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torchrl.envs import Compose, EnvBase

from torchrl_d2r.envs import get_task_info, make_env
from torchrl_d2r.frame_indices import subsample_indices
from torchrl_d2r.transforms import (REWARD_TIMINGS, ConfusionModelReward, RewardHackingMonitor,
                                    SeedingTransformedEnv, VLMRewardTransform)

__all__ = ["REWARD_SOURCES", "reward_timing", "vlm_reward_transform", "make_reward_env", "reward_monitor"]


def reward_timing(reward: Mapping[str, Any]) -> str:
    """``reward.mode``: ``"episode_end"`` (default; the paper's RL setup) or ``"per_step"`` (its motivating
    example, Fig. 2, where the reward model is asked at every step)."""
    mode = reward.get("mode", None) or "episode_end"
    if mode not in REWARD_TIMINGS:
        raise ValueError(f"reward.mode must be one of {REWARD_TIMINGS}, got {mode!r}.")
    return mode


def vlm_reward_transform(reward: Mapping[str, Any], *, task: str,
                         demos: str | Path | None = None) -> VLMRewardTransform:
    """The ``vlm`` reward source's transform: the registered reward model ``reward.model`` (default
    ``vlm-sd``, :func:`~torchrl_d2r.critics.registry.reward_model_names`) built from ``reward``'s options.

    What the model reads (:class:`~torchrl_d2r.critics.registry.RewardModelConfig`) decides what is read here:
    its text is ``reward.instruction`` or ``reward.best_json``'s, else its default (VLM-SD: the paper's generic
    instruction; the baselines: the task description); a model that reads a demo gets demo
    ``reward.demo_index`` of ``demos`` (every demo for one that reads them all); one on a VLM runs on the
    backend ``reward.critic`` (a model id, folder or server URL). Every other key of ``reward`` that names one
    of the model's options (e.g. ``threshold``, ``s3d_weights``) is passed to its config.

    Args:
        reward: a recipe's ``reward`` config (see :func:`make_reward_env`).

    Keyword Args:
        task: the task name (its description is the baselines' text).
        demos: the demo dataset (a LeRobot folder or hub id).
    """
    from torchrl_d2r.critics.registry import get_reward_model
    from torchrl_d2r.vlm import AnswerRule, make_backend

    name = reward.get("model") or "vlm-sd"
    entry = get_reward_model(name)
    options = {k: reward[k] for k in entry.config_class.options() if reward.get(k) is not None}
    config = entry.config(**options)
    task_text = get_task_info(task).instruction
    instruction = reward.get("instruction")
    if reward.get("best_json"):
        instruction = json.loads(Path(reward["best_json"]).read_text())["instruction"]
    if not instruction:
        instruction = config.default_text(task_text)
    if config.needs_backend and not reward.get("critic"):
        raise ValueError(f"reward.source=vlm with reward.model={name} needs reward.critic (a model id, folder or "
                         "server URL of its VLM).")
    demo, demo_list = None, None
    if config.demos != "none":
        if not demos:
            raise ValueError(f"reward.model={name} needs the demos (demos.path) for its in-context demonstration.")
        from torchrl_d2r.data import read_demo_episodes
        from torchrl_d2r.data.lerobot_io import read_sidecar

        camera = read_sidecar(demos).get("critic_camera", "corner2")
        index = int(reward.get("demo_index") or 0)
        # a model that reads one demo gets only that one decoded; one that reads them all (RoboCLIP's
        # normalization) gets every demo
        wanted = None if config.demos == "all" else [index]
        episodes = read_demo_episodes(demos, cameras=[camera], episodes=wanted, progress=False)
        demo = episodes[index if wanted is None else 0].images[camera]
        demo_list = [e.images[camera] for e in episodes]
    from torchrl_d2r.critics.presets import resolve_instruction

    backend = make_backend(reward["critic"]) if config.needs_backend else None
    model = config.build(backend=backend, instruction=resolve_instruction(instruction), demo=demo,
                         demos=demo_list)
    # how a malformed answer counts (torchrl_d2r.vlm.AnswerRule): "official" (default) pays no success
    model.answer_rule = AnswerRule.of(reward.get("answer_rule"))
    return VLMRewardTransform(model, mode=reward_timing(reward))


def _gt_env(task: str, reward: Mapping[str, Any], *, monitor: RewardHackingMonitor, env_kwargs: dict,
            demos=None) -> EnvBase:
    per_step = reward_timing(reward) == "per_step"
    return SeedingTransformedEnv(make_env(task, reward_mode="gt_step" if per_step else "gt_sparse", **env_kwargs),
                                 monitor)


def _vlm_env(task: str, reward: Mapping[str, Any], *, monitor: RewardHackingMonitor, env_kwargs: dict,
             demos=None) -> EnvBase:
    transform = vlm_reward_transform(reward, task=task, demos=demos)
    # an episode-end reward model reads k known frames: the env renders its camera only there (same reward)
    k = transform.critic.num_frames
    on_demand = reward.get("render_on_demand", True) and transform.mode == "episode_end" and k is not None
    frames: Any = "all"
    if on_demand:
        max_steps = env_kwargs.get("max_steps") or get_task_info(task).max_steps  # make_env's default
        frames = subsample_indices(max_steps + 1, k)
    base = make_env(task, reward_mode="none", critic_pixels=True, critic_frames=frames, **env_kwargs)
    return SeedingTransformedEnv(base, Compose(transform, monitor))


def _confusion_env(task: str, reward: Mapping[str, Any], *, monitor: RewardHackingMonitor, env_kwargs: dict,
                   demos=None) -> EnvBase:
    progress = reward.get("progress_key", None) or "grasp_success"
    base = make_env(task, reward_mode="none", info_keys=(progress,), **env_kwargs)
    confusion = ConfusionModelReward(reward["source"], in_keys=["success", ("info", progress)],
                                     fp_rate=reward.get("fp_rate", 1.0), fn_rate=reward.get("fn_rate", 0.31),
                                     progress_below=reward.get("progress_below"), mode=reward_timing(reward),
                                     seed=env_kwargs["seed"])
    # env.set_seed(s) reseeds the confusion model's draws too (ParallelEnv workers differ); without it: seed=seed
    return SeedingTransformedEnv(base, Compose(confusion, monitor))


_BUILDERS: dict[str, Callable[..., EnvBase]] = {"gt": _gt_env, "vlm": _vlm_env, "premature": _confusion_env,
                                                "strict": _confusion_env}

#: the reward sources :func:`make_reward_env` builds.
REWARD_SOURCES = tuple(_BUILDERS)


def make_reward_env(task: str, reward: Mapping[str, Any], *, max_steps: int | None = None, seed: int = 0,
                    pixels: bool = False, policy_size: int = 84, shadows: bool = True,
                    demos: str | Path | None = None) -> EnvBase:
    """The training env: ``task`` with the reward source ``reward.source`` and a :class:`RewardHackingMonitor`.

    Args:
        task: e.g. ``"metaworld/box-close"``.
        reward: a config with ``source`` in :data:`REWARD_SOURCES`: ``gt`` (sparse GT at episode end), ``vlm``
            (the reward model ``model``, any registered one, default ``vlm-sd``, on the VLM ``critic`` (model id /
            folder / URL); ``instruction`` or ``best_json``; ``render_on_demand`` (default on) renders the
            reward-model camera only at the frames it reads; see :func:`vlm_reward_transform`), ``premature`` /
            ``strict`` (confusion-model rewards with ``fp_rate`` / ``fn_rate``; ``progress_key``, default
            ``grasp_success``, is the MetaWorld info flag that makes a failed episode a premature false
            positive — coffee-push never reports ``grasp_success`` on a push, ``near_object`` fits it;
            ``progress_below`` reads a distance key instead, e.g. drawer-open's ``obj_to_target`` < 0.1: the
            drawer more than half open).
            ``mode`` (see :func:`reward_timing`): ``episode_end`` (default) rewards the last step only;
            ``per_step`` rewards every step (``gt``: the success flag; ``vlm``: the clip so far; the confusion
            models: that step's state) and the monitor then counts every step.

    Keyword Args:
        max_steps, seed, pixels, policy_size, shadows: see :func:`~torchrl_d2r.envs.make_env`.
        demos: the demo dataset (the demo a reward model such as ``icl`` / ``gvl`` reads).

    Examples:
        >>> env = make_reward_env("metaworld/drawer-open", {"source": "strict", "fn_rate": 0.3}, max_steps=5)
        >>> reward_monitor(env).rates()["episodes"]
        0
    """
    source = reward.get("source")
    if source not in _BUILDERS:
        raise ValueError(f"unknown reward source {source!r}; use one of {REWARD_SOURCES}.")
    env_kwargs = dict(max_steps=max_steps, seed=seed, pixels=pixels, policy_size=policy_size, shadows=shadows)
    monitor = RewardHackingMonitor(every_step=reward_timing(reward) == "per_step")
    return _BUILDERS[source](task, reward, monitor=monitor, env_kwargs=env_kwargs, demos=demos)


def reward_monitor(env: EnvBase) -> RewardHackingMonitor:
    """The monitor inside a :func:`make_reward_env` env."""
    transform = env.transform
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    return next(t for t in parts if isinstance(t, RewardHackingMonitor))
