"""Collector frames/s with episode-end VLM labeling vs. the same collector with no reward transform.

Usage:
    .venv/bin/python benchmarks/reward_transform_speed.py [--frames 400] [--max-steps 100] [--envs 1]

Both runs collect the same number of frames from the same MetaWorld env (critic camera on, random
policy) with ``torchrl.collectors.Collector``; the labeled run adds ``VLMRewardTransform`` on the tiny
random-weight Qwen3-VL (built offline into a temporary folder). The tiny model's scores are meaningless;
this measures the plumbing's cost. On a real 8B model the scoring cost is the model's forward.
"""
from __future__ import annotations

import argparse
import functools
import tempfile
import time
import warnings

import torch

import torchrl_d2r  # noqa: F401  (MUJOCO_GL)
from torchrl_d2r.critics import VLMSuccessDetector, generic_instruction
from torchrl_d2r.envs import get_task_info, make_env
from torchrl_d2r.transforms import VLMRewardTransform
from torchrl_d2r.vlm import TransformersVLM, build_tiny_qwen3_vl


def frames_per_second(make, frames: int, per_batch: int) -> float:
    from torchrl.collectors import Collector

    env = make()
    collector = Collector(env, None, frames_per_batch=per_batch, total_frames=frames)
    start = time.perf_counter()
    n = sum(batch.numel() for batch in collector)
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return n / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="metaworld/coffee-push")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--no-shadows", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as tmp:
        vlm = TransformersVLM(build_tiny_qwen3_vl(tmp), device="cpu")
        critic = VLMSuccessDetector(vlm, instruction=generic_instruction(get_task_info(args.task).instruction))
        base = functools.partial(make_env, args.task, critic_pixels=True, max_steps=args.max_steps, seed=0,
                                 shadows=not args.no_shadows)

        def labeled():
            from torchrl.envs import TransformedEnv

            return TransformedEnv(base(), VLMRewardTransform(critic))

        plain = frames_per_second(base, args.frames, args.max_steps)
        with_vlm = frames_per_second(labeled, args.frames, args.max_steps)
    print(f"{'collector':<40} {'frames/s':>9} {'ratio':>7}")
    print(f"{'no reward transform':<40} {plain:9.1f} {1.0:7.3f}")
    print(f"{'episode-end VLM labeling (tiny model)':<40} {with_vlm:9.1f} {with_vlm / plain:7.3f}")
    print(f"episodes scored: {vlm.stats.queries_scored}, backend seconds: {vlm.stats.seconds:.2f}")


if __name__ == "__main__":
    main()
