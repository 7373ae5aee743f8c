"""scripts/compare_runs.py says where two seeded runs first diverge: the episode and the quantity."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import compare_runs  # noqa: E402


def _run(root: Path, rewards: list[float], q_loss: list[float], actor: float = 0.0) -> Path:
    run = root / "RLPD_x"
    (run / "RLPD_x" / "scalars" / "train").mkdir(parents=True)
    (run / "episodes.jsonl").write_text("".join(json.dumps({"frames": 100 * (i + 1), "reward": r, "success": r > 0})
                                                + "\n" for i, r in enumerate(rewards)))
    (run / "summary.json").write_text(json.dumps({"frames": 100 * len(rewards), "fpr": 0.0}))
    (run / "RLPD_x" / "scalars" / "train" / "q_loss.csv").write_text(
        "".join(f"{100 * (i + 1)},{v}\n" for i, v in enumerate(q_loss)))
    torch.save({"actor": {"w": torch.tensor([actor])}}, run / "checkpoint.pt")
    return root


def test_identical_runs_pass_and_a_divergence_is_located(tmp_path, capsys):
    a = _run(tmp_path / "a", [0, 1, 0, 1], [0.5, 0.4, 0.3, 0.2])
    b = _run(tmp_path / "b", [0, 1, 0, 1], [0.5, 0.4, 0.3, 0.2])
    assert compare_runs.main([str(a), str(b)]) == 0
    assert "DIFF" not in capsys.readouterr().out
    c = _run(tmp_path / "c", [0, 1, 1, 1], [0.5, 0.4, 0.31, 0.2], actor=1.0)
    assert compare_runs.main([str(a), str(c)]) == 1
    out = capsys.readouterr().out
    assert "DIFF  episodes.jsonl  first diverges at episode 2 (frames 300): reward 0 vs 1, success False vs True; " \
           "the first 2 episodes match" in out
    assert "DIFF  train/q_loss.csv  first diverges at frame 300: 0.3 vs 0.31" in out
    assert "actor: DIFFERENT" in out


def test_a_rerun_is_checked_against_a_committed_compact_cell_log(tmp_path, capsys):
    a = _run(tmp_path / "a", [0, 1, 0], [0.5, 0.4, 0.3])
    log = tmp_path / "cell.json"
    log.write_text(json.dumps({"episodes": [{"frames": 100, "reward": 0, "success": False},
                                            {"frames": 200, "reward": 0, "success": False},
                                            {"frames": 300, "reward": 0, "success": False}],
                               "summary": {"frames": 300, "fpr": 0.0, "wall_s": 12.0}, "eval": {}}))
    assert compare_runs.main([str(log), str(a)]) == 1
    out = capsys.readouterr().out
    assert "same  summary.json" in out  # the grid's own keys (wall_s) are not compared
    assert "episode 1 (frames 200): reward 0 vs 1, success False vs True" in out


def test_machine_facts_name_the_cpu_and_the_kernel_pins_that_are_set(monkeypatch):
    """A cell's log says which CPU it ran on and which kernel pins were set (torchrl_d2r.rl.machine): what a seeded
    run's numbers depend on besides the code (docs/experiments/reward-hacking.md, "What reproduces")."""
    from torchrl_d2r.rl.machine import machine_facts

    monkeypatch.delenv("MKL_CBWR", raising=False)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    facts = machine_facts()
    assert facts["kernel_pins"].get("ONEDNN_MAX_CPU_ISA") == "AVX2" and "MKL_CBWR" not in facts["kernel_pins"]
    assert facts["cpu_family"] and facts["aten_cpu_capability"]
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    assert "ONEDNN_MAX_CPU_ISA" not in machine_facts()["kernel_pins"]
