"""Train imagemanip-v1 (weights/python/imagemanip_ref/model.py) on `imagemanip-sim
collect` folders with the paper's objective, and export it in the runtime's format.

    L = (L_a1 + L_a2) + L_r + 100 L_s + (L_d1 + L_d2) + L_v   (+ L_c, see below)

What each term is, and where we deviate from the paper, is in docs/TRAINING.md. The
same script runs on a 2-core CPU (the bundled default) and on a GPU (--device cuda,
larger --batch, --workers): nothing else changes.

    .venv-torch/bin/python weights/python/train.py --data data/train-128 --out runs/v1-128 --minutes 80
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from imagemanip_ref import data as collect_data  # noqa: E402
from imagemanip_ref.model import ImageManipV1, config_with, export_safetensors  # noqa: E402

MAX_DEPTH = 5.0  # the runtime's max_depth: pixels beyond are not valid
BACKGROUND, CARCASS = 0, 1  # collect's labels: 2 = moving part, 3 = handle


# --- Data ----------------------------------------------------------------------------

class Interactions(torch.utils.data.Dataset):
    """One sample per collected scene: both views, ground-truth depth, the candidate's
    pose encoding, and every interaction tried from those views (padded to the most a
    scene has, `has` marking the real ones): its contact pixel in view 1, its outcome
    and its executed rotation in view 2's camera frame. With probability `self_pair`
    (and always when view 2 is missing) view 2 is view 1 again: the runtime's "no next
    view"."""

    def __init__(self, recs, root_of, image, self_pair, seed):
        self.recs, self.root_of, self.image, self.self_pair = recs, root_of, image, self_pair
        self.rng = np.random.default_rng(seed)
        self.k = max(len(r["interactions"]) for r in recs)
        # Decoded once: PNG decoding in Python is slow, and the set fits in memory.
        self.views = [self._views(r) for r in recs]

    def _views(self, r):
        root = self.root_of[id(r)]
        out = []
        for key in ("view1", "view2"):
            v = r.get(key)
            if not v:
                out.append(None)
                continue
            rgb = collect_data.read_png(os.path.join(root, v["rgb"]))
            if rgb.shape[:2] != (self.image, self.image):
                raise ValueError(f"{root}: interaction {r['index']} {key} is {rgb.shape[:2]}, "
                                 f"the network takes {self.image}x{self.image} (collect with --image {self.image})")
            out.append({
                "rgb": rgb,
                "depth": np.load(os.path.join(root, v["depth"])).astype(np.float32),
                "labels": np.load(os.path.join(root, v["labels"])),
                "pose": np.asarray(v["pose"], np.float64).reshape(4, 4),
            })
        return out

    def __len__(self):
        return len(self.recs)

    def __getitem__(self, i):
        r = self.recs[i]
        v1, v2 = self.views[i]
        same = v2 is None or self.rng.random() < self.self_pair
        if same:
            v2 = v1
        t21 = np.linalg.inv(v2["pose"]) @ v1["pose"]
        k = self.k
        contact, success = np.full((k, 2), -1, np.int64), np.zeros(k, np.float32)
        up, fwd, has = np.zeros((k, 3), np.float32), np.zeros((k, 3), np.float32), np.zeros(k, bool)
        for j, it in enumerate(r["interactions"]):
            rot_world = np.asarray(it["action"]["rotation_rows"], np.float64).reshape(3, 3)
            rot_cam2 = v2["pose"][:3, :3].T @ rot_world  # the actor's frame: view 2's camera
            up[j], fwd[j], has[j] = rot_cam2[:, 2], rot_cam2[:, 0], True
            success[j] = float(it["outcome"]["success"])
            if it["contact_pixel"] is not None:
                contact[j] = it["contact_pixel"]
        enc = r["view2"]["encoding"] if r.get("view2") else [0.0] * 8
        return {
            "rgb1": torch.from_numpy(v1["rgb"]).permute(2, 0, 1).contiguous(),
            "rgb2": torch.from_numpy(v2["rgb"]).permute(2, 0, 1).contiguous(),
            "depth1": torch.from_numpy(v1["depth"]),
            "labels1": torch.from_numpy(v1["labels"].astype(np.int64)),
            "K": torch.tensor(r["intrinsics"], dtype=torch.float64),
            "t21": torch.from_numpy(t21),
            "contact": torch.from_numpy(contact),
            "success": torch.from_numpy(success),
            "up": torch.from_numpy(up),
            "forward": torch.from_numpy(fwd),
            "encoding": torch.tensor(enc, dtype=torch.float32),
            "real_view2": torch.tensor(not same),
            "has": torch.from_numpy(has),
        }


def load_sets(dirs, val_frac, seed, primitive=None):
    """The scenes of `dirs` (of `primitive`'s task only, when given), split into
    training and validation by seed."""
    recs, root_of, manifests = [], {}, []
    for d in dirs:
        manifest, rs = collect_data.load(d, with_images=False)
        manifests.append({"dir": d, **manifest})
        rs = [r for r in rs if primitive is None or r["task"] == primitive]
        for r in rs:
            root_of[id(r)] = d
        recs += rs
    if not recs:
        raise SystemExit(f"no scenes in {dirs}" + (f" for the {primitive} task" if primitive else ""))
    # Hold out whole seeds (one object each), the last fraction in seed order.
    recs.sort(key=lambda r: (r["seed"], r["index"]))
    n_val = max(1, int(len(recs) * val_frac))
    return recs[:-n_val], recs[-n_val:], root_of, manifests


# --- Augmentation and normalisation -------------------------------------------------

def augment(rgb, gen):
    """Colour jitter (brightness, contrast, saturation, per image) and pixel noise, on
    u8 [B, 3, H, W] -> float [0, 1]. Geometry is left alone: poses and intrinsics must
    stay true for the fusion."""
    x = rgb.float() / 255.0
    b = x.shape[0]

    def u(lo, hi):
        return torch.empty(b, 1, 1, 1, device=x.device).uniform_(lo, hi, generator=gen)

    x = x * u(0.7, 1.3)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * u(0.7, 1.3) + mean
    grey = x.mean(dim=1, keepdim=True)
    x = (x - grey) * u(0.6, 1.4) + grey
    x = x + 0.02 * torch.randn(x.shape, generator=gen, device=x.device)
    return x.clamp(0.0, 1.0)


def normalise(x01, config):
    mean = torch.tensor(config["mean"], device=x01.device).view(1, 3, 1, 1)
    std = torch.tensor(config["std"], device=x01.device).view(1, 3, 1, 1)
    return (x01 - mean) / std


# --- The spec's token-wise fusion, batched --------------------------------------------

@torch.no_grad()
def token_matches(depth, K, t21, s, min_votes):
    """As weights/python/imagemanip_ref/pipeline.py token_matches (the spec), for a
    batch: depth [B, H, W] (metres, invalid where <= 0 or >= MAX_DEPTH), K [B, 4],
    t21 [B, 4, 4] -> match [B, T] (view-2 token per view-1 token, -1 if none)."""
    b, h, w = depth.shape
    dev = depth.device
    d = depth.double()
    vv, uu = torch.meshgrid(torch.arange(h, device=dev), torch.arange(w, device=dev), indexing="ij")
    fx, fy, cx, cy = (K[:, i].view(b, 1, 1) for i in range(4))
    X = torch.stack([(uu + 0.5 - cx) / fx * d, (vv + 0.5 - cy) / fy * d, d], -1)  # B H W 3
    R, t = t21[:, :3, :3], t21[:, :3, 3]
    X2 = torch.einsum("bij,bhwj->bhwi", R, X) + t.view(b, 1, 1, 3)
    z = X2[..., 2]
    u2 = fx * X2[..., 0] / z + cx
    v2 = fy * X2[..., 1] / z + cy
    ok = (d > 0) & (d < MAX_DEPTH) & (z > 0) & (u2 >= 0) & (u2 < w) & (v2 >= 0) & (v2 < h)
    th, tw = h // s, w // s
    n_tok = th * tw
    t1 = ((vv // s) * tw + (uu // s)).expand(b, h, w)
    t2 = torch.where(ok, torch.floor(v2.clamp(0, h - 1) / s).long() * tw + torch.floor(u2.clamp(0, w - 1) / s).long(), 0)
    key = torch.arange(b, device=dev).view(b, 1, 1) * n_tok * n_tok + t1 * n_tok + t2
    counts = torch.bincount(key[ok], minlength=b * n_tok * n_tok).view(b, n_tok, n_tok)
    votes, best = counts.max(dim=2)  # first maximum: ties go to the lowest index
    return torch.where(votes >= min_votes * s * s, best, torch.full_like(best, -1))


def fuse_level(conv, f1, f2, match):
    b, c, th, tw = f1.shape
    a1, a2 = f1.flatten(2), f2.flatten(2)
    g2 = torch.gather(a2, 2, match.clamp(min=0).unsqueeze(1).expand(b, c, -1))
    fused = conv(torch.cat([a1, g2], 1).view(b, 2 * c, th, tw)).flatten(2)
    return torch.where((match >= 0).unsqueeze(1), fused, a1).view(b, c, th, tw)


# --- Rotations ------------------------------------------------------------------------

def gram_schmidt(six):
    up = F.normalize(six[..., :3], dim=-1)
    b = six[..., 3:]
    fwd = F.normalize(b - (up * b).sum(-1, keepdim=True) * up, dim=-1)
    return up, fwd


# --- One step -------------------------------------------------------------------------

def pick(maps, contact):
    """maps [B, C, H, W] at contact [B, K, 2] (row, col) -> [B, K, C]."""
    b = maps.shape[0]
    return maps[torch.arange(b, device=maps.device).unsqueeze(1), :, contact[..., 0], contact[..., 1]]


def patch(maps, contact, r=1):
    """The (2r+1)^2 pixels around each contact [B, K, 2] of channel 0, [B, K, (2r+1)^2]
    (clamped at the edge)."""
    b, _, h, w = maps.shape
    offs = torch.arange(-r, r + 1, device=maps.device)
    rows = (contact[..., 0:1] + offs.repeat_interleave(2 * r + 1)).clamp(0, h - 1)
    cols = (contact[..., 1:2] + offs.repeat(2 * r + 1)).clamp(0, w - 1)
    return maps[torch.arange(b, device=maps.device).view(b, 1, 1), 0, rows, cols]


def masked_mean(x, mask):
    return (x * mask).sum() / mask.sum().clamp(min=1)


def refined(model, feats1, feats2, match_depth, K, t21, config):
    """P2: view 2's encoder levels fused into view 1's (the spec's fusion), decoded."""
    fused = list(feats1)
    for s in config["fusion_strides"]:
        lvl = {8: 2, 16: 3, 32: 4}[s]
        match = token_matches(match_depth, K, t21, s, config["fusion_min_votes"])
        fused[lvl] = fuse_level(model.fusion[f"s{s}"], feats1[lvl], feats2[lvl], match)
    return model.decoder(fused)


def outcome_bce(logit, cp, y):
    """BCE of a map against each interaction's outcome on its contact's 3x3 pixels, [B, K]."""
    pl = patch(logit, cp)
    return F.binary_cross_entropy_with_logits(pl, y.unsqueeze(-1).expand_as(pl), reduction="none").mean(-1)


def per_view_l1(D, gt, valid):
    """Each view's mean L1 depth error over its pixels with depth, [B]."""
    return ((D[:, 0] - gt).abs() * valid).sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)


def policy_losses(model, P2, logit_a2, batch, cp, has, config, gen):
    """L_r, L_c and L_s: the actor and the critic on P2 at each labelled contact."""
    dev = P2.device
    y, hasf = batch["success"], has.float()
    # Actor: one of the proposals should match the executed rotation (successes only);
    # a two-finger hand is the same turned half a turn about its approach axis.
    f2 = pick(P2, cp)  # [B, K, F]
    n = config["num_proposals"]
    z = torch.randn(*f2.shape[:2], n, config["z_dim"], generator=gen, device=dev)
    f2n = f2.unsqueeze(2).expand(-1, -1, n, -1)
    six = model.actor(torch.cat([f2n, z], -1))
    up, fwd = gram_schmidt(six)
    up_gt, fwd_gt = batch["up"].unsqueeze(2), batch["forward"].unsqueeze(2)
    du = (up - up_gt).pow(2).sum(-1)
    dist = du + torch.minimum((fwd - fwd_gt).pow(2).sum(-1), (fwd + fwd_gt).pow(2).sum(-1))  # [B, K, n]
    pos = (y > 0.5) & has
    r = dist.min(-1).values[pos].mean() if pos.any() else dist.sum() * 0.0

    # Critic: each executed (p, R) against its outcome (Where2Act), and the paper's L_s:
    # the mean score over the proposals against the affordance at p.
    c_exec = model.critic(torch.cat([f2, batch["up"], batch["forward"]], -1))[..., 0]
    c = masked_mean(F.binary_cross_entropy_with_logits(c_exec, y, reduction="none"), hasf)
    c_prop = torch.sigmoid(model.critic(torch.cat([f2n, up.detach(), fwd.detach()], -1))[..., 0])
    a2_at = torch.sigmoid(pick(logit_a2, cp)[..., 0]).detach()
    s = masked_mean((c_prop.mean(-1) - a2_at).pow(2), hasf)
    return {"r": r, "c": c, "s": s}


def forward_losses(model, batch, config, gen, match_with_truth, train, view_label="gain", d2_no_worse=0.0):
    """The objective (docs/TRAINING.md) and its statistics. `d2_no_worse` weighs L_d2g:
    per real second view, how much D2's error exceeds that of view 1 fused with itself
    (the runtime's "no next view", detached: the term asks the fusion to use view 2
    well, never the baseline to get worse)."""
    dev = batch["rgb1"].device
    x1 = normalise(augment(batch["rgb1"], gen) if train else batch["rgb1"].float() / 255.0, config)
    x2 = normalise(augment(batch["rgb2"], gen) if train else batch["rgb2"].float() / 255.0, config)
    gt1 = batch["depth1"]
    feats1 = model.encoder(x1)
    P1 = model.decoder(feats1)
    D1 = F.softplus(model.depth_head(P1))
    logit_a1 = model.affordance_head(P1)

    feats2 = model.encoder(x2)
    match_depth = gt1 if match_with_truth else D1.detach()[:, 0]
    P2 = refined(model, feats1, feats2, match_depth, batch["K"], batch["t21"], config)
    D2 = F.softplus(model.depth_head(P2))
    logit_a2 = model.affordance_head(P2)

    L = {}
    valid = (gt1 > 0) & (gt1 < MAX_DEPTH)
    for name, D in (("d1", D1), ("d2", D2)):
        L[name] = (D[:, 0] - gt1).abs()[valid].mean()

    # Affordance: every interaction's outcome at its contact (3x3 pixels), and the
    # certain failures: pixels of geometry that cannot move (background, carcass).
    has = batch["has"] & (batch["contact"][..., 0] >= 0)  # [B, K]
    hasf = has.float()
    cp = batch["contact"].clamp(min=0)  # [B, K, 2]
    y = batch["success"]  # [B, K]
    labels = batch["labels1"]
    fixed = (labels == BACKGROUND) | (labels == CARCASS)
    bce = {}
    for name, logit in (("a1", logit_a1), ("a2", logit_a2)):
        bce[name] = outcome_bce(logit, cp, y)
        neg = F.binary_cross_entropy_with_logits(logit[:, 0][fixed], torch.zeros_like(logit[:, 0][fixed])) if fixed.any() else 0.0
        L[name] = masked_mean(bce[name], hasf) + 0.5 * neg

    L.update(policy_losses(model, P2, logit_a2, batch, cp, has, config, gen))

    # View 1 fused with itself: what the runtime does with no next view.
    P2_self = None

    def self_fused():
        nonlocal P2_self
        if P2_self is None:
            same = torch.eye(4, dtype=batch["t21"].dtype, device=dev).expand_as(batch["t21"])
            P2_self = refined(model, feats1, feats1, match_depth, batch["K"], same, config)
        return P2_self

    D2_self = None  # what the term and, in evaluation, the depth bar compare D2 with
    if d2_no_worse > 0 or not train:
        with torch.no_grad():
            D2_self = F.softplus(model.depth_head(self_fused()))
        L["d2g"] = masked_mean(F.relu(per_view_l1(D2, gt1, valid) - per_view_l1(D2_self, gt1, valid)), batch["real_view2"].float())

    def without_view2():
        return model.affordance_head(self_fused())

    with torch.no_grad():
        good, real = view_worth(view_label, logit_a1, logit_a2, bce, hasf, valid, batch["real_view2"], without_view2, cp, y)
    # Its input at run time: view 1's global feature, P1 at the contact the candidates
    # were centred on (the scene's first interaction's), the candidate's encoding.
    sc_in = torch.cat([feats1[4].mean((2, 3)), pick(P1, cp[:, :1])[:, 0], batch["encoding"]], -1).detach()
    v_logit = model.view_scorer(sc_in)[:, 0]
    L["v"] = masked_mean(F.binary_cross_entropy_with_logits(v_logit, good, reduction="none"), real.float())

    total = (L["a1"] + L["a2"]) + L["r"] + 100.0 * L["s"] + (L["d1"] + L["d2"]) + L["v"] + L["c"]
    if d2_no_worse > 0:
        total = total + d2_no_worse * L["d2g"]
    stats = {k: float(v.detach()) if torch.is_tensor(v) else float(v) for k, v in L.items()}
    with torch.no_grad():
        # In evaluation also the self-fused D2's: the issue's depth bar on the held-out scenes.
        depths = (("absrel_d1", D1), ("absrel_d2", D2)) + ((("absrel_d2_self", D2_self),) if not train else ())
        for name, D in depths:
            stats[name] = float(((D[:, 0] - gt1).abs() / gt1.clamp(min=1e-6))[valid].mean())
        stats["view_good"] = float((good * real).sum() / real.sum().clamp(min=1))
    return total, stats


def view_worth(label, logit_a1, logit_a2, bce, hasf, valid, real, without_view2, cp, y):
    """The view scorer's label and the samples it applies to.
    - "paper": 1 when the affordance's confidence |a - 0.5| rose from A1 to A2 on more
      than half of the valid pixels.
    - "gain": 1 when A2 with view 2 predicts the scene's outcomes (BCE at its labelled
      contacts) better than A2 with view 1 fused with itself, the runtime's "no next
      view": the view earned its cost on what the robot does with it. Only scenes with
      a labelled contact."""
    if label == "paper":
        c1 = (torch.sigmoid(logit_a1[:, 0]) - 0.5).abs()
        c2 = (torch.sigmoid(logit_a2[:, 0]) - 0.5).abs()
        sign = torch.where(c2 > c1, 1.0, -1.0) * valid
        return ((sign.sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)) > 0).float(), real
    labelled = hasf.sum(1) > 0
    real = real & labelled
    if not real.any():
        return torch.zeros_like(hasf[:, 0]), real
    def per_scene(b):
        return (b * hasf).sum(1) / hasf.sum(1).clamp(min=1)

    return (per_scene(bce["a2"]) < per_scene(outcome_bce(without_view2(), cp, y))).float(), real


# --- Main -----------------------------------------------------------------------------

class Progress:
    """One status line on stderr, rewritten in place, only when stderr is a terminal:
    the JSON lines on stdout stay the machine-readable record either way."""

    def __init__(self, step0):
        self.on = sys.stderr.isatty()
        self.step0, self.t0, self.shown = step0, time.time(), 0.0

    def update(self, step, horizon, wall_s, loss, limit_s):
        now = time.time()
        if not self.on or now - self.shown < 0.5:
            return
        self.shown = now
        rate = (step - self.step0) / max(now - self.t0, 1e-9)  # this run's steps per second
        left = (horizon - step) / rate if rate > 0 else float("inf")
        if limit_s:
            left = min(left, max(limit_s - wall_s, 0.0))
        eta = "?" if math.isinf(left) else f"{int(left // 60)} min {int(left % 60):02d} s"
        sys.stderr.write(f"\rstep {step}/{horizon} ({100 * step / max(horizon, 1):.0f}%), loss {loss:.3f}, "
                         f"{wall_s / 60:.1f} min so far, {eta} left  ")
        sys.stderr.flush()

    def close(self):
        if self.on:
            sys.stderr.write("\n")


def git_commit():
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout
        return out.stdout.strip() + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def collate(samples):
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def to(batch, dev):
    return {k: v.to(dev, non_blocking=True) for k, v in batch.items()}


def evaluate(model, loader, config, dev, view_label):
    """The held-out losses and statistics; leaves the model in eval mode."""
    model.eval()
    sums, n = {}, 0
    gen = torch.Generator(device=dev).manual_seed(0)
    with torch.no_grad():
        for batch in loader:
            _, st = forward_losses(model, to(batch, dev), config, gen, match_with_truth=False, train=False, view_label=view_label)
            for k, v in st.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
    return {k: v / max(n, 1) for k, v in sums.items()}


def trainable_parts(model, only):
    """The parameters an optimiser gets: all, or those of the named top-level parts
    (`--train-only fusion,actor,critic`); the rest are frozen (requires_grad off)."""
    if not only:
        return list(model.parameters())
    parts = dict(model.named_children())
    unknown = [n for n in only if n not in parts]
    if unknown:
        raise SystemExit(f"--train-only: no part {unknown} (the model has {', '.join(parts)})")
    for name, part in parts.items():
        part.requires_grad_(name in only)
    return [p for p in model.parameters() if p.requires_grad]


def part_list(text):
    """`--train-only`'s comma-separated part names; empty: every part."""
    return [n for n in text.split(",") if n]


def resume(last, model, opt, only, dev):
    """Model and optimiser from the checkpoint `last`; its step, elapsed time and init."""
    ck = torch.load(last, map_location=dev, weights_only=True)
    # The optimiser's state is per trained parameter: another part list cannot continue it.
    was = part_list(ck.get("args", {}).get("train_only", ""))
    if was != only:
        raise SystemExit(f"{last} was trained with --train-only '{','.join(was)}', "
                         f"not '{','.join(only)}': give the same parts, or another --out")
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["opt"])
    return ck["step"], ck["elapsed_s"], ck.get("init")


def train_mode(model, only):
    """Training mode for the parts being trained; frozen parts stay in eval mode, so
    their BatchNorm uses and keeps its running statistics: a frozen part computes what
    it computes at run time, bit for bit."""
    model.train()
    if only:
        for name, part in model.named_children():
            if name not in only:
                part.eval()


def load_init(model, path, dev):
    """Start from a checkpoint's weights (`last.pt`) or an exported file (a bundled
    `.safetensors`: its f16 tensors widened); returns what the provenance says of it."""
    if path.endswith(".safetensors"):
        from safetensors import safe_open
        from safetensors.torch import load_file

        sd = {k: v.float() for k, v in load_file(path, device=str(dev)).items()}
        missing, unexpected = model.load_state_dict(sd, strict=False)
        # BatchNorm's step counters are not exported; anything else missing is an error.
        missing = [k for k in missing if not k.endswith(".num_batches_tracked")]
        if missing or unexpected:
            raise SystemExit(f"--init {path}: missing {missing[:5]}, unexpected {unexpected[:5]}")
        with safe_open(path, "pt") as f:
            meta = f.metadata() or {}
        return {"file": path, "provenance": json.loads(meta.get("imagemanip.provenance") or "null")}
    ck = torch.load(path, map_location=dev, weights_only=True)
    model.load_state_dict(ck["model"])
    return {"checkpoint": path, "steps": ck["step"], "wall_s": round(ck["elapsed_s"], 1),
            "data": ck["args"]["data"], "batch": ck["args"]["batch"]}


def provenance_of(args, manifests, train_recs, n_val, step, init, only, dev, wall_s, ev):
    """What the export says of how it was made: the recipe, the data (where view 2 was
    placed included), the run's settings and its last validation."""
    return {
        "recipe": "weights/python/train.py",
        "git_commit": git_commit(),
        "data": [{k: m.get(k) for k in ("dir", "format", "episodes", "seed_base", "categories", "oracle_mix", "image",
                                    "interactions_per_scene", "tasks", "next_view_from", "next_view_from_sha256")} for m in manifests],
        "primitive": args.primitive,
        "view_label": args.view_label,
        "train_scenes": len(train_recs),
        "train_interactions": sum(len(r["interactions"]) for r in train_recs),
        "val_scenes": n_val,
        "steps": step,
        "init": init,
        "batch": args.batch,
        "lr": args.lr,
        "seed": args.seed,
        "self_pair": args.self_pair,
        "train_only": only or "all",
        "d2_no_worse": args.d2_no_worse,
        "device": str(dev),
        "torch": torch.__version__,
        "wall_s": round(wall_s, 1),
        "val": {k: round(v, 4) for k, v in ev.items()},
        "date": time.strftime("%Y-%m-%d"),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, help="collect folders (docs/DATA.md)")
    ap.add_argument("--out", required=True, help="run folder: checkpoints, losses.jsonl, the export")
    ap.add_argument("--image", type=int, default=128, help="network input (square; the data must be collected at it)")
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--steps", type=int, default=100000, help="upper bound on optimiser steps")
    ap.add_argument("--minutes", type=float, default=0.0, help="stop after this wall time (0: no limit)")
    ap.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    ap.add_argument("--threads", type=int, default=0, help="CPU threads for torch (0: all cores)")
    ap.add_argument("--workers", type=int, default=0, help="data-loader processes (0 on a 2-core CPU)")
    ap.add_argument("--self-pair", type=float, default=0.1, help="fraction of samples with view 2 = view 1")
    ap.add_argument("--primitive", choices=("push", "pull"), default=None,
                    help="train networks for this primitive on its task's scenes (the export's config names it); default one set for both")
    ap.add_argument("--view-label", choices=("gain", "paper"), default="gain",
                    help="the view scorer's label (forward_losses: view_worth)")
    ap.add_argument("--truth-match-steps", type=float, default=0.2, help="fraction of steps matching tokens with true depth")
    ap.add_argument("--train-only", default="", help="comma-separated top-level parts to train (e.g. fusion,actor,critic); the rest frozen")
    ap.add_argument("--d2-no-worse", type=float, default=0.0,
                    help="weight of L_d2g: D2 with a real view 2 no worse than view 1 fused with itself (forward_losses)")
    ap.add_argument("--val-frac", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=20)
    ap.add_argument("--eval-every", type=int, default=500)
    ap.add_argument("--ckpt-every", type=int, default=500)
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--init", default=None,
                    help="start from this checkpoint's (last.pt) or export's (.safetensors) weights: a fresh optimiser and schedule, fine-tuning")
    ap.add_argument("--export", default=None, help="write the f16 safetensors here too (default OUT/imagemanip-v1.safetensors)")
    ap.add_argument("--export-only", action="store_true", help="no training: export OUT/last.pt (validated again)")
    args = ap.parse_args()

    if args.image % 32:
        raise SystemExit(f"--image {args.image}: the network needs a multiple of 32")
    dev = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    os.makedirs(args.out, exist_ok=True)

    train_recs, val_recs, root_of, manifests = load_sets(args.data, args.val_frac, args.seed, args.primitive)
    t0 = time.time()
    train_set = Interactions(train_recs, root_of, args.image, args.self_pair, args.seed)
    val_set = Interactions(val_recs, root_of, args.image, 0.0, args.seed + 1)
    print(json.dumps({"event": "data", "train": len(train_set), "val": len(val_set), "load_s": round(time.time() - t0, 1),
                      "device": str(dev), "threads": torch.get_num_threads()}), flush=True)
    loader = torch.utils.data.DataLoader(train_set, batch_size=args.batch, shuffle=True, drop_last=True,
                                         num_workers=args.workers, collate_fn=collate, pin_memory=dev.type == "cuda")
    val_loader = torch.utils.data.DataLoader(val_set, batch_size=args.batch, collate_fn=collate)

    config = config_with(input_hw=[args.image, args.image], **({"primitive": args.primitive} if args.primitive else {}))
    model = ImageManipV1(config).to(dev)
    only = part_list(args.train_only)
    params = trainable_parts(model, only)
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=1e-4)
    step, elapsed0 = 0, 0.0
    last = os.path.join(args.out, "last.pt")
    if args.export_only and not os.path.exists(last):
        raise SystemExit(f"--export-only: no checkpoint {last}")
    resuming = (args.resume or args.export_only) and os.path.exists(last)
    init = None
    if args.init and not resuming:
        init = load_init(model, args.init, dev)
    if resuming:
        step, elapsed0, init = resume(last, model, opt, only, dev)
    # The horizon of the cosine schedule: the step bound, or the steps the time allows
    # (re-estimated as training goes).
    gen = torch.Generator(device=dev).manual_seed(args.seed + step)
    log = open(os.path.join(args.out, "losses.jsonl"), "a")
    start = time.time() - elapsed0
    horizon = args.steps
    train_mode(model, only)

    def save(path):
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                    "elapsed_s": time.time() - start, "config": config, "args": vars(args), "init": init}, path + ".tmp")
        os.replace(path + ".tmp", path)

    done = args.export_only
    progress = Progress(step)
    while not done:
        for batch in loader:
            elapsed = time.time() - start
            if args.minutes and step > 20:
                horizon = min(args.steps, int(step / elapsed * args.minutes * 60))
            if step >= horizon or (args.minutes and elapsed > args.minutes * 60):
                done = True
                break
            lr = args.lr * 0.5 * (1 + math.cos(math.pi * min(step / max(horizon, 1), 1.0)))
            for g in opt.param_groups:
                g["lr"] = lr
            truth = step < args.truth_match_steps * horizon
            loss, st = forward_losses(model, to(batch, dev), config, gen, truth, train=True, view_label=args.view_label,
                                      d2_no_worse=args.d2_no_worse)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, 5.0)
            opt.step()
            step += 1
            progress.update(step, horizon, time.time() - start, loss.item(), args.minutes * 60)
            if step % args.log_every == 0:
                rec = {"step": step, "wall_s": round(time.time() - start, 1), "lr": lr, "loss": loss.item(), **st}
                log.write(json.dumps(rec) + "\n")
                log.flush()
                print(json.dumps(rec), flush=True)
            if step % args.eval_every == 0:
                ev = evaluate(model, val_loader, config, dev, args.view_label)
                train_mode(model, only)
                rec = {"step": step, "val": ev}
                log.write(json.dumps(rec) + "\n")
                log.flush()
                print(json.dumps(rec), flush=True)
            if step % args.ckpt_every == 0:
                save(last)
    progress.close()
    if not args.export_only:
        save(last)
    ev = evaluate(model, val_loader, config, dev, args.view_label)
    log.write(json.dumps({"step": step, "val": ev, "final": True}) + "\n")
    log.close()

    wall_s = elapsed0 if args.export_only else time.time() - start
    provenance = provenance_of(args, manifests, train_recs, len(val_set), step, init, only, dev, wall_s, ev)
    out = args.export or os.path.join(args.out, "imagemanip-v1.safetensors")
    model.eval()
    export_safetensors(model.cpu(), out, trained=True, provenance=json.dumps(provenance), half=True)
    print(json.dumps({"event": "exported", "path": out, **provenance}), flush=True)


if __name__ == "__main__":
    main()
