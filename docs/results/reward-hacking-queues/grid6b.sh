#!/usr/bin/env bash
# The fourth round, re-queued at 03:45 (docs/experiments/reward-hacking.md): chain A's runner was stopped while
# its ibrl_assembly_gt_s3 cell ran (the cell went on and finished; a later runner call recorded it), and its
# remaining cells were split over two runners, so that seed 4 runs beside seed 3.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/reward_hacking4
R="$PY recipes/experiments/reward_hacking.py --out $OUT --jobs 1 --eval-every 2500 --eval-episodes 20 --frames 15000"
$R --algos ibrl --tasks assembly --sources strict premature-all --seeds 3 --seed-major > $OUT/chain_a2.log 2>&1 &
$R --algos ibrl --tasks assembly --sources gt strict premature-all --seeds 4 --seed-major > $OUT/chain_c.log 2>&1 &
wait
