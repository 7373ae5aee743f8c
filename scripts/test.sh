#!/usr/bin/env bash
# The test command: sets up .venv (see setup.sh) and runs the test suite. Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
# Tiny models and 2-core machines: one thread per process avoids oversubscription (torch and OpenMP would
# otherwise start a thread per core in every test process and server).
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1
# Two worker processes (pytest-xdist), whole files per worker so that module fixtures are built once: the suite
# is mostly single-threaded simulation and tiny-model inference, so the 2 cores of these machines halve its time.
# D2R_TEST_WORKERS=0 runs in this process (e.g. to debug with pdb).
WORKERS="${D2R_TEST_WORKERS:-2}"
if [ "$WORKERS" = "0" ]; then
  exec .venv/bin/python -m pytest "$@"
fi
exec .venv/bin/python -m pytest -n "$WORKERS" --dist loadfile "$@"
