"""The behaviour-cloning baseline's loop: train a deterministic actor on the demos with torchrl's ``BCLoss``,
then evaluate it on the RL recipes' held-out schedule."""
from __future__ import annotations

import json

import torch
from tqdm import tqdm

from recipes.common.utils import finish_run, log_metrics, make_demo_data, make_environment, start_run
from recipes.ibrl.utils import pretrain_bc
from torchrl_d2r.objectives import make_deterministic_actor
from torchrl_d2r.rl.reward_sources import reward_monitor
from torchrl_d2r.rl.rollouts import evaluate_policy
from torchrl_d2r.rl.run_files import RLRunFiles

__all__ = ["eval_frames", "train_bc"]


def eval_frames(total: int, every: int, first: int = 100) -> list[int]:
    """The frames at which an RL recipe evaluates: after its first batch, then every ``every`` frames.

    Examples:
        >>> eval_frames(10000, 2500)
        [100, 2500, 5000, 7500, 10000]
    """
    if min(total, every, first) < 1:
        raise ValueError(f"eval.total_frames={total}, eval.every_frames={every} and eval.first_frames={first} "
                         "must be positive.")
    return [first, *range(every, total + 1, every)]


def train_bc(cfg) -> dict:
    """Trains the BC policy on ``cfg.demos`` and evaluates it once per RL evaluation frame; returns the last
    evaluation (``success_rate``, ``success_any_step``)."""
    if cfg.env.pixels:
        raise ValueError("env.pixels=true: the BC baseline is the state policy (set env.pixels=false).")
    run_dir, logger = start_run(cfg, "BC")
    env = make_environment(cfg, train=False)  # GT reward, env.seed + 10000: the RL recipes' evaluation env
    _, demos = make_demo_data(cfg, env)
    policy = make_deterministic_actor(env.observation_spec["observation"].shape[-1], env.action_spec,
                                      hidden=tuple(cfg.network.hidden))
    bc_loss = pretrain_bc(cfg, policy, demos)
    log_metrics(logger, {"train/bc_loss": bc_loss}, 0)
    last = None
    schedule = eval_frames(cfg.eval.total_frames, cfg.eval.every_frames, cfg.eval.first_frames)
    for frames in tqdm(schedule, desc=f"BC {cfg.env.task}: held-out evaluations", unit="eval"):
        last = evaluate_policy(env, policy, cfg.eval.episodes)
        log_metrics(logger, {f"eval/{k}": v for k, v in last.items()}, frames)
    RLRunFiles(run_dir).episodes.touch()  # no training episodes: BC never acts in the env
    torch.save({"actor": policy.state_dict(), "bc_loss": bc_loss}, run_dir / "checkpoint.pt")
    finish_run(run_dir, frames=0, monitor=reward_monitor(env), last_eval=last, bc_loss=bc_loss)
    print(f"wrote {RLRunFiles(run_dir).summary}: {json.dumps(last)}")
    env.close(raise_if_closed=False)
    return last
