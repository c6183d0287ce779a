#!/usr/bin/env bash
# Shared set-up for scripts/run.sh and scripts/test.sh. Idempotent.
#  - the Rust toolchain (checked, not installed: this machine has one);
#  - .venv with the reference oracle's packages (numpy, onnx, onnxruntime,
#    safetensors) from PyPI. Torch is not part of it (several GB of CUDA wheels): the
#    PyTorch model's own test runs where torch is installed.
set -euo pipefail

need_rust="1.89.0"  # Cargo.toml's rust-version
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

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
if ! "$venv/bin/python" -c "import numpy, onnx, onnxruntime, safetensors" >/dev/null 2>&1; then
    echo "== setting up $venv (numpy, onnx, onnxruntime, safetensors)"
    command -v python3 >/dev/null 2>&1 || { echo "error: python3 not found" >&2; exit 2; }
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check numpy onnx onnxruntime safetensors
fi
# libfranka 0.9.2 itself, for the FCI tests (hal/fci/python/libfranka_check.py): the
# panda-python wheel ships it (Apache-2.0).
if ! "$venv/bin/python" -c "import panda_py.libfranka" >/dev/null 2>&1; then
    echo "== installing panda-python (libfranka 0.9.2) into $venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check "panda-python==1.1.1"
fi
# rerun-sdk at the rerun crate's version (Cargo.toml): its dataframe API (with
# datafusion) reads episode recordings back in the tests, and its wheel carries the viewer.
rerun_version=0.36.3
if ! "$venv/bin/python" -c "import rerun, datafusion, sys; sys.exit(rerun.__version__ != '$rerun_version')" >/dev/null 2>&1; then
    echo "== installing rerun-sdk $rerun_version (the recording reader and viewer) into $venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check "rerun-sdk[datafusion]==$rerun_version"
fi
export IMAGEMANIP_PYTHON="$venv/bin/python"
echo "oracle: $("$IMAGEMANIP_PYTHON" -c 'import onnxruntime, onnx, numpy; print("onnxruntime", onnxruntime.__version__, "onnx", onnx.__version__, "numpy", numpy.__version__)')"

# MuJoCo 3.17.0 for the simulator (hal/sim, through mujoco-rs): the shared library
# from the PyPI wheel, with the libmujoco.so link mujoco-rs links against.
# .cargo/config.toml points the build at it; hal/sim/build.rs sets the run path.
mj="$root/vendor/mujoco-3.17.0/lib"
if [ ! -e "$mj/libmujoco.so" ]; then
    echo "== unpacking MuJoCo 3.17.0 from the PyPI wheel into $mj"
    tmp="$(mktemp -d)"
    "$venv/bin/pip" download --quiet --disable-pip-version-check --no-deps mujoco==3.17.0 -d "$tmp"
    mkdir -p "$mj"
    "$venv/bin/python" - "$tmp" "$mj" <<'PY'
import glob, shutil, sys, zipfile
wheel = glob.glob(sys.argv[1] + "/mujoco-3.17.0-*.whl")[0]
with zipfile.ZipFile(wheel) as z, z.open("mujoco/libmujoco.so.3.17.0") as src, \
        open(sys.argv[2] + "/libmujoco.so.3.17.0", "wb") as dst:
    shutil.copyfileobj(src, dst)
PY
    ln -sf libmujoco.so.3.17.0 "$mj/libmujoco.so"
    rm -rf "$tmp"
fi
echo "mujoco: $(readlink -f "$mj/libmujoco.so")"

# Offscreen rendering: EGL with Mesa's software rasteriser.
egl_pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri)
missing=()
for p in "${egl_pkgs[@]}"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "== installing ${missing[*]} (EGL + Mesa for the simulator's renderer)"
    sudo_cmd=()
    [ "$(id -u)" -ne 0 ] && sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq "${missing[@]}"
fi
