"""The sixth round's regime rule (docs/experiments/reward-hacking.md, "Sixth round"), applied to the screen's logs.

Stage A screens settings (a task and a demo count) with RL on GT rewards against BC alone on the same demos, on
seeds 0-2. A setting is one where the reward matters when the mean over its paired seeds of
(RL with GT - BC alone), on the headline metric (held-out success at the last step, mean of the last two
evaluations), is at least ``MARGIN`` and RL is ahead on every screened seed. This script prints one line per
screened setting, then the selected ones (at most ``--max`` of them, largest difference first; ties keep the
order given), as ``SELECTED <dir>`` lines a queue reads. If none qualifies it selects the setting with the
largest difference and says so: stage B then runs there, and the page calls its lines descriptive.

    python recipes/experiments/select_regime.py OUT6/screen-assembly-1demo OUT6/screen-stick-pull-3demo ...
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_reward_hacking import cell_metrics, load  # noqa: E402

MARGIN = 0.15  # fixed in the protocol before any screen cell ran
RL_ALGO, BC_ALGO = "rlpd_td3_bc1", "bc_rlpd_actor"


def screen_difference(logs_dir: Path) -> tuple[str, list[int], list[float]]:
    """``(task, seeds, per-seed RL(GT) - BC alone)`` of one screened setting's ``logs`` folder.

    Only seeds both cells finished are paired."""
    groups = load(logs_dir)
    tasks = {task for _, task in groups}
    if len(tasks) != 1:
        raise SystemExit(f"{logs_dir}: a screened setting holds one task, found {sorted(tasks)}.")
    (task,) = tasks
    rl = groups.get((RL_ALGO, task), {}).get("gt", {})
    bc = groups.get((BC_ALGO, task), {}).get("demos", {})
    seeds = sorted(set(rl) & set(bc))
    return task, seeds, [cell_metrics(rl[s])["last2"] - cell_metrics(bc[s])["last2"] for s in seeds]


def select(dirs: list[Path], *, max_selected: int = 2,
           margin: float = MARGIN) -> tuple[list[str], list[Path], bool]:
    """Report lines, the selected settings' folders, and whether they qualified (see the module's docstring)."""
    lines, scored = [], []
    for d in dirs:
        task, seeds, diffs = screen_difference(d / "logs")
        mean = float(np.mean(diffs)) if diffs else float("nan")
        ok = bool(diffs) and mean >= margin and min(diffs) > 0
        verdict = "qualifies" if ok else "does not qualify"
        lines.append(f"{d.name}: {task}, seeds {seeds}, RL(GT) - BC alone = "
                     f"{', '.join(f'{x:+.2f}' for x in diffs)} (mean {mean:+.2f}) -> {verdict} (margin {margin})")
        if diffs:
            scored.append((mean, ok, d))
    ranked = sorted(scored, key=lambda t: -t[0])  # stable: ties keep the order given
    chosen = [d for mean, ok, d in ranked if ok][:max_selected]
    found = bool(chosen)
    if not found and ranked:
        chosen = [ranked[0][2]]
        lines.append(f"no setting reached the margin: stage B runs on {chosen[0].name} (largest difference), "
                     "its lines descriptive")
    return lines, chosen, found


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="stage A output folders (each with logs/)")
    parser.add_argument("--max", type=int, default=2, help="settings stage B runs on")
    args = parser.parse_args(argv)
    lines, chosen, _ = select(args.dirs, max_selected=args.max)
    print("\n".join(lines))
    for d in chosen:
        print(f"SELECTED {d}")


if __name__ == "__main__":
    main()
