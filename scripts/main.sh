#!/usr/bin/env bash
# The main job: sets up .venv (see setup.sh), then records scripted demos of one MetaWorld task as a
# LeRobot v3 dataset in outputs/. TASK, EPISODES and SEED may be set in the environment.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
TASK="${TASK:-metaworld/box-close}"
OUT="outputs/demos/${TASK//\//_}"
exec .venv/bin/d2r collect --task "$TASK" --episodes "${EPISODES:-3}" --seed "${SEED:-0}" --out "$OUT" --overwrite
