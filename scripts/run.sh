#!/usr/bin/env bash
# The main job end to end on its embedded default. Until the runtime and the simulator
# land (issues 4, 6, 7) that is the kernel benchmark over every conv shape of
# imagemanip-v1 at 256x256, at 1 and 2 threads, on every ISA path this CPU has, next
# to this machine's measured FMA peak. Extra arguments go to kernel-bench
# (--json, --check, --res N, --threads 1,2, --isa avx512, ...). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo build --release -p imagemanip-kernels --bin kernel-bench
exec ./target/release/kernel-bench "$@"
