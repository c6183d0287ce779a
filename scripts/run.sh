#!/usr/bin/env bash
# The main job end to end on its embedded default. Until the runtime pipeline, the
# simulator and the process links land (issues 4, 6, 7), that is its two halves as
# they exist:
#   1. perception compute: the kernel benchmark over every conv shape of imagemanip-v1
#      at 256x256 (and its pixel heads), 1 and 2 threads, every ISA path this CPU has,
#      next to the FMA peak the same binary measures;
#   2. actuation: the manipulation executor on the mock Panda (long-horizon door pull,
#      drawer push and pull, a miss) for 60 s of 1 kHz control, with the control
#      callback's latency.
# Extra arguments go to kernel-bench (--json, --check, --threads 1,2, --isa avx512, ...).
# Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo build --release -p imagemanip-kernels --bin kernel-bench -p imagemanip-hal --bin control-bench
echo "== 1. kernels (kernel-bench)"
./target/release/kernel-bench "$@"
echo "== 2. manipulation on the mock arm (control-bench)"
./target/release/control-bench
