"""The training recipe against the spec's reference (runs where torch is installed):
its batched token matching and fusion equal weights/python/imagemanip_ref/pipeline.py,
the one the runtime is tested against; one optimiser step on collected-like data is
finite and lowers the loss on that batch; training only some parts leaves the others
bit for bit; the depth term L_d2g counts only where view 2 makes D2 worse."""

import os
import sys
import unittest

import numpy as np

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))

try:
    import torch
except ImportError:  # the test command says so plainly
    torch = None


def random_pose(rng, around=None):
    """A camera 0.6-0.9 m in front of the origin looking at it (OpenCV axes)."""
    c = rng.uniform([-0.2, -0.8, 0.3], [0.2, -0.6, 0.6]) if around is None else around
    z = -c / np.linalg.norm(c)
    up = np.array([0.0, 0.0, 1.0])
    y = -up + (up @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = c
    return T


def toy_scenes():
    """A small network and a batch of four collected-like scenes (two interactions each)."""
    from imagemanip_ref.model import ImageManipV1, config_with

    torch.manual_seed(0)
    rng = np.random.default_rng(5)
    cfg = config_with(input_hw=[64, 64], decoder_channels=[32, 16, 16, 8, 8], head_hidden=16, policy_hidden=32, num_proposals=8)
    model = ImageManipV1(cfg)
    b, h, w = 4, 64, 64
    p1 = random_pose(rng)
    p2 = random_pose(rng, p1[:3, 3] + np.array([0.05, 0.0, 0.05]))
    labels = np.zeros((b, h, w), np.int64)
    labels[:, 16:48, 16:48] = 2
    up = torch.nn.functional.normalize(torch.randn(2 * b, 3), dim=1)
    fwd = torch.nn.functional.normalize(torch.cross(up, torch.randn(2 * b, 3), dim=1), dim=1)
    batch = {
        "rgb1": torch.randint(0, 255, (b, 3, h, w), dtype=torch.uint8),
        "rgb2": torch.randint(0, 255, (b, 3, h, w), dtype=torch.uint8),
        "depth1": torch.full((b, h, w), 0.8),
        "labels1": torch.tensor(labels),
        "K": torch.tensor([[60.0, 60.0, 32.0, 32.0]] * b, dtype=torch.float64),
        "t21": torch.tensor(np.stack([np.linalg.inv(p2) @ p1] * b)),
        # Two interactions per scene; scene 2 has one without a pixel, scene 3 one slot padded.
        "contact": torch.tensor([[[32, 32], [30, 20]], [[20, 40], [44, 44]], [[-1, -1], [25, 25]], [[40, 20], [0, 0]]]),
        "success": torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [1.0, 0.0]]),
        "up": up.view(b, 2, 3),
        "forward": fwd.view(b, 2, 3),
        "has": torch.tensor([[True, True], [True, True], [True, True], [True, False]]),
        "encoding": torch.randn(b, 8),
        "real_view2": torch.tensor([True, True, False, True]),
    }
    return cfg, model, batch


@unittest.skipIf(torch is None, "torch is not installed: the training recipe is not tested")
class TrainingRecipe(unittest.TestCase):
    def test_token_matches_equal_the_reference(self):
        import train
        from imagemanip_ref import pipeline

        rng = np.random.default_rng(3)
        h = w = 64
        K = (60.0, 60.0, 32.0, 32.0)
        depths, t21s, refs = [], [], {s: [] for s in (8, 16, 32)}
        for b in range(3):
            D = rng.uniform(0.5, 1.2, (h, w)).astype(np.float32)
            D[rng.random((h, w)) < 0.1] = 0.0 if b % 2 else np.inf  # no depth, both spellings
            p1 = random_pose(rng)
            p2 = random_pose(rng, p1[:3, 3] + rng.normal(0, 0.08, 3))
            t21 = np.linalg.inv(p2) @ p1
            for s in refs:
                valid = np.isfinite(D) & (D > 0) & (D < train.MAX_DEPTH)
                refs[s].append(pipeline.token_matches(np.where(valid, D, 0), valid, K, t21, s, 0.25)[0])
            depths.append(np.where(np.isfinite(D), D, 0.0))
            t21s.append(t21)
        depth = torch.tensor(np.stack(depths))
        Kb = torch.tensor([K] * 3, dtype=torch.float64)
        t21 = torch.tensor(np.stack(t21s))
        for s, ref in refs.items():
            got = train.token_matches(depth, Kb, t21, s, 0.25).numpy()
            np.testing.assert_array_equal(got, np.stack(ref), err_msg=f"stride {s}")
            self.assertGreater((got >= 0).mean(), 0.2, "a test that matches nothing proves nothing")

    def test_fusion_equals_the_reference(self):
        import train
        from imagemanip_ref import pipeline

        rng = np.random.default_rng(4)
        c, th, tw = 16, 4, 4
        conv = torch.nn.Conv2d(2 * c, c, 1)
        f1, f2 = rng.normal(size=(c, th, tw)).astype(np.float32), rng.normal(size=(c, th, tw)).astype(np.float32)
        match = rng.integers(-1, th * tw, th * tw)
        weights = {"fusion.s8.weight": conv.weight.detach().numpy(), "fusion.s8.bias": conv.bias.detach().numpy()}
        want = pipeline.fuse(f1, f2, match, weights, 8)
        got = train.fuse_level(conv, torch.tensor(f1)[None], torch.tensor(f2)[None], torch.tensor(match)[None])
        np.testing.assert_allclose(got[0].detach().numpy(), want, rtol=1e-5, atol=1e-5)

    def test_a_step_is_finite_and_learns(self):
        import train

        cfg, model, batch = toy_scenes()
        # A padded slot counts for nothing, whatever it holds.
        def loss_of(b):
            with torch.no_grad():
                return float(train.forward_losses(model, b, cfg, torch.Generator().manual_seed(1), False, train=False)[0])

        other = {**batch, "contact": batch["contact"].clone(), "success": batch["success"].clone()}
        other["contact"][3, 1] = torch.tensor([10, 50])
        other["success"][3, 1] = 1.0
        self.assertEqual(loss_of(batch), loss_of(other))
        other["has"] = torch.ones_like(batch["has"])
        self.assertNotEqual(loss_of(batch), loss_of(other))

        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(0)
        for label in ("gain", "paper"):
            losses = []
            for step in range(6):
                loss, stats = train.forward_losses(model, batch, cfg, gen, match_with_truth=step < 3, train=False, view_label=label)
                self.assertTrue(all(np.isfinite(v) for v in stats.values()), stats)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss))
            self.assertLess(losses[-1], losses[0], label)

    def test_the_gain_label_says_whether_view_2_predicted_the_outcomes_better(self):
        import train

        b, k, h, w = 2, 2, 8, 8
        cp = torch.tensor([[[2, 2], [5, 5]], [[2, 2], [5, 5]]])
        y = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
        hasf = torch.ones(b, k)
        right = torch.full((1, 1, h, w), -4.0)
        right[..., 1:4, 1:4] = 4.0  # confident and right: success at (2, 2), failure at (5, 5)
        unsure = torch.zeros(1, 1, h, w)
        a2 = torch.cat([right, unsure])  # scene 0's view 2 helped, scene 1's did not
        without = torch.cat([unsure, right])
        bce = {"a2": train.outcome_bce(a2, cp, y)}
        real = torch.tensor([True, True])
        good, real_out = train.view_worth("gain", None, a2, bce, hasf, None, real, lambda: without, cp, y)
        self.assertEqual(good.tolist(), [1.0, 0.0])
        self.assertEqual(real_out.tolist(), [True, True])
        # A scene with no labelled contact teaches the scorer nothing.
        _, real_out = train.view_worth("gain", None, a2, bce, torch.tensor([[1.0, 1.0], [0.0, 0.0]]), None, real, lambda: without, cp, y)
        self.assertEqual(real_out.tolist(), [True, False])


    def test_training_only_the_fusion_leaves_every_other_tensor_as_it_was(self):
        import train

        cfg, model, batch = toy_scenes()
        before = {k: v.clone() for k, v in model.state_dict().items()}
        only = ["fusion"]
        params = train.trainable_parts(model, only)
        self.assertEqual(len(params), len(list(model.fusion.parameters())))
        opt = torch.optim.Adam(params, lr=1e-2)
        train.train_mode(model, only)
        self.assertTrue(model.fusion.training)
        self.assertFalse(model.encoder.training or model.decoder.training)
        gen = torch.Generator().manual_seed(0)
        for _ in range(3):
            loss, _ = train.forward_losses(model, batch, cfg, gen, False, train=True, d2_no_worse=1.0)
            opt.zero_grad()
            loss.backward()
            opt.step()
        after = model.state_dict()
        for name, v in before.items():
            if name.startswith("fusion."):
                self.assertFalse(torch.equal(v, after[name]), name)
            else:  # weights and BatchNorm's running statistics alike
                self.assertTrue(torch.equal(v, after[name]), name)
        with self.assertRaises(SystemExit):
            train.trainable_parts(model, ["fusion", "decoders"])

    def test_the_depth_term_counts_only_where_view_2_makes_d2_worse(self):
        import train

        cfg, model, batch = toy_scenes()
        # BatchNorm on the batch's statistics: with an initialisation's running statistics
        # the decoder hardly depends on the fused levels and D2 equals the self-fused D2.
        model.train()

        def stats_of(b):
            with torch.no_grad():
                return train.forward_losses(model, b, cfg, torch.Generator().manual_seed(1), False, train=False)[1]

        # View 2 = view 1 at the same pose: D2 is the self-fused D2, the term is 0.
        same = {**batch, "rgb2": batch["rgb1"], "t21": torch.eye(4, dtype=torch.float64).expand(4, 4, 4),
                "real_view2": torch.ones(4, dtype=torch.bool)}
        st = stats_of(same)
        self.assertEqual(st["d2g"], 0.0)
        self.assertEqual(st["absrel_d2"], st["absrel_d2_self"])
        # Another view, 3 cm to the side (so view 1's points at 0.8 m land in it and its
        # tokens are matched): D2 differs from the self-fused one, the term is the excess
        # error over the real second views only, never negative.
        beside = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
        beside[:, 0, 3] = -0.03  # t21 maps camera-1 points into camera 2, moved +3 cm in x
        batch = {**batch, "t21": beside}
        st = stats_of(batch)
        self.assertNotEqual(st["absrel_d2"], st["absrel_d2_self"])
        # The term by hand: per view, the mean L1 of D2 minus that of the self-fused D2
        # on pixels with depth, kept where positive, averaged over the real second views.
        with torch.no_grad():
            f1 = model.encoder(train.normalise(batch["rgb1"].float() / 255.0, cfg))
            f2 = model.encoder(train.normalise(batch["rgb2"].float() / 255.0, cfg))
            d1 = torch.nn.functional.softplus(model.depth_head(model.decoder(f1)))[:, 0]
            same_pose = torch.eye(4, dtype=torch.float64).expand(4, 4, 4)
            gt, valid = batch["depth1"], (batch["depth1"] > 0).float()

            def err(fa, fb, t):
                d = torch.nn.functional.softplus(model.depth_head(train.refined(model, fa, fb, d1, batch["K"], t, cfg)))[:, 0]
                return ((d - gt).abs() * valid).sum((1, 2)) / valid.sum((1, 2))

            excess = torch.relu(err(f1, f2, batch["t21"]) - err(f1, f1, same_pose))
            real = batch["real_view2"]
        self.assertGreater(float(excess[real].max()), 0.0)  # view 2 makes some D2 worse
        self.assertAlmostEqual(st["d2g"], float(excess[real].mean()), places=5)
        none_real = stats_of({**batch, "real_view2": torch.zeros(4, dtype=torch.bool)})
        self.assertEqual(none_real["d2g"], 0.0)


if __name__ == "__main__":
    unittest.main()
