#!/usr/bin/env bash
# The paper's Tables I and II in our world (docs/RESULTS.md): success per category and
# split for push and pull, for the random policy and the model without a next view,
# with a random next view, with the selected next view, and with ground-truth depth;
# AbsRel of D1 and D2. Held-out seeds from 1 000 000; every category (door and drawer
# seen in training, fridge and oven not). One JSON per row into $OUT.
#
#   ./scripts/eval-model.sh                 # 50 episodes per category and task
#   EPISODES=100 WEIGHTS=w.safetensors OUT=runs/eval ./scripts/eval-model.sh
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${EPISODES:-50}
weights=${WEIGHTS:-weights/trained/imagemanip-v1-128.safetensors}
out=${OUT:-runs/eval}
# The random policy renders at the model's input size, so that both see the same images.
size=${IMAGE:-128}
mkdir -p "$out"
source scripts/setup.sh >/dev/null
cargo build --release -p imagemanip-examples --bin imagemanip-sim
sim=./target/release/imagemanip-sim
run() { # name, then eval arguments
    local name=$1; shift
    echo "== $name"
    "$sim" eval --episodes "$episodes" --json "$@" > "$out/$name.json"
    python3 - "$out/$name.json" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))
for r in t["splits"]:
    print(f'  {r["split"]:6} {r["task"]:4} success {r["success_rate"]:.3f} of {r["episodes"]}'
          f'  second views {r["second_views"]}  robot aborts {r["robot_aborts"]}'
          + (f'  AbsRel D1 {r["absrel_d1"]:.3f} D2 {r["absrel_d2"]:.3f}' if r.get("absrel_d1") is not None else ''))
print(f'  [{t["seconds"]:.0f} s]')
PY
}
run random --policy random --image "$size"
run model-no-view --policy model --weights "$weights" --next-view none
run model-random-view --policy model --weights "$weights" --next-view random
run model-selected-view --policy model --weights "$weights" --next-view selected
run model-depth-truth --policy model --weights "$weights" --next-view selected --depth truth
