#!/usr/bin/env bash
# Does a change leave seeded runs identical? Runs a 600-frame seeded IBRL and RLPD+BC drawer-open run at two
# commits (each from its own git worktree, one torch thread) and compares them with scripts/compare_runs.py:
# every logged scalar but wall-clock time, episodes.jsonl, summary.json and every trained network.
#
#   bash scripts/check_seeded_identity.sh OLD_COMMIT [NEW_COMMIT (default HEAD)] [OUT (default /tmp/seeded_identity)]
#
# Needs .venv (scripts/setup.sh) and the scripted drawer-open demos in outputs/demos/metaworld_drawer-open
# (d2r collect --task metaworld/drawer-open --episodes 3 --out outputs/demos/metaworld_drawer-open --no-shadows).
# Exits 1 if either pair differs outside time/*.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OLD=$(git -C "$ROOT" rev-parse --short "${1:?usage: check_seeded_identity.sh OLD_COMMIT [NEW_COMMIT] [OUT]}")
NEW=$(git -C "$ROOT" rev-parse --short "${2:-HEAD}")
OUT="${3:-/tmp/seeded_identity}"
DEMOS="$ROOT/outputs/demos/metaworld_drawer-open"
[ -f "$DEMOS/meta/d2r.json" ] || { echo "no demos at $DEMOS: collect them first (see the header)" >&2; exit 2; }
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
COMMON=(env.task=metaworld/drawer-open env.seed=0 collector.total_frames=600 eval.every_frames=300 eval.episodes=3
        "demos.path=$DEMOS" threads=1)
status=0
for c in "$OLD" "$NEW"; do
  tree="$OUT/tree_$c"
  [ -d "$tree" ] || git -C "$ROOT" worktree add -f --detach "$tree" "$c" >/dev/null
  for algo in ibrl rlpd; do
    log="$OUT/${algo}_$c"
    [ -f "$log/done" ] && continue
    rm -rf "$log"
    if [ "$algo" = ibrl ]; then
      args=(recipes/ibrl/ibrl.py "${COMMON[@]}" bc.steps=200 bc.warmup_episodes=5)
    else
      args=(recipes/rlpd/rlpd.py --config-name config_td3_bc "${COMMON[@]}" collector.warmup_episodes=2)
    fi
    (cd "$tree" && PYTHONPATH="$tree" "$ROOT/.venv/bin/python" "${args[@]}" "logger.log_dir=$log" \
        "hydra.run.dir=$log/hydra" > "$log.log" 2>&1) && touch "$log/done"
  done
done
for algo in ibrl rlpd; do
  echo "== $algo: $OLD against $NEW"
  "$ROOT/.venv/bin/python" "$ROOT/scripts/compare_runs.py" "$OUT/${algo}_$OLD" "$OUT/${algo}_$NEW" || status=1
done
for c in "$OLD" "$NEW"; do git -C "$ROOT" worktree remove --force "$OUT/tree_$c"; done
exit $status
