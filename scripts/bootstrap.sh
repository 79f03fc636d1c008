#!/usr/bin/env bash
# Create .venv in the checkout and install the pinned dependencies, once per lock-file change.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
stamp=.venv/.installed
want=$(cat pyproject.toml requirements.lock | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# torch==2.13.0 first and alone: it is the CPU build on this machine's disk (no CUDA download).
.venv/bin/pip install --quiet --disable-pip-version-check torch==2.13.0
.venv/bin/pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[dev]'
echo "$want" > "$stamp"
