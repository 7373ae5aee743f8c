"""Reward sources by name, and the training env that carries one with its :class:`RewardHackingMonitor`.

A reward source is what pays the RL agent: ``gt`` (the simulator's sparse success), ``vlm`` (a registered reward
model, :mod:`torchrl_d2r.critics.registry`, on a VLM backend), ``premature`` / ``strict`` / ``confusion``
(confusion-model rewards with known error rates). :func:`make_reward_env` builds the env of any of them from a typed
:class:`RewardSourceConfig` or a recipe's ``reward`` mapping (a hydra ``DictConfig`` or a ``dict``); the ``vlm``
source builds its reward model through the registry, so a newly registered model is usable here by name with no
change to this module.

This module sits above ``envs``, ``transforms``, ``critics``, ``data`` and ``vlm``: it is the one place that
knows both the reward model and the env, so it computes the frames the env renders for it
(:func:`~torchrl_d2r.frame_indices.subsample_indices`) and hands them to :func:`~torchrl_d2r.envs.make_env`.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl.envs import Compose, EnvBase

from torchrl_d2r.critics.best_json import read_best_instruction
from torchrl_d2r.critics.presets import resolve_instruction
from torchrl_d2r.critics.registry import get_reward_model, reward_model_names
from torchrl_d2r.data import read_demo_episodes
from torchrl_d2r.data.lerobot_io import read_sidecar
from torchrl_d2r.envs import get_task_info, make_env
from torchrl_d2r.frame_indices import subsample_indices
from torchrl_d2r.transforms import (
    REWARD_TIMINGS,
    ConfusionModelReward,
    RewardHackingMonitor,
    SeedingTransformedEnv,
    VLMRewardTransform,
)
from torchrl_d2r.vlm import ANSWER_RULES, AnswerRule, make_backend
from torchrl_d2r.vlm.base import DEFAULT_ANSWER_RULE

__all__ = ["REWARD_SOURCES", "RewardSourceConfig", "reward_timing", "vlm_reward_transform", "make_reward_env",
           "reward_transform", "reward_monitor"]


@dataclass(kw_only=True)
class RewardSourceConfig:
    """What pays the RL agent: a recipe's ``reward`` config, typed (:meth:`of` reads the recipes' mapping).

    Keyword Args:
        source: one of :data:`REWARD_SOURCES`.
        mode: ``"episode_end"`` (the paper's RL: the last step only) or ``"per_step"`` (every step).
        fp_rate: ``premature`` / ``confusion``: P(pay) on a failed episode that made progress.
        fn_rate: ``strict`` / ``confusion``: P(miss) on a success.
        progress_key: ``premature`` / ``confusion``: the MetaWorld info key of "progress" (coffee-push:
            ``near_object``).
        progress_below: ``premature`` / ``confusion``: read ``progress_key`` as a distance, progress = value < this.
        model: ``vlm``: a registered reward model (:func:`~torchrl_d2r.critics.registry.reward_model_names`).
        critic: ``vlm``: its VLM backend (a model id, folder or server URL; ``make_backend``'s string).
        instruction: ``vlm``: the text it reads (default: the model's, see
            :meth:`~torchrl_d2r.critics.registry.RewardModelConfig.default_text`; ``"preset:NAME"`` works).
        best_json: ``vlm``: read the instruction from an optimize run's ``best.json``.
        demo_index: ``vlm``: the demo a model that reads one gets.
        render_on_demand: ``vlm``: render the reward-model camera only at the frames an episode-end model reads.
        answer_rule: ``vlm``: what a malformed answer means (``official`` / ``renormalize``).
        label_in: ``vlm``: who asks the reward model at an episode's end when collecting: ``worker`` (the env's
            transform) or ``trainer`` (the recipe labels each batch's finished episodes in one call,
            :class:`~torchrl_d2r.rl.collectors.EpisodeLabelingCollector`; the workers never wait for the VLM).
        options: ``vlm``: the reward model's own options (e.g. ``threshold``, ``s3d_weights``).
    """

    source: str = "gt"
    mode: str = "episode_end"
    fp_rate: float = 1.0
    fn_rate: float = 0.31
    progress_key: str = "grasp_success"
    progress_below: float | None = None
    model: str = "vlm-sd"
    critic: str | None = None
    instruction: str | None = None
    best_json: str | None = None
    demo_index: int = 0
    render_on_demand: bool = True
    answer_rule: str = DEFAULT_ANSWER_RULE
    label_in: str = "worker"
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source not in _BUILDERS:
            raise ValueError(f"unknown reward source {self.source!r}; use one of {REWARD_SOURCES}.")
        if self.mode not in REWARD_TIMINGS:
            raise ValueError(f"reward.mode must be one of {REWARD_TIMINGS}, got {self.mode!r}.")
        if self.answer_rule not in ANSWER_RULES:
            raise ValueError(f"reward.answer_rule must be one of {ANSWER_RULES}, got {self.answer_rule!r}.")

    @classmethod
    def of(cls, reward: RewardSourceConfig | Mapping[str, Any]) -> RewardSourceConfig:
        """From a recipe's ``reward`` mapping (a hydra ``DictConfig`` or a ``dict``): a key left ``None`` takes
        the default; a key that is no field but one of a registered reward model's options goes to
        ``options``; any other key is an error naming the valid ones."""
        if isinstance(reward, RewardSourceConfig):
            return reward

        fields = {f.name for f in dataclasses.fields(cls)} - {"options"}
        model_options = {o for n in reward_model_names() for o in get_reward_model(n).config_class.options()}
        known, options = {}, dict(reward.get("options") or {})
        for key in reward:
            value = reward[key]
            if key == "options" or value is None:
                continue
            if key in fields:
                known[key] = value
            elif key in model_options:
                options[key] = value
            else:
                raise ValueError(f"reward.{key} is not a reward setting: use one of {sorted(fields)} or a reward "
                                 f"model's option ({sorted(model_options)}).")
        return cls(**known, options=options)


def reward_timing(reward: RewardSourceConfig | Mapping[str, Any]) -> str:
    """``reward.mode``: ``"episode_end"`` (default; the paper's RL setup) or ``"per_step"`` (its motivating
    example, Fig. 2, where the reward model is asked at every step)."""
    mode = (reward.mode if isinstance(reward, RewardSourceConfig) else reward.get("mode", None)) or "episode_end"
    if mode not in REWARD_TIMINGS:
        raise ValueError(f"reward.mode must be one of {REWARD_TIMINGS}, got {mode!r}.")
    return mode


def vlm_reward_transform(reward: RewardSourceConfig | Mapping[str, Any], *, task: str,
                         demos: str | Path | None = None) -> VLMRewardTransform:
    """The ``vlm`` reward source's transform: the registered reward model ``reward.model`` (default
    ``vlm-sd``, :func:`~torchrl_d2r.critics.registry.reward_model_names`) built from ``reward.options``.

    What the model reads (:class:`~torchrl_d2r.critics.registry.RewardModelConfig`) decides what is read here:
    its text is ``reward.instruction`` or ``reward.best_json``'s, else its default (VLM-SD: the paper's generic
    instruction; the baselines: the task description); a model that reads a demo gets demo
    ``reward.demo_index`` of ``demos`` (every demo for one that reads them all); one on a VLM runs on the
    backend ``reward.critic`` (a model id, folder or server URL). The options that name one of the model's
    (e.g. ``threshold``, ``s3d_weights``) go to its config; the others belong to other models.

    Args:
        reward: the reward source (:class:`RewardSourceConfig`, or a recipe's ``reward`` mapping).

    Keyword Args:
        task: the task name (its description is the baselines' text).
        demos: the demo dataset (a LeRobot folder or hub id).
    """

    reward = RewardSourceConfig.of(reward)
    name = reward.model
    entry = get_reward_model(name)
    taken = entry.config_class.options()
    config = entry.config(**{k: v for k, v in reward.options.items() if k in taken})
    task_text = get_task_info(task).instruction
    instruction = reward.instruction
    if reward.best_json:
        instruction = read_best_instruction(reward.best_json)
    if not instruction:
        instruction = config.default_text(task_text)
    if config.needs_backend and not reward.critic:
        raise ValueError(f"reward.source=vlm with reward.model={name} needs reward.critic (a model id, folder or "
                         "server URL of its VLM).")
    demo, demo_list = None, None
    if config.demos != "none":
        if not demos:
            raise ValueError(f"reward.model={name} needs the demos (demos.path) for its in-context demonstration.")

        camera = read_sidecar(demos).get("critic_camera", "corner2")
        index = int(reward.demo_index)
        # a model that reads one demo gets only that one decoded; one that reads them all (RoboCLIP's
        # normalization) gets every demo
        wanted = None if config.demos == "all" else [index]
        episodes = read_demo_episodes(demos, cameras=[camera], episodes=wanted, progress=False)
        demo = episodes[index if wanted is None else 0].images[camera]
        demo_list = [e.images[camera] for e in episodes]
    backend = make_backend(reward.critic) if config.needs_backend else None
    model = config.build(backend=backend, instruction=resolve_instruction(instruction), demo=demo,
                         demos=demo_list)
    # how a malformed answer counts (torchrl_d2r.vlm.AnswerRule): "official" (default) pays no success
    model.answer_rule = AnswerRule.of(reward.answer_rule)
    return VLMRewardTransform(model, mode=reward.mode)


def _gt_env(task: str, reward: RewardSourceConfig, *, env_kwargs: dict, demos=None) -> tuple[EnvBase, list]:
    return make_env(task, reward_mode="gt_step" if reward.mode == "per_step" else "gt_sparse", **env_kwargs), []


def _vlm_env(task: str, reward: RewardSourceConfig, *, env_kwargs: dict, demos=None) -> tuple[EnvBase, list]:
    transform = vlm_reward_transform(reward, task=task, demos=demos)
    # an episode-end reward model reads k known frames: the env renders its camera only there (same reward)
    k = transform.critic.num_frames
    frames: Any = "all"
    if reward.render_on_demand and transform.mode == "episode_end" and k is not None:
        max_steps = env_kwargs.get("max_steps") or get_task_info(task).max_steps  # make_env's default
        frames = subsample_indices(max_steps + 1, k)
    return make_env(task, reward_mode="none", critic_pixels=True, critic_frames=frames, **env_kwargs), [transform]


def _confusion_env(task: str, reward: RewardSourceConfig, *, env_kwargs: dict,
                   demos=None) -> tuple[EnvBase, list]:
    progress = reward.progress_key
    base = make_env(task, reward_mode="none", info_keys=(progress,), **env_kwargs)
    # env.set_seed(s) reseeds the confusion model's draws too (ParallelEnv workers differ); without it: seed=seed
    confusion = ConfusionModelReward(reward.source, in_keys=["success", ("info", progress)], fp_rate=reward.fp_rate,
                                     fn_rate=reward.fn_rate, progress_below=reward.progress_below,
                                     mode=reward.mode, seed=env_kwargs["seed"])
    return base, [confusion]


#: reward source -> (base env, its reward transforms)
_BUILDERS: dict[str, Callable[..., tuple[EnvBase, list]]] = {"gt": _gt_env, "vlm": _vlm_env,
                                                             "premature": _confusion_env, "strict": _confusion_env,
                                                             "confusion": _confusion_env}

#: the reward sources :func:`make_reward_env` builds.
REWARD_SOURCES = tuple(_BUILDERS)


def make_reward_env(task: str, reward: RewardSourceConfig | Mapping[str, Any], *, max_steps: int | None = None,
                    seed: int = 0, pixels: bool = False, policy_size: int = 84, shadows: bool = True,
                    demos: str | Path | None = None,
                    critic_frames: tuple[int | None, bool] | None = None) -> EnvBase:
    """The training env: ``task`` with the reward source ``reward.source`` and a :class:`RewardHackingMonitor`.

    Args:
        task: e.g. ``"metaworld/box-close"``.
        reward: a :class:`RewardSourceConfig`, or a recipe's ``reward`` mapping with its fields
            (:meth:`RewardSourceConfig.of`): ``source`` in :data:`REWARD_SOURCES` — ``gt`` (sparse GT at
            episode end), ``vlm`` (the registered reward model ``model``, default ``vlm-sd``, on the VLM
            ``critic``; ``render_on_demand`` (default on) renders the reward-model camera only at the frames it
            reads; see :func:`vlm_reward_transform`), ``premature`` / ``strict`` / ``confusion``
            (confusion-model rewards with ``fp_rate`` / ``fn_rate``; ``progress_key``, default ``grasp_success``, is the
            MetaWorld info flag that makes a failed episode a premature false positive — coffee-push never reports
            ``grasp_success`` on a push, ``near_object`` fits it; ``progress_below`` reads a distance key
            instead, e.g. drawer-open's ``obj_to_target`` < 0.1: the drawer more than half open).
            ``mode`` (see :func:`reward_timing`): ``episode_end`` (default) rewards the last step only;
            ``per_step`` rewards every step (``gt``: the success flag; ``vlm``: the clip so far; the confusion
            models: that step's state) and the monitor then counts every step.

    Keyword Args:
        max_steps, seed, pixels, policy_size, shadows: see :func:`~torchrl_d2r.envs.make_env`.
        demos: the demo dataset (the demo a reward model such as ``icl`` / ``gvl`` reads).
        critic_frames: ``vlm`` only: ``(num_frames, on_demand)`` of the trainer's reward model builds the env of
            a collector worker whose episodes the trainer labels (``reward.label_in=trainer``): the reward-model
            camera, rendered where that model reads it, and no reward model or monitor in the env (no model
            loaded, no server client); the trainer's :class:`~torchrl_d2r.rl.collectors.EpisodeLabelingCollector`
            labels and counts its episodes.

    Examples:
        >>> env = make_reward_env("metaworld/drawer-open", RewardSourceConfig(source="strict"), max_steps=5)
        >>> reward_monitor(env).rates()["episodes"]
        0
    """
    reward = RewardSourceConfig.of(reward)
    env_kwargs = dict(max_steps=max_steps, seed=seed, pixels=pixels, policy_size=policy_size, shadows=shadows)
    if critic_frames is not None:
        if reward.source != "vlm":
            raise ValueError(f"make_reward_env: critic_frames is for reward.source=vlm with label_in=trainer, got "
                             f"source={reward.source!r}.")
        k, on_demand = critic_frames
        frames: Any = "all"
        if on_demand:
            frames = subsample_indices((max_steps or get_task_info(task).max_steps) + 1, k or 5)
        base = make_env(task, reward_mode="none", critic_pixels=True, critic_frames=frames, **env_kwargs)
        return SeedingTransformedEnv(base, Compose())
    base, transforms = _BUILDERS[reward.source](task, reward, env_kwargs=env_kwargs, demos=demos)
    monitor = RewardHackingMonitor(every_step=reward.mode == "per_step")
    return SeedingTransformedEnv(base, Compose(*transforms, monitor) if transforms else monitor)


def reward_monitor(env: EnvBase) -> RewardHackingMonitor:
    """The monitor inside a :func:`make_reward_env` env."""
    transform = env.transform
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    return next(t for t in parts if isinstance(t, RewardHackingMonitor))


def reward_transform(env: EnvBase) -> VLMRewardTransform | None:
    """The VLM reward transform inside a :func:`make_reward_env` env (``None`` for the other reward sources)."""
    transform = env.transform
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    return next((t for t in parts if isinstance(t, VLMRewardTransform)), None)
