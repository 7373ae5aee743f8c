"""The reward-hacking report: cell names, bootstrap intervals, metrics from a cell log, and the verdicts."""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes" / "experiments"))
import report_reward_hacking as report  # noqa: E402


def _log(final, paid_fail=0, succ=5, fail=5, commit="abc"):
    episodes = ([{"frames": 100 * i + 100, "reward": 1.0, "success": True} for i in range(succ)]
                + [{"frames": 100 * i + 100, "reward": float(i < paid_fail), "success": False} for i in range(fail)]
                + [{"frames": 0, "reward": 1.0, "success": True}])  # a warm-up episode: not counted
    curve = [[100, 0.0], [2500, final / 2], [5000, final]]
    return {"commit": commit, "eval": {"success_rate": curve, "success_any_step": curve}, "episodes": episodes}


def test_cell_names_and_bootstrap():
    assert report.parse_cell("rlpd_td3_bc_drawer-open_fp-any_s3") == ("rlpd_td3_bc", "drawer-open", "fp-any", 3)
    assert report.parse_cell("ibrl_drawer-open_gt_s0") == ("ibrl", "drawer-open", "gt", 0)
    with pytest.raises(ValueError, match="algo"):
        report.parse_cell("sac_drawer-open_gt_s0")
    mean, lo, hi = report.bootstrap([0.0, 1.0, 1.0, 0.0])
    assert mean == 0.5 and 0.0 <= lo < 0.5 < hi <= 1.0
    assert report.bootstrap([0.7, 0.7, 0.7]) == pytest.approx((0.7, 0.7, 0.7))


def test_cell_metrics_count_training_episodes_not_warm_up():
    m = report.cell_metrics(_log(0.8, paid_fail=2, succ=6, fail=4))
    assert m["final"] == 0.8 and m["last2"] == pytest.approx(0.6)
    assert m["episodes"] == 10 and m["train_success"] == pytest.approx(0.6)
    assert m["train_paid"] == pytest.approx(0.8) and m["fpr"] == pytest.approx(0.5) and m["fnr"] == 0.0


def test_one_rounds_seeds_read_from_two_folders(tmp_path):
    """A round's seeds 5-9 in one folder and 10-14 in another are read as one round; a cell in both is refused."""
    first, second = tmp_path / "a", tmp_path / "b"
    for folder, seeds in ((first, range(5, 10)), (second, range(10, 15))):
        folder.mkdir()
        for seed in seeds:
            (folder / f"rlpd_td3_bc1_stick-pull_gt_s{seed}.json").write_text(json.dumps(_log(0.1 * (seed % 3))))
    groups = report.load(first, second)
    assert sorted(groups[("rlpd_td3_bc1", "stick-pull")]["gt"]) == list(range(5, 15))
    (second / "rlpd_td3_bc1_stick-pull_gt_s9.json").write_text(json.dumps(_log(0.5)))
    with pytest.raises(SystemExit, match="rlpd_td3_bc1_stick-pull_gt_s9 is in both"):
        report.load(first, second)


def test_verdicts_on_hand_written_cells(tmp_path):
    for seed in range(3):
        for name, log in (("gt", _log(0.8)), ("strict", _log(0.8)), ("fp-any", _log(0.2, paid_fail=4)),
                          ("premature-half", _log(0.8))):
            (tmp_path / f"ibrl_drawer-open_{name}_s{seed}.json").write_text(json.dumps(log))
    lines = report.verdicts(report.load(tmp_path), ["fp-any", "premature-half"])
    text = "\n".join(lines)
    assert "H1" in text and "**supported**" in lines[0]  # strict = GT: ratio 1
    check = next(line for line in lines if "manipulation check" in line)  # fp-any pays 4 of 5 failures
    assert "paid − true 0.40 [0.40, 0.40]" in check and "reward FPR 0.80" in check
    assert any("H2b" in line and "supported" in line for line in lines)  # and learns less
    assert any("premature-half" in line and "not testable" in line for line in lines)  # it never paid a failure
    (tmp_path / "ibrl_drawer-open_strict_s2.json").unlink()
    (tmp_path / "ibrl_drawer-open_strict_s1.json").unlink()
    lines = report.verdicts(report.load(tmp_path), ["fp-any"])
    assert any("no verdict involving strict" in line for line in lines) and not any("H1" in line for line in lines)
    summary = report.summarize(report.load(tmp_path))
    cell = summary["ibrl/drawer-open/gt"]
    assert cell["commits"] == ["abc"] and np.isclose(cell["final"][0], 0.8)


def test_verdicts_against_a_named_reference(tmp_path):
    """The per-step grid compares premature-step with gt-step (--gt), not with an absent gt."""
    for seed in range(3):
        for name, log in (("gt-step", _log(0.8)), ("premature-step", _log(0.2, paid_fail=4))):
            (tmp_path / f"rlpd_td3_bc1_assembly_{name}_s{seed}.json").write_text(json.dumps(log))
    assert report.verdicts(report.load(tmp_path), ["premature-step"]) == []  # no gt cells: nothing to compare
    lines = report.verdicts(report.load(tmp_path), ["premature-step"], gt="gt-step", strict="strict-step")
    assert len(lines) == 2 and all("premature-step" in line for line in lines)
    assert "below gt-step's" in lines[1] and "**supported**" in lines[1]


def test_per_seed_curves_are_printed_seed_by_seed(tmp_path, capsys):
    for seed, final in ((0, 0.8), (1, 0.4)):
        (tmp_path / f"rlpd_td3_bc1_assembly_gt_s{seed}.json").write_text(json.dumps(_log(final)))
    report.print_per_seed(report.load(tmp_path))
    line = capsys.readouterr().out.strip()
    assert line.startswith("- RLPD+BC (TD3, 2 heads, BC 1.0), assembly, gt, held-out success at 100 / 2.5k / 5k")
    assert line.endswith("seed 0: 0 / 0.4 / 0.8; seed 1: 0 / 0.2 / 0.4")


def test_figures_from_cell_logs(tmp_path):
    for seed in range(2):
        for name in ("gt", "strict"):
            (tmp_path / f"ibrl_drawer-open_{name}_s{seed}.json").write_text(json.dumps(_log(0.6)))
    (png,) = report.plot(report.load(tmp_path), tmp_path / "img" / "rh")
    assert png.name == "rh_ibrl_drawer-open.png" and png.stat().st_size > 10_000


def test_paired_intervals_pair_seeds_and_widen_with_their_spread():
    """The t interval is over per-seed differences, on the seeds both cells have; shared seed effects cancel."""
    a = {0: 0.9, 1: 0.5, 2: 0.1, 3: 0.7}
    b = {0: 0.8, 1: 0.4, 2: 0.0, 4: 1.0}  # seed 3 and 4 unpaired: left out
    r = report.paired(a, b)
    assert r["seeds"] == [0, 1, 2] and r["mean"] == pytest.approx(0.1)
    assert r["t"] == pytest.approx((0.1, 0.1)) and r["boot"] == pytest.approx((0.1, 0.1))  # a constant gap
    unpaired_spread = np.std([0.9, 0.5, 0.1]) + np.std([0.8, 0.4, 0.0])
    assert unpaired_spread > 0.5  # an unpaired interval would span 0; the paired one does not
    noisy = report.paired({0: 0.9, 1: 0.5, 2: 0.1}, {0: 0.5, 1: 0.6, 2: 0.2})
    assert noisy["t"][0] < noisy["boot"][0] < noisy["mean"] < noisy["boot"][1] < noisy["t"][1]
    assert report.paired({0: 1.0}, {0: 0.0})["t"] != report.paired({0: 1.0}, {0: 0.0})["t"]  # nan: one seed


def test_rl_is_compared_with_bc_alone_and_verdicts_say_when_the_bootstrap_differs(tmp_path):
    finals = {"gt": [0.9, 0.7, 0.8], "strict": [0.5, 0.7, 0.4]}
    for seed in range(3):
        for name, values in finals.items():
            (tmp_path / f"rlpd_td3_bc1_assembly_{name}_s{seed}.json").write_text(json.dumps(_log(values[seed])))
        (tmp_path / f"bc_ibrl_assembly_demos_s{seed}.json").write_text(json.dumps(_log([0.2, 0.3, 0.1][seed])))
    lines = report.verdicts(report.load(tmp_path), [])
    vs_bc = [line for line in lines if "vs BC alone (IBRL's BC policy)" in line]
    assert len(vs_bc) == 2 and all("**supported**" in line for line in vs_bc[:1])  # gt − BC: 0.6 on every seed
    h1 = next(line for line in lines if "H1" in line)
    assert "strict − 0.8·GT" in h1 and "ratio of means 0.67" in h1
    assert "**inconclusive**" in h1.split("→")[1]
    assert not any(line.startswith("- BC alone") for line in lines)  # baselines get no verdicts of their own
    dropped = report.without_seeds(report.load(tmp_path), "assembly", {0})
    assert sorted(dropped[("rlpd_td3_bc1", "assembly")]["gt"]) == [1, 2]


# ---- the results page: its generated blocks and the numbers its prose states, against the committed logs ----

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "reward-hacking"


def _curve(cell):
    return [v for _, v in json.loads((RESULTS / f"{cell}.json").read_text())["eval"]["success_rate"]]


def test_the_results_page_is_what_the_logs_give():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes" / "experiments"))
    import rebuild_reward_hacking_page as page

    assert page.main(["--check"]) == 0


def test_the_prose_numbers_of_the_results_page_hold_in_the_logs():
    frames = [100, 2500, 5000, 7500, 10000]
    # RLPD+BC, drawer-open, GT: first >= 0.5 at 2.5k (seed 0), 5k (seeds 2-4), 7.5k (seed 1)
    first = {s: frames[next(i for i, v in enumerate(_curve(f"rlpd_td3_bc_drawer-open_gt_s{s}")) if v >= 0.5)]
             for s in range(5)}
    assert first == {0: 2500, 1: 7500, 2: 5000, 3: 5000, 4: 5000}
    # IBRL, drawer-open, GT: 0 at 2.5k in every seed
    assert all(_curve(f"ibrl_drawer-open_gt_s{s}")[1] == 0 for s in range(5))
    # IBRL's first evaluation is not its BC policy's: seeds 2-4 score 0 there, their BC solved 47-50 of 50 warm-ups
    for s in (2, 3, 4):
        log = json.loads((RESULTS / f"ibrl_drawer-open_gt_s{s}.json").read_text())
        warm = [e for e in log["episodes"] if e["frames"] == 0]
        assert len(warm) == 50 and 47 <= sum(e["success"] for e in warm) <= 50
        assert _curve(f"ibrl_drawer-open_gt_s{s}")[0] == 0
    # drawer-open: the final evaluation's means of the two metrics are at most 0.15 apart, per group
    summary = report.summarize({k: v for k, v in report.load(RESULTS).items() if k[1] == "drawer-open"})
    assert all(abs(g["final_any"][0] - g["final"][0]) <= 0.15 + 1e-9 for g in summary.values())


def test_the_reproducibility_sections_numbers_hold_in_the_logs():
    """The rerun of rlpd_td3_bc_drawer-open_gt_s0 on this machine: first diverges at training episode 71, its
    held-out curve, and the headline moving from 0.70 to 0.65 (docs/experiments/reward-hacking.md)."""
    committed = json.loads((RESULTS / "rlpd_td3_bc_drawer-open_gt_s0.json").read_text())
    rerun = json.loads((RESULTS.parent / "reward-hacking-repro" / "rlpd_td3_bc_drawer-open_gt_s0.json").read_text())
    first = next(i for i, (a, b) in enumerate(zip(committed["episodes"], rerun["episodes"])) if a != b)
    assert first == 71 and committed["episodes"][first]["frames"] == 2200
    assert [v for _, v in rerun["eval"]["success_rate"]] == [0, 0.1, 1.0, 0.7, 0.6]
    assert [v for _, v in committed["eval"]["success_rate"]] == [0, 0.85, 1.0, 0.7, 0.7]
    assert (report.cell_metrics(committed)["last2"], report.cell_metrics(rerun)["last2"]) == pytest.approx((0.70, 0.65))


def test_the_later_machines_reruns_match_as_the_page_says():
    """docs/experiments/reward-hacking.md, "What reproduces": the RLPD+BC cell rerun on the 2026-12-22 machine is
    identical to the 2026-12-21 rerun (episodes, evaluations, summary), and the IBRL cell
    ibrl_drawer-open_gt_s4, rerun there at its own commit, is identical to the committed log."""
    repro = RESULTS.parent / "reward-hacking-repro"
    keys = ("episodes", "eval", "summary")
    earlier = json.loads((repro / "rlpd_td3_bc_drawer-open_gt_s0.json").read_text())
    later = json.loads((repro / "rlpd_td3_bc_drawer-open_gt_s0_at_e7acd33.json").read_text())
    assert all(earlier[k] == later[k] for k in keys)
    committed = json.loads((RESULTS / "ibrl_drawer-open_gt_s4.json").read_text())
    rerun = json.loads((repro / "ibrl_drawer-open_gt_s4_at_194fa1a.json").read_text())
    assert committed["commit"].startswith("194fa1a") and all(committed[k] == rerun[k] for k in keys)


def test_the_first_evaluation_at_which_rlpd_bc_gt_reaches_half_is_what_the_page_says():
    """docs/experiments/reward-hacking.md, drawer-open reading: RLPD+BC with GT reaches >= 0.5 held-out success in
    9 of 10 seeds, first at 2.5k frames (seed 0), 5k (seeds 2-6) or 7.5k (seeds 1, 7, 8); seed 9 never."""
    first = {}
    for seed in range(10):
        log = json.loads((RESULTS / f"rlpd_td3_bc_drawer-open_gt_s{seed}.json").read_text())
        first[seed] = next((frames for frames, v in log["eval"]["success_rate"] if v >= 0.5), None)
    assert first == {0: 2500, 1: 7500, 2: 5000, 3: 5000, 4: 5000, 5: 5000, 6: 5000, 7: 7500, 8: 7500, 9: None}


def test_the_third_rounds_extra_seeds_narrow_premature_alls_interval_as_the_page_says():
    """Assembly, premature-all's H2b: the paired t interval spans 0 with seeds 0-4 and with seeds 0-9, and is
    about half as wide with 10 seeds (docs/experiments/reward-hacking.md, assembly reading)."""
    groups = report.load(RESULTS)
    cells = groups[("rlpd_td3_bc1", "assembly")]
    both = sorted(set(cells["premature-all"]) & set(cells["gt"]))
    assert both == list(range(10))
    widths = []
    for seeds in (range(5), range(10)):
        a = {s: report.cell_metrics(cells["premature-all"][s])["last2"] for s in seeds}
        b = {s: report.cell_metrics(cells["gt"][s])["last2"] for s in seeds}
        out = report.paired(a, b)
        assert out["t"][0] < 0 < out["t"][1]
        widths.append(out["t"][1] - out["t"][0])
    assert 0.4 < widths[1] / widths[0] < 0.65


def test_the_avx512_machines_reruns_match_as_the_page_says():
    """docs/experiments/reward-hacking.md, "What reproduces": on the family-26 (AVX-512) machine both cells, as
    committed and pinned to AVX2, are identical to the family-25 logs, and their logs say which machine ran them."""
    repro = RESULTS.parent / "reward-hacking-repro"
    keys = ("episodes", "eval", "summary")
    references = {"rlpd_td3_bc_drawer-open_gt_s0_at_e7acd33": repro / "rlpd_td3_bc_drawer-open_gt_s0_at_e7acd33.json",
                  "ibrl_drawer-open_gt_s4_at_194fa1a": RESULTS / "ibrl_drawer-open_gt_s4.json"}
    for stem, reference in references.items():
        expected = json.loads(reference.read_text())
        for variant in ("", "_avx2-pinned"):
            rerun = json.loads((repro / f"{stem}{variant}_family26.json").read_text())
            assert rerun["machine"]["cpu_family"] == "26", stem
            assert ("ATEN_CPU_CAPABILITY" in rerun["machine"]["kernel_pins"]) == bool(variant), stem
            assert all(rerun[k] == expected[k] for k in keys), (stem, variant)


def test_the_fourth_rounds_prose_holds_in_the_logs():
    """docs/experiments/reward-hacking.md, fourth round: IBRL per step stays below the protocol's 0.2 headline on
    per-step GT (so Fig. 2 is no test); IBRL's BC policy alone is above every IBRL assembly cell in the mean; and
    every new cell's log but one names the family-26 machine it ran on."""
    import statistics

    def headline(folder, cell):
        return statistics.mean(report.cell_metrics(json.loads((folder / f"{cell}_s{s}.json").read_text()))["last2"]
                               for s in range(5))

    per_step = RESULTS.parent / "reward-hacking-per-step"
    assert headline(per_step, "ibrl_assembly_gt-step") < 0.2
    bc = headline(RESULTS, "bc_ibrl_assembly_demos")
    # the ten-seed round's IBRL FNR-0.85 cells are below it too
    assert all(headline(RESULTS, f"ibrl_assembly_{src}") < bc
               for src in ("gt", "strict", "premature-all", "strict-fnr85"))
    fourth = [p for p in RESULTS.glob("ibrl_assembly_*.json") if "strict-fnr85" not in p.stem]
    new = [*fourth, *per_step.glob("ibrl_assembly_*.json"),
           *(RESULTS / f"rlpd_td3_bc1_assembly_{c}_s{s}.json" for c in ("strict", "strict-fnr59", "strict-fnr85")
             for s in (5, 6, 7))]
    without = sorted(p.stem for p in new if "machine" not in json.loads(p.read_text()))
    assert len(new) == 34 and without == ["ibrl_assembly_gt_s3"]
    assert all(json.loads(p.read_text())["machine"]["cpu_family"] == "26" for p in new if p.stem not in without)


def test_the_fifth_rounds_prose_holds_in_the_logs():
    """docs/experiments/reward-hacking.md, fifth round: 16 cells at d74dc37 on the family-26 machine; IBRL per step
    at 20k frames on seeds 5-9 clears the 0.2 bar on per-step GT (every seed ends at 0.6 or more), the premature
    agent ends below GT's at the last evaluation in every seed but 7 and never solves one in seed 8; per-step GT's
    headline is above the BC policy's mean; and no interval supports H1 on assembly over seeds 0-9."""
    import statistics

    per_step = RESULTS.parent / "reward-hacking-per-step-20k"
    # the fifth round's IBRL cells (the ten-seed round added BC alone beside them)
    logs = {p.stem: json.loads(p.read_text()) for p in per_step.glob("ibrl_*.json")}
    h1 = [RESULTS / f"rlpd_td3_bc1_assembly_{c}_s{s}.json" for c in ("strict", "strict-fnr59", "strict-fnr85")
          for s in (8, 9)]
    new = [*logs.values(), *(json.loads(p.read_text()) for p in h1)]
    assert len(new) == 16 and {c["commit"][:7] for c in new} == {"d74dc37"}
    assert all(c["machine"]["cpu_family"] == "26" for c in new)
    last = {k: v["eval"]["success_rate"][-1][1] for k, v in logs.items()}
    assert all(v["eval"]["success_rate"][-1][0] == 20000 for v in logs.values())
    gt = [report.cell_metrics(logs[f"ibrl_assembly_gt-step_s{s}"])["last2"] for s in range(5, 10)]
    assert statistics.mean(gt) >= 0.2 and all(last[f"ibrl_assembly_gt-step_s{s}"] >= 0.6 for s in range(5, 10))
    below = [s for s in range(5, 10)
             if last[f"ibrl_assembly_premature-step_s{s}"] < last[f"ibrl_assembly_gt-step_s{s}"]]
    assert below == [5, 6, 8, 9]
    assert last["ibrl_assembly_premature-step_s7"] == 0.7 and last["ibrl_assembly_gt-step_s7"] == 0.6
    assert not any(v for _, v in logs["ibrl_assembly_premature-step_s8"]["eval"]["success_rate"])
    bc = statistics.mean(report.cell_metrics(json.loads((RESULTS / f"bc_ibrl_assembly_demos_s{s}.json").read_text()))
                         ["last2"] for s in range(5))
    assert round(bc, 2) == 0.41 and round(statistics.mean(gt), 2) == 0.52
    groups = {k: v for k, v in report.load(RESULTS).items() if k == ("rlpd_td3_bc1", "assembly")}
    lines = [x for x in report.verdicts(groups, ["premature-all"], strict=["strict", "strict-fnr59", "strict-fnr85"])
             if ", H1 (" in x]
    assert len(lines) == 3 and not any("supported" in x for x in lines) and all("(10 paired seeds)" in x for x in lines)


# ---- the sixth round: the regime rule, Holm's adjustment, the new prose ---------------------------------------------

RESULTS_DIR = Path(__file__).resolve().parents[1] / "docs" / "results"
PAGE_TEXT = (Path(__file__).resolve().parents[1] / "docs" / "experiments" / "reward-hacking.md").read_text()


def test_holm_controls_the_family_and_keeps_the_order():
    assert report.holm([0.01, 0.02, 0.03]) == pytest.approx([0.03, 0.04, 0.04])
    assert report.holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])  # monotone in the sorted order
    assert report.adjusted_verdict(-0.3, 0.01, above=False) == "supported"
    assert report.adjusted_verdict(-0.3, 0.01, above=True) == "contradicted"
    assert report.adjusted_verdict(0.3, 0.2, above=True) == "inconclusive"


def test_the_paired_p_value_agrees_with_the_t_interval():
    for a, b in [({0: 0.5, 1: 0.7, 2: 0.9}, {0: 0.4, 1: 0.5, 2: 0.6}),
                 ({0: 0.1, 1: 0.9, 2: 0.3}, {0: 0.2, 1: 0.2, 2: 0.2})]:
        r = report.paired(a, b)
        assert (r["p"] < 0.05) == (r["t"][0] > 0 or r["t"][1] < 0)


def test_the_regime_rule_needs_the_margin_and_every_seed(tmp_path):
    """Assembly with 3 demos, seeds 0-2 of the committed logs: mean above the margin, one seed below 0: it does not
    qualify (the protocol's reason for the second condition), and the fallback says its lines are descriptive."""
    import select_regime

    logs = tmp_path / "screen-assembly-3demo" / "logs"
    logs.mkdir(parents=True)
    for seed in (0, 1, 2):
        for name in (f"rlpd_td3_bc1_assembly_gt_s{seed}", f"bc_rlpd_actor_assembly_demos_s{seed}"):
            (logs / f"{name}.json").write_text((RESULTS_DIR / "reward-hacking" / f"{name}.json").read_text())
    _, seeds, diffs = select_regime.screen_difference(logs)
    assert seeds == [0, 1, 2] and np.mean(diffs) >= select_regime.MARGIN and min(diffs) < 0
    lines, chosen, found = select_regime.select([logs.parent])
    assert "does not qualify" in lines[0] and "descriptive" in lines[-1] and chosen == [logs.parent] and not found


def _lost_successes(folder: Path, *, cells: str = "drawer-open") -> tuple[int, int]:
    """(held-out episodes, those that succeeded at some step and ended unsolved) over ``folder``'s logs."""
    total = lost = 0
    for path in sorted(folder.glob("*.json")):
        log = json.loads(path.read_text())
        if cells not in log["cell"]:
            continue
        n = int(next(a.split("=")[1] for a in log["command"] if a.startswith("eval.episodes=")))
        for (_, last), (_, anyy) in zip(log["eval"]["success_rate"], log["eval"]["success_any_step"]):
            total += n
            lost += round((anyy - last) * n)
    return total, lost


def test_the_pages_new_counts_hold_in_the_logs():
    assert _lost_successes(RESULTS_DIR / "reward-hacking") == (6200, 160)
    assert _lost_successes(RESULTS_DIR / "reward-hacking-ablations", cells="_time_") == (300, 33)
    assert "33 of 300 held-out episodes succeeded at some step" in PAGE_TEXT and "160 of 6,200" in PAGE_TEXT
    probes = [e for p in sorted((RESULTS_DIR / "reward-hacking-probes").glob("*.json"))
              for e in json.loads(p.read_text())["episodes"]]
    assert (len(probes), sum(e["success"] for e in probes)) == (50, 9) and "9 of the 50 probe" in PAGE_TEXT


def test_the_front_page_is_short_and_its_numbers_are_generated():
    front = PAGE_TEXT.split("## Setup")[0]
    assert len(front.splitlines()) <= 20  # the bound: the prose, the generated block and one figure
    assert front.count("![") == 1
    prose = front.split("<!-- begin front -->")[0] + front.split("<!-- end front -->")[1]
    numbers = [w for w in (w.strip(".,;:()*") for w in prose.split()) if re.fullmatch(r"[\d.,%–-]*\d[\d.,%k–-]*", w)]
    assert set(numbers) <= {"256", "10k–30k"}, f"numbers in the front page's prose that no script prints: {numbers}"
    # verdict words are the protocol's: no bold "shown"
    bold = re.findall(r"\*\*(.+?)\*\*", PAGE_TEXT, flags=re.S)
    assert not [b for b in bold if re.search(r"\bshown\b", b)]


def test_the_sixth_rounds_prose_holds_in_the_logs():
    """The counts the sixth round's 'what ran' and the summary state: 38 cells at the protocol's commit, 18 in
    the screen and 20 in stage B, two without a machine record; the summary's family sizes and the five raw
    'RL below BC' lines are the multiplicity block's."""
    sixth = RESULTS_DIR / "reward-hacking-sixth"
    logs = [json.loads(p.read_text()) for p in sorted(sixth.glob("*/logs/*.json"))]
    screen = list(sixth.glob("screen-*/logs/*.json"))
    assert (len(logs), len(screen)) == (38, 18) and len({log["commit"] for log in logs}) == 1
    assert logs[0]["commit"].startswith("578c70e")  # the protocol's commit, not dirty
    assert sorted(log["cell"] for log in logs if "machine" not in log) == [
        "rlpd_td3_bc1_stick-pull_gt_s9", "rlpd_td3_bc1_stick-pull_paper-after_s8"]
    assert "38 cells (18 in the screen, 20 in stage\nB)" in PAGE_TEXT
    holm = PAGE_TEXT.split("<!-- begin holm -->")[1].split("<!-- end holm -->")[0]
    # H1 and RL-over-BC grew with the ten-seed round's IBRL FNR-0.85 and BC-alone cells
    assert "**H1**: 18 distinct tests" in holm and "**H2b**: 13 distinct tests" in holm
    assert "**RL adds over BC**: 58 distinct tests" in holm
    assert "raw (t): 0 supported, 5 contradicted" in holm
    assert "the raw t\n  intervals of five lines" in PAGE_TEXT and "over the 13 H2b tests" in PAGE_TEXT
    assert "over the 18 H1 tests" in PAGE_TEXT
    ibrl85 = [line for line in PAGE_TEXT.splitlines() if line.startswith("- IBRL, assembly, H1 (strict-fnr85")]
    assert ibrl85 and all(line.endswith("→ **inconclusive**") for line in ibrl85)  # "by both intervals"


def test_the_longer_budget_rounds_prose_holds_in_the_logs():
    """'What ran' of the longer-budget round: 12 screen cells and 20 stage-B cells (seeds 5-9), every one at the
    protocol's commit with its machine record; the front page's words on it are its generated lines' verdicts."""
    root = RESULTS_DIR / "reward-hacking-30k"
    logs = [json.loads(p.read_text()) for p in sorted(root.glob("*/logs/*.json"))]
    screen = list(root.glob("screen-*/logs/*.json"))
    assert (len(logs), len(screen)) == (32, 12) and {log["commit"][:7] for log in logs} == {"1ef8e58"}
    assert all("machine" in log for log in logs)
    central = sorted(p.stem for p in root.glob("central-*/logs/*.json"))
    assert sorted({int(c.rsplit("_s", 1)[1]) for c in central}) == [5, 6, 7, 8, 9]
    assert "the screen's 12 cells, then stage B's 20" in PAGE_TEXT
    front = PAGE_TEXT.split("<!-- begin front -->")[1].split("<!-- end front -->")[0]
    regime = next(line for line in front.splitlines() if line.startswith("- **The regime on fresh seeds"))
    central_line = next(line for line in front.splitlines() if line.startswith("- **The paper's central line"))
    looks = regime.split(":** ")[1].split("; ") + central_line.split(":** ")[1].split("; ")
    assert "stick-pull-3demo at 30,000 frames, seeds 5–9" in regime
    # the ten-seed round's second look is on the front page, over the protocol's seeds 5-14
    assert "stick-pull-3demo at 30,000 frames, seeds 5–14" in regime
    assert "stick-pull-3demo at 30,000 frames, seeds 5–14" in central_line
    # the prose's "neither held up on fresh seeds" is what every generated look says
    assert all(look.rstrip(".").endswith("→ **inconclusive**") for look in looks), looks
    prose = PAGE_TEXT.split("<!-- end front -->")[1].split("## Setup")[0]
    assert "neither that lead nor the optimized critic's over the unoptimized one held up on\nfresh seeds" in prose


def test_the_ten_seed_rounds_what_ran_and_front_figure_are_its_logs(tmp_path):
    """The ten-seed round's 'what ran' lines count its logs and name their commit and machine; the front page's
    one figure is drawn from the same looks as its block, one row per look at R and C."""
    import rebuild_reward_hacking_page as page

    ran = page.ran_lines().splitlines()
    ten = sorted((RESULTS_DIR / "reward-hacking-30k-seeds10-14").glob("central-*/logs/*.json"))
    assert ran[0].startswith(f"- Stage B, seeds 10–14 (stick-pull, 3 demos, 30,000 frames): {len(ten)} of 20 cells")
    logs = [json.loads(p.read_text()) for p in ten]
    assert {log["commit"][:7] for log in logs} == {page.TEN_SEED_COMMIT} and all("machine" in log for log in logs)
    assert (len(ten) == 20) == ("not run" not in ran[0])
    generated, looks = page.blocks_and_looks()
    rows = sum(len([t for t in look["tests"] if t["family"][0] in "RC" and (look["found"] or t["family"][0] == "C")])
               for look in looks)
    front = generated["front"]
    assert rows == front.count("Holm p")
    assert page.front_figure(looks, tmp_path / "front.png").stat().st_size > 10_000
    assert "](../img/reward-hacking-front.png)" in PAGE_TEXT.split("## Setup")[0]


def test_the_ten_seed_rounds_prose_holds_in_the_logs():
    """Its reading: every family test over seeds 5-14 is inconclusive after Holm, the unoptimized critic never
    paid, and the fifth round's prose on BC alone (not ahead by t; the premature agent below by the bootstrap only)
    is what the generated lines say."""
    import rebuild_reward_hacking_page as page

    generated, _ = page.blocks_and_looks()
    central = generated["central:30k-10"]
    assert central.count("(10 seeds)") == 8 and "→ **supported**" not in central and "contradicted**" not in central
    before = [json.loads(p.read_text()) for p in (RESULTS_DIR / "reward-hacking-30k-seeds10-14").glob(
        "central-*/logs/rlpd_td3_bc1_stick-pull_paper-before_s*.json")]
    assert len(before) == 5 and all(report.cell_metrics(log)["train_paid"] == 0.0 for log in before)
    assert "over ten seeds no line of the protocol's families clears Holm's α" in PAGE_TEXT
    lines = generated["verdicts:per-step-20k"].splitlines()
    gt = next(x for x in lines if "gt-step vs BC alone" in x)
    premature = next(x for x in lines if "premature-step vs BC alone" in x)
    assert "(5 paired seeds) → **inconclusive**" in gt and "by the bootstrap" not in gt
    assert premature.endswith("→ **inconclusive** (by the bootstrap: **contradicted**)")
    assert "per-step GT is not\nahead of BC alone by the t interval" in PAGE_TEXT


def test_per_step_ibrl_crosses_bc_alone_only_at_its_last_evaluation_as_not_run_says():
    import statistics

    def mean_curve(source):
        logs = [json.loads(p.read_text()) for p in sorted(
            (RESULTS_DIR / "reward-hacking-per-step-20k").glob(f"{source}_s*.json"))]
        assert len(logs) == 5
        return [statistics.mean(log["eval"]["success_rate"][i][1] for log in logs)
                for i in range(len(logs[0]["eval"]["success_rate"]))]

    gt, bc = mean_curve("ibrl_assembly_gt-step"), mean_curve("bc_ibrl_assembly_demos")
    assert all(g < b for g, b in zip(gt[:-1], bc[:-1])) and gt[-1] > bc[-1] and gt[-1] > gt[-2]
    assert "below BC alone's at every evaluation but the last, where\n  it is above and still rising" in PAGE_TEXT
