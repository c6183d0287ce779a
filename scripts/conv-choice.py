#!/usr/bin/env python3
"""The auto conv choice against every algorithm, timed in the network.

kernel-bench times a layer alone, its weights hot in the caches; in the network every
layer's weights come from memory (the packed model is several times the L3), and that
is what the choice weighs. This runs `imagemanip bench --profile` with `--conv direct`,
`direct-f16`, `winograd`, `winograd4` and `auto` in alternating rounds (the bench's weights are
stored in f16, as the deployed ones are), takes each conv's median time per algorithm,
and checks that on every conv more than one algorithm applies to, the algorithm auto
chose is within 10% of the fastest, and auto's whole network within 5% of the fastest
network of one forced algorithm. One JSON object per line; exit 1 if a check fails.

    scripts/conv-choice.py [--bin target/release/imagemanip] [--res 128x128]
                           [--threads 2] [--isa avx512] [--rounds 3]
"""
import argparse
import json
import statistics
import subprocess
import sys

FORCED = ("direct", "direct-f16", "winograd", "winograd4")
ALGOS = FORCED + ("auto",)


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
    for op in algo["direct"]:
        # Ops auto splits otherwise (a decoder conv1 run as up taps and skip sums) are
        # judged in the whole network only.
        if algo["direct"][op] is None or op not in algo["auto"]:
            continue
        # The forced runs that computed this op with the algorithm they force.
        times = {c: med[c][op] for c in FORCED if algo[c].get(op) == c}
        if len(times) < 2:
            continue
        chosen = algo["auto"][op]
        if chosen not in times:
            continue
        ratio = times[chosen] / min(times.values())
        ok &= ratio <= 1.10
        print(json.dumps({"op": op, **{f"{c}_ms": t for c, t in times.items()}, "auto": chosen,
                          "ratio": round(ratio, 3), "pass": ratio <= 1.10}))
    totals = {c: round(sum(med[c].values()), 3) for c in ALGOS}
    ratio = totals["auto"] / min(totals[c] for c in FORCED)
    ok &= ratio <= 1.05
    print(json.dumps({"network_ms": totals, "res": a.res, "threads": a.threads, "isa": a.isa,
                      "auto_over_best": round(ratio, 3), "pass": ratio <= 1.05}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
