#!/usr/bin/env bash
cd /work/grid
export PYTHONPATH=/work/grid
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
while pgrep -f "recipes/experiments/reward_hacking.py" > /dev/null; do sleep 10; done
R=".venv/bin/python recipes/experiments/reward_hacking.py --out /work/main/outputs/experiments/reward_hacking2 --jobs 2 --eval-every 2500 --eval-episodes 20 --seeds 0 1 2 3 4 --seed-major"
D="--tasks drawer-open --frames 10000"
A="--tasks assembly --frames 15000"
$R $A --algos rlpd_td3_bc1 --sources strict-fnr85
$R $D --algos rlpd_td3_bc --sources strict-fnr85 strict-fnr59
$R $A --algos rlpd_td3_bc1 --sources strict-fnr59
echo GRID DONE
