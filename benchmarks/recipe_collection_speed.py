"""Env frames/s of the recipes' collection loop, and whether torch.compile pays for the IBRL update.

Usage:
    .venv/bin/python benchmarks/recipe_collection_speed.py [--frames 2000] [--updates 200]

Collection: ``torchrl.collectors.Collector`` over the IBRL recipe's training env (state policy, 100-step
MetaWorld assembly episodes) with (a) no policy (random actions), (b) the IBRL acting rule (actor + BC policy
+ the 10-head critic scoring both proposals) on the GT reward, and (c) the IBRL acting rule on the episode-end
VLM reward (tiny random-weight Qwen3-VL; critic camera rendered on demand vs. at every step). Updates: the
IBRL state update (batch 256, 10 heads) eager vs. ``torch.compile``-d loss forward. Ratios are to (a) and to
eager in the same run. One torch thread.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import torchrl_d2r  # noqa: F401,I001  (sets MUJOCO_GL before anything imports mujoco)
import torch
from omegaconf import OmegaConf
from torchrl.collectors import Collector

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the `recipes` package
from recipes.common.utils import make_environment  # noqa: E402
from recipes.ibrl.utils import make_ibrl_agent, make_loss_module, make_policy  # noqa: E402


def collection_fps(env, policy, frames: int) -> float:
    collector = Collector(env, policy, frames_per_batch=100, total_frames=frames)
    start = time.perf_counter()
    n = sum(b.numel() for b in collector)
    fps = n / (time.perf_counter() - start)
    collector.shutdown()
    return fps


def update_rate(loss, optims, updater, batch, n: int, forward) -> float:
    def step():
        out = forward(batch)
        for o in optims:
            o.zero_grad()
        (out["loss_qvalue"] + out["loss_actor"]).backward()
        for o in optims:
            o.step()
        updater.step()

    for _ in range(3):  # warm-up (and compilation)
        step()
    start = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--updates", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    from recipes.common import compose_recipe

    cfg = compose_recipe("ibrl", "config", ["demos.path=unused"])
    env = make_environment(cfg)
    actor, bc, qnet = make_ibrl_agent(cfg, env)
    loss, updater = make_loss_module(cfg, env, actor, bc, qnet)
    policy = make_policy(cfg, loss)

    rows = [("random actions, GT reward", collection_fps(env, None, args.frames))]
    rows.append(("IBRL acting rule, GT reward", collection_fps(env, policy, args.frames)))
    with tempfile.TemporaryDirectory() as tmp:
        from torchrl_d2r.vlm import build_tiny_qwen3_vl

        critic = build_tiny_qwen3_vl(Path(tmp) / "tiny")
        vlm_frames = max(200, args.frames // 10)
        for on_demand in (False, True):
            vcfg = cfg.copy()
            vcfg.reward = OmegaConf.create({"source": "vlm", "critic": str(critic), "render_on_demand": on_demand})
            venv = make_environment(vcfg)
            name = "on demand" if on_demand else "every step"
            rows.append((f"IBRL acting rule, VLM reward, critic camera {name}", collection_fps(venv, policy,
                                                                                             vlm_frames)))
            venv.close()
    env.close()
    print(f"{'collection loop (Collector, 1 env, assembly, state policy)':<62}{'frames/s':>10}{'ratio':>8}")
    for name, fps in rows:
        print(f"{name:<62}{fps:>10.1f}{fps / rows[0][1]:>8.3f}")

    from torchrl_d2r.rl.transitions import to_training_data, transition_keys

    keys = transition_keys(False, n_steps=cfg.optim.n_steps)
    env = make_environment(cfg)
    data = to_training_data(env.rollout(100), keys, n_steps=cfg.optim.n_steps)
    batch = data[torch.randint(0, data.shape[0], (cfg.optim.batch_size,))]
    critic_opt = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=1e-4)
    actor_opt = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=1e-4)
    eager = update_rate(loss, (critic_opt, actor_opt), updater, batch, args.updates, loss)
    try:
        compiled_forward = torch.compile(loss)
        compiled = update_rate(loss, (critic_opt, actor_opt), updater, batch, args.updates, compiled_forward)
        note = ""
    except Exception as err:  # report, don't hide: compile support for functional losses varies
        compiled, note = float("nan"), f"  (torch.compile failed: {type(err).__name__}: {str(err)[:80]})"
    print(f"\n{'IBRL state update (batch 256, 10 heads)':<62}{'updates/s':>10}{'ratio':>8}")
    print(f"{'eager':<62}{eager:>10.1f}{1.0:>8.3f}")
    print(f"{'torch.compile(loss)':<62}{compiled:>10.1f}{compiled / eager:>8.3f}{note}")
    env.close()


if __name__ == "__main__":
    main()
