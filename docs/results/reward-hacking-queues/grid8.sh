#!/usr/bin/env bash
# The sixth round (docs/experiments/reward-hacking.md): stage A's screen, the regime rule
# (recipes/experiments/select_regime.py), then stage B's central line on the selected settings; two chains of cells
# side by side (one job each), from the worktree at a fixed commit; the runner skips finished cells, so rerunning
# this script continues it.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT6=/work/main/outputs/experiments/reward_hacking6
R="$PY recipes/experiments/reward_hacking.py --jobs 1 --frames 15000 --eval-every 2500 --eval-episodes 20 --seed-major"
rl() { $R --out "$1" --algos rlpd_td3_bc1 --tasks "$2" --demo-episodes "$3" --sources "${@:5}" --seeds $4; }
bc() { $R --out "$1" --algos bc_rlpd_actor --tasks "$2" --demo-episodes "$3" --sources demos --seeds $4; }
A1=$OUT6/screen-assembly-1demo A2=$OUT6/screen-stick-pull-3demo A3=$OUT6/screen-stick-pull-1demo
mkdir -p $A1 $A2 $A3
{ rl $A1 assembly 1 "0 1 2" gt; bc $A2 stick-pull 3 "0 1 2"; rl $A3 stick-pull 1 "0 1 2" gt; } > $OUT6/screen_a.log 2>&1 &
sleep 5
{ rl $A2 stick-pull 3 "0 1 2" gt; bc $A1 assembly 1 "0 1 2"; bc $A3 stick-pull 1 "0 1 2"; } > $OUT6/screen_b.log 2>&1 &
wait
$PY recipes/experiments/select_regime.py $A1 $A2 $A3 | tee $OUT6/selection.txt
for dir in $(sed -n 's/^SELECTED //p' $OUT6/selection.txt); do
  name=$(basename "$dir"); rest=${name#screen-}; task=${rest%-*demo}; demos=${rest##*-}; demos=${demos%demo}
  B=$OUT6/central-$task-${demos}demo
  mkdir -p "$B"
  rl "$B" "$task" "$demos" "5 6 7 8 9" gt paper-after > "$B/chain_a.log" 2>&1 &
  sleep 5
  { rl "$B" "$task" "$demos" "5 6 7 8 9" paper-before; bc "$B" "$task" "$demos" "5 6 7 8 9"; } > "$B/chain_b.log" 2>&1 &
  wait
done
