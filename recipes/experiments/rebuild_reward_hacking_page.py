"""Rebuilds the generated blocks of docs/experiments/reward-hacking.md from the committed cell logs.

Every table, verdict line and per-seed line of the results sections sits between ``<!-- begin NAME -->`` and
``<!-- end NAME -->`` markers and is written here by ``report_reward_hacking.py``'s functions, so that no number
in them is typed by hand. Blocks, per task T (``drawer-open``, ``assembly``): ``table:T``, ``verdicts:T``,
``per-seed:T``, ``verdicts-seeds0-4:T`` (the verdicts on seeds 0-4 only, beside those over every seed);
``verdicts-without-seed0:assembly`` (assembly's λ was chosen on seed 0); ``probe:assembly`` (the
probed premature-all policies, docs/results/reward-hacking-probes/); ``table:per-step``, ``verdicts:per-step``,
``per-seed:per-step`` (docs/results/reward-hacking-per-step/); ``table:per-step-20k``, ``bar:per-step-20k`` (is
per-step GT's headline at the fifth round's bar?), ``verdicts:per-step-20k``, ``per-seed:per-step-20k``
(docs/results/reward-hacking-per-step-20k/: the fifth round's 20k-frame cells).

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
PER_STEP_20K = ROOT / "docs" / "results" / "reward-hacking-per-step-20k"
GT_BAR = 0.2  # the fourth and fifth rounds' bar: per-step GT's headline below it makes H2b no test of Fig. 2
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


def bar_lines(groups: dict, *, gt: str = "gt-step", bar: float = GT_BAR) -> str:
    """Per (agent, task): per-step GT's headline (mean over seeds of the last two evaluations, t interval) and
    whether it reaches the protocol's bar, hence whether the H2b line counts as evidence."""
    lines = []
    for (algo, task), sources in sorted(groups.items()):
        runs = sources.get(gt, {})
        mean, lo, hi = report.t_interval([report.cell_metrics(runs[s])["last2"] for s in sorted(runs)])
        met = mean >= bar
        lines.append(f"- {report.ALGO_NAMES[algo]}, {task}: {gt}'s headline (mean over seeds "
                     f"{', '.join(map(str, sorted(runs)))} of the last two evaluations) {mean:.2f}, t [{lo:.2f}, "
                     f"{hi:.2f}] → {'at or above' if met else 'below'} the bar of {bar:g}: the H2b line "
                     + ("counts as evidence" if met else "is no test of Fig. 2"))
    return "\n".join(lines)


def per_step_blocks(groups: dict, name: str) -> dict[str, str]:
    """The table, verdicts and per-seed lines of one folder of per-step cells, as blocks ``table:NAME`` etc."""
    return {f"table:{name}": _printed(report.print_table, report.summarize(groups)),
            f"verdicts:{name}": "\n".join(report.verdicts(groups, ["premature-step"], gt="gt-step",
                                                          strict=["strict-step"])),
            f"per-seed:{name}": _printed(report.print_per_seed, groups)}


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
    out.update(per_step_blocks(report.load(PER_STEP), "per-step"))
    per_step_20k = report.load(PER_STEP_20K)
    out.update(per_step_blocks(per_step_20k, "per-step-20k"))
    out["bar:per-step-20k"] = bar_lines(per_step_20k)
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
