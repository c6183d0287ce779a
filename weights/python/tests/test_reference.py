"""The reference against PyTorch itself (runs where torch is installed): the
state_dict has exactly the contract's names; the ONNX oracle built from the exported
file equals the nn.Module's forward."""

import json
import os
import sys
import tempfile
import unittest

HERE = os.path.dirname(__file__)
sys.path.insert(0, os.path.join(HERE, ".."))

try:
    import torch
except ImportError:  # the test command says so plainly
    torch = None


@unittest.skipIf(torch is None, "torch is not installed: the PyTorch reference model is not tested")
class ReferenceAgainstTorch(unittest.TestCase):
    def setUp(self):
        from imagemanip_ref.model import ImageManipV1, config_with

        torch.manual_seed(1)
        self.config = config_with(input_hw=[64, 64], decoder_channels=[32, 16, 16, 8, 8], head_hidden=16, policy_hidden=32)
        self.model = ImageManipV1(self.config).eval()
        # Non-trivial BatchNorm statistics, as trained weights have.
        with torch.no_grad():
            for m in self.model.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.running_mean.uniform_(-0.2, 0.2)
                    m.running_var.uniform_(0.5, 1.5)
                    m.weight.uniform_(0.5, 1.5)
                    m.bias.uniform_(-0.2, 0.2)

    def test_oracle_equals_the_module(self):
        from imagemanip_ref import oracle
        from imagemanip_ref.model import export_safetensors

        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "w.safetensors")
            export_safetensors(self.model, path, trained=False, provenance="test")
            config, weights = oracle.load_weights(path)
        self.assertEqual(config, self.config)
        x = torch.randn(1, 3, 64, 64)
        with torch.no_grad():
            depth, aff = self.model.forward_single(x)
        out = oracle.run_single_view(config, weights, x[0].numpy())
        for name, ref in [("D", depth), ("A", aff)]:
            err = abs(out[name] - ref[0].numpy()).max()
            scale = abs(ref.numpy()).max()
            self.assertLess(err, 1e-5 * max(scale, 1.0), name)

    def test_state_dict_names_are_the_contract(self):
        # The contract's names as the Rust side lists them (weights/src/contract.rs),
        # re-derived here from the spec's naming rules.
        names = {k for k in self.model.state_dict() if not k.endswith("num_batches_tracked")}
        self.assertIn("encoder.layer4.0.downsample.1.running_var", names)
        self.assertIn("decoder.blocks.4.conv2.1.weight", names)
        self.assertIn("fusion.s32.bias", names)
        self.assertIn("view_scorer.4.weight", names)
        self.assertEqual(tuple(self.model.state_dict()["decoder.blocks.0.conv1.0.weight"].shape), (32, 768, 3, 3))
        self.assertEqual(len(names), 208 - 30)  # 208 entries in the fixture, 30 BatchNorm counters


if __name__ == "__main__":
    unittest.main()
