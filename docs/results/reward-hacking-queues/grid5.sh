#!/usr/bin/env bash
# Two chains of cells (one job each), from the worktree at a fixed commit; the runner skips finished cells.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/reward_hacking3
R="$PY recipes/experiments/reward_hacking.py --out $OUT --jobs 1 --eval-every 2500 --eval-episodes 20"
chain_a() {
  $R --algos rlpd_td3_bc1 --tasks assembly --sources strict-fnr59 --seeds 0 1 2 3 4 --frames 15000
  $R --algos rlpd_td3_bc --tasks drawer-open --sources gt strict --seeds 5 6 7 8 9 --frames 10000 --seed-major
  $R --algos ibrl --tasks assembly --sources gt strict premature-all --seeds 0 1 2 3 4 --frames 15000 --seed-major
}
chain_b() {
  $R --algos rlpd_td3_bc_qn --tasks assembly --sources gt-step premature-step --seeds 0 1 2 3 4 --frames 15000 --seed-major
  $R --algos rlpd_td3_bc1 --tasks assembly --sources gt premature-all --seeds 5 6 7 8 9 --frames 15000 --seed-major
}
mkdir -p $OUT
chain_a > $OUT/chain_a.log 2>&1 &
sleep 5
chain_b > $OUT/chain_b.log 2>&1 &
wait
# What happened (2026-12-22): chain A was stopped at 14:00, as IBRL on assembly started (its cells could not
# finish in the sitting: not run); its core then ran, from the other end, the seeds chain B would reach last:
#   reward_hacking.py --out $OUT --jobs 1 --eval-every 2500 --eval-episodes 20 --algos rlpd_td3_bc1 \
#       --tasks assembly --sources gt premature-all --seeds 9 8 --frames 15000 --seed-major
# Both chains were stopped at the end of the sitting; the cells that had not finished are listed as not run.
