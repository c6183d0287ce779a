"""Train the view scorer (`view_scorer.{0,2,4}`) of a weights file on what each next
view gave the robot (`imagemanip-sim view-outcomes`, docs/DATA.md), and write the file
again with only those tensors changed.

The label of a candidate is the episode it led to: success or failure of the action the
robot took after fusing that view. The loss is the per-candidate BCE (the scorer's
output stays a probability) plus a ranking term within each scene: every successful
candidate above every failed one, which is what the runtime's argmax uses. The scenes
are split into train and validation; the validation figures are what a run of the
robot would see: the success of the best-scored reachable candidate (the runtime's
choice), of a random reachable one, and of no next view.

    .venv-torch/bin/python weights/python/train_view_scorer.py --data data/views-pull-500000 \\
        --weights weights/trained/imagemanip-v1-128-pull.safetensors --out runs/view-pull.safetensors
"""

import argparse
import hashlib
import json
import os
import sys
import time

import torch
from torch.nn import functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from imagemanip_ref.model import ImageManipV1, export_safetensors  # noqa: E402
from train import git_commit  # noqa: E402

FORMAT = "imagemanip-view-outcomes-v1"


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_outcomes(dirs, weights):
    """Every scene of the folders, refusing one made with other weights' bytes (its
    features would be another encoder's)."""
    want = sha256(weights)
    scenes, manifests = [], []
    for d in dirs:
        with open(os.path.join(d, "manifest.json")) as f:
            m = json.load(f)
        if m.get("format") != FORMAT:
            raise SystemExit(f"{d}: format {m.get('format')!r}, not {FORMAT}")
        if m["weights_sha256"] != want:
            raise SystemExit(f"{d}: made with weights {m['weights_sha256'][:12]}, not {weights} ({want[:12]})")
        manifests.append({"dir": d, **{k: m[k] for k in ("seed_base", "scenes", "categories", "task", "long")}})
        with open(os.path.join(d, "outcomes.jsonl")) as f:
            scenes += [json.loads(line) for line in f if line.strip()]
    return scenes, manifests


def tensors(scenes):
    """x [S, C, W] (the runtime's scorer rows), success and reached [S, C] over the
    candidates, the recorded scores [S, C], and no next view's success [S]."""
    xs, ok, reached, scores, none = [], [], [], [], []
    for s in scenes:
        cells = [c for c in s["next_views"] if c["outcome"]["candidate"] is not None]
        xs.append([s["features"] + c["encoding"] for c in cells])
        ok.append([float(c["outcome"]["success"]) for c in cells])
        reached.append([bool(c["outcome"]["reached"]) for c in cells])
        scores.append([c["score"] for c in cells])
        none.append(float(next(c for c in s["next_views"] if c["outcome"]["candidate"] is None)["outcome"]["success"]))
    f = torch.tensor
    return f(xs), f(ok), f(reached), f(scores), f(none)


def choices(logits, ok, reached, none):
    """What the robot gets per scene: the best-scored reachable candidate (ties: the
    lowest index; none reachable: no next view), a random reachable one (its mean),
    no next view, and the best of them (an oracle)."""
    masked = torch.where(reached, logits, torch.full_like(logits, -torch.inf))
    best = masked.argmax(1)
    any_reached = reached.any(1)
    selected = torch.where(any_reached, ok.gather(1, best[:, None])[:, 0], none)
    n = reached.sum(1).clamp(min=1)
    random = torch.where(any_reached, (ok * reached).sum(1) / n, none)
    oracle = torch.where(any_reached, (ok * reached).amax(1), none)
    return {"selected": selected.mean().item(), "random": random.mean().item(), "none": none.mean().item(),
            "oracle": oracle.mean().item()}


def losses(logits, ok, reached, rank_weight):
    bce = F.binary_cross_entropy_with_logits(logits, ok, reduction="none")
    bce = (bce * reached).sum() / reached.sum().clamp(min=1)
    # Every (successful, failed) pair of reached candidates of a scene, the first above.
    pair = reached[:, :, None] & reached[:, None, :] & (ok[:, :, None] > ok[:, None, :])
    margin = logits[:, :, None] - logits[:, None, :]
    rank = (F.softplus(-margin) * pair).sum() / pair.sum().clamp(min=1)
    return bce + rank_weight * rank, bce.item(), rank.item()


def load_model(path):
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(path, "pt") as f:
        meta = f.metadata() or {}
    config = json.loads(meta["imagemanip.config"])
    model = ImageManipV1(config)
    sd = {k: v.float() for k, v in load_file(path).items()}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    missing = [k for k in missing if not k.endswith(".num_batches_tracked")]
    if missing or unexpected:
        raise SystemExit(f"{path}: missing {missing[:5]}, unexpected {unexpected[:5]}")
    return model, meta


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, help="view-outcomes folders made with --weights")
    ap.add_argument("--weights", required=True, help="the file whose scorer is trained (its other tensors are kept)")
    ap.add_argument("--out", required=True, help="the file written (whole or not at all)")
    ap.add_argument("--val-fraction", type=float, default=0.25)
    ap.add_argument("--epochs", type=int, default=400)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-3)
    ap.add_argument("--rank-weight", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    return ap.parse_args(argv)


def check_rows(scorer, x, recorded):
    """The records must be the runtime's rows: the reference scorer gives the recorded
    scores (the runtime keeps the sigmoid). Returns the largest difference."""
    with torch.no_grad():
        off = (torch.sigmoid(scorer(x)[..., 0]) - recorded).abs().max().item()
    if off > 1e-3:
        raise SystemExit(f"the reference scorer differs from the recorded scores by {off:.3g}: rows not as the runtime's")
    return off


def evaluate(scorer, data, split):
    """`choices` on the train and validation scenes."""
    x, ok, reached, none = data
    with torch.no_grad():
        return {name: choices(scorer(x[i])[..., 0], ok[i], reached[i], none[i]) for name, i in split.items()}


def fit(scorer, data, split, args):
    """Full-batch AdamW on the train scenes; the scorer ends with the weights of the
    epoch of lowest validation loss. Returns that epoch and loss."""
    x, ok, reached, _ = data
    train, val = split["train"], split["val"]
    opt = torch.optim.AdamW(scorer.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    best = (float("inf"), None, 0)
    for epoch in range(args.epochs):
        scorer.train()
        loss, _, _ = losses(scorer(x[train])[..., 0], ok[train], reached[train], args.rank_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        scorer.eval()
        with torch.no_grad():
            v_loss, v_bce, v_rank = losses(scorer(x[val])[..., 0], ok[val], reached[val], args.rank_weight)
        if v_loss.item() < best[0]:
            best = (v_loss.item(), {k: t.clone() for k, t in scorer.state_dict().items()}, epoch)
        if epoch % 50 == 0 or epoch == args.epochs - 1:
            print(json.dumps({"epoch": epoch, "train_loss": loss.item(), "val_loss": v_loss.item(), "val_bce": v_bce,
                              "val_rank": v_rank}), flush=True)
    scorer.load_state_dict(best[1])
    scorer.eval()
    return best[2], best[0]


def export(model, meta, out, provenance):
    """The whole model with its new scorer, f16, written whole or not at all."""
    model.eval()
    tmp = out + ".partial"
    export_safetensors(model, tmp, trained=meta.get("imagemanip.trained") == "true",
                       provenance=json.dumps(provenance), half=True)
    with open(tmp, "rb") as f:  # on disk before the rename
        os.fsync(f.fileno())
    os.replace(tmp, out)


def main(argv=None):
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    scenes, manifests = load_outcomes(args.data, args.weights)
    x, ok, reached, recorded, none = tensors(scenes)
    data = (x, ok, reached, none)
    model, meta = load_model(args.weights)
    scorer = model.view_scorer
    off = check_rows(scorer, x, recorded)

    perm = torch.randperm(len(scenes), generator=torch.Generator().manual_seed(args.seed))
    n_val = max(1, int(len(scenes) * args.val_fraction))
    split = {"train": perm[n_val:], "val": perm[:n_val]}
    before = evaluate(scorer, data, split)
    print(json.dumps({"event": "before", "scenes": len(scenes), "val_scenes": n_val, "recorded_off": off, **before}),
          flush=True)
    start = time.time()
    best_epoch, best_loss = fit(scorer, data, split, args)
    after = evaluate(scorer, data, split)
    print(json.dumps({"event": "after", "best_epoch": best_epoch, "val_loss": best_loss, **after}), flush=True)

    provenance = {
        "recipe": "weights/python/train_view_scorer.py",
        "git_commit": git_commit(),
        "view_scorer_data": manifests,
        "scenes": len(scenes),
        "val_scenes": n_val,
        "epochs": args.epochs,
        "best_epoch": best_epoch,
        "lr": args.lr,
        "weight_decay": args.weight_decay,
        "rank_weight": args.rank_weight,
        "seed": args.seed,
        "torch": torch.__version__,
        "wall_s": round(time.time() - start, 1),
        "before": before,
        "after": after,
        "date": time.strftime("%Y-%m-%d"),
        "init": {"file": args.weights, "provenance": json.loads(meta.get("imagemanip.provenance") or "null")},
    }
    export(model, meta, args.out, provenance)
    print(json.dumps({"event": "exported", "path": args.out}), flush=True)


if __name__ == "__main__":
    main()
