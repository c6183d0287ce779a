"""The oracle's geometric half against cases whose answer is known by construction
(numpy only: runs in the test command without torch)."""

import os
import sys
import unittest

import numpy as np

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))

from imagemanip_ref import oracle, pipeline  # noqa: E402

K = (60.0, 60.0, 32.0, 32.0)  # for a 64x64 image


class Geometry(unittest.TestCase):
    def test_resize_puts_pixel_centres_at_half_integers(self):
        img = np.arange(4, dtype=np.float64).reshape(1, 4, 1)
        # Output centre 0.5 maps to input 0.5 * 2 - 0.5 = 0.5: halfway between 0 and 1.
        np.testing.assert_allclose(pipeline.resize_bilinear(img, 1, 2)[0, :, 0], [0.5, 2.5])
        same = np.random.default_rng(0).random((5, 7, 3))
        np.testing.assert_array_equal(pipeline.resize_bilinear(same, 5, 7), same)

    def test_preprocess_scales_intrinsics_with_the_resize(self):
        cfg = {"input_hw": [64, 64], "mean": [0.5] * 3, "std": [0.5] * 3}
        x, Kn = pipeline.preprocess(np.full((128, 96, 3), 255, np.uint8), (100.0, 110.0, 48.0, 64.0), cfg)
        self.assertEqual(x.shape, (3, 64, 64))
        np.testing.assert_allclose(x, 1.0)
        np.testing.assert_allclose(Kn, (100 * 64 / 96, 110 * 0.5, 48 * 64 / 96, 32.0))

    def test_unproject_inverts_projection(self):
        X = pipeline.unproject(10, 20, 1.5, K)
        u = K[0] * X[0] / X[2] + K[2] - 0.5
        v = K[1] * X[1] / X[2] + K[3] - 0.5
        np.testing.assert_allclose([v, u], [10, 20])

    def test_a_fronto_parallel_plane_faces_the_camera(self):
        D = np.full((64, 64), 2.0)
        np.testing.assert_allclose(pipeline.normal_at(D, K, 30, 40), [0, 0, -1], atol=1e-12)

    def test_candidates_look_at_the_point_from_the_view_grid(self):
        cfg = {"view_grid": {"azimuth_deg": [-20, 20], "altitude_deg": [-20, 20], "cells": [3, 3], "distance_m": [0.3, 0.5]}}
        X1 = np.array([0.6, 0.1, 0.4])
        n1 = np.array([-1.0, 0.2, 0.1])
        n1 /= np.linalg.norm(n1)
        poses, enc, az, alt = pipeline.candidates(X1, n1, np.eye(3), cfg)
        self.assertEqual(poses.shape, (9, 4, 4))
        np.testing.assert_allclose(np.degrees(az[:3]), [-40 / 3, 0, 40 / 3])
        np.testing.assert_allclose(np.degrees(alt[::3]), [-40 / 3, 0, 40 / 3])
        for T in poses:
            R, C = T[:3, :3], T[:3, 3]
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
            self.assertAlmostEqual(np.linalg.det(R), 1.0)
            np.testing.assert_allclose(np.linalg.norm(C - X1), 0.4)
            np.testing.assert_allclose(R[:, 2], (X1 - C) / 0.4, atol=1e-12)
            self.assertLess(R[:, 1] @ pipeline.WORLD_UP, 0)  # image y points down
        np.testing.assert_allclose(poses[4][:3, 3], X1 + 0.4 * n1, atol=1e-12)
        np.testing.assert_allclose(enc[4][:4], list(n1) + [0.4], atol=1e-12)

    def test_tokens_match_themselves_and_follow_a_shift(self):
        D = np.full((64, 64), 2.0)
        valid = np.ones_like(D, bool)
        for s in (8, 16, 32):
            m, n = pipeline.token_matches(D, valid, K, np.eye(4), s, 0.25)
            np.testing.assert_array_equal(m, np.arange((64 // s) ** 2))
            np.testing.assert_array_equal(n, s * s)
            # Camera 2 moved right by exactly one token: the image moves one token left.
            T = np.eye(4)
            T[0, 3] = -s * 2.0 / K[0]
            m, _ = pipeline.token_matches(D, valid, K, T, s, 0.25)
            tw = 64 // s
            for t in range(tw * tw):
                self.assertEqual(m[t], t - 1 if t % tw else -1, (s, t))

    def test_unmatched_tokens_keep_view_one(self):
        c = 128
        w = {"fusion.s8.weight": np.ones((c, 2 * c, 1, 1), np.float32), "fusion.s8.bias": np.zeros(c, np.float32)}
        f1 = np.random.default_rng(1).random((c, 2, 2)).astype(np.float32)
        f2 = np.zeros_like(f1)
        out = pipeline.fuse(f1, f2, np.array([-1, 0, -1, -1]), w, 8)
        np.testing.assert_array_equal(out.reshape(c, -1)[:, [0, 2, 3]], f1.reshape(c, -1)[:, [0, 2, 3]])
        np.testing.assert_allclose(out.reshape(c, -1)[:, 1], f1.reshape(c, -1).sum(0)[1] + 0.0, rtol=1e-5)

    def test_the_whole_pipeline_on_the_fixture(self):
        path = os.path.join(HERE, "..", "..", "fixtures", "small.safetensors")
        config, weights = oracle.load_weights(path)
        rng = np.random.default_rng(2)
        img1 = rng.integers(0, 256, (48, 80, 3), dtype=np.uint8)
        img2 = np.roll(img1, 3, axis=1)
        pose1 = np.eye(4)
        pose1[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera looking along +x (world)
        pose2 = pose1.copy()
        pose2[:3, 3] = [0.0, 0.02, 0.0]
        z = rng.standard_normal((config["num_proposals"], config["z_dim"]))
        Kimg = (70.0, 70.0, 40.0, 24.0)
        out = pipeline.run_pipeline(config, weights, img1, img2, Kimg, pose1, pose2, z)
        again = pipeline.run_pipeline(config, weights, img1, img2, Kimg, pose1, pose2, z)
        for k, v in out.items():
            self.assertTrue(np.all(np.isfinite(v)), k)
            np.testing.assert_array_equal(v, again[k], k)
        self.assertEqual(out["D1"].shape, (64, 64))
        self.assertEqual(out["candidate_scores"].shape, (9,))
        self.assertEqual(out["proposal_scores"].shape, (config["num_proposals"],))
        R = out["action_rotation"]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        self.assertAlmostEqual(np.linalg.det(R), 1.0, places=9)
        self.assertEqual(out["best_proposal"][0], int(np.argmax(out["proposal_scores"])))


if __name__ == "__main__":
    unittest.main()
