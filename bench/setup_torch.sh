#!/usr/bin/env bash
# The PyTorch reference's virtual environment (not a dependency of the product): torch, numpy and
# safetensors from PyPI into ~/.cache/aerodm-torch. Prints the interpreter to use.
set -euo pipefail
venv="${AERODM_TORCH_VENV:-$HOME/.cache/aerodm-torch}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q torch numpy safetensors
echo "$venv/bin/python"
