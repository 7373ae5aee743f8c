"""One reward-hacking cell end to end in float32 and with ``optim.autocast=bfloat16``, side by side.

Usage:
    .venv/bin/python benchmarks/autocast_cells.py --out outputs/benchmarks/autocast_cells \\
        --algo rlpd_td3_bc1 --task assembly --source strict-fnr59 --seed 0 --frames 15000

Starts the grid runner (``recipes/experiments/reward_hacking.py``) twice at once, one torch thread each, on the
same cell: ``OUT/float32`` as committed, ``OUT/bfloat16`` with ``--extra optim.autocast=bfloat16``; on a 2-core
machine each gets a core, so both see the same load. Then prints each one's wall time (the runner's, BC
pre-training and warm-up included), its loop's stages (``benchmarks/run_stages.py``) and its held-out success
(mean of the last two evaluations), and the float32 / bfloat16 ratios. A finished cell is not run again (the
runner skips it), so a rerun only prints.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from run_stages import STAGES, stage_seconds  # noqa: E402

VARIANTS = {"float32": [], "bfloat16": ["--extra", "optim.autocast=bfloat16"]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--algo", default="rlpd_td3_bc1")
    parser.add_argument("--task", default="assembly")
    parser.add_argument("--source", default="strict-fnr59")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=15000)
    parser.add_argument("--eval-every", type=int, default=2500)
    parser.add_argument("--eval-episodes", type=int, default=20)
    args = parser.parse_args(argv)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs = {}
    for variant, extra in VARIANTS.items():
        cmd = [sys.executable, str(ROOT / "recipes" / "experiments" / "reward_hacking.py"),
               "--out", str(args.out / variant), "--algos", args.algo, "--tasks", args.task,
               "--sources", args.source, "--seeds", str(args.seed), "--frames", str(args.frames),
               "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes), *extra]
        (args.out / variant).mkdir(parents=True, exist_ok=True)
        log = (args.out / variant / "runner.log").open("a")
        procs[variant] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    failed = [v for v, p in procs.items() if p.wait() != 0]
    if failed:
        raise SystemExit(f"the {', '.join(failed)} run failed: see {args.out}/<variant>/runner.log")
    name = f"{args.algo}_{args.task}_{args.source}_s{args.seed}"
    rows = {}
    for variant in VARIANTS:
        log = json.loads((args.out / variant / "logs" / f"{name}.json").read_text())
        last = [v for _, v in log["eval"]["success_rate"]]
        rows[variant] = {"wall": log.get("wall_s", float("nan")), **stage_seconds(args.out / variant / name),
                         "success": sum(last[-2:]) / len(last[-2:])}
    cols = ["wall", *STAGES]
    print(f"{name}, {args.frames} frames, both variants at once, one thread each")
    print("| variant | " + " | ".join(f"{c} (s)" for c in cols) + " | held-out success, last two evals |")
    print("|---|" + "---:|" * len(cols) + "---:|")
    for variant, r in rows.items():
        print(f"| {variant} | " + " | ".join(f"{r[c]:.0f}" for c in cols) + f" | {r['success']:.2f} |")
    f32, b16 = rows["float32"], rows["bfloat16"]
    print("| float32 / bfloat16 | " + " | ".join(f"{f32[c] / b16[c]:.2f}x" if b16[c] else "–" for c in cols)
          + " | |")


if __name__ == "__main__":
    main()
