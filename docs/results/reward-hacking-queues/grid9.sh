#!/usr/bin/env bash
# The longer-budget round (docs/experiments/reward-hacking.md, "A longer budget"): the screen at 30,000 frames, the
# regime rule (recipes/experiments/select_regime.py), then stage B at 30k on the selected setting, or, if none
# qualifies, seeds 10-14 of the sixth round's stage B at 15k; two chains side by side (one job each), from the
# worktree at a fixed commit; the runner skips finished cells, so rerunning this script continues it.
set -u
cd /work/grid
export PYTHONPATH=/work/grid OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=/work/main/.venv/bin/python
OUT=/work/main/outputs/experiments/reward_hacking_30k
OUT6=/work/main/outputs/experiments/reward_hacking6
run() { frames=$1; shift; $PY recipes/experiments/reward_hacking.py --jobs 1 --frames "$frames" --eval-every 2500 \
  --eval-episodes 20 --seed-major "$@"; }
rl() { run "$1" --out "$2" --algos rlpd_td3_bc1 --tasks "$3" --demo-episodes "$4" --sources "${@:6}" --seeds $5; }
bc() { run "$1" --out "$2" --algos bc_rlpd_actor --tasks "$3" --demo-episodes "$4" --sources demos --seeds $5; }
A1=$OUT/screen-assembly-3demo A2=$OUT/screen-stick-pull-3demo
mkdir -p $A1 $A2
{ rl 30000 $A1 assembly 3 "0 1 2" gt; bc 30000 $A2 stick-pull 3 "0 1 2"; } > $OUT/screen_a.log 2>&1 &
sleep 5
{ rl 30000 $A2 stick-pull 3 "0 1 2" gt; bc 30000 $A1 assembly 3 "0 1 2"; } > $OUT/screen_b.log 2>&1 &
wait
$PY recipes/experiments/select_regime.py --max 1 $A1 $A2 | tee $OUT/selection.txt
if grep -q "^no setting reached" $OUT/selection.txt; then
  B=$OUT6/central-stick-pull-3demo frames=15000 task=stick-pull
else
  name=$(basename "$(sed -n 's/^SELECTED //p' $OUT/selection.txt)"); rest=${name#screen-}; task=${rest%-*demo}
  B=$OUT/central-$rest frames=30000
fi
seeds=$([ "$frames" = 15000 ] && echo "10 11 12 13 14" || echo "5 6 7 8 9")
mkdir -p "$B"
for s in $seeds; do  # seed by seed, so a stopped round stays balanced
  rl $frames "$B" "$task" 3 "$s" gt paper-after >> "$B/chain_a.log" 2>&1 &
  sleep 5
  { rl $frames "$B" "$task" 3 "$s" paper-before; bc $frames "$B" "$task" 3 "$s"; } >> "$B/chain_b.log" 2>&1 &
  wait
done
