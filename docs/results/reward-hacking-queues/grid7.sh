#!/usr/bin/env bash
# The fifth round (docs/experiments/reward-hacking.md): two chains of cells (one job each), from the worktree at a
# fixed commit; the runner skips finished cells. The 20k-frame per-step cells have their own output directory,
# since a cell's name does not say its budget.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT4=/work/main/outputs/experiments/reward_hacking4
OUT5=/work/main/outputs/experiments/reward_hacking5
R="$PY recipes/experiments/reward_hacking.py --jobs 1 --eval-every 2500 --eval-episodes 20"
chain_a() {
  $R --out $OUT5 --frames 20000 --algos ibrl --tasks assembly --sources gt-step premature-step --seeds 5 6 7 --seed-major
}
chain_b() {
  $R --out $OUT5 --frames 20000 --algos ibrl --tasks assembly --sources gt-step premature-step --seeds 8 9 --seed-major
  $R --out $OUT4 --frames 15000 --algos rlpd_td3_bc1 --tasks assembly --sources strict strict-fnr59 strict-fnr85 \
    --seeds 8 9 --seed-major
}
mkdir -p $OUT4 $OUT5
chain_a > $OUT5/chain_a.log 2>&1 &
sleep 5
chain_b > $OUT5/chain_b.log 2>&1 &
wait
