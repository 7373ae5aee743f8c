#!/usr/bin/env bash
# The bfloat16 speed measurement (docs/benchmarks.md, "bfloat16 updates"), on a quiet machine (nothing else
# running): each cell in float32 and bfloat16 side by side, at this commit and with the float32 side at 3a7e026
# (the last commit before the updates were made faster, issue 30's baseline); then the update benchmark.
set -u
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../../.." && pwd)"
cd "$ROOT"
OUT=${1:-outputs/benchmarks/autocast_speed}
RLPD=(--algo rlpd_td3_bc1 --task assembly --source strict-fnr59 --seed 0 --frames 15000)
IBRL=(--algo ibrl --task drawer-open --source gt --seed 0 --frames 10000)
for cell in RLPD IBRL; do
  declare -n args=$cell
  .venv/bin/python benchmarks/autocast_cells.py --out $OUT/vs_head "${args[@]}"
  .venv/bin/python benchmarks/autocast_cells.py --out $OUT/vs_3a7e026 "${args[@]}" --float32-commit 3a7e026
done
OMP_NUM_THREADS=1 .venv/bin/python benchmarks/recipe_update_speed.py --updates 60 --rounds 3 2>&1 | grep -v INFO
