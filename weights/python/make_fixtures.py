"""Fixtures for the Rust loader, made with real PyTorch (run where torch is
installed; the outputs are committed):

  weights/fixtures/small.pth            torch.save of ImageManipV1(small config).state_dict()
  weights/fixtures/small.config.json    its config (a checkpoint carries none)
  weights/fixtures/small.manifest.json  per tensor: shape, f64 sum, sum of squares, first values
  weights/fixtures/small.safetensors    the same tensors through export_safetensors (f16)

The encoder is always ResNet-18 (11.2 M parameters), too large to commit as separate
tensors. So every floating tensor of the state_dict is made a view into one shared
f16 storage, which torch.save writes once: the file stays small, and the reader's
offset/stride handling is exercised. BatchNorm variances are views too (of |x| + 0.5).

Also tiny wrapped_*.pth for the reader's other paths (see `wrappers`).

  python weights/python/make_fixtures.py
"""

import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
from imagemanip_ref.model import ImageManipV1, config_with, export_safetensors  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "..", "fixtures")
SMALL = config_with(input_hw=[64, 64], decoder_channels=[32, 16, 16, 8, 8], head_hidden=16, policy_hidden=32)


def main():
    torch.manual_seed(0)
    model = ImageManipV1(SMALL).eval()
    sd = model.state_dict()
    pool = (torch.randn(1 << 20) * 0.05).half()
    var_pool = (pool.abs() + 0.5).half()
    out = {}
    offset = 0
    for k, v in sd.items():
        if not v.is_floating_point():
            out[k] = v  # num_batches_tracked (int64)
            continue
        n = v.numel()
        src = var_pool if k.endswith("running_var") else pool
        start = offset % 100_000
        offset += 7919
        if n <= 65536:
            out[k] = src[start : start + n].view(v.shape)
        else:
            # Rows overlap (stride 131): a non-contiguous view, as torch.save records it.
            inner = list(v.shape[1:])
            strides = [1] * len(inner)
            for i in range(len(inner) - 2, -1, -1):
                strides[i] = strides[i + 1] * inner[i + 1]
            out[k] = src.as_strided(v.shape, [131] + strides, start)
    os.makedirs(OUT, exist_ok=True)
    torch.save(out, os.path.join(OUT, "small.pth"))
    # The same tensors through the reference export (safetensors cannot share storage:
    # this twin holds every value, 22 MB in f16).
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in out.items()})
    export_safetensors(model, os.path.join(OUT, "small.safetensors"), trained=False, provenance="make_fixtures.py", half=True)
    with open(os.path.join(OUT, "small.config.json"), "w") as f:
        json.dump(SMALL, f, indent=1)
    manifest = {}
    for k, v in out.items():
        d = v.double()
        manifest[k] = {"shape": list(v.shape), "sum": d.sum().item(), "sumsq": (d * d).sum().item(), "first": d.flatten()[:4].tolist()}
    with open(os.path.join(OUT, "small.manifest.json"), "w") as f:
        json.dump(manifest, f, indent=0, sort_keys=True)
    print(f"{len(out)} tensors, {os.path.getsize(os.path.join(OUT, 'small.pth'))} bytes")


def wrappers():
    """Tiny checkpoints for the reader's other paths (not contract-complete):
    the state_dict under `model` or `state_dict` next to optimizer-like values,
    nn.Parameter values, and bf16 / f32 / int64 storages."""
    torch.manual_seed(1)
    a = torch.arange(6, dtype=torch.float32).reshape(2, 3) / 4
    b = torch.tensor([1.5, -2.25], dtype=torch.bfloat16)
    c = torch.tensor(7, dtype=torch.int64)
    sd = {"a": a, "b": b, "c": c, "t": a.t()}  # `t` is a transposed (non-contiguous) view
    torch.save({"epoch": 3, "lr": 1e-3, "best": None, "flags": [True, False], "model": sd}, os.path.join(OUT, "wrapped_model.pth"))
    params = {k: torch.nn.Parameter(v.float()) for k, v in {"a": a, "b": b}.items()}
    torch.save({"state_dict": params, "optimizer": {"state": {}, "param_groups": [{"lr": 0.1, "params": [0, 1]}]}}, os.path.join(OUT, "wrapped_params.pth"))


if __name__ == "__main__":
    main()
    wrappers()
