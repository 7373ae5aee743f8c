"""Rollouts of a policy in a training or evaluation env: GT success evaluation, warm-up episodes, per-episode
and per-batch logs."""
from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_d2r.transforms import RewardHackingMonitor

__all__ = ["evaluate_policy", "evaluate_success", "warm_up", "EpisodeLog", "batch_metrics"]


def _episode_length(env) -> int:
    return env.base_env.max_steps if hasattr(env, "base_env") else env.max_steps


@torch.no_grad()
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
