"""The optimizer's critic cost, plain vs. optimized, side by side in one process (issue 7's benchmark).

Usage:
    .venv/bin/python benchmarks/optimizer_cost.py [--demos outputs/demos/metaworld_box-close] [--steps 5]

Runs one Demo2Reward optimization twice on the same real MetaWorld D_sub with the same seeds:

- plain: every prompt scored in full (``shared_prefix=False``), every candidate on every clip, no cache;
- optimized: shared image prefix with cached clip prefixes and per-frame vision outputs, racing, and the
  on-disk score cache,

and prints prefill tokens, vision-encoder images, clips scored, critic wall time and their ratios, and
whether the accepted prompts and the result are the same. Then env frames/s of an episode-end VLM reward
env with the critic camera rendered at every step vs. on demand.

The critic and the meta-critic are the tiny RANDOM-WEIGHT Qwen3-VL (built offline into a temporary folder):
its decisions mean nothing. A random model puts P("1") of nearly every clip on one side of 0.5, so every
prompt would tie; the decision threshold is set to the median P("1") of the initial prompt on D_sub so that
decisions vary (``--threshold`` overrides). The demos come from ``d2r collect --task metaworld/box-close``.
"""
from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

import torchrl_d2r  # noqa: F401  (MUJOCO_GL)
from torchrl_d2r.critics import VLMSuccessDetector, generic_instruction
from torchrl_d2r.data import PrefixClipDataset, read_demo_episodes
from torchrl_d2r.data.lerobot_io import read_sidecar
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings, evaluate_instruction
from torchrl_d2r.vlm import SamplingParams, TransformersVLM, build_tiny_qwen3_vl


def run(model: Path, d_sub, task: str, out: Path, *, optimized: bool, steps: int, threshold: float, seed: int):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kwargs = dict(prefix_cache_size=4096, vision_cache_size=8192) if optimized else dict(shared_prefix=False)
        critic_vlm = TransformersVLM(model, device="cpu", **kwargs)
        meta = TransformersVLM(model, device="cpu")
    critic = VLMSuccessDetector(critic_vlm, threshold=threshold)
    settings = OptimizerSettings(steps=steps, restarts=1, seed=seed,
                                 sampling=SamplingParams(max_new_tokens=24, temperature=1.3, top_p=0.97, top_k=50))
    opt = Demo2RewardOptimizer(critic, [meta], d_sub, generic_instruction(task), out, settings=settings,
                               progress=True, racing=optimized, score_cache=optimized)
    start = time.perf_counter()
    result = opt.run()
    wall = time.perf_counter() - start
    stats = critic_vlm.stats
    import json

    steps = [json.loads(x) for x in (out / "runs" / "meta0_restart0" / "steps.jsonl").read_text().splitlines()][1:]
    rejected = [x["clips_scored"] for x in steps if x.get("candidate") and not x["accepted"]]
    return {"result": result, "rejected clips": rejected, "prefill tokens": stats.prefill_tokens,
            "vision-encoder images": stats.vision_images,
            "clips scored": opt.clips_scored, "critic wall time (s)": stats.seconds, "optimizer wall time (s)": wall}


def env_fps(task: str, frames: str, episodes: int, max_steps: int) -> float:
    """Frames/s of the env an episode-end VLM reward wraps (224 px critic camera, random actions)."""
    from torchrl_d2r.envs import make_env
    from torchrl_d2r.frame_indices import subsample_indices

    # "episode_end": only the 5 frames the episode-end reward model reads (what make_reward_env asks for)
    steps = subsample_indices(max_steps + 1, 5) if frames == "episode_end" else frames
    env = make_env(task, critic_pixels=True, max_steps=max_steps, seed=0, critic_frames=steps)
    env.rollout(2)  # renderer start-up outside the timing
    start = time.perf_counter()
    for _ in range(episodes):
        env.rollout(max_steps)
    fps = episodes * max_steps / (time.perf_counter() - start)
    env.close()
    return fps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default="outputs/demos/metaworld_box-close")
    parser.add_argument("--num-demos", type=int, default=3)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--env-episodes", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    side = read_sidecar(args.demos)
    camera = side["critic_camera"]
    demos = read_demo_episodes(args.demos, cameras=[camera], episodes=list(range(args.num_demos)))
    d_sub = PrefixClipDataset(demos, camera=camera, num_demos=args.num_demos, num_test=0)
    task = side.get("instruction") or demos[0].task
    with tempfile.TemporaryDirectory() as tmp:
        model = build_tiny_qwen3_vl(Path(tmp) / "tiny")
        threshold = args.threshold
        if threshold is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                probe = VLMSuccessDetector(TransformersVLM(model, device="cpu", prefix_cache_size=4096))
            threshold = float(np.median(evaluate_instruction(probe, d_sub, generic_instruction(task)).p_success))
        print(f"{d_sub}\ndecision threshold {threshold:.6f}; tiny RANDOM-WEIGHT model: decisions mean nothing")
        plain = run(model, d_sub, task, Path(tmp) / "plain", optimized=False, steps=args.steps, threshold=threshold,
                    seed=args.seed)
        fast = run(model, d_sub, task, Path(tmp) / "fast", optimized=True, steps=args.steps, threshold=threshold,
                   seed=args.seed)
    same = ([r.accepted_steps for r in plain["result"].runs] == [r.accepted_steps for r in fast["result"].runs]
            and plain["result"].instruction == fast["result"].instruction
            and plain["result"].confusion == fast["result"].confusion)
    print(f"\n{'':<26}{'plain':>14}{'optimized':>14}{'ratio':>9}")
    for key in ("prefill tokens", "vision-encoder images", "clips scored", "critic wall time (s)",
                "optimizer wall time (s)"):
        a, b = plain[key], fast[key]
        fmt = "{:>14.1f}" if isinstance(a, float) else "{:>14d}"
        print(f"{key:<26}{fmt.format(a)}{fmt.format(b)}{a / max(b, 1e-9):>8.1f}x")
    per_step = lambda r: r["clips scored"] / (args.steps + 1)  # noqa: E731  (the initial evaluation + steps)
    print(f"{'clips scored per step':<26}{per_step(plain):>14.1f}{per_step(fast):>14.1f}"
          f"{per_step(plain) / max(per_step(fast), 1e-9):>8.1f}x")
    for name, r in (("plain", plain), ("optimized", fast)):
        rej = r["rejected clips"]
        if rej:
            print(f"clips scored per rejected candidate, {name}: {np.mean(rej):.1f} (over {len(rej)} rejections)")
    print(f"accepted steps plain {plain['result'].runs[0].accepted_steps}, optimized "
          f"{fast['result'].runs[0].accepted_steps}; same accepted prompts and result: {same}")

    task_name = side["task"]
    max_steps = int(side.get("max_steps", 100))
    every = env_fps(task_name, "all", args.env_episodes, max_steps)
    on_demand = env_fps(task_name, "episode_end", args.env_episodes, max_steps)
    print(f"\nenv frames/s, {task_name}, 224 px critic camera, episode-end reward, random actions:")
    print(f"{'render every step':<26}{every:>14.1f}\n{'render on demand':<26}{on_demand:>14.1f}"
          f"{on_demand / every:>8.1f}x")


if __name__ == "__main__":
    main()
