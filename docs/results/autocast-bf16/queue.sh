#!/usr/bin/env bash
# The bfloat16 learning check (docs/benchmarks.md, "bfloat16 updates"): each drawer-open GT cell in float32 and
# with optim.autocast=bfloat16, side by side (benchmarks/autocast_cells.py), from a worktree at the commit that
# fixed the protocol; finished cells are skipped.
set -u
cd /work/grid2
export PYTHONPATH=/work/grid2
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/autocast_bf16
mkdir -p $OUT
for seed in 0 1 2 3 4 5 6 7 8 9; do
  $PY benchmarks/autocast_cells.py --out $OUT --algo rlpd_td3_bc --task drawer-open --source gt --seed $seed --frames 10000
done >> $OUT/chain.log 2>&1
for seed in 0 1 2 3 4; do
  $PY benchmarks/autocast_cells.py --out $OUT --algo ibrl --task drawer-open --source gt --seed $seed --frames 10000
done >> $OUT/chain.log 2>&1
