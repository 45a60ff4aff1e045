#!/usr/bin/env bash
# Creates .venv with what the Python tests need (small: no torch). Training needs torch too:
#   .venv/bin/pip install torch onnx onnxruntime==1.31.1
# Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check numpy tqdm pytest ruff
