"""The loss modules' learning checks, outside the test suite: RLPDLoss (SAC) and EnsembleTD3Loss each solve
Pendulum-v1 from scratch, a dense-reward task apart from MetaWorld's sparse rewards.

    .venv/bin/python benchmarks/learning_checks.py [--loss rlpd td3] [--jobs 2]

Each check is recipes/experiments/loss_sanity.py's run (6,000 frames, seed 0, one thread) with the assertions the
suite used to make: the untrained policy's return is below -900 and one of the last two evaluations is above
-400 (solved is about -150). They take ~7 min each on one core, so they are not in the README's test command;
CI (``.ci/run``) runs this script as its own step, both checks side by side on the 2 cores, and fails when one
fails. It prints one row per check and exits 1 if any failed.
"""
from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes" / "experiments"))

UNTRAINED_BELOW = -900.0
SOLVED_ABOVE = -400.0


def check(loss: str, frames: int = 6000, seed: int = 0) -> tuple[str, list, float, list[str]]:
    """Runs one learning check; returns its name, curve, seconds and the failed assertions (empty: passed)."""
    import torch

    from loss_sanity import run

    torch.set_num_threads(1)
    start = time.perf_counter()
    curve = run(loss, frames=frames, seed=seed)
    failed = []
    if not curve[0][1] < UNTRAINED_BELOW:
        failed.append(f"first evaluation {curve[0][1]:.0f} is not below {UNTRAINED_BELOW:.0f} (untrained)")
    if not max(r for _, r in curve[-2:]) > SOLVED_ABOVE:
        failed.append(f"last two evaluations {[round(r) for _, r in curve[-2:]]} not above {SOLVED_ABOVE:.0f}")
    return loss, curve, time.perf_counter() - start, failed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loss", nargs="+", default=["rlpd", "td3"], choices=["rlpd", "td3"])
    parser.add_argument("--jobs", type=int, default=2, help="checks run side by side (one process each)")
    args = parser.parse_args(argv)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(check, args.loss))
    print("| loss | return at 1k / ... / 6k frames | seconds | result |\n|---|---|---|---|")
    for loss, curve, seconds, failed in results:
        print(f"| {loss} | {' / '.join(f'{r:.0f}' for _, r in curve)} | {seconds:.0f} | "
              f"{'; '.join(failed) or 'passed'} |")
    return 1 if any(failed for *_, failed in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
