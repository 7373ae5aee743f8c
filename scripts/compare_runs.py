"""Are two seeded recipe runs the same? Compares their logs file by file and their trained networks tensor by tensor.

A refactor must leave a seeded run's logs identical. Run the same recipe command (same seed, same overrides) on
the old and the new commit, each into its own ``logger.log_dir``, then::

    .venv/bin/python scripts/compare_runs.py OLD_LOG_DIR NEW_LOG_DIR

It prints ``same`` / ``DIFF`` / ``only in ...`` for every logged scalar (``*.csv``), ``episodes.jsonl`` and
``summary.json``, and ``identical`` / ``DIFFERENT`` for each network of ``checkpoint.pt``; for a DIFF, where the
two first diverge: the frame and both values of a scalar, the episode (its index, frames and the fields that
differ) of ``episodes.jsonl``, the keys of ``summary.json``. Wall-clock scalars (``time/*``) are listed but
expected to differ. Either side may also be a compact cell log of the reward-hacking grid
(``docs/results/reward-hacking/<cell>.json``: its episodes, evaluation curves and summary; no networks), to check
a rerun of a cell against the committed one. The exit status is 1 when a file or network outside ``time/``
differs (or exists on one side only), so a script can use it as a check.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from torchrl_d2r.rl.run_files import EPISODES_JSONL, SUMMARY_JSON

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


def compact_files(log: Path) -> dict[str, object]:
    """A grid cell's compact log as the parsed contents of the files it summarises."""
    import json

    data = json.loads(log.read_text())
    out = {EPISODES_JSONL: data["episodes"], SUMMARY_JSON: data["summary"]}  # the names a run folder has
    for key, curve in data.get("eval", {}).items():
        out[f"eval/{key}.csv"] = [(int(f), float(v)) for f, v in curve]
    return out


def parsed(key: str, path: Path):
    """A run file's contents: ``[(frame, value)]`` for a scalar, the episodes for ``episodes.jsonl``, a dict for
    ``summary.json``."""
    import json

    text = path.read_text()
    if key.endswith(".csv"):
        rows = [line.split(",") for line in text.splitlines() if line.strip()]
        return [(int(float(a)), float(b)) for a, b in rows]
    if key.endswith(".jsonl"):
        return [json.loads(line) for line in text.splitlines() if line.strip()]
    return json.loads(text)


def first_divergence(key: str, old, new) -> str:
    """Where two parsed files first differ, in words."""
    if isinstance(old, dict):
        keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        return "keys " + ", ".join(f"{k} ({old.get(k)!r} vs {new.get(k)!r})" for k in keys[:6])
    for i, (a, b) in enumerate(zip(old, new)):
        if a != b:
            if key.endswith(".jsonl"):
                fields = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
                return (f"episode {i} (frames {a.get('frames')}): "
                        + ", ".join(f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in fields)
                        + f"; the first {i} episodes match")
            return f"frame {a[0]}: {a[1]!r} vs {b[1]!r}" if a[0] == b[0] else f"row {i}: {a} vs {b}"
    return f"lengths {len(old)} vs {len(new)} (the first {min(len(old), len(new))} match)"


def side(path: Path) -> tuple[dict, dict | None]:
    """(file key -> parsed contents, checkpoint or None) of a run's log_dir or of a compact cell log."""
    if path.is_file():
        return compact_files(path), None
    run = run_dir(path)
    files = {k: parsed(k, p) for k, p in logged_files(run).items() if not k.startswith("hydra")}
    ckpt = run / "checkpoint.pt"
    return files, torch.load(ckpt, map_location="cpu", weights_only=True) if ckpt.is_file() else None


def same_tensors(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path, help="the old run's logger.log_dir, or a compact cell log (.json)")
    parser.add_argument("new", type=Path, help="the new run's logger.log_dir, or a compact cell log (.json)")
    args = parser.parse_args(argv)
    (fa, ca), (fb, cb) = side(args.old), side(args.new)
    compact = args.old.is_file() or args.new.is_file()
    bad = 0
    for key in sorted(set(fa) | set(fb)):
        timing = key.startswith("time/")
        if key not in fa or key not in fb:
            if not compact:  # a compact log keeps only the episodes, the eval curves and the summary
                print(f"only in {'new' if key not in fa else 'old'}: {key}")
                bad += not timing
            continue
        old, new = fa[key], fb[key]
        if key == SUMMARY_JSON and compact:  # the grid adds its own keys to the summary it records
            shared = set(old) & set(new)
            old, new = {k: old[k] for k in shared}, {k: new[k] for k in shared}
        same = old == new
        where = "" if same or timing else f"  first diverges at {first_divergence(key, old, new)}"
        print(f"{'same' if same else 'DIFF'}  {key}{'  (wall clock)' if timing and not same else ''}{where}")
        bad += not same and not timing
    if ca is not None and cb is not None:
        for net in NETWORKS:
            if net in ca or net in cb:
                same = net in ca and net in cb and same_tensors(ca[net], cb[net])
                print(f"{net}: {'identical' if same else 'DIFFERENT'}")
                bad += not same
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
