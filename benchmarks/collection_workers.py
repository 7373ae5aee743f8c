"""Env frames/s of the recipes' collection against the number of env workers, with the episode-end VLM reward
served by a loopback server with a fixed latency per request and a fixed number of concurrent slots.

Usage:
    .venv/bin/python benchmarks/collection_workers.py [--latency 0.5] [--slots 4] [--workers 1 2 4]
        [--kinds multi_async multi_sync]

Each row runs ``recipes.common.utils.make_collector`` on the RLPD recipe's training env (100-step
MetaWorld episodes, 224 px critic camera rendered on demand at the 5 frames the critic reads, shadows on, random
actions: collection only, no updates) with ``reward.source=vlm`` on the server (``OpenAIVLM``, default client
concurrency 8), for a collector kind, a number of workers and who labels (``reward.label_in``). frames/s counts
the labeled frames the collector yields after its first batch (worker start-up excluded; reported apart), per
second of wall time. ``occupancy`` is the server's mean busy fraction of its slots over its busy period
(``torchrl_d2r.testing.latency_server.LatencySlotServer``, answering with the keyword-threshold critic double).
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import torchrl_d2r  # noqa: F401,I001  (sets MUJOCO_GL before anything imports mujoco)
import torch
from omegaconf import OmegaConf

from torchrl_d2r.testing.latency_server import ConcurrentKeywordCritic, LatencySlotServer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the recipes package (recipes/common: the recipes' env and collector factories)
from recipes.common.utils import make_collector, make_environment  # noqa: E402


def run(cfg, server, kind: str, workers: int, label_in: str, episodes: int) -> dict:
    cfg = OmegaConf.merge(cfg, {"collector": {"kind": kind, "num_workers": workers,
                                              "total_frames": 100 * (1 + episodes)},
                                "reward": {"label_in": label_in}})
    start = time.perf_counter()
    env = make_environment(cfg)
    collector = make_collector(cfg, env, None)
    first, frames = None, 0
    for batch in collector:
        if first is None:
            first = time.perf_counter()
            server.reset()
            continue
        frames += batch.numel()
    wall = time.perf_counter() - first
    occupancy = server.occupancy()["fraction"]
    collector.shutdown()
    env.close(raise_if_closed=False)
    return {"fps": frames / wall, "startup": first - start, "occupancy": occupancy, "frames": frames}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=0.5, help="seconds per request")
    parser.add_argument("--slots", type=int, default=4, help="requests the server serves at once")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--episodes", type=int, default=4, help="measured episodes per row (after the first batch)")
    parser.add_argument("--kinds", nargs="+", default=["multi_async"], help="collector kinds with spawned workers")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    # the keyword-threshold critic double answers (a deterministic P("1") from the last frame's brightness)
    server = LatencySlotServer(ConcurrentKeywordCritic(), slots=args.slots, latency=args.latency)
    from recipes.common import compose_recipe

    cfg = compose_recipe("rlpd", "config", ["demos.path=unused", "reward.source=vlm", f"reward.critic={server.url}"])
    rows = []
    for label_in in ("worker", "trainer"):
        for workers in args.workers:
            # one worker in this process is the plain single-env path; spawned workers: multi_async (and
            # --kinds multi_sync)
            kinds = ["sync"] if workers == 1 and label_in == "worker" else list(args.kinds)
            for kind in kinds:
                episodes = max(args.episodes, 2 * workers)
                r = run(cfg, server, kind, workers, label_in, episodes)
                rows.append((label_in, kind, workers, r))
                print(f"{label_in:8s} {kind:12s} {workers:2d}  {r['fps']:7.1f} frames/s  occupancy "
                      f"{r['occupancy']:.2f}  start-up {r['startup']:5.1f} s  ({r['frames']} frames)", flush=True)
    server.close()
    print(f"\nlatency {args.latency} s per request, {args.slots} slots; {torch.get_num_threads()} torch thread; "
          f"this machine: {__import__('os').cpu_count()} CPU cores")
    print("| label_in | kind | workers | frames/s | server occupancy | start-up (s) |")
    print("|---|---|---|---|---|---|")
    for label_in, kind, workers, r in rows:
        print(f"| {label_in} | {kind} | {workers} | {r['fps']:.1f} | {r['occupancy']:.2f} | {r['startup']:.1f} |")


if __name__ == "__main__":
    main()
