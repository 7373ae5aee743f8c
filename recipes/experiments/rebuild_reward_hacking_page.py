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
import select_regime  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "experiments" / "reward-hacking.md"
LOGS = ROOT / "docs" / "results" / "reward-hacking"
PROBES = ROOT / "docs" / "results" / "reward-hacking-probes"
PER_STEP = ROOT / "docs" / "results" / "reward-hacking-per-step"
PER_STEP_20K = ROOT / "docs" / "results" / "reward-hacking-per-step-20k"
SIXTH = ROOT / "docs" / "results" / "reward-hacking-sixth"  # screen-<setting>/ and central-<setting>/, each logs/
LONGER = ROOT / "docs" / "results" / "reward-hacking-30k"  # the longer-budget round, laid out the same way
LONGER_SEEDS10_14 = ROOT / "docs" / "results" / "reward-hacking-30k-seeds10-14"  # its stage B's seeds 10-14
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
        if algo in report.BC_ALGOS:  # the reward-free baseline has no per-step GT headline
            continue
        runs = sources.get(gt, {})
        mean, lo, hi = report.t_interval([report.cell_metrics(runs[s])["last2"] for s in sorted(runs)])
        met = mean >= bar
        lines.append(f"- {report.ALGO_NAMES[algo]}, {task}: {gt}'s headline (mean over seeds "
                     f"{', '.join(map(str, sorted(runs)))} of the last two evaluations) {mean:.2f}, t [{lo:.2f}, "
                     f"{hi:.2f}] → {'at or above' if met else 'below'} the bar of {bar:g}: the H2b line "
                     + ("counts as evidence" if met else "is no test of Fig. 2"))
    return "\n".join(lines)


def per_step_blocks(groups: dict, name: str, tests: list[dict]) -> dict[str, str]:
    """The table, verdicts and per-seed lines of one folder of per-step cells, as blocks ``table:NAME`` etc."""
    return {f"table:{name}": _printed(report.print_table, report.summarize(groups)),
            f"verdicts:{name}": "\n".join(report.verdicts(groups, ["premature-step"], gt="gt-step",
                                                          strict=["strict-step"], tests=tests)),
            f"per-seed:{name}": _printed(report.print_per_seed, groups)}


#: the sixth round's families (its protocol): name -> [(label, a, b, hypothesis above 0)], a - b paired by seed
CENTRAL_FAMILIES = {"C (primary)": [("after − before", "paper-after", "paper-before")],
                    "R (the regime)": [("GT − BC alone", "gt", "demos")],
                    "S (secondary)": [("after − BC alone", "paper-after", "demos"),
                                      ("GT − after", "gt", "paper-after")]}


def round_blocks(root: Path, tag: str, *, budget: str, max_selected: int = 2,
                 stage_b_if_none: bool = True) -> tuple[dict[str, str], dict]:
    """One screen-then-central round's blocks (``screen:TAG``, ``table:TAG``, ``per-seed:TAG``, ``central:TAG``):
    the screen's lines (the regime rule), the central cells' table, per-seed lines and the families' tests with
    Holm's adjustment (each family over the selected settings), and whether they are descriptive; and what the
    front page says of the round (a ``rounds`` entry of :func:`front_lines`).

    Args:
        root: the round's folder (``screen-<setting>/logs``, ``central-<setting>/logs``).
        tag: the blocks' suffix.

    Keyword Args:
        budget: the round's budget in words, for the front page ("15,000 frames").
        max_selected: settings stage B runs on (the protocol's).
        stage_b_if_none: whether the protocol runs a descriptive stage B where no setting qualifies (the sixth
            round's) or none (the longer-budget round's, which ran the sixth round's seeds 10–14 instead).
    """
    screens = sorted(root.glob("screen-*"))
    lines, chosen, found = select_regime.select(screens, max_selected=max_selected)
    if not found and not stage_b_if_none:
        lines[-1] = "no setting reached the margin: no stage B in this round (its protocol)"
        chosen = []
    central = {d.name.removeprefix("screen-"): report.load(root / f"central-{d.name.removeprefix('screen-')}"
                                                             / "logs") for d in chosen}
    out = {f"screen:{tag}": "\n".join(f"- {line}" for line in lines)}
    blocks, tests = central_blocks(central, tag, found=found)
    out.update(blocks)
    qualified = [line.split(":")[0].removeprefix("screen-") for line in lines if "-> qualifies" in line]
    return out, {"budget": budget, "settings": len(screens), "qualified": qualified, "found": found,
                 "tests": tests}


def central_blocks(central: dict[str, dict], tag: str, *, found: bool) -> tuple[dict[str, str], list[dict]]:
    """Stage B's blocks of one round (``table:TAG``, ``per-seed:TAG``, ``central:TAG``) and its families' tests.

    Args:
        central: setting name (``stick-pull-3demo``) -> its cells (:func:`report_reward_hacking.load`).
        tag: the blocks' suffix.

    Keyword Args:
        found: whether the screen found the settings (else the lines are descriptive).
    """
    if not central:
        return {}, []
    out = {}
    merged = {}
    for setting, groups in central.items():
        for (algo, task), sources in groups.items():
            merged[(algo, f"{task} ({setting.split('-')[-1].replace('demo', ' demos')})")] = sources
    out[f"table:{tag}"] = _printed(report.print_table, report.summarize(merged))
    out[f"per-seed:{tag}"] = _printed(report.print_per_seed, merged)
    tests = []
    for setting, groups in central.items():
        task = next(t for _, t in groups)
        cells = {**groups.get((select_regime.RL_ALGO, task), {}), **groups.get((select_regime.BC_ALGO, task), {})}
        last2 = {src: {seed: report.cell_metrics(log)["last2"] for seed, log in runs.items()}
                 for src, runs in cells.items()}
        for family, contrasts in CENTRAL_FAMILIES.items():
            for label, a, b in contrasts:
                r = report.paired(last2.get(a, {}), last2.get(b, {}))
                tests.append({"family": family, "label": f"{setting}: {label} ({len(r['seeds'])} seeds)",
                              "mean": r["mean"], "p": r["p"], "above": True, "raw": report._word(r["t"], above=True),
                              "t": r["t"], "setting": setting, "seeds": sorted(r["seeds"])})
    status = ("in a setting the screen found" if found else
              "**descriptive**: the screen found no setting where the reward matters, so these lines do not test "
              "the central claim there")
    body = [f"- Stage B ran on {', '.join(central)} ({status})."]
    for t in tests:
        body.append(f"- {t['family']}, {t['label']}: {t['mean']:.2f}, t [{t['t'][0]:.2f}, {t['t'][1]:.2f}] "
                    f"→ raw **{t['raw']}**")
    out[f"central:{tag}"] = "\n".join(body + report.holm_lines(tests))
    return out, tests


def _seed_range(seeds: list[int]) -> str:
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    return (f"seeds {seeds[0]}–{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1))
            else "seeds " + ", ".join(map(str, seeds)))


def front_looks(rounds: list[dict], prefix: str):
    """``(round, test, Holm-adjusted p)`` of every look at family ``prefix`` (``"R"`` or ``"C"``) the front page
    shows, in order: Holm within each look's family; no R look where the round's stage B is descriptive (it
    confirms no regime)."""
    for r in rounds:
        if prefix == "R" and not r["found"]:
            continue
        family = [t for t in r["tests"] if t["family"].startswith(prefix)]
        for t, a in zip(family, report.holm([t["p"] for t in family])):
            yield r, t, a


def front_lines(rounds: list[dict], earlier: str) -> str:
    """The front page's block: where the screens found the reward to matter, then the regime on fresh seeds
    (family R) and the paper's central line (family C) of every round and look, each with its interval and
    Holm-adjusted verdict (Holm within the look's family), then the earlier rounds' line.

    Args:
        rounds: per round or look, in order: ``budget`` (in words), ``tests`` (its families' tests), ``found``
            (whether its setting came from a screen that found it), and for a round with a screen ``settings``
            (how many it screened) and ``qualified`` (their names).
        earlier: the earlier rounds' line.
    """
    screens = [f"at {r['budget']}, " + (f"{', '.join(r['qualified'])} of {r['settings']}" if r["found"]
                                         else f"none of {r['settings']} settings")
               for r in rounds if "settings" in r]
    lines = [f"- **Where the reward matters** (screens on seeds 0–2: RL on GT ahead of BC alone on every seed, by "
             f"{select_regime.MARGIN:g} or more on average): " + "; ".join(screens) + "."]
    for prefix, what in (("R", "The regime on fresh seeds (R, GT − BC alone)"),
                         ("C", "The paper's central line (C, after − before)")):
        looks = [f"{t['setting']} at {r['budget']}" + ("" if r["found"] else ", descriptive")
                 + f", {_seed_range(t['seeds'])}: {t['mean']:.2f}, t [{t['t'][0]:.2f}, {t['t'][1]:.2f}], "
                 f"Holm p {a:.2f} → **" + report.adjusted_verdict(t["mean"], a, above=True) + "**"
                 for r, t, a in front_looks(rounds, prefix)]
        lines.append(f"- **{what}:** " + "; ".join(looks) + ".")
    return "\n".join([*lines, earlier])


def blocks() -> dict[str, str]:
    """Every generated block of the page, by name."""
    return blocks_and_looks()[0]


def blocks_and_looks() -> tuple[dict[str, str], list[dict]]:
    """The page's blocks, and the rounds' looks at R and C that the front page states (:func:`front_lines`)."""
    groups = report.load(LOGS)
    out = {}
    tests: list[dict] = []  # every H1, H2b and RL-vs-BC test on the page, for Holm's adjustment per hypothesis
    for task in ("drawer-open", "assembly"):
        g = _task(groups, task)
        out[f"table:{task}"] = _printed(report.print_table, report.summarize(g))
        out[f"verdicts:{task}"] = "\n".join(report.verdicts(g, PREMATURES, strict=STRICTS, tests=tests))
        out[f"per-seed:{task}"] = _printed(report.print_per_seed, g)
    out["verdicts-without-seed0:assembly"] = "\n".join(
        report.verdicts(report.without_seeds(groups, "assembly", {0}), PREMATURES, strict=STRICTS, tests=tests))
    for task in ("drawer-open", "assembly"):  # the third round's seeds 5-9 aside: the verdicts on seeds 0-4
        out[f"verdicts-seeds0-4:{task}"] = "\n".join(
            report.verdicts(report.without_seeds(groups, task, set(range(5, 10))), PREMATURES, strict=STRICTS,
                            tests=tests))
    out["probe:assembly"] = probe_table()
    out.update(per_step_blocks(report.load(PER_STEP), "per-step", tests))
    per_step_20k = report.load(PER_STEP_20K)
    out.update(per_step_blocks(per_step_20k, "per-step-20k", tests))
    out["bar:per-step-20k"] = bar_lines(per_step_20k)
    out["holm"] = "\n".join(report.holm_lines(tests))
    sixth, sixth_front = round_blocks(SIXTH, "sixth", budget="15,000 frames")
    rounds = [sixth_front]
    if LONGER.is_dir():
        longer, longer_front = round_blocks(LONGER, "30k", budget="30,000 frames", max_selected=1,
                                            stage_b_if_none=False)
        sixth.update(longer)
        rounds.append(longer_front)
    if LONGER_SEEDS10_14.is_dir():  # the second look: seeds 5-14 of the longer-budget round's stage B
        central = {d.name.removeprefix("central-"): report.load(LONGER / d.name / "logs", d / "logs")
                   for d in sorted(LONGER_SEEDS10_14.glob("central-*"))}
        ten, ten_tests = central_blocks(central, "30k-10", found=longer_front["found"])
        sixth.update(ten, **{"ran:30k-10": ran_lines()})
        rounds.append({"budget": "30,000 frames", "found": longer_front["found"], "tests": ten_tests})
    families = {}
    for t in tests:
        families.setdefault(t["family"], set()).add((t["label"], round(t["mean"], 9), round(t["p"], 12)))
    summary = [re.search(r"\*\*(.+?)\*\*: (\d+) distinct tests; raw \(t\): (\d+) supported, (\d+) contradicted; "
                         r"Holm-adjusted \(α = [\d.]+\): (\d+) supported, (\d+) contradicted", line).groups()
               for line in out["holm"].splitlines() if line.startswith("- **")]
    earlier = (f"- **Earlier rounds**, {sum(len(v) for v in families.values())} distinct tests ("
             + ", ".join(f"{name} {n}" for name, n, *_ in summary) + "), Holm-adjusted within each hypothesis: "
             f"{sum(int(s[4]) for s in summary)} supported, {sum(int(s[5]) for s in summary)} contradicted (raw t: "
             + ", ".join(f"{name} {s} supported, {c} contradicted" for name, _, s, c, *_ in summary) + ").")
    out["front"] = front_lines(rounds, earlier)
    out.update(sixth)
    return out, rounds


#: the ten-seed round's protocol commit (docs/results/reward-hacking-queues/grid10.sh ran every cell from it)
TEN_SEED_COMMIT = "900b3d6"


def ran_lines() -> str:
    """What the ten-seed round ran, from its logs: each part's cells against the protocol's, their commit and
    machine, and the seeds not run."""
    def describe(what: str, logs: list[Path], planned: dict[str, list[int]]) -> str:
        cells = [json.loads(p.read_text()) for p in logs]
        have = {report.parse_cell(c["cell"])[2:] for c in cells}
        missing = [f"{source} {_seed_range(gone)}" for source, seeds in planned.items()
                   if (gone := [s for s in seeds if (source, s) not in have])]
        commits = sorted({c["commit"][:7] for c in cells})
        machines = sorted({f"{m['cpu']} family {m['cpu_family']}" for c in cells if (m := c.get("machine"))})
        n = sum(len(s) for s in planned.values())
        return (f"- {what}: {len(cells)} of {n} cells" + (f", at {', '.join(commits)}" if commits else "")
                + (f", on {', '.join(machines)}" if machines else "")
                + (f"; not run: {', '.join(missing)}" if missing else "") + ".")

    ours = [] if not LONGER_SEEDS10_14.is_dir() else sorted(LONGER_SEEDS10_14.glob("central-*/logs/*.json"))
    seeds = list(range(10, 15))
    mine = sorted(PER_STEP_20K.glob("bc_ibrl_*.json"))
    ibrl = [p for p in sorted(LOGS.glob("ibrl_assembly_strict-fnr85_s*.json"))]
    return "\n".join([
        describe("Stage B, seeds 10–14 (stick-pull, 3 demos, 30,000 frames)", ours,
                 {s: seeds for s in ("gt", "paper-after", "paper-before", "demos")}),
        describe("BC alone (IBRL's BC policy) on the fifth round's 20k per-step seeds (assembly)", mine,
                 {"demos": list(range(5, 10))}),
        describe("IBRL at FNR 0.85 (`strict-fnr85`) on assembly, 15,000 frames", ibrl,
                 {"strict-fnr85": list(range(5))})])


FRONT_FIGURE = ROOT / "docs" / "img" / "reward-hacking-front.png"


def front_figure(rounds: list[dict], path: Path = FRONT_FIGURE) -> Path:
    """The front page's figure: every look at the regime line (R, GT − BC alone) and the paper's central line (C,
    after − before), each its mean over paired seeds with the t interval, beside 0 (descriptive looks hollow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(f"{what}\n{t['setting']}, {r['budget']}, {_seed_range(t['seeds'])}", t, r["found"])
            for prefix, what in (("R", "R: GT − BC alone"), ("C", "C: after − before"))
            for r, t, _ in front_looks(rounds, prefix)]
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(rows) + 1.4))
    for i, (label, t, found) in enumerate(rows):
        y = len(rows) - 1 - i
        color = "tab:blue" if label.startswith("R") else "tab:purple"
        ax.plot([t["t"][0], t["t"][1]], [y, y], color=color, lw=2)
        ax.plot([t["mean"]], [y], "o", color=color, mfc=color if found else "white", ms=7)
    ax.axvline(0, color="gray", lw=0.8, ls="--")
    ax.set_yticks(range(len(rows)), [row[0] for row in reversed(rows)], fontsize=8)
    ax.set_xlabel("difference in held-out success at the last step (mean of the last two evaluations)\n"
                  "mean over paired seeds and 95 % t interval; hollow: descriptive", fontsize=8)
    ax.set_title("Does the reward matter (R), and does the optimized critic beat the unoptimized one (C)?",
                 fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    generated, looks = blocks_and_looks()
    new = rebuild(text, generated)
    if args.check:
        if new != text:
            print(f"{PAGE} differs from what the cell logs give: run {Path(__file__).name}")
            return 1
        print(f"{PAGE}: every generated block matches the logs")
        return 0
    PAGE.write_text(new)
    print(f"rebuilt {PAGE} and its front figure {front_figure(looks)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
