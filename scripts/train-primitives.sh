#!/usr/bin/env bash
# One chunk of the per-primitive networks (docs/TRAINING.md, "Per-primitive networks"):
# dense data (K interactions per scene), then for each primitive a fine-tune of MINUTES
# from its committed file (the first chunk: from the common bundled file), exported,
# checked and put in place as weights/trained/imagemanip-v1-IMAGE-PRIMITIVE.safetensors.
# Commit those files after a chunk: the next chunk, on any machine, continues from them.
# An interrupted chunk run again resumes its run folders; data comes again from seeds.
#
#   ./scripts/train-primitives.sh                   # a chunk on 2 CPU cores (~2.5 h)
#   DEVICE=cuda BATCH=64 WORKERS=8 MINUTES=30 SCENES=20000 ./scripts/train-primitives.sh
set -euo pipefail
cd "$(dirname "$0")/.."

image=${IMAGE:-128}
scenes=${SCENES:-2000}
per_scene=${PER_SCENE:-8}
seed_base=${SEED_BASE:-0}
minutes=${MINUTES:-50}
primitives=${PRIMITIVES:-pull push}
batch=${BATCH:-8}
workers=${WORKERS:-0}
device=${DEVICE:-auto}
view_label=${VIEW_LABEL:-gain}
data=${DATA:-data/dense-$image-$seed_base}
common=weights/trained/imagemanip-v1-$image.safetensors

source scripts/training.sh
cargo build --release -p imagemanip-sim-tools --bin imagemanip-sim -p imagemanip-runtime --bin imagemanip
# Resumes a folder it finds (keeping what is there); exit 1: some seeds gave no scene
# (no global view the arm reaches), and training goes on without them.
echo "== collecting $scenes scenes x $per_scene interactions (seeds from $seed_base) into $data"
./target/release/imagemanip-sim collect --out "$data" --episodes "$scenes" --seed-base "$seed_base" \
    --image "$image" --interactions-per-scene "$per_scene" --jobs 2 || [ $? -eq 1 ]
for p in $primitives; do
    target=weights/trained/imagemanip-v1-$image-$p.safetensors
    run=runs/$p-$image-$(git rev-parse --short HEAD)
    init=$common
    [ -f "$target" ] && init=$target
    resume=()
    [ -f "$run/last.pt" ] && resume=(--resume)
    echo "== $p: fine-tuning $init for $minutes min into $run (log: $run/losses.jsonl)"
    "$venv/bin/python" weights/python/train.py --data "$data" --out "$run" --image "$image" --primitive "$p" \
        --init "$init" --truth-match-steps 0 --minutes "$minutes" --batch "$batch" --workers "$workers" \
        --device "$device" --view-label "$view_label" --export "$run/imagemanip-v1-$p.safetensors" "${resume[@]}"
    install_checked "$run/imagemanip-v1-$p.safetensors" "$target" "$p"
done
