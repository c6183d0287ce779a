#!/usr/bin/env bash
# Run every command of the README's "Useful commands" block as written, in order, from
# the repository root (after ./scripts/run.sh has built the binaries). A command passes
# when it exits 0, or is still running after TIMEOUT seconds (default 240: long work has
# started without an error); anything else fails. Prints one line per command and exits
# 1 if any failed.
set -uo pipefail
cd "$(dirname "$0")/.."
timeout_s=${TIMEOUT:-240}
export IMAGEMANIP_PYTHON=${IMAGEMANIP_PYTHON:-$PWD/.venv/bin/python}
mkdir -p runs
# The first ```sh block after the heading: lines that start with ./ (comments dropped).
mapfile -t commands < <(awk '/^## Useful commands/ { h = 1 } h && /^```sh/ { b = 1; next } b && /^```/ { exit } b && /^\.\// { sub(/[ \t]+# .*$/, ""); print }' README.md)
[ ${#commands[@]} -gt 0 ] || { echo "check-readme: no commands found in README.md" >&2; exit 2; }
failed=0
for c in "${commands[@]}"; do
    start=$(date +%s)
    timeout --signal=INT --kill-after=10 "$timeout_s" bash -c "$c" >runs/check-readme.log 2>&1
    rc=$?
    took=$(( $(date +%s) - start ))
    case $rc in
        0) echo "ok       ${took}s  $c" ;;
        124) echo "started  ${took}s  $c   (still running after ${timeout_s}s, stopped)" ;;
        *) echo "FAILED   rc $rc ${took}s  $c"; tail -5 runs/check-readme.log | sed 's/^/         | /'; failed=1 ;;
    esac
done
rm -f runs/check-readme.log
exit $failed
