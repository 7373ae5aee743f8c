#!/usr/bin/env bash
# The fourth round (docs/experiments/reward-hacking.md): two chains of cells (one job each), from the worktree at a
# fixed commit; the runner skips finished cells.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/reward_hacking4
R="$PY recipes/experiments/reward_hacking.py --out $OUT --jobs 1 --eval-every 2500 --eval-episodes 20 --frames 15000"
chain_a() {
  $R --algos ibrl --tasks assembly --sources gt strict premature-all --seeds 0 1 2 3 4 --seed-major
}
chain_b() {
  $R --algos ibrl --tasks assembly --sources gt-step premature-step --seeds 0 1 2 3 4 --seed-major
  $R --algos rlpd_td3_bc1 --tasks assembly --sources strict strict-fnr59 strict-fnr85 --seeds 5 6 7 8 9 --seed-major
}
mkdir -p $OUT
chain_a > $OUT/chain_a.log 2>&1 &
sleep 5
chain_b > $OUT/chain_b.log 2>&1 &
wait
