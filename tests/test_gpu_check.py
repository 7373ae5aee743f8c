"""benchmarks/gpu_check.py: exits 0 with nothing measured without CUDA; its precision check runs (bf16 on CPU)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import gpu_check  # noqa: E402


@pytest.mark.skipif(torch.cuda.is_available(), reason="the no-CUDA path")
def test_gpu_check_without_cuda_says_so_and_exits_0(capsys):
    assert gpu_check.main() == 0
    assert "nothing measured" in capsys.readouterr().out


def test_gpu_check_precision_table_on_the_tiny_model(tiny_vlm_path):
    """On the CPU the shared-prefix path decides as the plain one in bf16, and bf16 stays within the tolerance
    of fp32: the check's own verdicts, which a broken prefix cache or a wrong dtype would turn."""
    rows = gpu_check.vlm_check(tiny_vlm_path, device="cpu")
    assert rows[2].endswith("| identical |"), rows[2]
    worst = float(rows[3].split("|")[2].split()[0])
    assert 0.0 < worst <= gpu_check.BF16_TOL and "(ok)" in rows[3], rows[3]  # > 0: bf16 really ran
