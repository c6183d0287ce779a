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

echo "== cargo test --workspace (profile ci: optimised, debug assertions on)"
cargo test --workspace --profile ci
