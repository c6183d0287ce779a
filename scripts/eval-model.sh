#!/usr/bin/env bash
# The paper's Tables I and II in our world (docs/RESULTS.md): success per category and
# split for push and pull, for the random policy, the model without a next view, with a
# random next view, with the selected next view, and with ground-truth depth, and the
# oracle; AbsRel of D1 and D2; and the paired comparison of the selected next view with
# none (the same seeds, McNemar's exact test). Held-out seeds from 1 000 000; every
# category (door and drawer seen in training, fridge and oven not). One JSON per row,
# and each row's failed episodes, into $OUT.
#
#   ./scripts/eval-model.sh                 # 200 episodes per category and task (~25 min)
#   LONG=1 OUT=runs/eval-long ./scripts/eval-model.sh     # long-horizon mode
#   EPISODES=50 WEIGHTS=w.safetensors OUT=runs/eval ./scripts/eval-model.sh
#   WEIGHTS="push.safetensors pull.safetensors" ./scripts/eval-model.sh   # one file per primitive
#   TASKS=pull WEIGHTS=pull.safetensors ./scripts/eval-model.sh          # one task
#   ROWS="model-no-view model-random-view model-selected-view" ./scripts/eval-model.sh
#                                            # the rows the paired comparison needs
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${EPISODES:-200}
weights=()
for w in ${WEIGHTS:-weights/trained/imagemanip-v1-128.safetensors}; do weights+=(--weights "$w"); done
tasks=(--tasks "${TASKS:-push,pull}")
out=${OUT:-runs/eval}
long=()
if [ -n "${LONG:-}" ]; then long=(--long); fi
# The random policy renders at the model's input size, so that both see the same images.
size=${IMAGE:-128}
all_rows="random model-no-view model-random-view model-selected-view model-depth-truth oracle"
wanted=${ROWS:-$all_rows}
for r in $wanted; do
    case " $all_rows " in *" $r "*) ;; *) echo "ROWS: unknown row '$r' (rows: $all_rows)" >&2; exit 2 ;; esac
done
mkdir -p "$out"
source scripts/setup.sh >/dev/null
cargo build --release -p imagemanip-sim-tools --bin imagemanip-sim
SECONDS=0
sim=./target/release/imagemanip-sim
rows=$(echo $wanted | wc -w) done=0
run() { # name, then eval arguments
    local name=$1; shift
    case " $wanted " in *" $name "*) ;; *) return 0 ;; esac
    # Where the run stands: rows done, and the time left at the pace so far.
    local left=""
    if [ "$done" -gt 0 ]; then left=", about $(( SECONDS * (rows - done) / done / 60 + 1 )) min left"; fi
    echo "== $name (row $((done + 1)) of $rows, ${SECONDS} s so far$left)"
    "$sim" eval --episodes "$episodes" --json --failures "${tasks[@]}" ${long[@]+"${long[@]}"} "$@" > "$out/$name.json" 2> "$out/$name.failures"
    python3 - "$out/$name.json" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))
for r in t["splits"]:
    print(f'  {r["split"]:6} {r["task"]:4} success {r["success_rate"]:.3f} of {r["episodes"]}'
          f'  second views {r["second_views"]}  robot aborts {r["robot_aborts"]}'
          + (f'  AbsRel D1 {r["absrel_d1"]:.3f} D2 {r["absrel_d2"]:.3f}' if r.get("absrel_d1") is not None else ''))
print(f'  [{t["seconds"]:.0f} s]')
PY
    done=$((done + 1))
}
run random --policy random --image "$size"
run model-no-view --policy model "${weights[@]}" --next-view none
run model-random-view --policy model "${weights[@]}" --next-view random
run model-selected-view --policy model "${weights[@]}" --next-view selected
run model-depth-truth --policy model "${weights[@]}" --next-view selected --depth truth
run oracle --policy oracle --image "$size"
echo "== selected next view against none and against a random one, paired by seed"
python3 - "$out" <<'PY'
import json, math, sys
def failed(name):
    out = set()
    for line in open(f"{sys.argv[1]}/{name}.failures"):
        if line.startswith("failed: "):
            e = json.loads(line[len("failed: "):])
            out.add((e["split"], e["task"], e["category"], e["seed"]))
    return out
import os
if not os.path.exists(f"{sys.argv[1]}/model-selected-view.failures"):
    sys.exit(0)
sel = failed("model-selected-view")
for other in ("model-no-view", "model-random-view"):
    if not os.path.exists(f"{sys.argv[1]}/{other}.failures"):
        continue
    base = failed(other)
    print(f"  selected against {other[len('model-'):]}:")
    keys = sorted({k[:3] for k in base | sel})
    for split, task, cat in [(s, t, None) for s, t in sorted({k[:2] for k in keys})] + keys:
        m = lambda f: {k for k in f if k[:2] == (split, task) and cat in (None, k[2])}
        a, b = len(m(base) - m(sel)), len(m(sel) - m(base))  # fixed by the selected view, broken by it
        n, k = a + b, min(a, b)
        p = min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n) if n else 1.0
        print(f"    {split:6} {task:4} {cat or 'all':6} the selected view fixes {a:3}, breaks {b:3}: McNemar exact p = {p:.2g}")
PY
