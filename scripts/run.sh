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
# Extra arguments go to `imagemanip bench` (--threads 1, --res 224x224, --profile, ...).
# The per-kernel table: cargo run --release -p imagemanip-kernels --bin kernel-bench.
# Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo build --release -p imagemanip-runtime --bin imagemanip -p imagemanip-hal --bin control-bench \
    -p imagemanip-examples --bin imagemanip-sim --example mock_loop -p imagemanip-link --bins
echo "== the deployed processes against the simulated robot over FCI (mock_loop --arm fci, 5 episodes)"
./target/release/examples/mock_loop --episodes 5 --arm fci --json
echo "== 0. the FCI link (imagemanip-sim fci-bench, 10 s of torque control)"
./target/release/imagemanip-sim fci-bench --seconds 10
echo "== 1. the pipeline against ONNX Runtime (imagemanip bench --vs-ort)"
./target/release/imagemanip bench --threads 2 --vs-ort "$@"
echo "== 2. manipulation on the mock arm (control-bench)"
./target/release/control-bench
echo "== 3. the simulated robot (imagemanip-sim)"
./target/release/imagemanip-sim eval --policy oracle --episodes 5
./target/release/imagemanip-sim eval --policy random --episodes 5
weights=weights/trained/imagemanip-v1-128.safetensors
./target/release/imagemanip weights inspect "$weights"
./target/release/imagemanip-sim eval --policy model --weights "$weights" --episodes 5
./target/release/imagemanip-sim episode --task push --category door --seed 1000000 --policy model --weights "$weights" \
    --out runs/model-door-push-1000000
./target/release/imagemanip-sim bench
