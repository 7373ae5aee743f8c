"""The training loop of every recipe, and its checkpoints.

IBRL and RLPD differ only in what their ``make_agent`` builds (networks, loss, optimizer, replay buffer,
warm-up): each returns an :class:`Agent`, and :func:`train` runs the same loop over it — collect whole episodes,
turn them into the buffer's transitions, ``optim.updates_per_batch`` updates, evaluate every
``eval.every_frames``, log, checkpoint.

Logged per collected batch, besides the agent's scalars: the MEAN over the batch's updates of each loss output
the agent names (``train/q_loss``, ...), and the seconds of each stage (torchrl's ``timeit``): ``time/collect``
(env steps, the reward model included), ``time/reward`` (the VLM reward model's share of it, vlm source only),
``time/relabel`` (episodes -> n-step transitions -> replay buffer, the episode log), ``time/update``,
``time/eval`` (0 between evaluations) and ``time/elapsed`` since the loop started.

Checkpoints (``checkpoint.every_frames``, and always at the end): ``<run>/checkpoint.pt`` — the agent's
networks under the names its ``export`` gives (``actor``, ``qvalue``, ...), the loss module's whole state
(networks, target networks, SAC's temperature), the optimizer's state, the frame counter, the evaluation
schedule, the resolved config, the RNG states and the reward-hacking monitor's counts; it loads with
``torch.load(..., weights_only=True)`` — and ``<run>/replay_buffer/`` (the buffer's contents, TorchRL's
``dumps``). ``checkpoint.resume=<run dir or checkpoint.pt>`` continues such a run in a new run directory: from
its frame counter to ``collector.total_frames``, with its optimizer state and buffer, no BC pre-training or
warm-up again; the config must match the saved one except :data:`RESUMABLE_CHANGES`.
"""
from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl import timeit
from torchrl.data import OfflineToOnlineReplayBuffer
from tqdm import tqdm

from recipes.common.utils import (finish_run, log_metrics, make_collector, make_environment, recipe_device,
                                  start_run)
from torchrl_d2r.objectives.update import augment_pixels, autocast_dtype, optimize_step
from torchrl_d2r.rl.reward_sources import reward_monitor
from torchrl_d2r.rl.rollouts import EpisodeLog, batch_metrics, evaluate_policy
from torchrl_d2r.rl.run_files import EPISODES_JSONL, RLRunFiles

__all__ = ["Agent", "Run", "train", "save_checkpoint", "load_checkpoint", "RESUMABLE_CHANGES"]

# Config keys a resumed run may change (a prefix covers its sub-keys): how long it runs, how it evaluates, logs
# and checkpoints, and where it computes. Anything else changes the experiment and is refused.
RESUMABLE_CHANGES = ("collector.total_frames", "eval", "logger", "checkpoint", "device", "threads")
# A resumed run's training env is reseeded with env.seed + this + the frames done, so that its episodes do not
# replay the first run's initial states and reward draws (the evaluation env keeps env.seed + 10000).
RESUME_SEED_OFFSET = 1_000_000
STAGES = ("collect", "relabel", "update", "eval")  # timed by timeit; time/reward by the reward model


@dataclass
class Agent:
    """What an algorithm's ``make_agent(cfg, env, episode_log, *, fresh)`` returns to :func:`train`.

    Attributes:
        loss: the loss module (its ``state_dict`` holds every network, target and temperature).
        updater: the target networks' soft update, stepped after every update.
        optimizer: one optimizer over every trained parameter (``torchrl.objectives.group_optimizers``).
        replay_buffer: sampled (``.sample()``) for every update, extended with the collected transitions.
        policy: the collector's policy.
        eval_policy: the policy of the deterministic GT evaluations.
        to_transitions: whole collected episodes -> the buffer's transitions.
        logged: loss output key -> logged scalar name; the mean over a batch's updates is logged.
        export: the trained networks under the checkpoint names tools read (``actor``, ``qvalue``, ...).
        initial_metrics: logged at frame 0 (BC loss, warm-up success); empty when resuming.
        batch_metrics: extra per-batch scalars of a collected batch (e.g. how often IBRL acted with BC).
    """

    loss: torch.nn.Module
    updater: object
    optimizer: torch.optim.Optimizer
    replay_buffer: object
    policy: Callable
    eval_policy: Callable
    to_transitions: Callable[[TensorDictBase], TensorDictBase]
    logged: dict[str, str]
    export: Callable[[], dict]
    initial_metrics: dict[str, float] = field(default_factory=dict)
    batch_metrics: Callable[[TensorDictBase], dict[str, float]] | None = None


@dataclass
class Run:
    """What :func:`train` returns: the run directory, the trained agent, the frames done and the last eval."""

    run_dir: Path
    agent: Agent
    frames: int
    last_eval: dict | None


def train(cfg, make_agent: Callable[..., Agent], *, name: str) -> Run:
    """Trains ``make_agent``'s agent as ``cfg`` says (see the module docstring) and returns the :class:`Run`.

    Args:
        cfg: the recipe's hydra config (``recipes/<algo>/config*.yaml``).
        make_agent: ``(cfg, env, episode_log, *, fresh) -> Agent``; ``fresh`` is False when resuming (no BC
            pre-training or warm-up: the checkpoint brings their results).

    Keyword Args:
        name: the algorithm's name in the run directory and the progress bar (``"IBRL"``, ``"RLPD"``).

    Examples:
        >>> from recipes.common import compose_recipe  # doctest: +SKIP
        >>> from recipes.rlpd.utils import make_agent  # doctest: +SKIP
        >>> demos = "demos.path=outputs/demos/metaworld_drawer-open"
        >>> cfg = compose_recipe("rlpd", "config_td3_bc", [demos])  # doctest: +SKIP
        >>> run = train(cfg, make_agent, name="RLPD")  # doctest: +SKIP
    """
    resume = load_checkpoint(cfg.checkpoint.resume, cfg) if cfg.checkpoint.get("resume") else None
    run_dir, logger = start_run(cfg, name)
    device = recipe_device(cfg)

    env, eval_env = make_environment(cfg), make_environment(cfg, train=False)
    episodes = EpisodeLog(RLRunFiles(run_dir).episodes)
    agent = make_agent(cfg, env, episodes, fresh=resume is None)  # fills the buffer before the collector resets
    monitor = reward_monitor(env)
    frames, next_eval, last_eval = 0, 0, None
    if resume is not None:
        frames, next_eval, last_eval = _restore(resume, agent, monitor)
        env.set_seed(cfg.env.seed + RESUME_SEED_OFFSET + frames)
    every = cfg.checkpoint.get("every_frames")
    next_checkpoint = (frames // every + 1) * every if every else None
    total = cfg.collector.total_frames
    collector = make_collector(cfg, env, agent.policy, frames_done=frames) if frames < total else None
    log_metrics(logger, agent.initial_metrics, 0)
    rewards = _reward_transforms(env)
    timeit.erase()
    start = time.perf_counter()
    pbar = tqdm(total=total, initial=min(frames, total), desc=f"{name} {cfg.env.task} ({cfg.reward.source})",
                unit="frame")
    batches = iter(collector) if collector is not None else iter(())
    autocast = autocast_dtype(cfg.optim.autocast, device)
    while True:
        reward_seconds = _reward_seconds(rewards)
        with timeit("collect"):
            batch = next(batches, None)
        if batch is None:
            break
        reward_seconds = _reward_seconds(rewards) - reward_seconds
        frames += batch.numel()
        pbar.update(batch.numel())
        with timeit("relabel"):
            episodes.write(batch, frames)
            agent.replay_buffer.extend(agent.to_transitions(batch))
        with timeit("update"):
            outs = []
            for _ in range(cfg.optim.updates_per_batch):
                out = optimize_step(agent.loss, augment_pixels(agent.replay_buffer.sample().to(device)),
                                    (agent.optimizer,), agent.updater, autocast=autocast)
                outs.append(out.select(*[k for k in agent.logged if k in out.keys()]).detach())
            metrics = mean_metrics(outs, agent.logged)
        metrics.update(batch_metrics(batch, monitor))
        if agent.batch_metrics is not None:
            metrics.update(agent.batch_metrics(batch))
        with timeit("eval"):
            if frames >= next_eval:
                last_eval = evaluate_policy(eval_env, agent.eval_policy, cfg.eval.episodes)
                metrics.update({f"eval/{k}": v for k, v in last_eval.items()})
                next_eval += cfg.eval.every_frames
                pbar.set_postfix(eval_success=last_eval["success_rate"])
        times = timeit.todict(percall=False)
        metrics.update({f"time/{k}": times[k] for k in STAGES if k in times})
        if rewards:
            metrics["time/reward"] = reward_seconds
        metrics["time/elapsed"] = time.perf_counter() - start
        timeit.erase()
        log_metrics(logger, metrics, frames)
        if next_checkpoint is not None and frames >= next_checkpoint:
            save_checkpoint(run_dir, cfg, agent, monitor, frames=frames, next_eval=next_eval, last_eval=last_eval)
            next_checkpoint += every
    pbar.close()
    if collector is not None:
        collector.shutdown()
    save_checkpoint(run_dir, cfg, agent, monitor, frames=frames, next_eval=next_eval, last_eval=last_eval)
    extra = {"resumed_from": str(cfg.checkpoint.resume)} if resume is not None else {}
    finish_run(run_dir, frames=frames, monitor=monitor, last_eval=last_eval, **extra)
    print(f"wrote {run_dir / 'checkpoint.pt'} and {RLRunFiles(run_dir).summary} (logs and {EPISODES_JSONL} beside "
          "them)")
    eval_env.close(raise_if_closed=False)
    return Run(run_dir, agent, frames, last_eval)


def mean_metrics(outs: list[TensorDictBase], names: dict[str, str]) -> dict[str, float]:
    """The mean over updates of each loss output in ``names`` (output key -> logged name); ``{}`` for none."""
    if not outs:
        return {}
    stacked = torch.stack(outs)
    return {names[k]: stacked.get(k).float().mean().item() for k in names if k in stacked.keys()}


def _reward_transforms(env) -> list:
    """The env's transforms that time their reward model (``VLMRewardTransform``'s ``counters["seconds"]``)."""
    parts = env.transform if hasattr(env.transform, "__iter__") else [env.transform]
    return [t for t in parts if isinstance(getattr(t, "counters", None), dict) and "seconds" in t.counters]


def _reward_seconds(transforms: list) -> float:
    return float(sum(t.counters["seconds"] for t in transforms))


# ====================================================================
# Checkpoints
# --------------------------------------------------------------------

def _buffers(rb) -> dict:
    """The TorchRL replay buffers that hold ``rb``'s contents, by name (RLPD's 50/50 buffer holds two)."""
    if isinstance(rb, OfflineToOnlineReplayBuffer):
        return {"offline": rb.offline_buffer, "online": rb.online_buffer}
    return {"buffer": rb}


def _rng_state() -> dict:
    np_name, np_keys, np_pos, np_gauss, np_cached = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "python": random.getstate(),
             # as tensors and plain numbers, so that the checkpoint loads with weights_only=True
             "numpy": (np_name, torch.from_numpy(np_keys.astype(np.int64)), np_pos, np_gauss, np_cached)}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    np_name, np_keys, *rest = state["numpy"]
    np.random.set_state((np_name, np_keys.numpy().astype(np.uint32), *rest))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run_dir: Path, cfg, agent: Agent, monitor, *, frames: int, next_eval: int,
                    last_eval: dict | None) -> Path:
    """Writes ``run_dir/checkpoint.pt`` and (``checkpoint.replay_buffer``, default on) ``run_dir/replay_buffer/``
    (see the module docstring); each replaces the previous one only once written. Returns the checkpoint path."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with_buffer = bool(cfg.checkpoint.get("replay_buffer", True))
    if with_buffer:
        import shutil

        tmp = run_dir / "replay_buffer.tmp"
        shutil.rmtree(tmp, ignore_errors=True)  # a previous save cut off mid-way
        for key, buffer in _buffers(agent.replay_buffer).items():
            (tmp / key).mkdir(parents=True)
            buffer.dumps(tmp / key)
        _replace_dir(tmp, run_dir / "replay_buffer")
    state = {**agent.export(), "loss": agent.loss.state_dict(), "optimizer": agent.optimizer.state_dict(),
             "frames": frames, "next_eval": next_eval, "last_eval": last_eval,
             "config": OmegaConf.to_yaml(cfg, resolve=True), "rng": _rng_state(),
             "monitor": {"counts": dict(monitor.counts), "malformed": int(monitor.malformed)},
             "replay_buffer": with_buffer}
    path = run_dir / "checkpoint.pt"
    torch.save(state, run_dir / "checkpoint.pt.tmp")
    os.replace(run_dir / "checkpoint.pt.tmp", path)
    return path


def _replace_dir(src: Path, dst: Path) -> None:
    import shutil

    old = dst.with_name(dst.name + ".old")
    if dst.exists():
        os.replace(dst, old)
    os.replace(src, dst)
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path, cfg) -> dict:
    """Reads the checkpoint at ``path`` (a run directory or its ``checkpoint.pt``) for ``cfg`` to resume.

    Raises:
        FileNotFoundError: no checkpoint there, or it was saved without its replay buffer.
        ValueError: ``cfg`` differs from the checkpoint's config outside :data:`RESUMABLE_CHANGES`; the message
            names every differing key with both values.
    """
    path = Path(path)
    file = path / "checkpoint.pt" if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"checkpoint.resume={path}: no checkpoint there (expected a run directory with a "
                                "checkpoint.pt, or the checkpoint.pt itself).")
    state = torch.load(file, map_location="cpu", weights_only=True)
    if "optimizer" not in state:
        raise ValueError(f"checkpoint.resume={path}: {file} holds the networks only (written before recipes "
                         "saved their training state); it cannot be resumed, start a new run.")
    differ = config_differences(OmegaConf.create(state["config"]), cfg)
    if differ:
        lines = "\n".join(f"  {k}: {a!r} (checkpoint) vs {b!r} (now)" for k, a, b in differ)
        raise ValueError(
            f"checkpoint.resume={path}: the config differs from the one the checkpoint was trained with:\n{lines}\n"
            f"A resumed run may change only {', '.join(RESUMABLE_CHANGES)}. Resume with the checkpoint's values "
            "(its config is in the run's hydra/.hydra/config.yaml and checkpoint.pt's 'config'), or start a new "
            "run without checkpoint.resume.")
    if state["replay_buffer"]:
        state["replay_buffer_dir"] = file.parent / "replay_buffer"
        if not state["replay_buffer_dir"].is_dir():
            raise FileNotFoundError(f"checkpoint.resume={path}: {state['replay_buffer_dir']} is missing; a resumed "
                                    "run needs the replay buffer saved beside checkpoint.pt.")
    else:
        raise FileNotFoundError(f"checkpoint.resume={path}: saved without its replay buffer "
                                "(checkpoint.replay_buffer=false), which a resumed run needs.")
    return state


def config_differences(saved, now) -> list[tuple[str, object, object]]:
    """``(key, saved value, current value)`` for every leaf that differs outside :data:`RESUMABLE_CHANGES`."""
    a, b = _flat(OmegaConf.to_container(saved, resolve=True)), _flat(OmegaConf.to_container(now, resolve=True))
    keys = sorted(set(a) | set(b))
    free = lambda k: any(k == p or k.startswith(p + ".") for p in RESUMABLE_CHANGES)  # noqa: E731
    return [(k, a.get(k, "<absent>"), b.get(k, "<absent>")) for k in keys if not free(k) and a.get(k) != b.get(k)]


def _flat(tree, prefix: str = "") -> dict:
    if not isinstance(tree, dict):
        return {prefix.removesuffix("."): tree}
    out = {}
    for k, v in tree.items():
        out.update(_flat(v, f"{prefix}{k}."))
    return out


def _restore(state: dict, agent: Agent, monitor) -> tuple[int, int, dict | None]:
    """Loads a checkpoint's training state into a freshly built ``agent`` and ``monitor``; returns the frames
    done, the next evaluation's frame and the last evaluation."""
    agent.loss.load_state_dict(state["loss"])
    agent.optimizer.load_state_dict(state["optimizer"])
    for key, buffer in _buffers(agent.replay_buffer).items():
        buffer.loads(state["replay_buffer_dir"] / key)
    monitor.counts.update(state["monitor"]["counts"])
    monitor.malformed = state["monitor"]["malformed"]
    _set_rng_state(state["rng"])
    return state["frames"], state["next_eval"], state["last_eval"]
