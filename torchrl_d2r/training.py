"""Pieces the IBRL and RLPD recipes share: the env with its reward source, demo transitions, evaluation."""
from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_d2r.envs import make_env
from torchrl_d2r.transforms import (REWARD_TIMINGS, ConfusionModelReward, RewardHackingMonitor,
                                    SeedingTransformedEnv, TimeFeature, VLMRewardTransform)

__all__ = ["REWARD_SOURCES", "augment_pixels", "optimize_step", "make_reward_env", "transition_keys",
           "demo_transitions", "to_training_data",
           "evaluate_success", "evaluate_policy", "EpisodeLog", "reward_monitor", "reward_transform", "batch_metrics",
           "log_metrics",
           "make_recipe_env",
           "start_run", "finish_run", "warm_up", "check_demo_actions", "make_recipe_demos",
           "make_recipe_transitions", "REWARD_TIMINGS", "reward_timing", "recipe_device"]

REWARD_SOURCES = ("gt", "vlm", "premature", "strict")


def reward_timing(reward) -> str:
    """``reward.mode``: ``"episode_end"`` (default; the paper's RL setup) or ``"per_step"`` (its motivating
    example, Fig. 2, where the critic is asked at every step)."""
    mode = reward.get("mode", None) or "episode_end"
    if mode not in REWARD_TIMINGS:
        raise ValueError(f"reward.mode must be one of {REWARD_TIMINGS}, got {mode!r}.")
    return mode


def _vlm_transform(cfg: dict) -> VLMRewardTransform:
    """The ``vlm`` reward source: ``model`` (VLM-SD by default, or any :data:`~torchrl_d2r.critics.registry.
    REWARD_MODELS` baseline/ablation) on the ``critic`` backend. VLM-SD variants read ``instruction`` /
    ``best_json`` (default: the paper's generic one); the baselines read the task description; ICL and GVL put
    the demo ``demo_index`` of ``demos`` (the recipe's demos) in context."""
    from torchrl_d2r.critics import generic_instruction
    from torchrl_d2r.critics.registry import make_reward_model
    from torchrl_d2r.envs import get_task_info
    from torchrl_d2r.vlm import AnswerRule, make_backend

    name = cfg.get("model") or "vlm-sd"
    task_text = get_task_info(cfg["task"]).instruction
    instruction = cfg.get("instruction")
    if cfg.get("best_json"):
        instruction = json.loads(Path(cfg["best_json"]).read_text())["instruction"]
    if not instruction:
        instruction = generic_instruction(task_text) if name.startswith("vlm-sd") else task_text
    if not cfg.get("critic") and name != "roboclip":
        raise ValueError("reward.source=vlm needs reward.critic (a model id, folder or server URL).")
    demo, demos = None, None
    if name in ("icl", "gvl", "roboclip"):
        if not cfg.get("demos"):
            raise ValueError(f"reward.model={name} needs the demos (demos.path) for its in-context demonstration.")
        from torchrl_d2r.data import read_demo_episodes
        from torchrl_d2r.data.lerobot_io import read_sidecar

        camera = read_sidecar(cfg["demos"]).get("critic_camera", "corner2")
        index = int(cfg.get("demo_index") or 0)
        # ICL and GVL show one demo: decode only that one; RoboCLIP's normalization reads them all
        wanted = None if name == "roboclip" else [index]
        episodes = read_demo_episodes(cfg["demos"], cameras=[camera], episodes=wanted, progress=False)
        demo = episodes[index if wanted is None else 0].images[camera]
        demos = [e.images[camera] for e in episodes]
    s3d = (cfg["s3d_weights"], cfg["s3d_dict"]) if cfg.get("s3d_weights") else None
    backend = None if name == "roboclip" else make_backend(cfg["critic"])
    model = make_reward_model(name, backend, instruction=instruction, demo=demo, threshold=cfg.get("threshold"),
                              s3d_files=s3d, calibration_demos=demos)
    # how a malformed answer counts (torchrl_d2r.vlm.AnswerRule): "official" (default) pays no success
    model.answer_rule = AnswerRule.of(cfg.get("answer_rule"))
    return VLMRewardTransform(model, mode=reward_timing(cfg))


def make_reward_env(task: str, reward, *, max_steps: int | None = None, seed: int = 0, pixels: bool = False,
                    policy_size: int = 84, shadows: bool = True, demos: str | Path | None = None,
                    critic_frames: tuple[int | None, bool] | None = None):
    """The training env: ``task`` with the reward source ``reward.source`` and a :class:`RewardHackingMonitor`.

    Args:
        task: e.g. ``"metaworld/box-close"``.
        reward: a config with ``source`` in ``gt`` (sparse GT at episode end), ``vlm`` (the VLM critic:
            ``critic`` model/URL, ``model`` = ``vlm-sd`` or a baseline/ablation name, ``instruction`` or
            ``best_json``; ``render_on_demand`` (default on) renders
            the critic camera only at the frames it reads), ``premature`` / ``strict``
            (confusion-model critics with ``fp_rate`` / ``fn_rate``; ``progress_key``, default
            ``grasp_success``, is the MetaWorld info flag that makes a failed episode a premature false
            positive — coffee-push never reports ``grasp_success`` on a push, ``near_object`` fits it;
            ``progress_below`` reads a distance key instead, e.g. drawer-open's ``obj_to_target`` < 0.1: the
            drawer more than half open).
            ``mode`` (see :func:`reward_timing`): ``episode_end`` (default) rewards the last step only;
            ``per_step`` rewards every step (``gt``: the success flag; ``vlm``: the clip so far; the confusion
            critics: that step's state) and the monitor then counts every step.

    Keyword Args:
        max_steps, seed, pixels, policy_size, shadows: see :func:`~torchrl_d2r.envs.make_env`.
        demos: the demo dataset (the ``icl`` / ``gvl`` reward models' in-context demonstration).
        critic_frames: ``vlm`` only: ``(num_frames, on_demand)`` of the trainer's critic builds the env of a
            worker whose episodes the trainer labels (``reward.label_in=trainer``): the critic camera, rendered as
            the trainer's critic reads it, and no critic or monitor in the env (no model loaded, no server
            client); the trainer's :class:`~torchrl_d2r.collectors.EpisodeLabelingCollector` labels and counts.
    """
    source = reward.source
    if source not in REWARD_SOURCES:
        raise ValueError(f"unknown reward source {source!r}; use one of {REWARD_SOURCES}.")
    mode = reward_timing(reward)
    per_step = mode == "per_step"
    kwargs = dict(max_steps=max_steps, seed=seed, pixels=pixels, policy_size=policy_size, shadows=shadows)
    monitor = RewardHackingMonitor(every_step=per_step)
    if source == "gt":
        return SeedingTransformedEnv(make_env(task, reward_mode="gt_step" if per_step else "gt_sparse", **kwargs),
                                     monitor)
    if source == "vlm" and critic_frames is not None:
        k, on_demand = critic_frames
        base = make_env(task, reward_mode="none", critic_pixels=True,
                        critic_frames="episode_end" if on_demand else "all", critic_num_frames=k or 5, **kwargs)
        return SeedingTransformedEnv(base, Compose())
    if source == "vlm":
        transform = _vlm_transform({**dict(reward), "task": task, "demos": demos})
        # the episode-end critic reads 5 known frames: render the critic camera only there (same reward)
        k = transform.critic.num_frames
        on_demand = reward.get("render_on_demand", True) and transform.mode == "episode_end" and k is not None
        base = make_env(task, reward_mode="none", critic_pixels=True,
                        critic_frames="episode_end" if on_demand else "all", critic_num_frames=k or 5, **kwargs)
        return SeedingTransformedEnv(base, Compose(transform, monitor))
    progress = reward.get("progress_key", None) or "grasp_success"
    base = make_env(task, reward_mode="none", info_keys=(progress,), **kwargs)
    critic = ConfusionModelReward(source, in_keys=["success", ("info", progress)], fp_rate=reward.get("fp_rate", 1.0),
                                  fn_rate=reward.get("fn_rate", 0.31), progress_below=reward.get("progress_below"),
                                  mode=mode, seed=seed)
    # env.set_seed(s) reseeds the critic's draws too (ParallelEnv workers differ); without it: seed=seed
    return SeedingTransformedEnv(base, Compose(critic, monitor))


def reward_monitor(env) -> RewardHackingMonitor:
    """The monitor inside a :func:`make_reward_env` env."""
    transform = env.transform
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    return next(t for t in parts if isinstance(t, RewardHackingMonitor))


def reward_transform(env) -> VLMRewardTransform | None:
    """The VLM reward transform inside a :func:`make_reward_env` env (``None`` for other reward sources)."""
    transform = env.transform
    parts = list(transform) if isinstance(transform, Compose) else [transform]
    return next((t for t in parts if isinstance(t, VLMRewardTransform)), None)


def transition_keys(pixels: bool, *, n_steps: int = 1) -> list:
    """The TED keys the learners read; demos and online data are cut to these so they share one buffer.
    With ``n_steps > 1`` the keys include ``steps_to_next_obs``, which TorchRL's TD(0) estimator reads to
    discount the bootstrap by γ^n."""
    obs = ["observation"] + (["pixels"] if pixels else [])
    keys = [*obs, "action", *[("next", k) for k in obs], ("next", "reward"), ("next", "done"),
            ("next", "terminated")]
    return keys + (["steps_to_next_obs"] if n_steps > 1 else [])


def to_training_data(td: TensorDictBase, keys: list, *, terminal_at_end: bool = True, n_steps: int = 1,
                     gamma: float = 0.99) -> TensorDictBase:
    """Flat transitions with ``keys`` from whole episodes (a rollout, a collector batch, or demos end to end).

    With ``terminal_at_end`` the last step of a fixed-length episode is terminal for learning (no bootstrap
    past it): the reward is given once, at that step, and the episode really ends there. With ``n_steps > 1``
    each transition becomes an n-step one (IBRL uses 3) by :class:`torchrl.data.postprocs.MultiStep`, applied
    per episode so no window crosses an episode boundary; the data must then end with a finished episode.
    """
    flat = td.reshape(-1)
    if terminal_at_end:
        flat = flat.clone(False)
        flat["next", "terminated"] = flat["next", "done"].clone()
    if n_steps > 1:
        flat = _n_step(flat, n_steps, gamma)
    return flat.select(*keys).clone()


def _n_step(flat: TensorDictBase, n_steps: int, gamma: float) -> TensorDictBase:
    from torchrl.data.postprocs import MultiStep

    done = flat["next", "done"].reshape(-1)
    if not bool(done[-1]):
        raise ValueError("n-step transitions need whole episodes: the data ends mid-episode. Collect whole "
                         "episodes (frames_per_batch a multiple of the episode length) or use n_steps=1.")
    ends = (done.nonzero().squeeze(-1) + 1).tolist()
    multi_step = MultiStep(gamma=gamma, n_steps=n_steps)
    parts, start = [], 0
    for end in ends:
        episode = flat[start:end]
        out = multi_step(episode.unsqueeze(0)).squeeze(0)
        # MultiStep shifts the next observation but not the end flags: a window that reaches the episode's end
        # must carry the last step's terminated/done, or it would bootstrap from the terminal observation.
        last = torch.arange(end - start) + out["steps_to_next_obs"].reshape(-1) - 1
        for key in ("done", "terminated", "truncated"):
            if ("next", key) in episode.keys(True):
                out["next", key] = episode["next", key][last]
        parts.append(out)
        start = end
    return torch.cat(parts, 0)


def optimize_step(loss, batch: TensorDictBase, optimizers, updater=None) -> TensorDictBase:
    """One gradient update: ``loss(batch)``, one backward of the sum of its ``loss_*`` outputs, a step of every
    optimizer, then the target networks' soft update. Each loss term reaches only its own network's parameters,
    so one backward serves every optimizer. Returns the loss outputs.

    Examples:
        >>> updater = SoftUpdate(loss, tau=0.01)  # doctest: +SKIP
        >>> out = optimize_step(loss, rb.sample(), [critic_optim, actor_optim], updater)  # doctest: +SKIP
    """
    out = loss(batch)
    for opt in optimizers:
        opt.zero_grad()
    sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
    for opt in optimizers:
        opt.step()
    if updater is not None:
        updater.step()
    return out


def augment_pixels(batch: TensorDictBase, *, pad: int = 4) -> TensorDictBase:
    """DrQ's random shift (replicate-pad ``pad`` px, random crop back) of a sampled batch's ``"pixels"`` and
    ``("next", "pixels")``, in place — IBRL's and RLPD's update-time augmentation, applied to the batch so that
    acting and evaluation see the true frames. Batches without pixels pass through."""
    from torchrl_d2r.objectives.networks import RandomShift

    shift = RandomShift(pad)
    for key in ("pixels", ("next", "pixels")):
        if key in batch.keys(True):
            batch.set(key, shift(batch.get(key)))
    return batch


def demo_transitions(path: str | Path, keys: list, *, pixels: bool, num_demos: int | None = None,
                     terminal_at_end: bool = True, n_steps: int = 1, gamma: float = 0.99,
                     action_spec=None, reward_mode: str = "episode_end",
                     time_feature_steps: int | None = None) -> TensorDictBase:
    """Demo transitions from a LeRobot dataset (``d2r collect``), with their GT sparse rewards (n-step ones
    with ``n_steps > 1``, see :func:`to_training_data`); with ``reward_mode="per_step"`` the reward is the GT
    success flag at every step (``next.success``), matching a per-step reward source's timing.

    With ``action_spec`` (the env's), demo actions outside its bounds are refused: a learner that acts in
    the action space must not train its critic or BC policy on actions it can never take.

    With ``time_feature_steps`` (the env's ``max_steps``) the observations get the
    :class:`~torchrl_d2r.transforms.TimeFeature` the env appends (``env.time_feature`` in the recipes).
    """
    if reward_mode not in REWARD_TIMINGS:
        raise ValueError(f"demo_transitions: reward_mode must be one of {REWARD_TIMINGS}, got {reward_mode!r}.")
    from torchrl_d2r.data import load_demo_buffer
    from torchrl_d2r.data.lerobot_io import read_sidecar

    side = read_sidecar(path)
    cam = side.get("critic_camera", "corner2")
    episodes = None if num_demos is None else list(range(num_demos))
    policy_cam = None
    if pixels:
        policy_cam = next((k for k in _image_features(path) if k.startswith(cam + "_")), None)
        if policy_cam is None:
            raise ValueError(f"{path}: no policy view recorded (features: {_image_features(path)}); "
                             "collect with `d2r collect --policy-pixels`.")
    buffer = load_demo_buffer(path, policy_camera=policy_cam, episodes=episodes, progress=False)
    data = buffer[:]
    if action_spec is not None:
        check_demo_actions(data["action"], action_spec, path)
    if time_feature_steps:
        TimeFeature(time_feature_steps)(data)
    if reward_mode == "per_step":
        data["next", "reward"] = data["next", "success"].to(data["next", "reward"].dtype).reshape(
            data["next", "reward"].shape)
    return to_training_data(data, keys, terminal_at_end=terminal_at_end, n_steps=n_steps, gamma=gamma)


def check_demo_actions(actions: torch.Tensor, action_spec, path="the demos") -> None:
    """Raises ``ValueError`` naming the worst offender when demo actions leave ``action_spec``'s bounds."""
    low, high = action_spec.space.low.to(actions), action_spec.space.high.to(actions)
    excess = torch.maximum(low - actions, actions - high).clamp_min(0)
    if (excess > 1e-5).any():
        row, dim = divmod(int(excess.argmax()), actions.shape[-1])
        raise ValueError(
            f"{path}: {int((excess > 1e-5).any(-1).sum())} of {actions.shape[0]} demo actions lie outside the "
            f"action space [{low.min().item():g}, {high.max().item():g}] (e.g. row {row}, dim {dim}: "
            f"{actions[row, dim].item():.3f}). The simulator clips them, so they are not the actions it executed; "
            "datasets from `d2r collect` before 2026-12-12 stored the scripted policy's raw output: collect "
            "them again (`d2r collect --overwrite ...`), or clip the actions to the action space.")


def _image_features(path) -> list[str]:
    from torchrl_d2r.data import open_lerobot_dataset
    from torchrl_d2r.data.lerobot_io import IMAGE_PREFIX

    feats = open_lerobot_dataset(path).meta.features
    return [k[len(IMAGE_PREFIX):] for k in feats if k.startswith(IMAGE_PREFIX)]


@torch.no_grad()
def _episode_length(env) -> int:
    return env.base_env.max_steps if hasattr(env, "base_env") else env.max_steps


def evaluate_policy(env, policy, episodes: int) -> dict[str, float]:
    """GT success over ``episodes`` deterministic rollouts of the full fixed length, by two metrics:
    ``success_rate`` — success at the last step (the paper's fixed-length setting, what its reward pays) — and
    ``success_any_step`` — success reached at some step (the IBRL repo's metric, whose episodes end at the first
    success). A policy on another device than the env (e.g. a GPU) gets each step's input on its device and
    returns the action to the env's.

    Examples:
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from torchrl_d2r.envs import make_env
        >>> env = make_env("metaworld/drawer-open", max_steps=5)
        >>> sorted(evaluate_policy(env, RandomPolicy(env.action_spec), 1))
        ['success_any_step', 'success_rate']
    """
    last, anywhere = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(_episode_length(env), policy, auto_cast_to_device=True)
            success = td["next", "success"].reshape(-1)
            last.append(bool(success[-1]))
            anywhere.append(bool(success.any()))
    n = max(1, episodes)
    return {"success_rate": sum(last) / n, "success_any_step": sum(anywhere) / n}


def evaluate_success(env, policy, episodes: int) -> float:
    """GT success rate at the last step over ``episodes`` deterministic rollouts (see :func:`evaluate_policy`)."""
    return evaluate_policy(env, policy, episodes)["success_rate"]


@torch.no_grad()
def warm_up(env, policy, episodes: int, buffer, to_data, episode_log: "EpisodeLog | None" = None) -> float:
    """Fills ``buffer`` with ``episodes`` whole episodes of ``policy`` before RL starts (IBRL's warm-up: BC
    rollouts for IBRL, uniform random actions for its RLPD baseline), with the reward source's rewards.

    Args:
        env: the training env (its reward source rewards the episodes; its monitor counts them).
        policy: the acting policy, e.g. the BC policy or :class:`torchrl.envs.utils.RandomPolicy`.
        episodes: how many episodes.
        buffer: where the transitions go (``buffer.extend``).
        to_data: episode tensordict -> the buffer's transitions (e.g. :func:`to_training_data` with its keys).
        episode_log: logs each episode's reward decision and GT success (frames 0).

    Returns:
        The episodes' GT success rate at the last step (0.0 for none).
    """
    successes = []
    for _ in range(episodes):
        td = env.rollout(_episode_length(env), policy, auto_cast_to_device=True)
        successes.append(bool(td["next", "success"][-1]))
        buffer.extend(to_data(td))
        if episode_log is not None:
            episode_log.write(td, 0)
    return sum(successes) / max(1, len(successes))


class EpisodeLog:
    """Appends, per finished training episode, the reward source's decision and GT success to a JSONL file
    (so the monitor's rates can be checked by hand)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, batch: TensorDictBase, frames: int) -> None:
        flat = batch.reshape(-1)
        done = flat["next", "done"].squeeze(-1)
        with self.path.open("a") as f:
            for reward, success in zip(flat["next", "reward"].squeeze(-1)[done].tolist(),
                                       flat["next", "success"].squeeze(-1)[done].tolist()):
                f.write(json.dumps({"frames": frames, "reward": reward, "success": bool(success)}) + "\n")


def batch_metrics(batch: TensorDictBase, monitor: RewardHackingMonitor) -> dict[str, float]:
    """Per collected batch: mean reward and GT success of its finished episodes' last steps, the mean reward
    per step (what a per-step reward source pays), and the monitor's rates."""
    done = batch["next", "done"].squeeze(-1)
    metrics = {
        "train/reward": float(batch["next", "reward"][done].mean()) if done.any() else 0.0,
        "train/reward_per_step": float(batch["next", "reward"].mean()),
        "train/gt_success": float(batch["next", "success"][done].float().mean()) if done.any() else 0.0,
    }
    metrics.update({f"reward_monitor/{k}": v for k, v in monitor.rates().items()})
    return metrics


def log_metrics(logger, metrics: dict[str, float], step: int) -> None:
    """Writes scalars to a TorchRL logger (no-op when logging is off)."""
    if logger is not None:
        for key, value in metrics.items():
            logger.log_scalar(key, value, step=step)


def make_recipe_env(cfg, *, train: bool = True, worker: int | None = None,
                    critic_frames: tuple[int | None, bool] | None = None):
    """A recipe's training env (its configured reward source) or evaluation env (GT reward, other seeds), with
    the :class:`~torchrl_d2r.transforms.TimeFeature` when ``cfg.env.time_feature`` is on.

    ``worker=i`` builds collector worker ``i``'s training env (:func:`make_recipe_collector`): seed
    ``cfg.env.seed + 1000 * (1 + i)`` (the trainer's own env, which the warm-up steps, keeps ``cfg.env.seed``), a VLM
    critic that marks what its server could not answer instead of raising (the trainer labels it), or, with
    ``critic_frames`` (see :func:`make_reward_env`), no critic at all."""
    from omegaconf import OmegaConf

    reward = cfg.reward if train else OmegaConf.create({"source": "gt"})
    seed = cfg.env.seed + (0 if train else 10_000) + (0 if worker is None else 1000 * (1 + worker))
    env = make_reward_env(cfg.env.task, reward, max_steps=cfg.env.max_steps, seed=seed, pixels=cfg.env.pixels,
                          shadows=cfg.env.shadows, demos=cfg.demos.path, critic_frames=critic_frames)
    transform = reward_transform(env)
    if worker is not None and transform is not None:
        transform.on_unscored = "mark"  # never a silent 0: nan, flagged, and labeled again in the trainer
    if cfg.env.get("time_feature"):
        env.append_transform(TimeFeature(cfg.env.max_steps))
    return env


def recipe_device(cfg) -> torch.device:
    """The device a recipe trains on (``cfg.device``): ``cpu``, ``cuda``, ``cuda:1``, ... or ``auto`` / null
    (CUDA when available, else CPU — TorchRL's sota-implementations' convention).

    Networks, losses and the sampled batches live there; the simulators, the reward transforms and the replay
    storage stay on the CPU (as in the IBRL repo, whose replay lives in host memory and whose batches are sent
    to the GPU), and the collector and evaluation rollouts move each step between the two.
    """
    name = cfg.get("device", None)
    if name in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(str(name))
    except RuntimeError as err:
        raise ValueError(f"device={name!r} is not a torch device: use cpu, cuda, cuda:<index> or "
                         "auto.") from err
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={name!r}, but this torch build sees no CUDA device (torch "
                         f"{torch.__version__}, torch.cuda.is_available() is False): run with device=cpu, or "
                         "device=auto to use a GPU only where there is one.")
    return device


def make_recipe_collector(cfg, env, policy):
    """A recipe's collector (``cfg.collector``): whole episodes per batch from ``env`` with ``policy``. The policy
    runs on :func:`recipe_device`, the envs and the stored batches stay on the env's device.

    ``collector.kind`` (``sync`` | ``multi_sync`` | ``multi_async`` | ``ray``) and ``collector.num_workers`` pick
    TorchRL's collector (:func:`torchrl_d2r.collectors.make_collector`; the workers' envs are
    :func:`make_recipe_env` ``(worker=i)``, the trainer's ``env`` keeps the warm-up's state); ``collector.
    ray_address`` joins a running Ray cluster (null: a local instance). With the VLM reward, ``reward.label_in``
    says who calls the critic at an episode's end: ``worker`` (the env's transform) or ``trainer`` (``env``'s
    transform labels each batch's finished episodes in one call; the workers never wait for the VLM). Except
    for ``sync`` with another reward source (a plain :class:`~torchrl.collectors.Collector` on ``env``, as
    before), the collector is an :class:`~torchrl_d2r.collectors.EpisodeLabelingCollector`: it yields whole,
    labeled episodes, holds back those the server could not answer until it can, and counts every episode in
    ``env``'s :class:`~torchrl_d2r.transforms.RewardHackingMonitor` (the recipes' ``summary.json``).
    """
    from torchrl_d2r.collectors import EpisodeLabelingCollector, make_collector, worker_env_fns

    col = cfg.collector
    kind, workers = col.get("kind", None) or "sync", int(col.get("num_workers", None) or 1)
    label_in = cfg.reward.get("label_in", None) or "worker"
    if label_in not in ("worker", "trainer"):
        raise ValueError(f"reward.label_in must be 'worker' or 'trainer', got {label_in!r}.")
    opts = dict(frames_per_batch=col.frames_per_batch, total_frames=col.total_frames,
                init_random_frames=col.init_random_frames, policy_device=recipe_device(cfg), env_device=env.device,
                storing_device=env.device)
    labeler = reward_transform(env)
    if kind == "sync" and labeler is None:
        return make_collector(env, policy, **opts)
    if kind == "sync":
        labeler.on_unscored = "mark"  # an episode the server could not answer waits, and is labeled again
        labeler.score_in_env = label_in == "worker"
        inner, count = make_collector(env, policy, **opts), "labeled"
    else:
        frames = None
        if labeler is not None and label_in == "trainer":
            k = labeler.critic.num_frames
            frames = (k, bool(cfg.reward.get("render_on_demand", True)) and labeler.mode == "episode_end"
                      and k is not None)
        ray = {"address": col.ray_address} if col.get("ray_address", None) else None
        fns = worker_env_fns(make_recipe_env, workers, cfg=cfg, critic_frames=frames)
        inner = make_collector(fns, policy, kind=kind, num_workers=workers, ray_init_config=ray, **opts)
        count = "all"
    if labeler is not None:
        labeler.on_unscored = "mark"
    return EpisodeLabelingCollector(inner, labeler=labeler, monitor=reward_monitor(env), count=count)


def make_recipe_demos(cfg, env) -> tuple[list, TensorDictBase]:
    """A recipe's transition keys and its demo transitions (``cfg.demos``, n-step per ``cfg.optim``), with the
    demo actions checked against ``env``'s action space."""
    keys = transition_keys(cfg.env.pixels, n_steps=cfg.optim.n_steps)
    return keys, demo_transitions(cfg.demos.path, keys, pixels=cfg.env.pixels, num_demos=cfg.demos.num_demos,
                                  terminal_at_end=cfg.demos.terminal_at_end, n_steps=cfg.optim.n_steps,
                                  gamma=cfg.optim.gamma, action_spec=env.action_spec,
                                  reward_mode=reward_timing(cfg.reward),
                                  time_feature_steps=cfg.env.max_steps if cfg.env.get("time_feature") else None)


def make_recipe_transitions(cfg, td: TensorDictBase, keys: list) -> TensorDictBase:
    """Whole collected episodes -> a recipe's buffer transitions (n-step per ``cfg.optim``)."""
    return to_training_data(td, keys, terminal_at_end=cfg.demos.terminal_at_end, n_steps=cfg.optim.n_steps,
                            gamma=cfg.optim.gamma)


def start_run(cfg, algo: str):
    """Seeds torch, sets its threads, and returns the run directory and the TorchRL logger (None when off)."""
    from torchrl.record.loggers import generate_exp_name, get_logger

    torch.manual_seed(cfg.env.seed)
    torch.set_num_threads(cfg.threads)
    run_dir = Path(cfg.logger.log_dir) / generate_exp_name(algo, cfg.logger.exp_name)
    logger = None
    if cfg.logger.backend:
        logger = get_logger(cfg.logger.backend, logger_name=str(run_dir), experiment_name=run_dir.name)
    return run_dir, logger


def finish_run(run_dir: Path, checkpoint: dict, *, frames: int, monitor: RewardHackingMonitor,
               last_eval: float | dict | None) -> None:
    """Writes ``checkpoint.pt`` and ``summary.json`` (frames, the monitor's rates, the last GT eval: a
    success rate, or :func:`evaluate_policy`'s dict, whose any-step rate is then saved too)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint, run_dir / "checkpoint.pt")
    summary = {"frames": frames, **monitor.rates()}
    if isinstance(last_eval, dict):
        summary.update(final_eval_success=last_eval["success_rate"],
                       final_eval_success_any_step=last_eval["success_any_step"])
    else:
        summary["final_eval_success"] = last_eval
    (run_dir / "summary.json").write_text(json.dumps(summary))
    print(f"wrote {run_dir / 'checkpoint.pt'} and {run_dir / 'summary.json'} (logs and episodes.jsonl beside them)")
