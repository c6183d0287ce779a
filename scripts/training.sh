# Sourced by the training scripts (train.sh, train-primitives.sh, train-view-scorer.sh):
# the shared set-up, the torch venv, and putting a checked export in place.
source scripts/setup.sh
# PyTorch from PyPI (it brings its CUDA libraries, several GB, also for CPU training);
# onnx and onnxruntime for tests/test_train.py's reference tests.
venv=.venv-torch
if ! "$venv/bin/python" -c "import torch, numpy, safetensors, onnx, onnxruntime" >/dev/null 2>&1; then
    echo "== setting up $venv (torch, numpy, safetensors, onnx, onnxruntime)"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check torch numpy safetensors onnx onnxruntime
fi

# put_in_place STAGED TARGET: copied beside the target, synced, then renamed over it:
# whole or not at all; a copy cut short is removed.
put_in_place() {
    local tmp="$2.tmp-$$"
    trap 'rm -f "'"$tmp"'"' EXIT
    cp "$1" "$tmp"
    sync "$tmp"
    mv -f "$tmp" "$2"
    trap - EXIT
    echo "== $2 replaced by $1"
}

# install_checked STAGED TARGET [PRIMITIVE]: a new export checked before it replaces
# TARGET (`imagemanip weights inspect` reads it and, given PRIMITIVE, finds it in its
# config; the pipeline matches the oracle on it), then put in place.
install_checked() {
    echo "== checking the export $1 before it replaces $2"
    # Read whole before grep: `grep -q` quitting early would end inspect with SIGPIPE,
    # which pipefail turns into a silent exit of the script.
    local about
    about=$(./target/release/imagemanip weights inspect "$1")
    echo "$about"
    if [ -n "${3:-}" ]; then
        grep -q "^primitive: $3$" <<<"$about"
    fi
    IMAGEMANIP_TRAINED_WEIGHTS=$PWD/$1 cargo test --release -p imagemanip-runtime --test pipeline_parity
    put_in_place "$1" "$2"
}
