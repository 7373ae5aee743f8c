"""The factories both recipes share, each reading its part of the hydra config (TorchRL's
``sota-implementations/<algo>/utils.py`` layout; the library functions they call take typed keyword arguments).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_d2r.rl.transitions import demo_transitions, to_training_data, transition_keys
from torchrl_d2r.rl.reward_sources import make_reward_env, reward_monitor, reward_timing, reward_transform
from torchrl_d2r.rl.run_files import RLRunFiles
from torchrl_d2r.transforms import RewardHackingMonitor, TimeFeature

__all__ = ["make_environment", "recipe_device", "make_collector", "make_demo_data", "make_transitions",
           "start_run", "finish_run", "log_metrics"]


def make_environment(cfg, *, train: bool = True, worker: int | None = None,
                     critic_frames: tuple[int | None, bool] | None = None):
    """A recipe's training env (its configured reward source) or evaluation env (GT reward, other seeds), with
    the :class:`~torchrl_d2r.transforms.TimeFeature` when ``cfg.env.time_feature`` is on.

    ``worker=i`` builds collector worker ``i``'s training env (:func:`make_collector`): seed
    ``cfg.env.seed + 1000 * (1 + i)`` (the trainer's own env, which the warm-up steps, keeps ``cfg.env.seed``), a
    VLM reward model that marks what its server could not answer instead of raising (the trainer labels it), or,
    with ``critic_frames`` (see :func:`~torchrl_d2r.rl.reward_sources.make_reward_env`), no reward model at all."""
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
    name = cfg.get("device")  # base.yaml: cpu; auto, empty or no key: CUDA where there is one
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


def make_collector(cfg, env, policy, *, frames_done: int = 0):
    """A recipe's collector (``cfg.collector``): whole episodes per batch from ``env`` with ``policy``, for the
    ``collector.total_frames`` less the ``frames_done`` of a resumed run. The policy runs on :func:`recipe_device`,
    the envs and the stored batches stay on the env's device.

    ``collector.kind`` (``sync`` | ``multi_sync`` | ``multi_async`` | ``ray``) and ``collector.num_workers`` pick
    TorchRL's collector (:func:`torchrl_d2r.rl.collectors.make_collector`; the workers' envs are
    :func:`make_environment` ``(worker=i)``, the trainer's ``env`` keeps the warm-up's state);
    ``collector.ray_address`` joins a running Ray cluster (null: a local instance). With the VLM reward,
    ``reward.label_in`` says who calls the reward model at an episode's end: ``worker`` (the env's transform) or
    ``trainer`` (``env``'s transform labels each batch's finished episodes in one call; the workers never wait
    for the VLM). Except for ``sync`` with another reward source (a plain :class:`~torchrl.collectors.Collector`
    on ``env``, as before), the collector is an :class:`~torchrl_d2r.rl.collectors.EpisodeLabelingCollector`: it
    yields whole, labeled episodes, holds back those the server could not answer until it can, and counts every
    episode in ``env``'s :class:`~torchrl_d2r.transforms.RewardHackingMonitor` (the recipes' ``summary.json``).
    """
    from torchrl_d2r.rl.collectors import EpisodeLabelingCollector, worker_env_fns
    from torchrl_d2r.rl.collectors import make_collector as make_torchrl_collector

    col = cfg.collector
    kind, workers, label_in = col.kind, int(col.num_workers), cfg.reward.label_in  # defaults: base.yaml, sources.yaml
    if label_in not in ("worker", "trainer"):
        raise ValueError(f"reward.label_in must be 'worker' or 'trainer', got {label_in!r}.")
    opts = dict(frames_per_batch=col.frames_per_batch, total_frames=col.total_frames - frames_done,
                init_random_frames=max(0, col.init_random_frames - frames_done), policy_device=recipe_device(cfg),
                env_device=env.device, storing_device=env.device)
    labeler = reward_transform(env)
    if kind == "sync" and labeler is None:
        return make_torchrl_collector(env, policy, **opts)
    if kind == "sync":
        labeler.score_in_env = label_in == "worker"
        inner, count = make_torchrl_collector(env, policy, **opts), "labeled"
    else:
        frames = None
        if labeler is not None and label_in == "trainer":
            k = labeler.critic.num_frames
            frames = (k, bool(cfg.reward.render_on_demand) and labeler.mode == "episode_end"
                      and k is not None)
        ray = {"address": col.ray_address} if col.ray_address else None
        fns = worker_env_fns(make_environment, workers, cfg=cfg, critic_frames=frames)
        inner = make_torchrl_collector(fns, policy, kind=kind, num_workers=workers, ray_init_config=ray, **opts)
        count = "all"
    if labeler is not None:
        labeler.on_unscored = "mark"  # an episode the server could not answer waits, and is labeled again
    return EpisodeLabelingCollector(inner, labeler=labeler, monitor=reward_monitor(env), count=count)


def make_demo_data(cfg, env) -> tuple[list, TensorDictBase]:
    """A recipe's transition keys and its demo transitions (``cfg.demos``, n-step per ``cfg.optim``), with the
    demo actions checked against ``env``'s action space."""
    keys = transition_keys(cfg.env.pixels, n_steps=cfg.optim.n_steps)
    return keys, demo_transitions(cfg.demos.path, keys, pixels=cfg.env.pixels, num_demos=cfg.demos.num_demos,
                                  terminal_at_end=cfg.demos.terminal_at_end, n_steps=cfg.optim.n_steps,
                                  gamma=cfg.optim.gamma, action_spec=env.action_spec,
                                  reward_mode=reward_timing(cfg.reward),
                                  time_feature_steps=cfg.env.max_steps if cfg.env.get("time_feature") else None)


def make_transitions(cfg, td: TensorDictBase, keys: list) -> TensorDictBase:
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


def log_metrics(logger, metrics: dict[str, float], step: int) -> None:
    """Writes scalars to a TorchRL logger (no-op when logging is off)."""
    if logger is not None:
        for key, value in metrics.items():
            logger.log_scalar(key, value, step=step)


def finish_run(run_dir: Path, *, frames: int, monitor: RewardHackingMonitor, last_eval: float | dict | None,
               **extra) -> None:
    """Writes ``summary.json``: frames, the monitor's rates, the last GT eval (a success rate, or
    :func:`~torchrl_d2r.rl.rollouts.evaluate_policy`'s dict, whose any-step rate is then saved too) and ``extra``
    (e.g. the checkpoint a resumed run started from)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    summary = {"frames": frames, **monitor.rates()}
    if isinstance(last_eval, dict):
        summary.update(final_eval_success=last_eval["success_rate"],
                       final_eval_success_any_step=last_eval["success_any_step"])
    else:
        summary["final_eval_success"] = last_eval
    summary.update(extra)
    RLRunFiles(run_dir).summary.write_text(json.dumps(summary))
