#!/usr/bin/env bash
# Shared set-up for scripts/run.sh and scripts/test.sh. Idempotent.
#  - the Rust toolchain (checked, not installed: this machine has one);
#  - .venv with the reference oracle's packages (numpy, onnx, onnxruntime,
#    safetensors) from PyPI. Torch is not part of it (several GB of CUDA wheels): the
#    PyTorch model's own test runs where torch is installed.
set -euo pipefail

need_rust="1.85.0"
if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo not found; install a Rust toolchain >= $need_rust (rustup)" >&2
    exit 2
fi
have=$(rustc --version | awk '{print $2}')
if [ "$(printf '%s\n%s\n' "$need_rust" "$have" | sort -V | head -n1)" != "$need_rust" ]; then
    echo "error: rustc $have is older than $need_rust" >&2
    exit 2
fi
echo "toolchain: $(cargo --version), $(rustc --version)"

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
if ! "$venv/bin/python" -c "import numpy, onnx, onnxruntime, safetensors" >/dev/null 2>&1; then
    echo "== setting up $venv (numpy, onnx, onnxruntime, safetensors)"
    command -v python3 >/dev/null 2>&1 || { echo "error: python3 not found" >&2; exit 2; }
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check numpy onnx onnxruntime safetensors
fi
export IMAGEMANIP_PYTHON="$venv/bin/python"
echo "oracle: $("$IMAGEMANIP_PYTHON" -c 'import onnxruntime, onnx, numpy; print("onnxruntime", onnxruntime.__version__, "onnx", onnx.__version__, "numpy", numpy.__version__)')"
