#!/usr/bin/env python3
"""The auto conv choice against both algorithms, timed in the network.

kernel-bench times a layer alone, its weights hot in the caches; in the network every
layer's weights come from memory (the packed model is several times the L3), and that
is what the choice weighs. This runs `imagemanip bench --profile` with `--conv direct`,
`winograd` and `auto` in alternating rounds, takes each conv's median time per
algorithm, and checks that on every conv Winograd applies to, the algorithm auto chose
is within 10% of the faster one, and auto's whole network within 5% of the faster
all-direct or all-Winograd one. One JSON object per line; exit 1 if a check fails.

    scripts/conv-choice.py [--bin target/release/imagemanip] [--res 128x128]
                           [--threads 2] [--isa avx512] [--rounds 3]
"""
import argparse
import json
import statistics
import subprocess
import sys

ALGOS = ("direct", "winograd", "auto")


def profile(a, conv):
    cmd = [a.bin, "bench", "--profile", "--json", "--runs", "5", "--threads", str(a.threads), "--res", a.res,
           "--conv", conv] + (["--isa", a.isa] if a.isa else [])
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)["profile"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bin", default="target/release/imagemanip")
    p.add_argument("--res", default="128x128")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--isa", default=None)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    ms = {c: {} for c in ALGOS}
    algo = {c: {} for c in ALGOS}
    for _ in range(a.rounds):
        for c in ALGOS:
            for op in profile(a, c):
                ms[c].setdefault(op["op"], []).append(op["ms"])
                algo[c][op["op"]] = op.get("algo")
    med = {c: {op: statistics.median(v) for op, v in ms[c].items()} for c in ALGOS}
    ok = True
    for op, w in algo["winograd"].items():
        if w != "winograd":
            continue
        d, wi = med["direct"][op], med["winograd"][op]
        chosen = algo["auto"][op]
        ratio = (wi if chosen == "winograd" else d) / min(d, wi)
        ok &= ratio <= 1.10
        print(json.dumps({"op": op, "direct_ms": d, "winograd_ms": wi, "auto": chosen, "ratio": round(ratio, 3),
                          "pass": ratio <= 1.10}))
    totals = {c: round(sum(med[c].values()), 3) for c in ALGOS}
    ratio = totals["auto"] / min(totals["direct"], totals["winograd"])
    ok &= ratio <= 1.05
    print(json.dumps({"network_ms": totals, "res": a.res, "threads": a.threads, "isa": a.isa,
                      "auto_over_best": round(ratio, 3), "pass": ratio <= 1.05}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
