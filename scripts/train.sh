#!/usr/bin/env bash
# Reproduce the bundled weights (docs/TRAINING.md): set-up, collect, train, export,
# check. Idempotent: an existing data folder is reused, an existing run continues from
# its checkpoint (a finished one is only exported again).
#
#   ./scripts/train.sh                          # the bundled default: 2 CPU cores, ~80 min
#   DEVICE=cuda BATCH=64 WORKERS=8 MINUTES=0 STEPS=20000 ./scripts/train.sh
set -euo pipefail
cd "$(dirname "$0")/.."

episodes=${EPISODES:-3000}
image=${IMAGE:-128}
minutes=${MINUTES:-80}
steps=${STEPS:-100000}
batch=${BATCH:-12}
workers=${WORKERS:-0}
device=${DEVICE:-auto}
data=${DATA:-data/train-$image}
run=${RUN:-runs/train-$image}
export_to=${EXPORT:-weights/trained/imagemanip-v1-$image.safetensors}

source scripts/setup.sh
# PyTorch from PyPI (it brings its CUDA libraries, several GB, also for CPU training).
venv=.venv-torch
if ! "$venv/bin/python" -c "import torch, numpy, safetensors" >/dev/null 2>&1; then
    echo "== setting up $venv (torch, numpy, safetensors)"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check torch numpy safetensors
fi
echo "torch: $("$venv/bin/python" -c 'import torch; print(torch.__version__, "cuda" if torch.cuda.is_available() else "cpu")')"

cargo build --release -p imagemanip-examples --bin imagemanip-sim -p imagemanip-runtime --bin imagemanip
if [ ! -f "$data/manifest.json" ]; then
    echo "== collecting $episodes interactions at ${image}x$image into $data"
    ./target/release/imagemanip-sim collect --out "$data" --episodes "$episodes" --image "$image" --jobs 2
fi
mkdir -p "$(dirname "$export_to")"
echo "== training into $run (log: $run/losses.jsonl)"
# An existing run continues from its checkpoint; a finished one only exports again.
resume=()
[ -f "$run/last.pt" ] && resume=(--resume)
"$venv/bin/python" weights/python/train.py --data "$data" --out "$run" --image "$image" --minutes "$minutes" \
    --steps "$steps" --batch "$batch" --workers "$workers" --device "$device" --export "$export_to" "${resume[@]}"
./target/release/imagemanip weights inspect "$export_to"
echo "== the runtime against the reference on weights/trained/imagemanip-v1-128.safetensors"
cargo test --release -p imagemanip-runtime --test pipeline_parity
