#!/usr/bin/env bash
# The main job end to end on its embedded default: the deployed processes
# (imagemanip-arm, imagemanip-camera, imagemanip run), linked by iceoryx2, against the
# simulated robot, for 5 episodes on the bundled configuration and trained weights
# (`mock_loop --arm fci`): the arm process drives the robot over FCI version 5, as it
# would a Panda, with `imagemanip-sim serve --fci` as the robot. Then the figures
# behind it:
#   0. the FCI link: our client against the emulator for 10 s of 1 kHz torque control
#      (commands on time, turnaround; `imagemanip-sim fci-bench`);
#   1. perception: the imagemanip-v1 pipeline (view 1, next-view candidates, view 2
#      with token-wise fusion, 100 actor proposals, the critic's action) on a weights
#      file it makes, timed per stage, next to ONNX Runtime on the same network in the
#      same run (`imagemanip bench --vs-ort`);
#   2. actuation: the manipulation executor on the mock Panda (long-horizon door pull,
#      drawer push and pull, a miss) for 60 s of 1 kHz control, with the control
#      callback's latency (`control-bench`);
#   3. the simulated robot: oracle and random baselines on every category, the
#      trained model on every category, one episode driven by it (views and maps in
#      runs/), and the simulator's render and physics benchmark (`imagemanip-sim`).
# It ends with a table of the episodes and the headline figures (`imagemanip-sim
# summary runs/main`); each step's JSON report is kept in runs/main/. With --json the
# reports go to stdout as well. Other arguments go to `imagemanip bench` (--threads 1,
# --res 224x224, --profile, ...).
# The per-kernel table: cargo run --release -p imagemanip-kernels --bin kernel-bench.
# Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
json=0
bench_args=()
for a in "$@"; do
    if [ "$a" = --json ]; then json=1; else bench_args+=("$a"); fi
done
source scripts/setup.sh
# One invocation for everything this script runs, the same set mock_loop checks
# (hal/sim/tools/src/processes.rs BUILD_SET), so that neither compiles what the other did.
cargo build --release --workspace --bins --examples
out=runs/main
mkdir -p "$out"
report() { # file, command...: the command's stdout into runs/main/FILE, whole or not at all
    local file=$out/$1
    shift
    "$@" >"$file.tmp"
    mv -f "$file.tmp" "$file"
    if [ "$json" = 1 ]; then cat "$file"; fi
}
bin=./target/release
echo "== the deployed processes against the simulated robot over FCI (mock_loop --arm fci, 5 episodes)"
report episodes.jsonl "$bin/examples/mock_loop" --episodes 5 --arm fci --json
echo "== 0. the FCI link (imagemanip-sim fci-bench, 10 s of torque control)"
report fci.json "$bin/imagemanip-sim" fci-bench --seconds 10
echo "== 1. the pipeline against ONNX Runtime (imagemanip bench --vs-ort)"
report bench.json "$bin/imagemanip" bench --threads 2 --vs-ort --json "${bench_args[@]}"
echo "== 2. manipulation on the mock arm (control-bench)"
report control.json "$bin/control-bench" --json
echo "== 3. the simulated robot (imagemanip-sim)"
"$bin/imagemanip-sim" eval --policy oracle --episodes 5
"$bin/imagemanip-sim" eval --policy random --episodes 5
# One file per primitive, as the bundled configuration deploys them.
weights=(--weights weights/trained/imagemanip-v1-128-push.safetensors --weights weights/trained/imagemanip-v1-128-pull.safetensors)
for w in weights/trained/imagemanip-v1-128-push.safetensors weights/trained/imagemanip-v1-128-pull.safetensors; do
    "$bin/imagemanip" weights inspect "$w"
done
report eval-model.json "$bin/imagemanip-sim" eval --policy model "${weights[@]}" --episodes 5 --json
"$bin/imagemanip-sim" episode --task push --category door --seed 1000000 --policy model "${weights[@]}" \
    --out runs/model-door-push-1000000
report sim-bench.json "$bin/imagemanip-sim" bench
echo "== summary (imagemanip-sim summary $out; the JSON reports are in $out/)"
"$bin/imagemanip-sim" summary "$out"
