"""The collect-format reader: its PNG decoder against images encoded here with every
PNG row filter (the collector writes unfiltered rows; other writers filter), and the
reader on a folder built to the documented layout. numpy only."""

import json
import os
import struct
import sys
import tempfile
import unittest
import zlib

import numpy as np

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))

from imagemanip_ref import data  # noqa: E402


def paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def encode_png(img, filters):
    """A PNG of uint8 img (H, W) or (H, W, 3); row y uses filters[y % len(filters)]."""
    h, w = img.shape[:2]
    ch = 1 if img.ndim == 2 else 3
    rows = img.reshape(h, w * ch).astype(np.int64)
    raw = bytearray()
    prev = np.zeros(w * ch, np.int64)
    for y in range(h):
        f = filters[y % len(filters)]
        cur = rows[y]
        out = np.zeros_like(cur)
        for x in range(w * ch):
            a = cur[x - ch] if x >= ch else 0
            b = prev[x]
            c = prev[x - ch] if x >= ch else 0
            pred = [0, a, b, (a + b) // 2, paeth(a, b, c)][f]
            out[x] = (cur[x] - pred) & 0xFF
        raw.append(f)
        raw.extend(out.astype(np.uint8).tobytes())
        prev = cur

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    colour = 0 if ch == 1 else 2
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(bytes(raw))) + chunk(b"IEND", b""))


class Png(unittest.TestCase):
    def roundtrip(self, img, filters):
        with tempfile.TemporaryDirectory() as d:
            p = os.path.join(d, "x.png")
            with open(p, "wb") as f:
                f.write(encode_png(img, filters))
            return data.read_png(p)

    def test_every_filter_decodes_exactly(self):
        rng = np.random.default_rng(0)
        rgb = rng.integers(0, 256, (9, 7, 3), dtype=np.uint8)
        grey = rng.integers(0, 256, (6, 11), dtype=np.uint8)
        for filters in ([0], [1], [2], [3], [4], [0, 1, 2, 3, 4]):
            np.testing.assert_array_equal(self.roundtrip(rgb, filters), rgb)
            np.testing.assert_array_equal(self.roundtrip(grey, filters), grey)

    def test_a_file_that_is_not_png_is_refused_by_name(self):
        with tempfile.TemporaryDirectory() as d:
            p = os.path.join(d, "bad.png")
            with open(p, "wb") as f:
                f.write(b"GIF89a....")
            with self.assertRaisesRegex(ValueError, "bad.png: not a PNG"):
                data.read_png(p)


class Folder(unittest.TestCase):
    def test_load_reads_the_documented_layout(self):
        rng = np.random.default_rng(1)
        with tempfile.TemporaryDirectory() as d:
            os.makedirs(os.path.join(d, "000000"))
            rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
            with open(os.path.join(d, "000000", "view1.png"), "wb") as f:
                f.write(encode_png(rgb, [0]))
            depth = rng.random((4, 5)).astype(np.float32)
            np.save(os.path.join(d, "000000", "view1_depth.npy"), depth)
            np.save(os.path.join(d, "000000", "view1_labels.npy"), np.zeros((4, 5), np.uint8))
            pose = np.eye(4)
            pose[:3, 3] = [0.1, 0.2, 0.3]
            rec = {"index": 0, "view1": {"rgb": "000000/view1.png", "depth": "000000/view1_depth.npy",
                                         "labels": "000000/view1_labels.npy", "pose": pose.ravel().tolist()},
                   "view2": None, "interactions": [{"outcome": {"success": True}}, {"outcome": {"success": False}}]}
            with open(os.path.join(d, "interactions.jsonl"), "w") as f:
                f.write(json.dumps(rec) + "\n")
            with open(os.path.join(d, "manifest.json"), "w") as f:
                json.dump({"format": data.FORMAT, "episodes": 1}, f)
            manifest, recs = data.load(d)
            self.assertEqual(manifest["episodes"], 1)
            v = recs[0]["view1_arrays"]
            np.testing.assert_array_equal(v["rgb"], rgb)
            np.testing.assert_array_equal(v["depth"], depth)
            np.testing.assert_array_equal(v["pose"], pose)
            self.assertNotIn("view2_arrays", recs[0])
            self.assertEqual([i["outcome"]["success"] for i in recs[0]["interactions"]], [True, False])

    def test_a_v1_folder_reads_as_scenes_of_one_interaction(self):
        with tempfile.TemporaryDirectory() as d:
            rec = {"index": 0, "seed": 7, "view1": {}, "contact_pixel": [1, 2], "source": "random",
                   "action": {"up": [0, 0, 1]}, "outcome": {"success": True},
                   "view2": {"cell": 4, "contact_pixel": [3, 4]}}
            with open(os.path.join(d, "interactions.jsonl"), "w") as f:
                f.write(json.dumps(rec) + "\n")
            with open(os.path.join(d, "manifest.json"), "w") as f:
                json.dump({"format": data.V1, "episodes": 1}, f)
            _, recs = data.load(d, with_images=False)
            self.assertEqual(recs[0]["interactions"], [{"source": "random", "contact_pixel": [1, 2],
                                                        "action": {"up": [0, 0, 1]}, "outcome": {"success": True},
                                                        "view2_contact_pixel": [3, 4]}])
            self.assertEqual(recs[0]["view2"], {"cell": 4})
            self.assertNotIn("outcome", recs[0])

    def test_an_unknown_format_is_refused(self):
        with tempfile.TemporaryDirectory() as d:
            with open(os.path.join(d, "manifest.json"), "w") as f:
                json.dump({"format": "something-else"}, f)
            with self.assertRaisesRegex(ValueError, "something-else"):
                data.load(d)


if __name__ == "__main__":
    unittest.main()
