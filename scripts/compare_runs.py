"""Are two seeded recipe runs the same? Compares their logs file by file and their trained networks tensor by tensor.

A refactor must leave a seeded run's logs identical. Run the same recipe command (same seed, same overrides) on
the old and the new commit, each into its own ``logger.log_dir``, then::

    .venv/bin/python scripts/compare_runs.py OLD_LOG_DIR NEW_LOG_DIR

It prints ``same`` / ``DIFF`` / ``only in ...`` for every logged scalar (``*.csv``), ``episodes.jsonl`` and
``summary.json``, and ``identical`` / ``DIFFERENT`` for each network of ``checkpoint.pt``. Wall-clock scalars
(``time/*``) are listed but expected to differ. The exit status is 1 when a file or network outside ``time/``
differs (or exists on one side only), so a script can use it as a check.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

NETWORKS = ("actor", "qvalue", "bc", "log_alpha")


def run_dir(root: Path) -> Path:
    """The one run folder a recipe wrote under its ``logger.log_dir`` (hydra's own folder aside)."""
    runs = [p for p in root.iterdir() if p.is_dir() and p.name != "hydra"]
    if len(runs) != 1:
        raise SystemExit(f"{root}: expected one run folder, found {[p.name for p in runs]}")
    return runs[0]


def logged_files(run: Path) -> dict[str, Path]:
    """Logged scalars (by their key, e.g. ``train/q_loss.csv``), episodes and summary of one run."""
    files = {}
    for path in run.rglob("*"):
        if path.is_file() and path.suffix in (".csv", ".jsonl", ".json") and "replay_buffer" not in path.parts:
            files[str(path.relative_to(run)).split("/scalars/")[-1]] = path
    return files


def same_tensors(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path, help="the old run's logger.log_dir")
    parser.add_argument("new", type=Path, help="the new run's logger.log_dir")
    args = parser.parse_args(argv)
    a, b = run_dir(args.old), run_dir(args.new)
    fa, fb = logged_files(a), logged_files(b)
    bad = 0
    for key in sorted(set(fa) | set(fb)):
        timing = key.startswith("time/")
        if key not in fa or key not in fb:
            print(f"only in {'new' if key not in fa else 'old'}: {key}")
            bad += not timing
            continue
        same = fa[key].read_bytes() == fb[key].read_bytes()
        print(f"{'same' if same else 'DIFF'}  {key}{'  (wall clock)' if timing and not same else ''}")
        bad += not same and not timing
    ca, cb = (torch.load(r / "checkpoint.pt", map_location="cpu", weights_only=True) for r in (a, b))
    for net in NETWORKS:
        if net in ca or net in cb:
            same = net in ca and net in cb and same_tensors(ca[net], cb[net])
            print(f"{net}: {'identical' if same else 'DIFFERENT'}")
            bad += not same
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
