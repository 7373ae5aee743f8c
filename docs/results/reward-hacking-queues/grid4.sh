#!/usr/bin/env bash
cd /work/grid
export PYTHONPATH=/work/grid
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
R=".venv/bin/python recipes/experiments/reward_hacking.py --out /work/main/outputs/experiments/reward_hacking2 --jobs 2 --eval-every 2500 --eval-episodes 20 --seeds 0 1 2 3 4 --seed-major"
$R --tasks drawer-open --frames 10000 --algos rlpd_td3_bc --sources strict-fnr85 strict-fnr59
$R --tasks assembly --frames 15000 --algos rlpd_td3_bc1 --sources strict-fnr85
echo GRID DONE
