"""The view scorer's recipe (train_view_scorer.py; runs where torch is installed): what
the robot gets per scene from a scorer's choice, the ranking loss, and a run on
view-outcomes records that learns a choice the features decide, rewrites only the
scorer's tensors, and refuses records made with other weights."""

import json
import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))

try:
    import torch
except ImportError:
    torch = None


@unittest.skipIf(torch is None, "torch is not installed: the view scorer's recipe is not tested")
class ViewScorerRecipe(unittest.TestCase):
    def test_the_choice_is_the_best_scored_reachable_candidate(self):
        from train_view_scorer import choices

        logits = torch.tensor([[3.0, 2.0, 1.0], [0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
        ok = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
        # Scene 0: the best is out of reach, the next one fails. Scene 2: none reached.
        reached = torch.tensor([[False, True, True], [True, True, True], [False, False, False]])
        none = torch.tensor([1.0, 0.0, 1.0])
        c = choices(logits, ok, reached, none)
        self.assertAlmostEqual(c["selected"], (0 + 1 + 1) / 3, places=6)
        self.assertAlmostEqual(c["random"], (0 + 2 / 3 + 1) / 3, places=6)
        self.assertAlmostEqual(c["none"], 2 / 3, places=6)
        self.assertAlmostEqual(c["oracle"], (0 + 1 + 1) / 3, places=6)

    def test_the_ranking_term_counts_reached_pairs_of_one_scene_only(self):
        from train_view_scorer import losses

        ok = torch.tensor([[1.0, 0.0, 0.0]])
        reached = torch.tensor([[True, True, False]])
        # One pair (0 over 1); candidate 2 is out of reach and says nothing.
        right = losses(torch.tensor([[5.0, -5.0, 9.0]]), ok, reached, 1.0)[2]
        wrong = losses(torch.tensor([[-5.0, 5.0, -9.0]]), ok, reached, 1.0)[2]
        self.assertLess(right, 0.01)
        self.assertGreater(wrong, 9.0)
        same = losses(torch.zeros(1, 3), torch.ones(1, 3), torch.ones(1, 3, dtype=torch.bool), 1.0)[2]
        self.assertEqual(same, 0.0)

    def test_a_run_learns_the_choice_and_rewrites_only_the_scorer(self):
        import train_view_scorer as tvs
        from imagemanip_ref.model import ImageManipV1, config_with, export_safetensors
        from safetensors.torch import load_file

        torch.manual_seed(0)
        cfg = config_with(input_hw=[64, 64], decoder_channels=[32, 16, 16, 8, 8], head_hidden=16, policy_hidden=32,
                          num_proposals=8, primitive="pull")
        model = ImageManipV1(cfg).eval()
        with tempfile.TemporaryDirectory() as d:
            weights = os.path.join(d, "pull.safetensors")
            export_safetensors(model, weights, trained=True, provenance=json.dumps({"recipe": "test"}), half=True)
            model, _ = tvs.load_model(weights)
            views = os.path.join(d, "views")
            os.makedirs(views)
            g = torch.Generator().manual_seed(1)
            lines = []
            for i in range(160):
                features = torch.randn(512 + 8, generator=g)
                encodings = torch.randn(9, 8, generator=g)
                # The candidate succeeds where its encoding's first entry is high.
                ok = encodings[:, 0] > 0.7
                with torch.no_grad():
                    scores = torch.sigmoid(model.view_scorer(torch.cat([features.expand(9, -1), encodings], 1))[:, 0])
                cells = [{"encoding": encodings[c].tolist(), "score": scores[c].item(),
                          "outcome": {"candidate": c, "reached": c != 4, "success": bool(ok[c])}} for c in range(9)]
                cells.append({"encoding": None, "score": None,
                              "outcome": {"candidate": None, "reached": True, "success": i % 3 == 0}})
                lines.append(json.dumps({"index": i, "seed": 500000 + i, "features": features.tolist(),
                                         "next_views": cells}))
            with open(os.path.join(views, "outcomes.jsonl"), "w") as f:
                f.write("\n".join(lines) + "\n")
            manifest = {"format": tvs.FORMAT, "seed_base": 500000, "scenes": 160, "categories": ["door"],
                        "task": "pull", "long": False, "weights_sha256": tvs.sha256(weights)}
            with open(os.path.join(views, "manifest.json"), "w") as f:
                json.dump(manifest, f)
            out = os.path.join(d, "out.safetensors")
            script = os.path.join(HERE, "..", "train_view_scorer.py")
            run = subprocess.run([sys.executable, script, "--data", views, "--weights", weights, "--out", out,
                                  "--epochs", "300", "--lr", "3e-3"], capture_output=True, text=True)
            self.assertEqual(run.returncode, 0, run.stderr)
            events = [json.loads(line) for line in run.stdout.splitlines()]
            after = next(e for e in events if e.get("event") == "after")["val"]
            self.assertGreater(after["selected"], after["random"] + 0.2, after)
            a, b = load_file(weights), load_file(out)
            self.assertEqual(set(a), set(b))
            changed = {k for k in a if not torch.equal(a[k], b[k])}
            self.assertTrue(changed and all(k.startswith("view_scorer.") for k in changed), changed)
            # Records of other weights' features are refused.
            manifest["weights_sha256"] = "0" * 64
            with open(os.path.join(views, "manifest.json"), "w") as f:
                json.dump(manifest, f)
            run = subprocess.run([sys.executable, script, "--data", views, "--weights", weights, "--out", out],
                                 capture_output=True, text=True)
            self.assertNotEqual(run.returncode, 0)
            self.assertIn("made with weights", run.stderr)


if __name__ == "__main__":
    unittest.main()
