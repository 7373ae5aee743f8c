#!/usr/bin/env bash
# Sets up everything torchrl_d2r needs, idempotently: system libraries (where it can), a Python 3.12
# virtual environment in .venv/ with the pinned stack (requirements/lock.txt), and the package itself.
# Safe to rerun: it does nothing when the environment already matches the lock file.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
log() { echo "[setup] $*" >&2; }

# ---- system libraries ---------------------------------------------------------------------------
# torchcodec (lerobot's video decoder) links the FFmpeg 5 shared libraries; MuJoCo renders headless
# through EGL (Mesa).
# chromium and chromium-driver: the headless browser the report page is tested in (tests/test_report.py).
SYSTEM_PKGS=(libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4
             libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri chromium chromium-driver)
missing_libs() {
  for lib in libavcodec.so.59 libavformat.so.59 libavutil.so.57 libswscale.so.6 libEGL.so.1; do
    ldconfig -p 2>/dev/null | grep -q "$lib" || { echo "$lib"; return; }
  done
  for tool in chromium chromedriver; do command -v "$tool" >/dev/null || { echo "$tool"; return; }; done
}
if [ -n "$(missing_libs)" ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && SUDO="sudo"
  if command -v apt-get >/dev/null && { [ "$(id -u)" -eq 0 ] || [ -n "$SUDO" ]; }; then
    log "installing system libraries: ${SYSTEM_PKGS[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${SYSTEM_PKGS[@]}" >/dev/null
  else
    log "WARNING: missing $(missing_libs); install FFmpeg 5, EGL and Chromium (${SYSTEM_PKGS[*]}) by hand."
  fi
fi

# ---- Python 3.12 --------------------------------------------------------------------------------
# shellcheck source=python312.sh
source "$ROOT/scripts/python312.sh"

# ---- the virtual environment --------------------------------------------------------------------
STAMP=".venv/.d2r-installed"
WANT="$(cat requirements/lock.txt pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ -x .venv/bin/python ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$WANT" ]; then
  exit 0
fi
PY="$(find_python)" || { log "ERROR: Python 3.12 not found. Install CPython 3.12, or set D2R_PYTHON=/path/to/python3.12."; exit 1; }
if ! is_py312 .venv/bin/python; then
  log "creating .venv with $PY"
  rm -rf .venv
  "$PY" -m venv .venv
fi
# pip in quiet mode, with one kind of line hidden: a machine-wide pip.conf that names a local package index
# which lacks a package makes pip print "WARNING: Location '…' is ignored" once per package (hundreds for the
# lock file). Every other line — real warnings and errors — still reaches stderr, and pip's exit status is kept.
pip_q() {
  { .venv/bin/python -m pip "$@" -q 2>&1 1>&3 3>&- \
      | { grep -v -E "^WARNING: Location '[^']*' is ignored" || true; } >&2; } 3>&1
}
log "installing the pinned stack (requirements/lock.txt); the first time takes a minute or a few"
pip_q install --upgrade "pip>=24"
# uv installs the same pins as pip (same versions, checked with pip freeze) in about a third of the time (62 s
# against ~3.5 min for the whole lock on a 2-core machine, measured 2026-12-21). It does not read pip's
# configuration, so the machine's extra indexes and find-links are handed to it; pip does the work if uv fails.
# --compile-bytecode: uv writes no .pyc by default (pip does), and these machines set PYTHONDONTWRITEBYTECODE=1, so
# without it every interpreter compiles torch, torchrl and transformers from source again: importing the stack
# took 20 s instead of 8 (measured 2026-12-22), in every test subprocess and ParallelEnv worker.
UV_VERSION="$(grep -E '^uv==' requirements/lock.txt | cut -d= -f3)"
uv_args=(--python .venv/bin/python --index-strategy unsafe-best-match)
for url in $(.venv/bin/python -m pip config get global.extra-index-url 2>/dev/null) ${PIP_EXTRA_INDEX_URL:-}; do
  uv_args+=(--extra-index-url "$url")
done
for dir in $(.venv/bin/python -m pip config get global.find-links 2>/dev/null) ${PIP_FIND_LINKS:-}; do
  uv_args+=(--find-links "$dir")
done
if [ -n "$UV_VERSION" ] && pip_q install "uv==$UV_VERSION" \
    && .venv/bin/uv pip install -q --compile-bytecode -r requirements/lock.txt "${uv_args[@]}"; then
  :
else
  log "uv unavailable or failed: installing with pip"
  pip_q install -r requirements/lock.txt
fi
log "installing torchrl_d2r itself (editable)"
pip_q install --no-deps --no-build-isolation -e .
# the project's own modules, for the same reason (an edited module is simply compiled again when imported)
.venv/bin/python -m compileall -q -j 0 torchrl_d2r recipes benchmarks >/dev/null
pip_q check >/dev/null || { log "ERROR: pip check found broken requirements:"; .venv/bin/python -m pip check; exit 1; }
echo "$WANT" > "$STAMP"
log "done: $(.venv/bin/d2r --version)"
