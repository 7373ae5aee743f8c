#!/usr/bin/env bash
# The longer budget on ten seeds (docs/experiments/reward-hacking.md, "The longer budget on ten seeds, and the
# leftovers"): seeds 10-14 of the longer-budget round's stage B (stick-pull, 3 demos, 30k frames), seed by seed on
# two chains (one job each), with BC alone on the fifth round's 20k per-step seeds in chain B's spare time; then
# IBRL at FNR 0.85 on assembly (15k) on both chains. From the worktree at a fixed commit; the runner skips finished
# cells, so rerunning this script continues it.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/reward_hacking_30k_seeds10_14
OUT4=/work/main/outputs/experiments/reward_hacking4
OUT5=/work/main/outputs/experiments/reward_hacking5
run() { frames=$1; shift; $PY recipes/experiments/reward_hacking.py --jobs 1 --frames "$frames" --eval-every 2500 \
  --eval-episodes 20 --seed-major "$@"; }
rl() { run 30000 --out "$B" --algos rlpd_td3_bc1 --tasks stick-pull --demo-episodes 3 --sources "${@:2}" --seeds $1; }
bc() { run 30000 --out "$B" --algos bc_rlpd_actor --tasks stick-pull --demo-episodes 3 --sources demos --seeds $1; }
bc20k() { run 20000 --out $OUT5 --algos bc_ibrl --tasks assembly --demo-episodes 3 --sources demos --seeds $1; }
ibrl() { run 15000 --out $OUT4 --algos ibrl --tasks assembly --demo-episodes 3 --sources strict-fnr85 --seeds "$@"; }
B=$OUT/central-stick-pull-3demo
mkdir -p "$B" $OUT4 $OUT5
for s in 10 11 12 13 14; do  # seed by seed, so a stopped round stays balanced
  rl $s gt paper-after >> "$B/chain_a.log" 2>&1 &
  sleep 5
  { rl $s paper-before; bc $s; bc20k $((s - 5)); } >> "$B/chain_b.log" 2>&1 &
  wait
done
ibrl 0 1 2 >> $OUT4/chain_a.log 2>&1 &
sleep 5
ibrl 3 4 >> $OUT4/chain_b.log 2>&1 &
wait
