#!/usr/bin/env bash
# Every test of the workspace, from a fresh clone. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh

if cargo fmt --version >/dev/null 2>&1; then
    echo "== cargo fmt --check"
    cargo fmt --all -- --check
else
    echo "== rustfmt not installed: formatting not checked"
fi

echo "== Python reference tests (weights/python/tests)"
if "$IMAGEMANIP_PYTHON" -c "import torch" >/dev/null 2>&1; then
    echo "torch found: the PyTorch model is tested against the oracle"
else
    echo "torch is not installed here: the PyTorch model's tests are skipped (the oracle's geometry tests run; its networks are proved by runtime/tests/oracle_parity.rs)"
fi
(cd weights/python && "$IMAGEMANIP_PYTHON" -m unittest discover -s tests -v)

echo "== the simulator without its renderer (physics only) still builds"
cargo check -p imagemanip-sim --no-default-features --profile ci --quiet

echo "== cargo test --workspace (profile ci: optimised, debug assertions on; with episode recordings, --features rerun)"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
cargo test --workspace --profile ci --features imagemanip-examples/rerun 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
set -e
# cargo's own last line is the last crate's (often empty) doc-test block: close with
# the workspace's totals instead.
awk '/^test result:/ { p += $4; f += $6; i += $8 } END { printf "tests: %d passed, %d failed, %d skipped\n", p, f, i }' "$log"
exit "$status"
