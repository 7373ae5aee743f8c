#!/usr/bin/env bash
# The package at both ends of its version ranges (pyproject.toml), installed from its built wheel:
#   bash scripts/test_bounds.sh lowest    # Python 3.12, every direct dependency at its lower bound
#   bash scripts/test_bounds.sh highest   # Python 3.13, the highest versions the ranges allow
# Each builds .venv-<end>/ (resolved with uv: `--resolution lowest-direct` or `highest`, the resolution kept in
# .venv-<end>/requirements.txt), installs the wheel with every extra, checks that the tests import the installed
# package, not the source tree, and runs the fast suite (-m "not slow") there. Extra pytest arguments pass through.
# Needs .venv (scripts/setup.sh) for uv and the wheel's build.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
END="${1:?usage: test_bounds.sh lowest|highest [pytest args]}"; shift
log() { echo "[bounds:$END] $*" >&2; }
# shellcheck source=python312.sh
source "$ROOT/scripts/python312.sh"
case "$END" in
  lowest) VERSION=3.12; RESOLUTION=lowest-direct ;;
  highest) VERSION=3.13; RESOLUTION=highest ;;
  *) echo "test_bounds.sh: the end is 'lowest' or 'highest', not '$END'" >&2; exit 2 ;;
esac
PY="$(find_python "$VERSION")" || { log "ERROR: Python $VERSION not found (set D2R_PYTHON${VERSION//./})"; exit 1; }
UV=.venv/bin/uv
VENV=".venv-$END"
DIST="$(mktemp -d)"
log "building the wheel"
# from the sdist, as wheel_smoke.sh builds it: a wheel built straight from the tree picks up whatever a stale
# build/lib/ still holds (a module since removed reached .venv-highest so, once)
"$UV" build -q -o "$DIST" .
WHEEL="$(ls "$DIST"/torchrl_d2r-*.whl)"
log "resolving ($RESOLUTION, Python $VERSION)"
"$UV" pip compile pyproject.toml --extra all --extra test --python-version "$VERSION" --resolution "$RESOLUTION" \
  --index-strategy unsafe-best-match -q -o "$DIST/requirements.txt"
rm -rf "$VENV"
"$UV" venv -q --python "$PY" "$VENV"
log "installing $(grep -cE '^[a-zA-Z]' "$DIST/requirements.txt") packages"
"$UV" pip install -q --compile-bytecode --python "$VENV/bin/python" --index-strategy unsafe-best-match \
  -r "$DIST/requirements.txt"
"$UV" pip install -q --compile-bytecode --python "$VENV/bin/python" --no-deps "$WHEEL"
cp "$DIST/requirements.txt" "$VENV/requirements.txt"
grep -iE '^(torch|torchvision|torchrl|tensordict|lerobot|transformers|numpy)==' "$VENV/requirements.txt" \
  | tr '\n' ' ' | sed "s/^/[bounds:$END] tested: python $VERSION /" >&2; echo >&2
# the tests run from a folder outside the source tree, against the installed package
RUN="$(mktemp -d)"
cp -r tests setup.cfg "$RUN/"
ln -s "$ROOT/README.md" "$ROOT/docs" "$ROOT/recipes" "$ROOT/scripts" "$ROOT/benchmarks" "$ROOT/.ci" \
  "$ROOT/pyproject.toml" "$ROOT/requirements" "$ROOT/LICENSE" "$RUN/"
cd "$RUN"
"$ROOT/$VENV/bin/python" -c "import torchrl_d2r, sys; f = torchrl_d2r.__file__; print(f); \
sys.exit('site-packages' not in f)" >&2
OMP_NUM_THREADS=1 "$ROOT/$VENV/bin/python" -m pytest tests -q -m "not slow" -n "${D2R_TEST_WORKERS:-2}" --dist loadfile \
  -o testpaths=tests "$@"
