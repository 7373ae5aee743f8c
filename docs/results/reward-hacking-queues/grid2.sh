#!/usr/bin/env bash
cd /work/grid
export PYTHONPATH=/work/grid
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
R=".venv/bin/python recipes/experiments/reward_hacking.py --out /work/main/outputs/experiments/reward_hacking2 --jobs 2 --eval-every 2500 --eval-episodes 20 --seeds 0 1 2 3 4 --seed-major"
D="--tasks drawer-open --frames 10000"
A="--tasks assembly --frames 15000"
$R $D --algos bc_ibrl bc_rlpd_actor --sources demos
$R $A --algos bc_ibrl bc_rlpd_actor --sources demos
$R $A --algos rlpd_td3_bc1 --sources premature-all
$R $D --algos rlpd_td3_bc --sources strict-fnr85 strict-fnr59
$R $A --algos rlpd_td3_bc1 --sources strict-fnr85 strict-fnr59
# issue 32: one cell per agent rerun on this machine, against the committed logs
.venv/bin/python recipes/experiments/reward_hacking.py --out /work/main/outputs/experiments/repro --jobs 2 --eval-every 2500 --eval-episodes 20 --seeds 0 --tasks drawer-open --frames 10000 --algos rlpd_td3_bc ibrl --sources gt
echo GRID DONE
