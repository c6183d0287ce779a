#!/usr/bin/env python3
"""Turn `kernel-bench --json [--check]` output (stdin) into the Markdown tables of
docs/PERFORMANCE.md. Standard library only."""
import json
import sys

rows, checks, cpus = [], [], []
for line in sys.stdin:
    line = line.strip()
    if not line.startswith("{"):
        continue
    o = json.loads(line)
    (cpus if "cpu" in o else checks if "check" in o else rows).append(o)

kib = lambda b: "unknown" if b is None else f"{b // 1024} KiB"
for c in cpus:
    print(f"**CPU:** {c['cpu']}; L1d {kib(c['l1d_bytes'])}, L2 {kib(c['l2_bytes'])} per core, L3 {kib(c['l3_bytes'])}.")

isas = list(dict.fromkeys(r["isa"] for r in rows))
threads = sorted({r["threads"] for r in rows})
for isa in isas:
    print(f"\n### {isa}\n")
    head = "| layer | shape (nb = channel blocks, nw = pixels per tile) |"
    sep = "|---|---|"
    for t in threads:
        head += f" {t}T ms | {t}T GFLOP/s | {t}T % of peak |"
        sep += "---:|---:|---:|"
    print(head)
    print(sep)
    # A Winograd row's GFLOP/s counts the conv's own FLOPs (what direct executes); its
    # % of peak the 16 products' FLOPs it executes (transforms not counted).
    keys = list(dict.fromkeys((r["name"], r.get("algo", "direct")) for r in rows if r["isa"] == isa))
    for n, algo in keys:
        line = None
        for t in threads:
            r = next((r for r in rows if r["isa"] == isa and (r["name"], r.get("algo", "direct")) == (n, algo)
                      and r["threads"] == t), None)
            if r is None:
                continue
            if line is None:
                label = n if algo == "direct" else f"{n}, Winograd"
                mark = " *" if r.get("auto") and any(x.get("algo") == "winograd" and x["name"] == n for x in rows) else ""
                line = f"| {label}{mark} | {r['shape']} |"
            line += f" {r['ms']:.3f} | {r['gflops']:.0f} | {100 * r['fraction_of_peak']:.0f}% |"
        print(line)
    peaks = {t: max(r["peak_gflops"] for r in rows if r["isa"] == isa and r["threads"] == t) for t in threads}
    def total(pick):
        return {t: sum(r["ms"] * r.get("count_per_view", 1) for r in rows
                       if r["isa"] == isa and r["threads"] == t and pick(r)) for t in threads}
    direct = total(lambda r: r.get("algo", "direct") == "direct")
    auto = total(lambda r: r.get("auto", r.get("algo", "direct") == "direct"))
    print("\nBest FMA peak seen: " + ", ".join(f"{t} thread(s) {p:.0f} GFLOP/s" for t, p in peaks.items())
          + ". One view's convolutions and heads, each shape's median times its count in the network (max pool excluded), "
          + "all direct: " + ", ".join(f"{t}T {v:.1f} ms" for t, v in direct.items())
          + "; with the auto choice (* where a layer ran both): " + ", ".join(f"{t}T {v:.1f} ms" for t, v in auto.items()) + ".")
if checks:
    print("\n### Bars (`--check`)\n")
    fails = [c for c in checks if not c["pass"]]
    print(f"{len(checks) - len(fails)} of {len(checks)} pass." + ("" if not fails else " Failing: " + "; ".join(c["what"] for c in fails) + "."))
