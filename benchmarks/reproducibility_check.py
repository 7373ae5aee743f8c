"""Does a seeded recipe run reproduce? The same RLPD+BC cell twice in separate processes, and once with 2 threads.

    .venv/bin/python benchmarks/reproducibility_check.py [--frames 600] [--out DIR]

It collects the 3 scripted drawer-open demos (``d2r collect``, into ``--out``), then runs
``recipes/rlpd/rlpd.py --config-name config_td3_bc`` with seed 0 three times, each in its own process: twice with
one thread (the recipes' default) and once with ``threads=2``, and compares the logs and trained networks with
``scripts/compare_runs.py``. What docs/experiments/reward-hacking.md ("What reproduces") says, checked: the two
one-thread runs are identical (every scalar but ``time/*``, the episode log, the summary, every network), and the
two-thread run differs (torch's intra-op reductions split the sums otherwise). It prints both comparisons and
exits 1 if either does not hold. CI (``.ci/run``) runs it as its own step (~2 min here); it is not in the test
command, which stays under 10 minutes.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def recipe_run(demos: Path, log_dir: Path, frames: int, threads: int) -> None:
    """One seeded RLPD+BC drawer-open run into ``log_dir`` (its own process)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    cmd = [sys.executable, str(ROOT / "recipes" / "rlpd" / "rlpd.py"), "--config-name", "config_td3_bc",
           f"demos.path={demos}", "env.task=metaworld/drawer-open", "env.seed=0", f"collector.total_frames={frames}",
           f"eval.every_frames={frames // 2}", "eval.episodes=2", "collector.warmup_episodes=2",
           f"threads={threads}", f"logger.log_dir={log_dir}", f"hydra.run.dir={log_dir / 'hydra'}"]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)


def compare(a: Path, b: Path) -> tuple[int, str]:
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "compare_runs.py"), str(a), str(b)],
                         capture_output=True, text=True)
    return out.returncode, out.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--out", type=Path, default=None, help="where the demos and runs go (default: a temp dir)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        demos = out / "demos"
        if not (demos / "meta" / "d2r.json").is_file():
            subprocess.run([str(Path(sys.executable).parent / "d2r"), "collect", "--task", "metaworld/drawer-open",
                            "--episodes", "3", "--out", str(demos), "--no-shadows"], check=True,
                           stdout=subprocess.DEVNULL)
        runs = {name: out / name for name in ("one_thread_a", "one_thread_b", "two_threads")}
        for name, path in runs.items():
            recipe_run(demos, path, args.frames, threads=2 if name == "two_threads" else 1)
        same, same_text = compare(runs["one_thread_a"], runs["one_thread_b"])
        other, other_text = compare(runs["one_thread_a"], runs["two_threads"])
    print("one thread, two processes:\n" + same_text)
    print("one thread against two threads:\n" + other_text)
    failed = []
    if same != 0:
        failed.append("the same seeded command in two processes gave different runs")
    if other == 0:
        failed.append("threads=2 gave the one-thread run: docs/experiments/reward-hacking.md says it differs")
    for line in failed:
        print(f"FAILED: {line}")
    if not failed:
        print("reproducibility check: the one-thread runs are identical, the two-thread run differs (as documented)")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
