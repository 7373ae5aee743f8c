#!/usr/bin/env bash
# The main job: sets up .venv (see setup.sh), then the Demo2Reward pipeline on one MetaWorld task:
#   1. record scripted demos as a LeRobot v3 dataset (outputs/demos/<task>, reused if present),
#   2. optimize the critic's instruction on them with the in-process backend (outputs/runs/<task>),
#   3. print the confusion matrix before and after, on the 3 optimization demos and on the held-out ones.
# Environment: TASK (metaworld/box-close), EPISODES (5: 3 to optimize on, the rest held out), SEED (0),
# STEPS (10), RESTARTS (1),
# CRITIC and META (model ids, folders or server URLs). Without CRITIC/META it builds and uses the tiny
# RANDOM-WEIGHT Qwen3-VL (these machines have no real weights): the numbers then mean nothing. With
# CRITIC=Qwen/Qwen3-VL-8B-Instruct META=Qwen/Qwen3-VL-8B-Instruct STEPS=100 RESTARTS=5 it is the real job.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
D2R=.venv/bin/d2r
TASK="${TASK:-metaworld/box-close}"
NAME="${TASK//\//_}"
DEMOS="outputs/demos/$NAME"
if [ ! -f "$DEMOS/meta/d2r.json" ]; then
  "$D2R" collect --task "$TASK" --episodes "${EPISODES:-5}" --seed "${SEED:-0}" --out "$DEMOS" --overwrite
else
  echo "reusing the demos in $DEMOS"
fi
if [ -z "${CRITIC:-}" ] || [ -z "${META:-}" ]; then
  # the tiny random-weight model, in format (it answers "0"/"1"; P("1") centred on these demos' clips)
  TINY="outputs/models/tiny-qwen3-vl-in-format_$NAME"
  [ -f "$TINY/config.json" ] || "$D2R" tiny-vlm --out "$TINY" --in-format --calibrate-on "$DEMOS"
  CRITIC="${CRITIC:-$TINY}"
  META="${META:-$TINY}"
  MAX_TOKENS="${MAX_TOKENS:-200}"  # its replies are constrained to the meta-critic's format (vlm/reply_format.py)
fi
RUN="outputs/runs/${NAME}_$(date +%Y%m%d-%H%M%S)"
EPISODES_HERE=$(.venv/bin/python -c "import json,sys; print(json.load(open(sys.argv[1]))['total_episodes'])" \
  "$DEMOS/meta/info.json")
exec "$D2R" optimize --demos "$DEMOS" --critic "$CRITIC" --meta "$META" --steps "${STEPS:-10}" \
  --num-demos 3 --num-test "$((EPISODES_HERE > 3 ? EPISODES_HERE - 3 : 0))" \
  --restarts "${RESTARTS:-1}" --seed "${SEED:-0}" --max-new-tokens "${MAX_TOKENS:-1000}" --out "$RUN"
