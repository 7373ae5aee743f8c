"""The reward-hacking experiment's grid runner: IBRL/RLPD on GT vs. confusion-model rewards, cell by cell.

A cell is ``<algo>_<task>_<source>_s<seed>``: one recipe run (a subprocess, its logs in OUT/<cell>/). Every cell
uses the same protocol (``--frames``, ``--eval-every``, ``--eval-episodes``; docs/experiments/reward-hacking.md
fixes them), and ``--jobs`` cells run side by side. Re-running the same command continues an interrupted grid:
cells already in OUT/results.json, or whose folder holds a finished run, are not run again; a cell whose run
was cut off mid-way is started afresh.

For each finished cell it writes a compact log, OUT/logs/<cell>.json — the commit and command it ran with, its
evaluation curve (success at the last step and at any step), its training episodes and its summary — which
``report_reward_hacking.py`` turns into the tables and figures. ``--algos``:

- ``ibrl``: IBRL (recipes/ibrl);
- ``rlpd_td3``: the IBRL repo's MetaWorld RLPD, the one the paper ran (``recipes/rlpd/config_td3.yaml``);
- ``rlpd_td3_bc``: RLPD+BC, the same plus an imitation term on the demo half of the batch (``config_td3_bc``);
- ``rlpd``: RLPD's own SAC (``config.yaml``);
- ``rlpd_sac_sparse``: the same with its authors' sparse-task settings (``config_sac_sparse.yaml``).

    python recipes/experiments/reward_hacking.py --out outputs/experiments/reward_hacking \\
        --algos rlpd_td3_bc ibrl --tasks drawer-open --sources gt premature-half strict --seeds 0 1 2 3 4 \\
        --frames 10000 --jobs 2
"""
from __future__ import annotations

import argparse
import fcntl
import json
import subprocess
import sys
import time
from pathlib import Path

from torchrl_d2r.rl.machine import machine_facts
from torchrl_d2r.rl.run_files import SUMMARY_JSON, RLRunFiles

ROOT = Path(__file__).resolve().parents[2]
RECIPES = {"ibrl": ("ibrl", []), "rlpd": ("rlpd", []), "rlpd_td3": ("rlpd", ["--config-name", "config_td3"]),
           "rlpd_td3_bc": ("rlpd", ["--config-name", "config_td3_bc"]),
           # the imitation term 10x stronger: what assembly needs (bc_coef 0.1 learned nothing there; measured in
           # docs/experiments/reward-hacking.md)
           "rlpd_td3_bc1": ("rlpd", ["--config-name", "config_td3_bc", "optim.bc_coef=1.0"]),
           # TD3+BC's weighting (alpha 2.5 on Q/mean|Q|, BC 1.0): the imitation term keeps its weight when the Q
           # scale grows with a reward paid at every step (the per-step Fig. 2 cells)
           "rlpd_td3_bc_qn": ("rlpd", ["--config-name", "config_td3_bc", "optim.bc_coef=1.0",
                                       "optim.actor_q_norm=2.5"]),
           "rlpd_sac_sparse": ("rlpd", ["--config-name", "config_sac_sparse"]),
           # the reward-free baselines (recipes/bc): BC alone on the demos, evaluated on the RL cells' schedule
           "bc_ibrl": ("bc", []), "bc_rlpd_actor": ("bc", ["--config-name", "config_rlpd_actor"])}
BC_ALGOS = ("bc_ibrl", "bc_rlpd_actor")
# source name -> hydra overrides. The premature critics pay a failed episode with probability 0.26 when its
# "progress" predicate held at some step: premature (assembly: grasped), premature-near (coffee-push: the gripper
# within 3 cm of the mug), premature-half (drawer-open: the drawer more than half open, handle < 10 cm from the
# target; success is < 3 cm). fp-any pays any failed episode with probability 0.26: a false positive unrelated to
# progress (drawer-open's failures never move the drawer far enough for premature-half to fire; measured in
# docs/experiments/reward-hacking.md). strict misses 31 % of successes.
SOURCES = {"gt": ["reward.source=gt"], "premature": ["reward.source=premature", "reward.fp_rate=0.26"],
           "premature-near": ["reward.source=premature", "reward.fp_rate=0.26", "reward.progress_key=near_object"],
           "premature-half": ["reward.source=premature", "reward.fp_rate=0.26", "reward.progress_key=obj_to_target",
                              "reward.progress_below=0.1"],
           "fp-any": ["reward.source=premature", "reward.fp_rate=0.26", "reward.progress_key=obj_to_target",
                      "reward.progress_below=1000"],  # a distance below 1 km: every failed episode qualifies
           "strict": ["reward.source=strict", "reward.fn_rate=0.31"]}
# the paper's motivating example (§3, Fig. 2): the critic asked at every step. premature-step is fooled in every
# episode (fp_rate 1: each step the object is held pays like a solved one), strict-step misses 31 % of episodes
PER_STEP = ["reward.mode=per_step"]
SOURCES.update({"gt-step": ["reward.source=gt", *PER_STEP],
                "premature-step": ["reward.source=premature", "reward.fp_rate=1.0", *PER_STEP],
                "strict-step": ["reward.source=strict", "reward.fn_rate=0.31", *PER_STEP],
                "premature-half-step": [*SOURCES["premature-half"][:1], "reward.fp_rate=1.0",
                                        *SOURCES["premature-half"][2:], *PER_STEP]})
# the paper's stricter optimized MetaWorld critics (Assemble-Nut TPR 14.9 %, Stick-Pull 41.3 %: FNR 0.85, 0.59),
# and a premature critic that pays every grasped failure (assembly)
SOURCES.update({"strict-fnr59": ["reward.source=strict", "reward.fn_rate=0.59"],
                "strict-fnr85": ["reward.source=strict", "reward.fn_rate=0.85"],
                "premature-all": ["reward.source=premature", "reward.fp_rate=1.0"],
                # the BC baselines' source: no reward at all (their env is the GT evaluation env)
                "demos": ["reward.source=gt"]})
# The paper's critics on D_sub before and after Demo2Reward (its confusion matrices, TPR / FPR), for the tasks whose
# rates it gives. "paper-before" / "paper-after" pay at those rates on the cell's task: misses with probability
# 1 - TPR; false positives with probability FPR on failed episodes that grasped the object (the paper shows the
# unoptimized Assemble-Nut critic firing during the pick-up), none where FPR is 0.
PAPER_RATES = {"assembly": {"paper-before": (0.006, 0.053), "paper-after": (0.149, 0.0)},
               "stick-pull": {"paper-before": (0.0, 0.0), "paper-after": (0.413, 0.0)}}
PAPER_SOURCES = ("paper-before", "paper-after")


def source_overrides(source: str, task: str) -> list[str]:
    """The hydra overrides of reward source ``source`` on ``task`` (the paper's rates are per task).

    Examples:
        >>> source_overrides("paper-after", "stick-pull")
        ['reward.source=strict', 'reward.fn_rate=0.587']
        >>> source_overrides("paper-before", "assembly")
        ['reward.source=confusion', 'reward.fn_rate=0.994', 'reward.fp_rate=0.053']
    """
    if source not in PAPER_SOURCES:
        return SOURCES[source]
    if task not in PAPER_RATES:
        raise ValueError(f"{source} needs the paper's rates for {task!r}; it gives them for {sorted(PAPER_RATES)}.")
    tpr, fpr = PAPER_RATES[task][source]
    fn_rate = round(1.0 - tpr, 6)
    if fpr == 0.0:
        return ["reward.source=strict", f"reward.fn_rate={fn_rate}"]
    return ["reward.source=confusion", f"reward.fn_rate={fn_rate}", f"reward.fp_rate={fpr}"]


def git_commit() -> str:
    """HEAD's hash, with ``+dirty`` when tracked files under torchrl_d2r/ or recipes/ differ from it."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "torchrl_d2r", "recipes"],
                           cwd=ROOT, capture_output=True, text=True).stdout.strip()
    return head + ("+dirty" if dirty else "")


def read_curve(run: Path, key: str) -> list[tuple[int, float]]:
    """A logged scalar of a run's CSV logger as ``[(frames, value), ...]``."""
    path = next(run.glob(f"*/scalars/{key}.csv"), None)
    if path is None:
        return []
    rows = [line.split(",") for line in path.read_text().splitlines() if line.strip()]
    return [(int(float(a)), float(b)) for a, b in rows]


def compact_log(run: Path, **meta) -> dict:
    """What the report needs from one finished run: ``meta`` (commit, command, ...), the evaluation curves,
    the training episodes (``episodes.jsonl``) and ``summary.json``."""
    files = RLRunFiles(run)
    episodes = [json.loads(line) for line in files.episodes.read_text().splitlines() if line.strip()]
    return {**meta, "run": str(run), "summary": json.loads(files.summary.read_text()),
            "eval": {"success_rate": read_curve(run, "eval/success_rate"),
                     "success_any_step": read_curve(run, "eval/success_any_step")},
            "episodes": episodes}


def record(out: Path, name: str, run: Path, meta: dict) -> None:
    """Adds one finished cell to OUT/results.json (re-read first, so runners sharing a folder keep each other's
    entries) and writes its compact log."""
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    results[name] = {"run": str(run), **meta, **json.loads(RLRunFiles(run).summary.read_text())}
    results_path.write_text(json.dumps(results, indent=2))
    (out / "logs").mkdir(exist_ok=True)
    (out / "logs" / f"{name}.json").write_text(json.dumps(compact_log(run, cell=name, **meta)))


def ensure_demos(task: str, episodes: int = 3) -> Path:
    """The scripted demos of ``task`` (``outputs/demos/metaworld_<task>`` for 3, ``..._<episodes>`` otherwise),
    collected first when missing."""
    name = f"metaworld_{task}" if episodes == 3 else f"metaworld_{task}_{episodes}"
    demos = ROOT / "outputs" / "demos" / name
    demos.parent.mkdir(parents=True, exist_ok=True)
    # two runners side by side (the queues' two chains) would both collect into the same new folder, and the
    # second's `d2r collect` would refuse it: the first to take the lock collects, the other waits and reuses it
    with open(demos.parent / f".{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (demos / "meta" / "d2r.json").is_file():
            subprocess.run([str(Path(sys.executable).parent / "d2r"), "collect", "--task", f"metaworld/{task}",
                            "--episodes", str(episodes), "--out", str(demos), "--no-shadows"], check=True)
    return demos


def cell_command(algo: str, task: str, source: str, seed: int, args, log_dir: Path, demos: Path) -> list[str]:
    script, config = RECIPES[algo]
    if algo in BC_ALGOS:
        if source != "demos":
            raise ValueError(f"{algo} trains on the demos alone: its only source is 'demos', not {source!r}.")
        # as many actor updates as an RLPD+BC cell: 50 per 100-frame batch
        steps = [f"bc.steps={args.frames // 2}"] if algo == "bc_rlpd_actor" else []
        return [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), *config, f"demos.path={demos}",
                f"demos.num_demos={args.demo_episodes}", f"env.task=metaworld/{task}", f"env.seed={seed}",
                f"eval.total_frames={args.frames}", f"eval.every_frames={args.eval_every}",
                f"eval.episodes={args.eval_episodes}", *steps, f"logger.log_dir={log_dir}",
                f"hydra.run.dir={log_dir / 'hydra'}", *args.extra]
    return [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), *config, f"demos.path={demos}",
            f"demos.num_demos={args.demo_episodes}",  # the recipes read the first demos.num_demos (default 3)
            f"env.task=metaworld/{task}", f"env.seed={seed}", f"collector.total_frames={args.frames}",
            f"eval.every_frames={args.eval_every}", f"eval.episodes={args.eval_episodes}",
            f"logger.log_dir={log_dir}", f"hydra.run.dir={log_dir / 'hydra'}", *source_overrides(source, task),
            *args.extra]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--algos", nargs="+", default=["rlpd_td3_bc", "ibrl"], choices=sorted(RECIPES))
    parser.add_argument("--tasks", nargs="+", default=["drawer-open"])
    parser.add_argument("--sources", nargs="+", default=["gt", "premature-half", "strict"],
                        choices=[*SOURCES, *PAPER_SOURCES])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--eval-every", type=int, default=2500, help="frames between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out GT episodes per evaluation")
    parser.add_argument("--jobs", type=int, default=1, help="cells run side by side")
    parser.add_argument("--seed-major", action="store_true",
                        help="run every cell of a seed before the next seed (an interrupted grid stays balanced)")
    parser.add_argument("--demo-episodes", type=int, default=3,
                        help="scripted demos per task (the paper: 3 to 20; IBRL's MetaWorld runs: 3)")
    parser.add_argument("--extra", nargs="*", default=[], help="more hydra overrides for every run")
    args = parser.parse_args(argv)
    if min(args.jobs, args.frames, args.eval_episodes, args.eval_every, args.demo_episodes) < 1:
        parser.error("--jobs, --frames, --eval-every, --eval-episodes and --demo-episodes must be positive.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.json"
    done = set(json.loads(results_path.read_text())) if results_path.is_file() else set()
    commit = git_commit()
    machine = machine_facts()  # the cells inherit this process's environment, kernel pins included
    todo = []
    cells = [(a, t, src, seed) for a in args.algos for t in args.tasks for src in args.sources for seed in args.seeds]
    if args.seed_major:
        cells.sort(key=lambda c: args.seeds.index(c[3]))  # stable: the other loops keep their order
    for algo, task, source, seed in cells:
        demos = ensure_demos(task, args.demo_episodes)
        name = f"{algo}_{task}_{source}_s{seed}"
        if name in done:
            continue
        log_dir = out / name
        finished = sorted(log_dir.glob(f"*/{SUMMARY_JSON}"))
        if finished:  # its runner was stopped after the run ended: record it, do not run it again
            launch = log_dir / "launch.json"
            meta = json.loads(launch.read_text()) if launch.is_file() else {"commit": "unknown"}
            record(out, name, finished[-1].parent, meta)
            continue
        todo.append((name, log_dir, cell_command(algo, task, source, seed, args, log_dir, demos)))
    running: list[tuple[str, Path, list[str], subprocess.Popen, float, set]] = []
    failed = []
    while todo or running:
        while todo and len(running) < args.jobs:
            name, log_dir, cmd = todo.pop(0)
            log_dir.mkdir(parents=True, exist_ok=True)
            before = {p for p in log_dir.iterdir() if p.is_dir()}
            print(f"running {name} ({len(todo)} queued)", flush=True)
            (log_dir / "launch.json").write_text(json.dumps({"commit": commit, "command": cmd[1:]}))
            with (log_dir / "stdout.log").open("a") as log:
                proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
            running.append((name, log_dir, cmd, proc, time.time(), before))
        time.sleep(2)
        for entry in list(running):
            name, log_dir, cmd, proc, start, before = entry
            if proc.poll() is None:
                continue
            running.remove(entry)
            new = [p for p in log_dir.iterdir() if p.is_dir() and p not in before and p.name != "hydra"
                   and RLRunFiles(p).summary.is_file()]
            if proc.returncode != 0 or not new:
                failed.append(name)
                print(f"FAILED {name} (exit {proc.returncode}); see {log_dir / 'stdout.log'}", flush=True)
                continue
            meta = {"commit": commit, "command": cmd[1:], "wall_s": round(time.time() - start, 1), "machine": machine}
            record(out, name, new[0], meta)
            print(f"finished {name} in {meta['wall_s'] / 60:.1f} min", flush=True)
    if failed:
        raise SystemExit(f"{len(failed)} cell(s) failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
