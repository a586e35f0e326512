#!/usr/bin/env bash
# One-time setup, idempotent: system libraries for headless rendering, a virtualenv in .venv, and
# egopose installed into it (editable, with the test extras). Used by `make demo` and `make test`.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
  echo "egopose needs Python 3.11 or newer ($PY is $("$PY" --version 2>&1))" >&2
  exit 1
fi

# Headless OpenGL for MuJoCo's renderer: EGL (preferred) or OSMesa, from Mesa's CPU rasteriser.
need=()
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || need+=(libegl1)
ls /usr/lib/*/dri/swrast_dri.so /usr/lib/*/dri/kms_swrast_dri.so >/dev/null 2>&1 || need+=(libgl1-mesa-dri)
ldconfig -p 2>/dev/null | grep -q 'libOSMesa.so' || need+=(libosmesa6)
ldconfig -p 2>/dev/null | grep -q 'libGL.so.1' || need+=(libgl1)
# Headless Chromium for the viewer's test (tests/test_viewer.py drives it over the DevTools protocol).
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "installing system packages for headless rendering and the viewer test: ${need[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "warning: missing ${need[*]} (headless rendering, the viewer test); install them with your package manager" >&2
  fi
fi

stamp=.venv/.egopose-installed
hash=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ]; then
  exit 0
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch is pinned to the CPU build this kind of machine carries (pip finds it on disk).
.venv/bin/python -m pip install -q -e '.[test]'
echo "$hash" > "$stamp"
echo "egopose installed in .venv"
