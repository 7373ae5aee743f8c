#!/usr/bin/env bash
# Sourced by setup.sh and vllm_server.sh: find a CPython 3.12 (the version the locks were compiled for).
is_py312() { "$@" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' >/dev/null 2>&1; }
find_python() {
  if [ -n "${D2R_PYTHON:-}" ] && is_py312 "$D2R_PYTHON"; then echo "$D2R_PYTHON"; return; fi
  for cand in python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12 python3; do
    if command -v "$cand" >/dev/null && is_py312 "$cand"; then command -v "$cand"; return; fi
  done
  # pyenv shims fail when the global version is not 3.12: ask pyenv for an installed 3.12 directly.
  if command -v pyenv >/dev/null; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -V -r); do
      p="$(pyenv root)/versions/$v/bin/python3.12"
      if is_py312 "$p"; then echo "$p"; return; fi
    done
  fi
  return 1
}
