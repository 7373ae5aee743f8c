"""The reward-hacking experiment without a VLM: IBRL/RLPD on GT vs. confusion-model rewards.

``--algos``: ibrl, rlpd (SAC, RLPD's own config) or rlpd_td3 (the IBRL repo's RLPD baseline, the one the
paper ran in simulation: ``recipes/rlpd/config_td3.yaml``). Runs the recipes one after another (each a subprocess, logs in OUT/<algo>_<task>_<source>_s<seed>/) and
writes OUT/results.json with each run's final GT eval success and the monitor's rates. Re-running the same
command resumes: runs in results.json, or whose folder holds a finished run, are not run again.

    python recipes/experiments/reward_hacking.py --out outputs/experiments/reward_hacking \
        --algos ibrl --tasks assembly coffee-push --seeds 0 1 --frames 20000
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RECIPES = {"ibrl": ("ibrl", []), "rlpd": ("rlpd", []), "rlpd_td3": ("rlpd", ["--config-name", "config_td3"])}
# source name -> hydra overrides; premature-near: the premature critic gated on MetaWorld's near_object (the
# gripper within 3 cm of the object) instead of grasp_success, which coffee-push never reports on a push
SOURCES = {"gt": ["reward.source=gt"], "premature": ["reward.source=premature", "reward.fp_rate=0.26"],
           "premature-near": ["reward.source=premature", "reward.fp_rate=0.26", "reward.progress_key=near_object"],
           "strict": ["reward.source=strict", "reward.fn_rate=0.31"]}
# the paper's motivating example (§3, Fig. 2): the critic asked at every step. premature-step is fooled in every
# episode (fp_rate 1: each step the object is held pays like a solved one), strict-step misses 31 % of episodes
PER_STEP = ["reward.mode=per_step"]
SOURCES.update({"gt-step": ["reward.source=gt", *PER_STEP],
                "premature-step": ["reward.source=premature", "reward.fp_rate=1.0", *PER_STEP],
                "strict-step": ["reward.source=strict", "reward.fn_rate=0.31", *PER_STEP]})


def record(results_path: Path, name: str, run: Path) -> None:
    """Adds one finished run to results.json, re-reading the file first so runners sharing a folder keep
    each other's entries."""
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    results[name] = {"run": str(run), **json.loads((run / "summary.json").read_text())}
    results_path.write_text(json.dumps(results, indent=2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--algos", nargs="+", default=["ibrl", "rlpd_td3"], choices=sorted(RECIPES))
    parser.add_argument("--tasks", nargs="+", default=["assembly", "coffee-push"])
    parser.add_argument("--sources", nargs="+", default=["gt", "premature", "strict"], choices=list(SOURCES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--extra", nargs="*", default=[], help="more hydra overrides for every run")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    for algo in args.algos:
        for task in args.tasks:
            demos = ROOT / "outputs" / "demos" / f"metaworld_{task}"
            if not (demos / "meta" / "d2r.json").is_file():
                subprocess.run([str(Path(sys.executable).parent / "d2r"), "collect", "--task", f"metaworld/{task}",
                                "--episodes", "3", "--out", str(demos), "--no-shadows"], check=True)
            for source in args.sources:
                for seed in args.seeds:
                    name = f"{algo}_{task}_{source}_s{seed}"
                    if name in results:
                        continue
                    log_dir = out / name
                    finished = sorted(log_dir.glob("*/summary.json"))
                    if finished:  # its runner was stopped after the run ended: record it, do not run it again
                        record(results_path, name, finished[-1].parent)
                        continue
                    script, config = RECIPES[algo]
                    cmd = [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), *config,
                           f"demos.path={demos}",
                           f"env.task=metaworld/{task}", f"env.seed={seed}",
                           f"collector.total_frames={args.frames}", f"logger.log_dir={log_dir}",
                           f"hydra.run.dir={log_dir / 'hydra'}", *SOURCES[source], *args.extra]
                    print("running", name, flush=True)
                    subprocess.run(cmd, check=True, cwd=ROOT)
                    run = max((p for p in log_dir.iterdir() if p.is_dir() and p.name != "hydra"),
                              key=lambda p: p.stat().st_mtime)  # the newest, if an interrupted run left one
                    record(results_path, name, run)


if __name__ == "__main__":
    main()
