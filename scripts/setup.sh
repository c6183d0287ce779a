#!/usr/bin/env bash
# Shared set-up for scripts/run.sh and scripts/test.sh: checks the toolchain. Idempotent.
# (The Python venv for the ONNX Runtime oracle joins here with issue 3.)
set -euo pipefail

need_rust="1.85.0"
if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo not found; install a Rust toolchain >= $need_rust (rustup)" >&2
    exit 2
fi
have=$(rustc --version | awk '{print $2}')
if [ "$(printf '%s\n%s\n' "$need_rust" "$have" | sort -V | head -n1)" != "$need_rust" ]; then
    echo "error: rustc $have is older than $need_rust" >&2
    exit 2
fi
echo "toolchain: $(cargo --version), $(rustc --version)"
