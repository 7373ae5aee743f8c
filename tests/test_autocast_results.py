"""docs/benchmarks.md, "bfloat16 updates": its learning table is what benchmarks/autocast_learning.py prints from
the committed cell logs, and its claims about the float32 reruns hold in those logs."""
from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
sys.path.insert(0, str(ROOT / "benchmarks"))


def test_the_learning_table_of_the_page_is_what_the_logs_give():
    import autocast_learning

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        autocast_learning.main([])
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    printed = [line for line in out.getvalue().splitlines() if line.startswith(("|", "- "))]
    assert len(printed) == 6 and all(line in page for line in printed)
    rows = autocast_learning.compare(RESULTS / "autocast-bf16" / "float32", RESULTS / "autocast-bf16" / "bfloat16")
    assert [(r["agent"][:4], len(r["seeds"]), r["verdict"]) for r in rows] == [
        ("IBRL", 5, "inconclusive"), ("RLPD", 10, "inconclusive")]


def test_the_float32_reruns_match_the_committed_cells_run_after_the_first_grids_machine():
    """The float32 side was rerun at the protocol's commit: identical to every committed cell from a later machine
    (194fa1a, f1d52a7), different from every one of 2026-12-16's (1fff149, 53a5eb2)."""
    same = {}
    for path in sorted((RESULTS / "autocast-bf16" / "float32").glob("*.json")):
        rerun = json.loads(path.read_text())
        committed = json.loads((RESULTS / "reward-hacking" / path.name).read_text())
        identical = rerun["eval"] == committed["eval"] and rerun["episodes"] == committed["episodes"]
        same.setdefault(committed["commit"][:7], set()).add(identical)
    assert same == {"1fff149": {False}, "53a5eb2": {False}, "194fa1a": {True}, "f1d52a7": {True}}


def test_the_speed_ratios_of_the_page_are_the_logs_wall_times():
    """Each ratio of the speed table is one side-by-side pair's wall times (the runner's wall_s), and the float32
    cells at 3a7e026 and now learned the same (seeded runs identical across the commits)."""
    speed = RESULTS / "autocast-bf16" / "speed"

    def log(pair, variant, cell):
        return json.loads((speed / pair / variant / "logs" / f"{cell}.json").read_text())

    page = (ROOT / "docs" / "benchmarks.md").read_text()
    cells = {"RLPD+BC assembly": "rlpd_td3_bc1_assembly_strict-fnr59_s0", "IBRL drawer-open": "ibrl_drawer-open_gt_s0"}
    for label, cell in cells.items():
        base, now = log("vs_3a7e026", "float32@3a7e026", cell), log("vs_head", "float32", cell)
        vs_base = base["wall_s"] / log("vs_3a7e026", "bfloat16", cell)["wall_s"]
        vs_now = now["wall_s"] / log("vs_head", "bfloat16", cell)["wall_s"]
        row = next(line for line in page.splitlines() if line.startswith(f"| {label} | "))
        assert f"{vs_base:.2f}×" in row and f"{vs_now:.2f}×" in row and f"{base['wall_s'] / now['wall_s']:.2f}×" in row
        assert base["commit"].startswith("3a7e026") and now["eval"] == base["eval"]
        assert now["episodes"] == base["episodes"]
