#!/usr/bin/env bash
# Reproduce the bundled weights (docs/TRAINING.md): set-up, collect, train, export,
# check. Idempotent: an existing data folder is reused, an existing run continues from
# its checkpoint (a finished one is only exported again).
#
#   ./scripts/train.sh            # the bundled default: 2 CPU cores, ~3 h (two stages, docs/TRAINING.md)
#   DEVICE=cuda BATCH=64 WORKERS=8 MINUTES=0 STEPS=20000 MORE_EPISODES=0 ./scripts/train.sh
set -euo pipefail
cd "$(dirname "$0")/.."

episodes=${EPISODES:-3000}
more_episodes=${MORE_EPISODES:-6000}  # stage 2's data (0: one stage only)
image=${IMAGE:-128}
minutes=${MINUTES:-85}
ft_minutes=${FT_MINUTES:-75}
steps=${STEPS:-100000}
batch=${BATCH:-12}
workers=${WORKERS:-0}
device=${DEVICE:-auto}
data=${DATA:-data/train-$image}
more_data=${MORE_DATA:-data/train-$image-b}
run=${RUN:-runs/train-$image}
ft_run=${FT_RUN:-runs/train-$image-ft}
export_to=${EXPORT:-weights/trained/imagemanip-v1-$image.safetensors}

source scripts/training.sh
echo "torch: $("$venv/bin/python" -c 'import torch; print(torch.__version__, "cuda" if torch.cuda.is_available() else "cpu")')"

cargo build --release -p imagemanip-sim-tools --bin imagemanip-sim -p imagemanip-runtime --bin imagemanip
collect() { # folder, episodes, first seed
    if [ ! -f "$1/manifest.json" ]; then
        echo "== collecting $2 interactions (seeds from $3) at ${image}x$image into $1"
        ./target/release/imagemanip-sim collect --out "$1" --episodes "$2" --seed-base "$3" --image "$image" --jobs 2
    fi
}
train() { # run folder, minutes, export, then train.py's other arguments
    local out=$1 min=$2 exp=$3; shift 3
    echo "== training into $out (log: $out/losses.jsonl)"
    # An existing run continues from its checkpoint; a finished one only exports again.
    local resume=()
    [ -f "$out/last.pt" ] && resume=(--resume)
    "$venv/bin/python" weights/python/train.py --out "$out" --image "$image" --minutes "$min" \
        --steps "$steps" --batch "$batch" --workers "$workers" --device "$device" --export "$exp" "${resume[@]}" "$@"
}
mkdir -p "$(dirname "$export_to")"
# The last stage exports into its run folder; the bundled file is replaced only by a
# complete export that loads, passes the contract and matches the reference.
collect "$data" "$episodes" 0
if [ "$more_episodes" -gt 0 ]; then
    # Stage 1 from scratch on the first data; stage 2 fine-tunes it on both folders
    # (a fresh cosine schedule, no true-depth matching: its D1 is already usable).
    train "$run" "$minutes" "$run/imagemanip-v1.safetensors" --data "$data"
    collect "$more_data" "$more_episodes" "$episodes"
    staged=$ft_run/imagemanip-v1.safetensors
    train "$ft_run" "$ft_minutes" "$staged" --data "$data" "$more_data" --init "$run/last.pt" --truth-match-steps 0
else
    staged=$run/imagemanip-v1.safetensors
    train "$run" "$minutes" "$staged" --data "$data"
fi
install_checked "$staged" "$export_to"
