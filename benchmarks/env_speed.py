"""Env steps/s with and without critic-camera rendering, shadows on and off, side by side.

Usage:
    .venv/bin/python benchmarks/env_speed.py [--steps 200] [--tasks metaworld/box-close robosuite/can]

Each configuration runs the same number of random-action policy steps on one env in this process
(one torch thread); the table reports steps/s and the ratio to the no-rendering run of the task.
"""
from __future__ import annotations

import argparse
import time

import torch

import torchrl_d2r  # noqa: F401  (MUJOCO_GL)
from torchrl_d2r.envs import make_env

CONFIGS = {
    "no rendering": dict(),
    "critic 224px, shadows+reflections": dict(critic_pixels=True),
    "critic 224px, shadows off": dict(critic_pixels=True, shadows=False),
    "critic 224px, shadows+reflections off": dict(critic_pixels=True, shadows=False, reflections=False),
    "critic 224px + policy 84px (resized)": dict(critic_pixels=True, pixels=True),
}


def steps_per_second(task: str, steps: int, **kwargs) -> float:
    env = make_env(task, seed=0, **kwargs)
    env.set_seed(0)
    env.rollout(3, break_when_any_done=False)  # warm-up: renderer creation, first frames
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--tasks", nargs="+", default=["metaworld/box-close", "robosuite/can"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{'task':<22} {'configuration':<40} {'steps/s':>9} {'ratio':>7}")
    for task in args.tasks:
        base = None
        for name, kwargs in CONFIGS.items():
            sps = steps_per_second(task, args.steps, **kwargs)
            base = base or sps
            print(f"{task:<22} {name:<40} {sps:9.1f} {sps / base:7.3f}", flush=True)


if __name__ == "__main__":
    main()
