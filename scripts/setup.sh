#!/usr/bin/env bash
# Set up .venv with tapvla-convert (editable) and its test tools.
# torch is pinned here, not in pyproject.toml: bring your own elsewhere (TORCH_SPEC="torch==X").
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${VENV:-.venv}
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q "${TORCH_SPEC:-torch==2.13.0}"
"$VENV/bin/python" -m pip install -q -e ".[test]"
echo "ready: $VENV ($("$VENV/bin/tapvla" --version))"
