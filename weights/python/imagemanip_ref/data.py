"""Reader of `imagemanip-sim collect` output (docs/DATA.md), with numpy and the
standard library only: JSON lines, NPY arrays, and PNG decoded here (8-bit grey or
RGB, non-interlaced: what the collector writes)."""

import json
import os
import struct
import zlib

import numpy as np

FORMAT = "imagemanip-collect-v2"  # one record per scene, its interactions inside
V1 = "imagemanip-collect-v1"  # one record per interaction; read as scenes of one

# A v1 record's keys that v2 keeps per interaction.
_PER_INTERACTION = ("source", "contact_pixel", "contact_point", "normal", "action", "outcome")


def _as_scene(rec):
    """A v1 record as a v2 scene of one interaction."""
    one = {k: rec.pop(k) for k in _PER_INTERACTION if k in rec}
    v2 = rec.get("view2")
    one["view2_contact_pixel"] = v2.pop("contact_pixel", None) if v2 else None
    rec["interactions"] = [one]
    return rec


def read_png(path):
    """An 8-bit grey (H, W) or RGB (H, W, 3) PNG as uint8."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if hdr is None:
        raise ValueError(f"{path}: no IHDR chunk")
    w, h, depth, colour, _, _, interlace = hdr
    channels = {0: 1, 2: 3}.get(colour)
    if depth != 8 or channels is None or interlace != 0:
        raise ValueError(f"{path}: only 8-bit grey/RGB non-interlaced PNG is supported "
                         f"(bit depth {depth}, colour type {colour}, interlace {interlace})")
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    stride = w * channels
    if raw.size != h * (stride + 1):
        raise ValueError(f"{path}: image data of {raw.size} bytes, expected {h * (stride + 1)}")
    rows = raw.reshape(h, stride + 1)
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    bpp = channels
    for y in range(h):
        f, line = rows[y, 0], rows[y, 1:].astype(np.int32)
        cur = np.zeros(stride, np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 0xFF
        else:
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) // 2
                elif f == 4:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                else:
                    raise ValueError(f"{path}: unknown PNG filter {f} in row {y}")
                cur[x] = (line[x] + pred) & 0xFF
        out[y] = cur
        prev = cur
    img = out.astype(np.uint8)
    return img.reshape(h, w, 3) if channels == 3 else img


def _view(root, v):
    return {
        "rgb": read_png(os.path.join(root, v["rgb"])),
        "depth": np.load(os.path.join(root, v["depth"])),
        "labels": np.load(os.path.join(root, v["labels"])),
        "pose": np.asarray(v["pose"], np.float64).reshape(4, 4),
    }


def load(root, with_images=True):
    """Every scene of a collect folder: the JSON record (its interactions under
    "interactions"; a v1 folder's records become scenes of one), and with_images the
    views' arrays under "view1_arrays"/"view2_arrays" (rgb uint8 HxWx3, depth float32 HxW
    in metres along the camera z with 0 = nothing, labels uint8 HxW, pose 4x4
    world-from-camera)."""
    with open(os.path.join(root, "manifest.json")) as f:
        manifest = json.load(f)
    fmt = manifest.get("format")
    if fmt not in (FORMAT, V1):
        raise ValueError(f"{root}: format {fmt!r}, this reader knows {FORMAT!r} and {V1!r}")
    out = []
    with open(os.path.join(root, "interactions.jsonl")) as f:
        for n, line in enumerate(f, 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{root}/interactions.jsonl line {n}: {e}") from e
            if fmt == V1:
                rec = _as_scene(rec)
            if with_images:
                rec["view1_arrays"] = _view(root, rec["view1"])
                if rec.get("view2"):
                    rec["view2_arrays"] = _view(root, rec["view2"])
            out.append(rec)
    out.sort(key=lambda r: r["index"])
    return manifest, out
