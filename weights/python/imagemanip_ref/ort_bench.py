"""ONNX Runtime side of `imagemanip bench --vs-ort`: the oracle's single-view graph,
timed one run at a time on request so that the Rust benchmark can alternate runs.

Protocol on stdin/stdout, one line each: `run` -> elapsed milliseconds of one
session.run; `rss` -> this process's peak RSS in bytes; `quit`.
"""

import argparse
import resource
import sys
import time

import numpy as np

from . import oracle


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    config, weights = oracle.load_weights(a.weights)
    sess = oracle.session(oracle.build(config, weights, "single"), a.threads)
    del weights
    h, w = config["input_hw"]
    x = np.random.default_rng(0).standard_normal((1, 3, h, w)).astype(np.float32)
    names = [o.name for o in sess.get_outputs() if o.name in ("D", "A")]
    print("ready", flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "run":
            t = time.perf_counter()
            sess.run(names, {"image": x})
            print(f"{(time.perf_counter() - t) * 1e3:.6f}", flush=True)
        elif cmd == "rss":
            print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, flush=True)
        elif cmd == "quit":
            break


if __name__ == "__main__":
    main()
