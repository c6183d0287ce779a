"""The independent reference the Rust runtime is proved against.

From a weights file (the runtime's safetensors format), the encoder, decoder and
pixel heads of imagemanip-v1 are built as an ONNX graph with onnx.helper, following
../shared/spec/model-v1.md, with BatchNorm as BatchNormalization nodes (not folded:
the runtime's folding is checked by the comparison), and run in onnxruntime. Needs
numpy, onnx, onnxruntime and safetensors only (no torch).

  python -m imagemanip_ref.oracle single --weights W.safetensors --input X.npy --out OUT.safetensors

X is the normalised network input, float32 [3, H, W]. OUT holds the depth map D,
the affordance map A, the pixel features P and the encoder levels s2..s32 (no batch
dimension). The geometric half of the pipeline (candidates, token fusion, proposals)
joins here with issue 3 (b).
"""

import argparse
import json

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from safetensors.numpy import load_file, save_file

ENCODER_CHANNELS = [64, 64, 128, 256, 512]
OPSET = 17


def load_weights(path):
    """(config dict, {name: float32 array}) of a runtime weights file."""
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
    config = json.loads(header["__metadata__"]["imagemanip.config"])
    return config, {k: v.astype(np.float32) for k, v in load_file(path).items()}


class Graph:
    def __init__(self, weights):
        self.w = weights
        self.nodes, self.inits, self.n = [], [], 0

    def fresh(self, hint):
        self.n += 1
        return f"{hint}_{self.n}"

    def init(self, name):
        if name not in {i.name for i in self.inits}:
            self.inits.append(numpy_helper.from_array(self.w[name], name))
        return name

    def op(self, kind, inputs, hint, **attrs):
        out = self.fresh(hint)
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def conv(self, x, name, stride, pad, bias=False):
        w = self.w[f"{name}.weight"]
        ins = [x, self.init(f"{name}.weight")] + ([self.init(f"{name}.bias")] if bias else [])
        k = w.shape[2]
        return self.op("Conv", ins, name, kernel_shape=[k, k], strides=[stride, stride], pads=[pad] * 4)

    def bn(self, x, name):
        ins = [x] + [self.init(f"{name}.{p}") for p in ("weight", "bias", "running_mean", "running_var")]
        return self.op("BatchNormalization", ins, name, epsilon=1e-5)

    def relu(self, x):
        return self.op("Relu", [x], "relu")


def _encoder(g, x):
    s2 = g.relu(g.bn(g.conv(x, "encoder.conv1", 2, 3), "encoder.bn1"))
    y = g.op("MaxPool", [s2], "maxpool", kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1])
    levels = [s2]
    for layer in range(1, 5):
        for b in range(2):
            p = f"encoder.layer{layer}.{b}"
            stride = 2 if (b == 0 and layer > 1) else 1
            t = g.relu(g.bn(g.conv(y, f"{p}.conv1", stride, 1), f"{p}.bn1"))
            t = g.bn(g.conv(t, f"{p}.conv2", 1, 1), f"{p}.bn2")
            idn = y
            if b == 0 and layer > 1:
                idn = g.bn(g.conv(y, f"{p}.downsample.0", 2, 0), f"{p}.downsample.1")
            y = g.relu(g.op("Add", [t, idn], "add"))
        levels.append(y)
    return levels


def _decoder(g, levels, config):
    s2, s4, s8, s16, s32 = levels
    g.inits.append(numpy_helper.from_array(np.array([1, 1, 2, 2], dtype=np.float32), "up_scales"))
    d = s32
    for i, skip in enumerate([s16, s8, s4, s2, None]):
        # Nearest x2: output pixel (y, x) reads input (floor(y/2), floor(x/2)).
        d = g.op("Resize", [d, "", "up_scales"], "up", mode="nearest", coordinate_transformation_mode="asymmetric", nearest_mode="floor")
        if skip is not None:
            d = g.op("Concat", [d, skip], "cat", axis=1)
        p = f"decoder.blocks.{i}"
        d = g.relu(g.bn(g.conv(d, f"{p}.conv1.0", 1, 1), f"{p}.conv1.1"))
        d = g.relu(g.bn(g.conv(d, f"{p}.conv2.0", 1, 1), f"{p}.conv2.1"))
    heads = {}
    for name, act in [("depth_head", "Softplus"), ("affordance_head", "Sigmoid")]:
        h = g.op("LeakyRelu", [g.conv(d, f"{name}.0", 1, 0, bias=True)], "leaky", alpha=float(config["leaky_slope"]))
        heads[name] = g.op(act, [g.conv(h, f"{name}.2", 1, 0, bias=True)], name)
    return d, heads["depth_head"], heads["affordance_head"]


LEVELS = ["s2", "s4", "s8", "s16", "s32"]


def _shapes(config):
    h, w = config["input_hw"]
    f = config["decoder_channels"][4]
    shapes = {"image": [1, 3, h, w], "D": [1, 1, h, w], "A": [1, 1, h, w], "P": [1, f, h, w]}
    for i, lvl in enumerate(LEVELS):
        shapes[lvl] = [1, ENCODER_CHANNELS[i], h >> (i + 1), w >> (i + 1)]
    return shapes


def build(config, weights, part="single"):
    """An ONNX model of `part`: "single" (image -> D, A, P and the levels),
    "encoder" (image -> levels) or "decoder" (levels -> P, D, A)."""
    g = Graph(weights)
    shapes = _shapes(config)
    if part == "decoder":
        inputs, levels = LEVELS, LEVELS
    else:
        inputs, levels = ["image"], _encoder(g, "image")
    outs = dict(zip(LEVELS, levels)) if part != "decoder" else {}
    if part != "encoder":
        p, d, a = _decoder(g, levels, config)
        outs.update({"D": d, "A": a, "P": p})
    for k, v in outs.items():
        g.nodes.append(helper.make_node("Identity", [v], [k]))
    graph = helper.make_graph(
        g.nodes,
        f"imagemanip_v1_{part}",
        [helper.make_tensor_value_info(k, TensorProto.FLOAT, shapes[k]) for k in inputs],
        [helper.make_tensor_value_info(k, TensorProto.FLOAT, shapes[k]) for k in outs],
        g.inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    onnx.checker.check_model(model)
    return model


def build_single_view(config, weights):
    return build(config, weights, "single")


def session(model, threads=1):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def run(sess, feeds):
    names = [o.name for o in sess.get_outputs()]
    res = sess.run(names, {k: v[None].astype(np.float32) for k, v in feeds.items()})
    return {n: r[0] for n, r in zip(names, res)}


def run_single_view(config, weights, image_chw, threads=1):
    return run(session(build(config, weights, "single"), threads), {"image": image_chw})


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("single", help="encoder, decoder and pixel heads on one normalised input")
    s.add_argument("--weights", required=True)
    s.add_argument("--input", required=True, help="float32 .npy, [3, H, W], normalised")
    s.add_argument("--out", required=True)
    a = ap.parse_args()
    config, weights = load_weights(a.weights)
    x = np.load(a.input)
    h, w = config["input_hw"]
    if x.shape != (3, h, w) or x.dtype != np.float32:
        raise SystemExit(f"error: input is {x.dtype} {x.shape}, the weights' config needs float32 (3, {h}, {w})")
    out = run_single_view(config, weights, x)
    save_file({k: np.ascontiguousarray(v) for k, v in out.items()}, a.out)


if __name__ == "__main__":
    main()
