"""benchmarks/run_stages.py: a run's wall time by stage, from the time/<stage>.csv logs a recipe writes."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import run_stages  # noqa: E402


def _write(run: Path, stage: str, values: list[float]) -> None:
    path = run / "scalars" / "time" / f"{stage}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{100 * (i + 1)},{v}\n" for i, v in enumerate(values)))


def test_stage_seconds_sum_each_stage_over_the_run(tmp_path, capsys):
    run = tmp_path / "cell" / "RLPD_run"
    _write(run, "collect", [1.0, 2.0])
    _write(run, "update", [3.0, 3.0])
    _write(run, "eval", [0.0, 1.0])
    assert run_stages.stage_seconds(tmp_path / "cell") == {"collect": 3.0, "relabel": 0.0, "update": 6.0,
                                                           "eval": 1.0}
    run_stages.main([str(tmp_path / "cell")])
    assert "| cell | 3 (30%) | 0 (0%) | 6 (60%) | 1 (10%) | 10 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no time/<stage>.csv"):
        run_stages.main([str(tmp_path / "empty")])
