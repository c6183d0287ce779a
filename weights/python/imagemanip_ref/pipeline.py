"""The whole imagemanip-v1 pipeline as the oracle computes it, following
../shared/spec/model-v1.md section by section: the networks in onnxruntime (oracle.py),
everything geometric in numpy, in float64 except where the network's f32 values enter.

Conventions (spec): camera frames OpenCV (x right, y down, z forward), world = robot
base (z up); depth along camera z in metres; pixel centres at integer + 0.5; poses
are T_world_camera, 4x4.

  python -m imagemanip_ref.pipeline --weights W --image1 I1.npy --image2 I2.npy \\
      --intrinsics fx,fy,cx,cy --pose1 16 numbers --pose2 16 numbers \\
      [--z Z.npy | --seed N] [--max-depth 5] --out OUT.safetensors

I1 and I2 are u8 RGB [H, W, 3] of any size (intrinsics are for that size); OUT holds
every intermediate (see `run_pipeline`).
"""

import argparse

import numpy as np
from safetensors.numpy import save_file

from . import oracle

WORLD_UP = np.array([0.0, 0.0, 1.0])


# --- Input ------------------------------------------------------------------------

def resize_bilinear(img, out_h, out_w):
    """Bilinear resize of an [H, W, C] array with pixel centres at +0.5 (output pixel
    centre (i + 0.5) maps to input (i + 0.5) * in / out); samples clamped to the edge."""
    in_h, in_w = img.shape[:2]
    img = img.astype(np.float64)

    def axis(n_out, n_in):
        src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        src = np.clip(src, 0.0, n_in - 1)
        i0 = np.floor(src).astype(int)
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, src - i0

    y0, y1, fy = axis(out_h, in_h)
    x0, x1, fx = axis(out_w, in_w)
    top = img[y0][:, x0] * (1 - fx)[None, :, None] + img[y0][:, x1] * fx[None, :, None]
    bot = img[y1][:, x0] * (1 - fx)[None, :, None] + img[y1][:, x1] * fx[None, :, None]
    return top * (1 - fy)[:, None, None] + bot * fy[:, None, None]


def preprocess(rgb_u8, K, config):
    """u8 RGB [H, W, 3] of any size -> normalised float32 [3, h, w] and K for it."""
    if rgb_u8.dtype != np.uint8 or rgb_u8.ndim != 3 or rgb_u8.shape[2] != 3:
        raise ValueError(f"image is {rgb_u8.dtype} {rgb_u8.shape}, expected u8 [H, W, 3]")
    h, w = config["input_hw"]
    H, W = rgb_u8.shape[:2]
    x = resize_bilinear(rgb_u8, h, w) / 255.0
    x = (x - np.array(config["mean"])) / np.array(config["std"])
    sx, sy = w / W, h / H
    fx, fy, cx, cy = K
    return x.transpose(2, 0, 1).astype(np.float32), (fx * sx, fy * sy, cx * sx, cy * sy)


# --- Geometry ---------------------------------------------------------------------

def unproject(v, u, d, K):
    """Pixel (row v, column u), its centre at (u + 0.5, v + 0.5), depth d -> camera point."""
    fx, fy, cx, cy = K
    return np.array([(u + 0.5 - cx) / fx * d, (v + 0.5 - cy) / fy * d, d], dtype=np.float64)


def valid_mask(D, max_depth):
    return np.isfinite(D) & (D < max_depth)


def argmax_valid(A, valid):
    """Row-major argmax of A over valid pixels; ties go to the lowest index."""
    if not valid.any():
        raise ValueError("no valid pixel")
    flat = np.where(valid, A, -np.inf).ravel()
    i = int(np.argmax(flat))  # numpy returns the first maximum
    return divmod(i, A.shape[1])


def normal_at(D, K, v, u):
    """Cross product of the central differences of unprojected neighbours (+-1 px,
    clamped at the border), oriented towards the camera; camera frame."""
    h, w = D.shape
    P = lambda vv, uu: unproject(vv, uu, float(D[vv, uu]), K)  # noqa: E731
    du = P(v, min(u + 1, w - 1)) - P(v, max(u - 1, 0))
    dv = P(min(v + 1, h - 1), u) - P(max(v - 1, 0), u)
    n = np.cross(du, dv)
    norm = np.linalg.norm(n)
    if not norm > 1e-12:
        raise ValueError("degenerate surface normal")
    n /= norm
    X = P(v, u)
    return -n if n @ X > 0 else n


def cell_centres(lo, hi, cells):
    step = (hi - lo) / cells
    return [np.radians(lo + (i + 0.5) * step) for i in range(cells)]


def candidates(X1, n1, R1, config):
    """The next-view candidates around the contact point X1 (world) with normal n1
    (world); R1 is view 1's camera rotation (world from camera). Row-major: altitude
    outer, azimuth inner, both ascending. Returns (poses [N, 4, 4] world from camera,
    encodings [N, 8], azimuths, altitudes)."""
    g = config["view_grid"]
    n = n1
    h = np.cross(WORLD_UP, n)
    if np.linalg.norm(h) < 1e-3:
        h = R1[:, 0].copy()
    h /= np.linalg.norm(h)
    v = np.cross(n, h)
    d = 0.5 * (g["distance_m"][0] + g["distance_m"][1])
    poses, enc, azs, alts = [], [], [], []
    for alt in cell_centres(*g["altitude_deg"], g["cells"][1]):
        for az in cell_centres(*g["azimuth_deg"], g["cells"][0]):
            direction = np.cos(alt) * (np.cos(az) * n + np.sin(az) * h) + np.sin(alt) * v
            C = X1 + d * direction
            z = X1 - C
            z /= np.linalg.norm(z)
            y = -WORLD_UP + (WORLD_UP @ z) * z
            y /= np.linalg.norm(y)
            x = np.cross(y, z)
            T = np.eye(4)
            T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, C
            poses.append(T)
            e = np.concatenate([R1.T @ (C - X1) / d, [d], [np.sin(az), np.cos(az), np.sin(alt), np.cos(alt)]])
            enc.append(e)
            azs.append(az)
            alts.append(alt)
    return np.array(poses), np.array(enc), np.array(azs), np.array(alts)


def leaky(x, s):
    return np.where(x >= 0, x, s * x)


def mlp(x, weights, names, acts, slope):
    for n, a in zip(names, acts):
        x = x @ weights[f"{n}.weight"].astype(np.float64).T + weights[f"{n}.bias"]
        if a == "leaky":
            x = leaky(x, slope)
        elif a == "sigmoid":
            x = 1.0 / (1.0 + np.exp(-x))
    return x


def token_matches(D1, valid, K, T_21, s, min_votes):
    """For level stride s: each view-1 token's matched view-2 token (row-major index,
    -1 if none) and its vote count. Every valid view-1 pixel is unprojected with D1,
    moved by T_21 and projected; it votes when in front of camera 2 and inside the image."""
    h, w = D1.shape
    fx, fy, cx, cy = K
    vv, uu = np.mgrid[0:h, 0:w]
    d = D1.astype(np.float64)
    X = np.stack([(uu + 0.5 - cx) / fx * d, (vv + 0.5 - cy) / fy * d, d], -1)
    X2 = X @ T_21[:3, :3].T + T_21[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        u2 = fx * X2[..., 0] / X2[..., 2] + cx
        v2 = fy * X2[..., 1] / X2[..., 2] + cy
    votes_ok = valid & (X2[..., 2] > 0) & (u2 >= 0) & (u2 < w) & (v2 >= 0) & (v2 < h)
    th, tw = h // s, w // s
    t1 = (vv // s) * tw + (uu // s)
    t2 = np.zeros_like(t1)
    t2[votes_ok] = (np.floor(v2[votes_ok] / s).astype(int)) * tw + np.floor(u2[votes_ok] / s).astype(int)
    counts = np.zeros((th * tw, th * tw), dtype=np.int64)
    np.add.at(counts, (t1[votes_ok], t2[votes_ok]), 1)
    best = counts.argmax(axis=1)  # first maximum: ties go to the lowest index
    n = counts[np.arange(th * tw), best]
    match = np.where(n >= min_votes * s * s, best, -1)
    return match, n


def fuse(f1, f2, match, weights, s):
    """Matched tokens: 1x1 conv [f1; f2] -> C with bias (fusion.s{s}); unmatched keep f1."""
    c, th, tw = f1.shape
    W = weights[f"fusion.s{s}.weight"].reshape(c, 2 * c).astype(np.float64)
    b = weights[f"fusion.s{s}.bias"].astype(np.float64)
    a1 = f1.reshape(c, -1).astype(np.float64)
    a2 = f2.reshape(c, -1).astype(np.float64)
    out = a1.copy()
    m = match >= 0
    out[:, m] = W @ np.concatenate([a1[:, m], a2[:, match[m]]], 0) + b[:, None]
    return out.reshape(c, th, tw).astype(np.float32)


def gram_schmidt(six):
    a, b = six[:, :3], six[:, 3:]
    up = a / np.linalg.norm(a, axis=1, keepdims=True)
    fwd = b - (up * b).sum(1, keepdims=True) * up
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    left = np.cross(up, fwd)
    return up, fwd, left


# --- The pipeline -----------------------------------------------------------------

def run_pipeline(config, weights, rgb1, rgb2, K, pose1, pose2, z, max_depth=5.0):
    """Every intermediate of the spec, as a dict of arrays."""
    slope = config["leaky_slope"]
    enc = oracle.session(oracle.build(config, weights, "encoder"))
    dec = oracle.session(oracle.build(config, weights, "decoder"))
    x1, Kn = preprocess(rgb1, K, config)
    x2, _ = preprocess(rgb2, K, config)
    L1 = oracle.run(enc, {"image": x1})
    m1 = oracle.run(dec, L1)
    D1, A1, P1 = m1["D"][0], m1["A"][0], m1["P"]
    valid1 = valid_mask(D1, max_depth)
    v1, u1 = argmax_valid(A1, valid1)
    R1, t1 = pose1[:3, :3], pose1[:3, 3]
    X1c = unproject(v1, u1, float(D1[v1, u1]), Kn)
    n1c = normal_at(D1, Kn, v1, u1)
    X1, n1 = R1 @ X1c + t1, R1 @ n1c
    cand, encs, azs, alts = candidates(X1, n1, R1, config)
    feat = np.concatenate([L1["s32"].reshape(512, -1).mean(1), P1[:, v1, u1]])
    sc_in = np.concatenate([np.repeat(feat[None], len(encs), 0), encs], 1)
    scores = mlp(sc_in, weights, ["view_scorer.0", "view_scorer.2", "view_scorer.4"], ["leaky", "leaky", "sigmoid"], slope)[:, 0]
    best_view = int(np.argmax(scores))
    # View 2 at the pose actually measured.
    T_21 = np.linalg.inv(pose2) @ pose1
    L2 = oracle.run(enc, {"image": x2})
    fused = dict(L1)
    out = {}
    for s in config["fusion_strides"]:
        lvl = f"s{s}"
        match, votes = token_matches(D1, valid1, Kn, T_21, s, config["fusion_min_votes"])
        fused[lvl] = fuse(L1[lvl], L2[lvl], match, weights, s)
        out[f"matches_{lvl}"], out[f"votes_{lvl}"] = match.astype(np.int64), votes.astype(np.int64)
    m2 = oracle.run(dec, fused)
    D2, A2, P2 = m2["D"][0], m2["A"][0], m2["P"]
    v, u = argmax_valid(A2, valid_mask(D2, max_depth))
    Xc = unproject(v, u, float(D2[v, u]), Kn)
    X = R1 @ Xc + t1
    f = P2[:, v, u].astype(np.float64)
    six = mlp(np.concatenate([np.repeat(f[None], len(z), 0), z], 1), weights, ["actor.0", "actor.2"], ["leaky", None], slope)
    up, fwd, left = gram_schmidt(six)
    crit = mlp(np.concatenate([np.repeat(f[None], len(z), 0), up, fwd], 1), weights, ["critic.0", "critic.2"], ["leaky", "sigmoid"], slope)[:, 0]
    best = int(np.argmax(crit))
    R2 = pose2[:3, :3]  # the orientation is in view 2's camera frame
    R = R2 @ np.stack([fwd[best], left[best], up[best]], 1)
    out.update({
        "D1": D1, "A1": A1, "p1": np.array([v1, u1]), "X1": X1, "n1": n1,
        "candidate_poses": cand, "candidate_encodings": encs, "candidate_scores": scores, "best_view": np.array([best_view]),
        "D2": D2, "A2": A2, "p": np.array([v, u]), "X": X,
        "proposals": six, "proposal_scores": crit, "best_proposal": np.array([best]),
        "action_point": X, "action_rotation": R, "action_score": np.array([crit[best]]),
        "intrinsics_net": np.array(Kn),
        "x1": x1, "x2": x2,
    })
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--image1", required=True)
    ap.add_argument("--image2", required=True)
    ap.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy for the images' own size")
    ap.add_argument("--pose1", required=True, help="T_world_camera1, 16 numbers row-major")
    ap.add_argument("--pose2", required=True, help="T_world_camera2 as measured, 16 numbers row-major")
    ap.add_argument("--z", help="proposal noise, .npy [num_proposals, z_dim]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-depth", type=float, default=5.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    config, weights = oracle.load_weights(a.weights)
    K = tuple(float(v) for v in a.intrinsics.split(","))
    pose = lambda s: np.array([float(v) for v in s.split(",")]).reshape(4, 4)  # noqa: E731
    z = np.load(a.z) if a.z else np.random.default_rng(a.seed).standard_normal((config["num_proposals"], config["z_dim"]))
    out = run_pipeline(config, weights, np.load(a.image1), np.load(a.image2), K, pose(a.pose1), pose(a.pose2), z, a.max_depth)
    save_file({k: np.ascontiguousarray(v) for k, v in out.items()}, a.out)


if __name__ == "__main__":
    main()
