#!/usr/bin/env bash
# The GPU checks (benchmarks/gpu_check.py): tiny Qwen3-VL in bf16 on CUDA, 2k-frame recipe runs with device=cuda,
# loss updates/s on CUDA beside the CPU. Under 10 minutes on one GPU; exits 0 with nothing measured without CUDA.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
export OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1
exec "${PYTHON:-.venv/bin/python}" benchmarks/gpu_check.py "$@"
