#!/usr/bin/env bash
# Sourced by setup.sh, vllm_server.sh and test_bounds.sh: find a CPython of a given version, 3.12 by default (the
# version the locks were compiled for; the package admits 3.12 and 3.13). D2R_PYTHON (3.12) or D2R_PYTHON313
# names one by hand.
is_py() { local want="$1"; shift; "$@" -c "import sys; sys.exit('%d.%d' % sys.version_info[:2] != '$want')" \
  >/dev/null 2>&1; }
is_py312() { is_py 3.12 "$@"; }
find_python() {
  local want="${1:-3.12}" hint
  hint="$( [ "$want" = 3.12 ] && echo "${D2R_PYTHON:-}" || printenv "D2R_PYTHON${want//./}" || true)"
  if [ -n "$hint" ] && is_py "$want" "$hint"; then echo "$hint"; return; fi
  for cand in "python$want" "/usr/bin/python$want" "/usr/local/bin/python$want" python3; do
    if command -v "$cand" >/dev/null && is_py "$want" "$cand"; then command -v "$cand"; return; fi
  done
  # pyenv shims fail when the global version is another: ask pyenv for an installed one directly.
  if command -v pyenv >/dev/null; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E "^${want//./\\.}(\.[0-9]+)?\$" | sort -V -r); do
      p="$(pyenv root)/versions/$v/bin/python$want"
      if is_py "$want" "$p"; then echo "$p"; return; fi
    done
  fi
  return 1
}
