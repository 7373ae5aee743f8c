"""Do the loss modules learn a standard dense-reward task? SAC-style RLPDLoss and EnsembleTD3Loss on
gymnasium's Pendulum-v1 (no demos, no VLM), as a correctness check apart from MetaWorld's sparse rewards.

    python recipes/experiments/loss_sanity.py --loss rlpd td3 --frames 6000 --out outputs/experiments/sanity

Prints, per loss, the mean return of 5 deterministic evaluation episodes every 1,000 frames (Pendulum: random
actions ~-1,200 to -1,500; a solved policy ~-150 to -200), and writes OUT/results.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from torchrl_d2r.objectives import (EnsembleTD3Loss, RLPDLoss, make_deterministic_actor, make_ensemble_qvalue,
                                    make_tanh_normal_actor)
from torchrl_d2r.rl.collectors import make_collector


def make_agent(kind: str, env):
    spec, obs = env.action_spec, env.observation_spec["observation"].shape[-1]
    q = make_ensemble_qvalue(obs, spec.shape[-1], num_heads=10)
    if kind == "rlpd":
        actor = make_tanh_normal_actor(obs, spec)
        loss = RLPDLoss(actor, q, action_spec=spec, num_min_qvalue_nets=2)
        return actor, actor, loss, 0.005, 3e-4
    actor = make_deterministic_actor(obs, spec)
    policy = TensorDictSequential(actor, AdditiveGaussianModule(spec, sigma_init=0.2, sigma_end=0.2))
    return actor, policy, EnsembleTD3Loss(actor, q, action_spec=spec, num_min_qvalue_nets=2), 0.005, 3e-4


@torch.no_grad()
def evaluate(env, actor, episodes: int = 5) -> float:
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return sum(float(env.rollout(200, actor)["next", "reward"].sum()) for _ in range(episodes)) / episodes


def run(kind: str, frames: int, seed: int) -> list[tuple[int, float]]:
    torch.manual_seed(seed)
    env, eval_env = GymEnv("Pendulum-v1"), GymEnv("Pendulum-v1")
    env.set_seed(seed)
    eval_env.set_seed(seed + 1000)
    actor, policy, loss, tau, lr = make_agent(kind, env)
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=tau)
    optim = torch.optim.Adam([p for p in loss.parameters() if p.requires_grad], lr=lr)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(frames), batch_size=256)
    collector = make_collector(env, policy, frames_per_batch=200, total_frames=frames, init_random_frames=1000)
    curve, done = [], 0
    bar = tqdm(total=frames, desc=kind)
    for batch in collector:
        done += batch.numel()
        rb.extend(batch.reshape(-1))
        if done > 1000:
            for _ in range(batch.numel()):  # UTD 1
                out = loss(rb.sample())
                optim.zero_grad()
                sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
                optim.step()
                updater.step()
        if done % 1000 == 0:
            curve.append((done, evaluate(eval_env, actor)))
            bar.set_postfix(eval_return=curve[-1][1])
        bar.update(batch.numel())
    collector.shutdown()
    return curve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loss", nargs="+", default=["rlpd", "td3"], choices=["rlpd", "td3"])
    parser.add_argument("--frames", type=int, default=6000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="outputs/experiments/sanity")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for kind in args.loss:
        start = time.perf_counter()
        results[kind] = {"curve": run(kind, args.frames, args.seed), "seconds": time.perf_counter() - start}
        print(kind, " ".join(f"{f}:{r:.0f}" for f, r in results[kind]["curve"]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
