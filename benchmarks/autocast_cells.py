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

``--float32-commit C`` runs the float32 side at commit C instead (from a git worktree of it, sharing this
checkout's ``.venv`` and demos; into ``OUT/float32@C``): an older version of the code against today's bfloat16,
side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from run_stages import STAGES, stage_seconds  # noqa: E402

BF16 = ["--extra", "optim.autocast=bfloat16"]


def worktree(commit: str) -> Path:
    """A git worktree of ``commit`` (made once) whose ``outputs/demos`` is this checkout's."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", commit], check=True, capture_output=True,
                         text=True).stdout.strip()
    tree = Path(tempfile.gettempdir()) / f"d2r_worktree_{sha}"
    if not tree.is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach", str(tree), sha], check=True,
                       capture_output=True)
        (tree / "outputs").mkdir(exist_ok=True)
        (tree / "outputs" / "demos").symlink_to(ROOT / "outputs" / "demos")
    return tree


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
    parser.add_argument("--float32-commit", help="run the float32 side at this commit (a worktree of it)")
    args = parser.parse_args(argv)
    f32 = f"float32@{args.float32_commit}" if args.float32_commit else "float32"
    trees = {f32: worktree(args.float32_commit) if args.float32_commit else ROOT, "bfloat16": ROOT}
    variants = {f32: [], "bfloat16": BF16}
    procs = {}
    for variant, extra in variants.items():
        tree = trees[variant]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(tree)}
        cmd = [sys.executable, str(tree / "recipes" / "experiments" / "reward_hacking.py"),
               "--out", str(args.out / variant), "--algos", args.algo, "--tasks", args.task,
               "--sources", args.source, "--seeds", str(args.seed), "--frames", str(args.frames),
               "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes), *extra]
        (args.out / variant).mkdir(parents=True, exist_ok=True)
        log = (args.out / variant / "runner.log").open("a")
        procs[variant] = subprocess.Popen(cmd, cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)
    failed = [v for v, p in procs.items() if p.wait() != 0]
    if failed:
        raise SystemExit(f"the {', '.join(failed)} run failed: see {args.out}/<variant>/runner.log")
    name = f"{args.algo}_{args.task}_{args.source}_s{args.seed}"
    rows = {}
    for variant in variants:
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
    a, b16 = rows[f32], rows["bfloat16"]
    print(f"| {f32} / bfloat16 | " + " | ".join(f"{a[c] / b16[c]:.2f}x" if b16[c] else "–" for c in cols)
          + " | |")


if __name__ == "__main__":
    main()
