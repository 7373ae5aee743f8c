#!/usr/bin/env bash
# The built artifacts work: `uv build` makes a wheel and an sdist; the wheel, installed with no extras into a
# clean Python 3.12 venv (the lock's versions as constraints, so nothing is downloaded twice), outside the
# source tree, passes a smoke test: its dependency list names no simulator, it imports without one, `d2r --help`
# runs, the presets file is there, `d2r tiny-vlm` builds the tiny model and `d2r evaluate` scores a small
# LeRobot dataset written by lerobot itself.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
log() { echo "[wheel] $*" >&2; }
# shellcheck source=python312.sh
source "$ROOT/scripts/python312.sh"
UV=.venv/bin/uv
WORK="$(mktemp -d)"
log "building the wheel and the sdist in $WORK/dist"
"$UV" build -q -o "$WORK/dist" .
WHEEL="$(ls "$WORK"/dist/torchrl_d2r-*.whl)"
ls "$WORK"/dist/torchrl_d2r-*.tar.gz >/dev/null
"$UV" venv -q --python "$(find_python 3.12)" "$WORK/venv"
grep -vE '^(-e|torchrl[-_]d2r)' requirements/lock.txt > "$WORK/constraints.txt"
"$UV" pip install -q --compile-bytecode --python "$WORK/venv/bin/python" --index-strategy unsafe-best-match \
  -c "$WORK/constraints.txt" "$WHEEL"
cd "$WORK"
D2R_SOURCE_TREE="$ROOT" "$WORK/venv/bin/python" - <<'PY'
import importlib.metadata as md
import importlib.util
import os
import sys

import torchrl_d2r
from torchrl_d2r.critics.presets import list_presets

assert "site-packages" in torchrl_d2r.__file__, torchrl_d2r.__file__
src = os.environ["D2R_SOURCE_TREE"]
assert not any(p and os.path.abspath(p).startswith(src) for p in sys.path), sys.path  # no source tree
core = md.requires("torchrl_d2r")
named = [r for r in core if "extra ==" not in r]
sims = [r for r in named if r.split(">")[0].split("=")[0].split("[")[0].strip().lower()
        in ("metaworld", "robosuite", "mujoco", "gymnasium", "opencv-python")]
assert not sims, f"the core wheel names simulators: {sims}"
missing = [m for m in ("metaworld", "robosuite", "mujoco") if importlib.util.find_spec(m)]
assert not missing, f"a core install brought {missing}"
assert len(list_presets()) > 0
print(f"[wheel] {torchrl_d2r.__file__}: core requires {len(named)} packages, none a simulator; "
      f"{len(list_presets())} presets", file=sys.stderr)

import numpy as np
from torchrl_d2r.data import demo_features, write_lerobot_dataset

rng = np.random.default_rng(0)
episodes = []
for e in range(2):
    T = 12
    frames = np.stack([np.full((32, 32, 3), int(255 * t / (T - 1)), np.uint8) for t in range(T)])
    episodes.append({"observation.state": rng.normal(size=(T, 3)).astype(np.float32),
                     "action": np.zeros((T, 2), np.float32), "next.reward": np.zeros((T, 1), np.float32),
                     "next.done": np.eye(1, T, T - 1, dtype=bool).T, "next.success": (np.arange(T) >= 8)[:, None],
                     "observation.images.cam": frames})
write_lerobot_dataset("demos", episodes, features=demo_features(3, 2, {"cam": 32}), fps=10,
                      instruction="close the box")
PY
"$WORK/venv/bin/d2r" --help >/dev/null
"$WORK/venv/bin/d2r" tiny-vlm --out tiny --in-format >/dev/null 2>&1  # answers in the critic's format
"$WORK/venv/bin/d2r" evaluate --demos demos --camera observation.images.cam --critic tiny --instruction "Is the box closed?" \
  --num-demos 2 --num-test 0 > evaluate.txt 2>&1 || { cat evaluate.txt >&2; exit 1; }
grep -E "TPR .* TNR" evaluate.txt >&2
log "passed: import, d2r --help, presets, d2r tiny-vlm, d2r evaluate ($WORK)"
