"""Frames/s of loading a LeRobot demo dataset: a baseline commit's reader and this checkout's, side by side.

Usage:
    d2r collect --task metaworld/coffee-push --episodes 20 --seed 3 --policy-pixels --no-shadows --out DEMOS
    .venv/bin/python benchmarks/demo_loading_speed.py --demos DEMOS [--baseline 53a5eb2] [--repeats 1]

Every measurement runs in a fresh subprocess (one torch thread) whose ``PYTHONPATH`` holds the code under test:
the baseline's ``torchrl_d2r`` is exported from git (``git archive``) into a temporary folder, the current one is
this checkout's. Imports and a first opening of the dataset (lerobot's metadata and table load, which both
versions share) are not timed; what is timed:

- ``read_demo_episodes``: every frame of every camera decoded (``d2r collect --policy-pixels``: the critic's
  224 px view and the policy's 84 px view);
- the recipes' demo path: ``demo_transitions(..., pixels=True, n_steps=3)`` (the policy view, 3-step returns)
  and the RLPD offline buffer built from it — as ``recipes/rlpd/utils.py`` builds it in each version: the
  baseline copies the transitions into a ``LazyTensorStorage``, the current one wraps them in a ``TensorStorage``.

Frames/s counts dataset frames (rows), whatever the number of cameras, per second of wall time and per second
of the worker's CPU time (all its threads: on shared cores the wall time measures the neighbours too). Each row
also prints a digest of the loaded tensors, so the run itself shows whether both versions load the same data.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ("read_demo_episodes", "recipe demos + RLPD offline buffer")
REPO = Path(__file__).resolve().parents[1]


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(a.tobytes() if hasattr(a, "tobytes") else str(a).encode())
    return h.hexdigest()[:16]


def _worker(demos: str, stage: str, storage: str) -> dict:
    import torch

    torch.set_num_threads(1)
    from torchrl_d2r.data import open_lerobot_dataset, read_demo_episodes

    open_lerobot_dataset(demos)  # warm: lerobot's metadata and the parquet tables, read by both versions alike
    if stage == STAGES[0]:
        start, cpu = time.perf_counter(), time.process_time()
        episodes = read_demo_episodes(demos, progress=False)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        frames = sum(len(e) for e in episodes)
        digest = _digest(x for e in episodes for x in (*[e.images[c] for c in sorted(e.images)], e.state,
                                                        e.action, e.success, e.reward, e.task))
    else:
        from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorStorage

        from torchrl_d2r.rl.transitions import demo_transitions, transition_keys

        start, cpu = time.perf_counter(), time.process_time()
        data = demo_transitions(demos, transition_keys(True, n_steps=3), pixels=True, n_steps=3)
        if storage == "copy":
            offline = ReplayBuffer(storage=LazyTensorStorage(data.shape[0]))
            offline.extend(data)
        else:
            offline = ReplayBuffer(storage=TensorStorage(data))
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        frames = len(offline)
        stored = offline[:]
        digest = _digest(stored.get(k).numpy() for k in sorted(stored.keys(True, True), key=str))
    return {"seconds": seconds, "cpu_seconds": cpu, "frames": frames, "digest": digest}


def _measure(code: Path, demos: str, stage: str, storage: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    out = subprocess.run([sys.executable, __file__, "--worker", stage, "--storage", storage, "--demos", demos],
                         env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"the {stage!r} worker on {code} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="a LeRobot dataset folder (d2r collect --policy-pixels)")
    parser.add_argument("--baseline", default="53a5eb2", help="git revision of the code to compare against")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--worker", choices=STAGES, help=argparse.SUPPRESS)
    parser.add_argument("--storage", choices=("copy", "wrap"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(_worker(args.demos, args.worker, args.storage)))
        return
    from tqdm.auto import tqdm

    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", args.baseline, "torchrl_d2r"],
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        versions = {f"baseline {args.baseline}": (Path(tmp), "copy"), "current": (REPO, "wrap")}
        runs = [(stage, name) for stage in STAGES for _ in range(args.repeats) for name in versions]
        results: dict = {}
        for stage, name in tqdm(runs, desc="measuring"):
            code, storage = versions[name]
            results.setdefault((stage, name), []).append(_measure(code, args.demos, stage, storage))
    print(f"{'stage':<36} {'code':<18} {'frames':>6} {'wall s':>7} {'CPU s':>7} {'frames/s':>9} "
          f"{'frames/CPU-s':>12} {'speed-up (CPU)':>14}  digest")
    for stage in STAGES:
        base = None
        for name in versions:
            rs = results[(stage, name)]
            # the least disturbed of the repeats (shared cores): the shortest wall time, and its CPU time
            best = min(rs, key=lambda r: r["seconds"])
            per_cpu = best["frames"] / best["cpu_seconds"]
            base = base or per_cpu
            digests = ",".join(sorted({r["digest"] for r in rs}))
            print(f"{stage:<36} {name:<18} {best['frames']:>6} {best['seconds']:>7.2f} {best['cpu_seconds']:>7.2f} "
                  f"{best['frames'] / best['seconds']:>9.1f} {per_cpu:>12.1f} {per_cpu / base:>13.2f}x  {digests}")


if __name__ == "__main__":
    main()
