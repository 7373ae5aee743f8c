"""Where a recipe run's wall time went, by stage, from its own logs (``scalars/time/*.csv``).

Usage:
    .venv/bin/python benchmarks/run_stages.py RUN_DIR [RUN_DIR ...]

A recipe logs, per collected batch, the seconds spent collecting it (``collect``: env steps and acting),
turning it into transitions (``relabel``), updating (``update``) and evaluating (``eval``: the held-out GT
episodes); this sums each over the run and prints its share of their total. ``RUN_DIR`` is a run folder (the one
holding ``summary.json``) or any folder above one.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

STAGES = ("collect", "relabel", "update", "eval")


def stage_seconds(run: Path) -> dict[str, float]:
    """Seconds per stage over a run (its ``time/<stage>.csv`` logs, summed)."""
    out = {}
    for stage in STAGES:
        files = sorted(run.rglob(f"time/{stage}.csv"))
        total = 0.0
        for path in files[:1]:
            for row in csv.reader(path.open()):
                try:
                    total += float(row[-1])
                except (ValueError, IndexError):
                    continue  # a header
        out[stage] = total
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args(argv)
    print("| run | " + " | ".join(f"{s} (s, share)" for s in STAGES) + " | total (s) |")
    print("|---|" + "---|" * (len(STAGES) + 1))
    for run in args.runs:
        seconds = stage_seconds(run)
        total = sum(seconds.values())
        if not total:
            raise SystemExit(f"{run}: no time/<stage>.csv logs under it; point at a recipe run's folder.")
        cells = " | ".join(f"{seconds[s]:.0f} ({seconds[s] / total:.0%})" for s in STAGES)
        print(f"| {run.name} | {cells} | {total:.0f} |")


if __name__ == "__main__":
    main()
