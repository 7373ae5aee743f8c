"""Does ``optim.autocast=bfloat16`` change what a cell learns? bf16 cells against the float32 cells of the same
seeds, paired by seed.

Usage:
    .venv/bin/python benchmarks/autocast_learning.py [--float32 docs/results/autocast-bf16/float32] \\
        [--bfloat16 docs/results/autocast-bf16/bfloat16] [--json OUT.json]

For every (agent, task, reward) that has cells in ``--bfloat16``, takes the ``--float32`` cells of the same seeds
and prints each seed's held-out success (mean of the last two evaluations), the paired difference bf16 −
float32 with its 95 % t(n−1) interval and paired bootstrap, and the verdict of the protocol in
``docs/benchmarks.md`` ("bfloat16 updates"): "no loss larger than 0.1 shown" if the t interval's lower end is
≥ −0.1, "a loss" if its upper end is < 0, "inconclusive" otherwise. Beside it, each pair's wall-time ratio
float32 / bfloat16 (the pairs ran side by side, ``benchmarks/autocast_cells.py``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from recipes.experiments.report_reward_hacking import ALGO_NAMES, cell_metrics, load, paired  # noqa: E402

MARGIN = 0.1


def verdict(t: tuple[float, float]) -> str:
    """The protocol's word for a t interval of bf16 − float32.

    Examples:
        >>> verdict((-0.05, 0.2)), verdict((-0.3, -0.01)), verdict((-0.3, 0.1)), verdict((float("nan"),) * 2)
        ('no loss larger than 0.1 shown', 'a loss', 'inconclusive', 'too few seeds')
    """
    lo, hi = t
    if lo != lo:  # NaN: fewer than 2 seeds
        return "too few seeds"
    if lo >= -MARGIN:
        return f"no loss larger than {MARGIN:g} shown"
    if hi < 0:
        return "a loss"
    return "inconclusive"


def compare(float32_dir: Path, bfloat16_dir: Path) -> list[dict]:
    """One entry per (agent, task, reward) of ``bfloat16_dir``: seeds, per-seed headlines, paired difference."""
    f32, b16 = load(float32_dir), load(bfloat16_dir)
    out = []
    for (algo, task), sources in sorted(b16.items()):
        for source, runs in sorted(sources.items()):
            ref = f32.get((algo, task), {}).get(source, {})
            missing = sorted(set(runs) - set(ref))
            if missing:
                raise SystemExit(f"{float32_dir}: no float32 cell for {algo}/{task}/{source} seeds {missing}.")
            a = {s: cell_metrics(runs[s])["last2"] for s in runs}
            b = {s: cell_metrics(ref[s])["last2"] for s in runs}
            r = paired(a, b)
            out.append({"agent": ALGO_NAMES[algo], "task": task, "reward": source, "seeds": r["seeds"],
                        "bfloat16": a, "float32": b, "mean_diff": r["mean"], "t": r["t"], "boot": r["boot"],
                        "verdict": verdict(r["t"]),
                        "bfloat16_commits": sorted({runs[s].get("commit", "?")[:7] for s in runs}),
                        "wall_ratio": {s: ref[s]["wall_s"] / runs[s]["wall_s"] for s in runs}})
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--float32", type=Path, default=ROOT / "docs" / "results" / "autocast-bf16" / "float32")
    parser.add_argument("--bfloat16", type=Path, default=ROOT / "docs" / "results" / "autocast-bf16" / "bfloat16")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    rows = compare(args.float32, args.bfloat16)
    print("| agent | task | reward | seeds | float32 | bfloat16 | bf16 − float32, t [95 %] | bootstrap | verdict | "
          "wall time float32 / bf16 (mean, range) |")
    print("|---|---|---|---|---:|---:|---|---|---|---|")
    mean = lambda d: sum(d.values()) / len(d)  # noqa: E731
    for r in rows:
        n = len(r["seeds"])
        print(f"| {r['agent']} | {r['task']} | {r['reward']} | {n} | {mean(r['float32']):.2f} | "
              f"{mean(r['bfloat16']):.2f} | {r['mean_diff']:+.2f} [{r['t'][0]:.2f}, {r['t'][1]:.2f}] | "
              f"[{r['boot'][0]:.2f}, {r['boot'][1]:.2f}] | {r['verdict']} | {mean(r['wall_ratio']):.2f}x "
              f"({min(r['wall_ratio'].values()):.2f}–{max(r['wall_ratio'].values()):.2f}) |")
    for r in rows:
        print(f"- {r['agent']}, {r['task']}, {r['reward']}, held-out success (last two evals) float32 / bfloat16: "
              + "; ".join(f"seed {s}: {r['float32'][s]:.3g} / {r['bfloat16'][s]:.3g}" for s in r["seeds"]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
