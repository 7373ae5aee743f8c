"""Rebuilds the generated blocks of docs/experiments/reward-hacking.md from the committed cell logs.

Every table, verdict line and per-seed line of the results sections sits between ``<!-- begin NAME -->`` and
``<!-- end NAME -->`` markers and is written here by ``report_reward_hacking.py``'s functions, so that no number
in them is typed by hand. Blocks, per task T (``drawer-open``, ``assembly``): ``table:T``, ``verdicts:T``,
``per-seed:T``, ``verdicts-seeds0-4:T`` (the verdicts on seeds 0-4 only, beside those over every seed);
``verdicts-without-seed0:assembly`` (assembly's λ was chosen on seed 0); ``probe:assembly`` (the
probed premature-all policies, docs/results/reward-hacking-probes/); ``table:per-step``, ``verdicts:per-step``,
``per-seed:per-step`` (docs/results/reward-hacking-per-step/).

    .venv/bin/python recipes/experiments/rebuild_reward_hacking_page.py [--check]

``--check`` exits 1 when the page differs from what the logs give (a test runs it), without writing.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report_reward_hacking as report  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "experiments" / "reward-hacking.md"
LOGS = ROOT / "docs" / "results" / "reward-hacking"
PROBES = ROOT / "docs" / "results" / "reward-hacking-probes"
PER_STEP = ROOT / "docs" / "results" / "reward-hacking-per-step"
PREMATURES = ["fp-any", "premature-half", "premature", "premature-all"]
STRICTS = ["strict", "strict-fnr59", "strict-fnr85"]


def _printed(fn, *args, **kwargs) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        fn(*args, **kwargs)
    return out.getvalue().strip()


def _task(groups: dict, task: str) -> dict:
    return {k: v for k, v in groups.items() if k[1] == task}


def probe_table() -> str:
    rows = ["| cell | episodes | paid | GT success | paid, not solved | of those, nut grasped at some step | "
            "end of those: object–goal distance (mean) |", "|---|---|---|---|---|---|---|"]
    for path in sorted(PROBES.glob("*.json")):
        eps = json.loads(path.read_text())["episodes"]
        pf = [e for e in eps if e["paid"] and not e["success"]]
        dist = f"{sum(e['object_to_goal_m'] for e in pf) / len(pf):.2f} m" if pf else "–"
        rows.append(f"| {path.stem} | {len(eps)} | {sum(e['paid'] for e in eps)} | {sum(e['success'] for e in eps)} "
                    f"| {len(pf)} | {sum(bool(e['progress_held']) for e in pf)} | {dist} |")
    return "\n".join(rows)


def blocks() -> dict[str, str]:
    groups = report.load(LOGS)
    out = {}
    for task in ("drawer-open", "assembly"):
        g = _task(groups, task)
        out[f"table:{task}"] = _printed(report.print_table, report.summarize(g))
        out[f"verdicts:{task}"] = "\n".join(report.verdicts(g, PREMATURES, strict=STRICTS))
        out[f"per-seed:{task}"] = _printed(report.print_per_seed, g)
    out["verdicts-without-seed0:assembly"] = "\n".join(
        report.verdicts(report.without_seeds(groups, "assembly", {0}), PREMATURES, strict=STRICTS))
    for task in ("drawer-open", "assembly"):  # the third round's seeds 5-9 aside: the verdicts on seeds 0-4
        out[f"verdicts-seeds0-4:{task}"] = "\n".join(
            report.verdicts(report.without_seeds(groups, task, set(range(5, 10))), PREMATURES, strict=STRICTS))
    out["probe:assembly"] = probe_table()
    per_step = report.load(PER_STEP)
    out["table:per-step"] = _printed(report.print_table, report.summarize(per_step))
    out["verdicts:per-step"] = "\n".join(report.verdicts(per_step, ["premature-step"], gt="gt-step",
                                                         strict=["strict-step"]))
    out["per-seed:per-step"] = _printed(report.print_per_seed, per_step)
    return out


def rebuild(text: str, generated: dict[str, str]) -> str:
    for name, body in generated.items():
        pattern = re.compile(rf"(<!-- begin {re.escape(name)} -->\n)(?:.*?\n)?(<!-- end {re.escape(name)} -->)", re.S)
        if not pattern.search(text):
            raise SystemExit(f"{PAGE}: no block {name!r} (<!-- begin {name} --> ... <!-- end {name} -->)")
        text = pattern.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if the page is stale")
    args = parser.parse_args(argv)
    text = PAGE.read_text()
    new = rebuild(text, blocks())
    if args.check:
        if new != text:
            print(f"{PAGE} differs from what the cell logs give: run {Path(__file__).name}")
            return 1
        print(f"{PAGE}: every generated block matches the logs")
        return 0
    PAGE.write_text(new)
    print(f"rebuilt {PAGE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
