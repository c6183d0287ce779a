#!/usr/bin/env bash
# The view scorer of each primitive's file (docs/TRAINING.md, "The view scorer"): the
# file's episodes on SCENES new seen-category scenes, finished once per next view
# (imagemanip-sim view-outcomes), then train_view_scorer.py on what each next view
# gave the robot; the file with its new view_scorer tensors is checked and put in
# place. Pushes are scored on long-horizon episodes, where the next view matters.
# Run again, it resumes its data folder, and skips a file whose scorer is already
# trained this way (RETRAIN=1 trains it again, on SCENES scenes of the file as it is:
# the outcomes do not depend on the scorer, which only ranks them). Commit the files
# afterwards.
#
#   ./scripts/train-view-scorer.sh                  # pull, then push, on 2 CPU cores
#   PRIMITIVES=pull SCENES=400 ./scripts/train-view-scorer.sh
#   RETRAIN=1 PRIMITIVES=push SCENES=2000 ./scripts/train-view-scorer.sh
set -euo pipefail
cd "$(dirname "$0")/.."

image=${IMAGE:-128}
scenes=${SCENES:-800}
seed_base=${SEED_BASE:-500000}
primitives=${PRIMITIVES:-pull push}
jobs=${JOBS:-2}
retrain=${RETRAIN:-0}

source scripts/training.sh
cargo build --release -p imagemanip-sim-tools --bin imagemanip-sim -p imagemanip-runtime --bin imagemanip
for p in $primitives; do
    target=weights/trained/imagemanip-v1-$image-$p.safetensors
    # Read whole before grep (training.sh says why).
    if [ "$retrain" != 1 ] &&
        grep -q '^provenance: {"recipe": "weights/python/train_view_scorer.py"' <<<"$(./target/release/imagemanip weights inspect "$target")"; then
        echo "== $p: $target's view scorer is already trained on view outcomes"
        continue
    fi
    long=()
    [ "$p" = push ] && long=(--long)
    sha=$(sha256sum "$target" | cut -c1-12)
    data=data/views-$p-$image-$seed_base-$sha
    echo "== $p: every next view of $scenes scenes (seeds from $seed_base) into $data"
    # Exit 1: some seeds gave no scene (no global view the arm reaches).
    ./target/release/imagemanip-sim view-outcomes --out "$data" --weights "$target" --task "$p" ${long[@]+"${long[@]}"} \
        --scenes "$scenes" --seed-base "$seed_base" --jobs "$jobs" || [ $? -eq 1 ]
    run=runs/view-$p-$image-$sha
    mkdir -p "$run"
    staged=$run/imagemanip-v1-$p.safetensors
    "$venv/bin/python" weights/python/train_view_scorer.py --data "$data" --weights "$target" --out "$staged" \
        | tee "$run/log.jsonl"
    install_checked "$staged" "$target" "$p"
done
