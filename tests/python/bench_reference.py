#!/usr/bin/env python3
"""Reference pipeline for the `bench-pairs` ratio: the same work done the
usual way in Python with numpy (vectorised), single process.

Per pair at 640x480: sample the four augmentations with torchvision's
semantics, compose view_from_orig, draw 2048 correspondences by rejection
(vectorised batches, per-stage validity), and optionally render both views
(jitter on the original in float, inverse warp of every output pixel,
per-stage validity, bilinear sampling; no antialiasing pyramid) and encode
each as PNG (Pillow, zlib level 1, the counterpart of the image crate's
fastest setting that `bench-pairs` uses). Prints JSON: pairs/s with and
without rendering.

usage: bench_reference.py [--pairs 200] [--render-pairs 20]
"""
import argparse
import json
import math
import random
import time

import io

import numpy as np
from PIL import Image

W, H = 640, 480


def sample_view(rng):
    j = dict(order=rng.sample(range(4), 4), b=rng.uniform(0.8, 1.2), c=rng.uniform(0.8, 1.2),
             s=rng.uniform(0.8, 1.2), h=rng.uniform(-0.2, 0.2))
    ang, sc = rng.uniform(0, 359), rng.uniform(0.5, 1.0)
    hw, hh = W // 2, H // 2
    bw, bh = int(0.4 * hw) + 1, int(0.4 * hh) + 1
    end = [[rng.randrange(0, bw), rng.randrange(0, bh)], [rng.randrange(W - bw, W), rng.randrange(0, bh)],
           [rng.randrange(W - bw, W), rng.randrange(H - bh, H)], [rng.randrange(0, bw), rng.randrange(H - bh, H)]]
    start = [[0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]]
    for _ in range(10):
        area = W * H * rng.uniform(0.7, 1.0)
        r = math.exp(rng.uniform(math.log(3 / 4), math.log(4 / 3)))
        w, h = int(round(math.sqrt(area * r))), int(round(math.sqrt(area / r)))
        if 0 < w <= W and 0 < h <= H:
            top, left = rng.randrange(0, H - h + 1), rng.randrange(0, W - w + 1)
            break
    else:
        w, h, top, left = W, H, 0, 0
    t = math.radians(ang)
    R = sc * np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    c = np.array([W / 2, H / 2])
    A = np.eye(3)
    A[:2, :2] = R
    A[:2, 2] = c - R @ c
    a = []
    b = []
    for (x, y), (u, v) in zip(end, start):
        a.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        a.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        b += [u, v]
    hm = np.append(np.linalg.solve(np.array(a, float), np.array(b, float)), 1).reshape(3, 3)
    P = np.linalg.inv(hm)
    C = np.array([[W / w, 0, -left * W / w], [0, H / h, -top * H / h], [0, 0, 1]])
    return j, A, P, C, (left, top, w, h)


def apply(M, pts):
    q = pts @ M.T
    return q[:, :2] / q[:, 2:3], q[:, 2]


def inside(p, w, h):
    return (p[:, 0] >= 0.5) & (p[:, 0] <= w - 0.5) & (p[:, 1] >= 0.5) & (p[:, 1] <= h - 0.5)


def valid_chain(view, p):
    _, A, P, C, (l, t, w, h) = view
    ok = inside(p, W, H)
    a, _ = apply(A, np.hstack([p, np.ones((len(p), 1))]))
    ok &= inside(a, W, H)
    b, wb = apply(P, np.hstack([a, np.ones((len(a), 1))]))
    ok &= (wb > 0) & (b[:, 0] >= l + 0.5) & (b[:, 0] <= l + w - 0.5) & (b[:, 1] >= t + 0.5) & (b[:, 1] <= t + h - 0.5)
    c, _ = apply(C, np.hstack([b, np.ones((len(b), 1))]))
    ok &= inside(c, W, H)
    return ok, c


def correspondences(rng_np, v1, v2, n=2048):
    M1 = v1[3] @ v1[2] @ v1[1]
    M1i = np.linalg.inv(M1)
    rows = []
    got = 0
    seen = np.zeros(W * H, bool)
    for _ in range(40):
        k = rng_np.integers(0, W * H, 8192)
        k = k[~seen[k]]
        k = np.unique(k)
        seen[k] = True
        q = np.stack([k % W + 0.5, k // W + 0.5, np.ones(len(k))], 1)
        p, _ = apply(M1i, q)
        ok1, _ = valid_chain(v1, p)
        ok2, c2 = valid_chain(v2, p)
        ok = ok1 & ok2
        rows.append(np.hstack([q[ok, :2] - 0.5, c2[ok] - 0.5, p[ok] - 0.5]))
        got += ok.sum()
        if got >= n:
            break
    return np.vstack(rows)[:n].astype(np.float32)


def gray(x):
    return 0.2989 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]


def hue_shift(x, f):
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    maxc, minc = x.max(-1), x.min(-1)
    v = maxc
    cr = maxc - minc
    s = cr / np.where(maxc == minc, 1, maxc)
    crd = np.where(maxc == minc, 1, cr)
    rc, gc, bc = (maxc - r) / crd, (maxc - g) / crd, (maxc - b) / crd
    h = np.where(maxc == r, bc - gc, 0) + np.where((maxc == g) & (maxc != r), 2 + rc - bc, 0) + \
        np.where((maxc != g) & (maxc != r), 4 + gc - rc, 0)
    h = ((h / 6 + 1) % 1 + f) % 1
    i = np.floor(h * 6)
    ff = h * 6 - i
    i = i.astype(int) % 6
    p, q, t = np.clip(v * (1 - s), 0, 1), np.clip(v * (1 - s * ff), 0, 1), np.clip(v * (1 - s * (1 - ff)), 0, 1)
    sel = [np.stack(z, -1) for z in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))]
    out = np.zeros_like(x)
    for k in range(6):
        out[i == k] = sel[k][i == k]
    return out


def render(img, view):
    j, A, P, C, _ = view
    x = img.copy()
    for op in j["order"]:
        if op == 0:
            x = np.clip(x * j["b"], 0, 1)
        elif op == 1:
            x = np.clip(j["c"] * x + (1 - j["c"]) * gray(x).mean(), 0, 1)
        elif op == 2:
            x = np.clip(j["s"] * x + (1 - j["s"]) * gray(x)[..., None], 0, 1)
        else:
            x = hue_shift(x, j["h"])
    M = C @ P @ A
    uu, vv = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    q = np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)], 1)
    p, _ = apply(np.linalg.inv(M), q)
    ok, _ = valid_chain(view, p)
    px, py = np.clip(p[:, 0] - 0.5, 0, W - 1.001), np.clip(p[:, 1] - 0.5, 0, H - 1.001)
    x0, y0 = px.astype(int), py.astype(int)
    fx, fy = (px - x0)[:, None], (py - y0)[:, None]
    out = (x[y0, x0] * (1 - fx) * (1 - fy) + x[y0, x0 + 1] * fx * (1 - fy) + x[y0 + 1, x0] * (1 - fx) * fy
           + x[y0 + 1, x0 + 1] * fx * fy)
    out[~ok] = 0
    return (out.reshape(H, W, 3) * 255 + 0.5).astype(np.uint8)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--render-pairs", type=int, default=20)
    a = ap.parse_args()
    rng, rng_np = random.Random(0), np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack([np.sin(xx * 0.07) * 0.35 + 0.5, np.cos(yy * 0.05) * 0.35 + 0.5, ((xx ^ yy) & 63) / 63.0], -1)
    t = time.perf_counter()
    for _ in range(a.pairs):
        correspondences(rng_np, sample_view(rng), sample_view(rng))
    plain = a.pairs / (time.perf_counter() - t)
    t = time.perf_counter()
    for _ in range(a.render_pairs):
        v1, v2 = sample_view(rng), sample_view(rng)
        correspondences(rng_np, v1, v2)
        for v in (v1, v2):
            buf = io.BytesIO()
            Image.fromarray(render(img, v)).save(buf, "PNG", compress_level=1)
    rendered = a.render_pairs / (time.perf_counter() - t)
    print(json.dumps({"pairs_per_s": plain, "pairs_per_s_rendered": rendered, "numpy": np.__version__,
                      "pillow": Image.__version__}))


if __name__ == "__main__":
    main()
