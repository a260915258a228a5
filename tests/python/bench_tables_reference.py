#!/usr/bin/env python3
"""Reference for the `bench-tables` ratio: the projection of geometry.md
with every check, done the usual way in Python with numpy (vectorised over
all pixels of A, single process): a 3x3 least-squares plane fit per pixel
for the discontinuity test (masked normal equations, batched solve), back-
projection with K, the relative pose, behind-camera and frame checks, and
the 4-tap occlusion test with tol(Z) = t0 + k Z^2 (at least two valid
taps, every valid tap agreeing).

usage: bench_tables_reference.py DIR PAIRS T0 K
DIR holds depth{i}.npy (float32 HxW metres, NaN = none), pose{i}.npy
(world_from_camera 4x4) and k.npy; pair p is (p, p + 3) as in bench-tables.
Prints JSON: points per second and the number of visible points.
"""
import json
import os
import sys
import time

import numpy as np


def project_all(za, zb, pa, pb, k, t0, kq):
    h, w = za.shape
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    valid = np.isfinite(za) & (za > 0)
    zpad = np.pad(za, 1, constant_values=np.nan)
    offs = [(du, dv) for dv in (-1, 0, 1) for du in (-1, 0, 1)]
    zs = np.stack([zpad[1 + dv:1 + dv + h, 1 + du:1 + du + w] for du, dv in offs])
    ms = np.isfinite(zs) & (zs > 0)
    zs0 = np.where(ms, zs, 0.0).astype(np.float64)
    du = np.array([o[0] for o in offs], dtype=np.float64)[:, None, None]
    dv = np.array([o[1] for o in offs], dtype=np.float64)[:, None, None]
    m = ms.astype(np.float64)
    s_uu, s_vv, s_uv = (m * du * du).sum(0), (m * dv * dv).sum(0), (m * du * dv).sum(0)
    s_u, s_v, n = (m * du).sum(0), (m * dv).sum(0), m.sum(0)
    s_z, s_uz, s_vz = zs0.sum(0), (du * zs0).sum(0), (dv * zs0).sum(0)
    a = np.stack([np.stack([s_uu, s_uv, s_u], -1), np.stack([s_uv, s_vv, s_v], -1), np.stack([s_u, s_v, n], -1)], -2)
    b = np.stack([s_uz, s_vz, s_z], -1)
    det = np.linalg.det(a)
    ok = valid & (n >= 6) & (np.abs(det) >= 1e-12)
    coef = np.zeros((h, w, 3))
    coef[ok] = np.linalg.solve(a[ok], b[ok][..., None])[..., 0]
    z0 = np.where(valid, za, 0.0).astype(np.float64)
    tol_a = t0 + kq * z0 * z0
    fit = coef[None, ..., 0] * du + coef[None, ..., 1] * dv + coef[None, ..., 2]
    smooth = ok & np.all(~ms | (np.abs(fit - zs0) <= tol_a[None]), axis=0)
    # Back-project, move to B, project.
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    x = np.stack([(uu - cx) / fx * z0, (vv - cy) / fy * z0, z0], -1)
    b_from_a = np.linalg.inv(pb) @ pa
    xb = x @ b_from_a[:3, :3].T + b_from_a[:3, 3]
    zb_pred = xb[..., 2]
    front = smooth & (zb_pred > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ub = fx * xb[..., 0] / zb_pred + cx
        vb = fy * xb[..., 1] / zb_pred + cy
    inside = front & (ub >= 0) & (ub <= w - 1) & (vb >= 0) & (vb <= h - 1)
    ubc, vbc = np.where(inside, ub, 0), np.where(inside, vb, 0)
    x0, y0 = np.floor(ubc).astype(np.int64), np.floor(vbc).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    tol_b = t0 + kq * zb_pred * zb_pred
    count = np.zeros((h, w), dtype=np.int64)
    bad = np.zeros((h, w), dtype=bool)
    for yy, xx in ((y0, x0), (y0, x1), (y1, x0), (y1, x1)):
        zt = zb[yy, xx].astype(np.float64)
        tv = np.isfinite(zt) & (zt > 0)
        count += tv
        bad |= tv & (np.abs(zt - zb_pred) > tol_b)
    visible = inside & ~bad & (count >= 2)
    return h * w, int(visible.sum())


def main():
    d, pairs, t0, kq = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    k = np.load(os.path.join(d, "k.npy"))
    data = [(np.load(os.path.join(d, f"depth{i}.npy")), np.load(os.path.join(d, f"pose{i}.npy"))) for i in range(pairs + 3)]
    start = time.perf_counter()
    pts = vis = 0
    for p in range(pairs):
        (za, pa), (zb, pb) = data[p], data[p + 3]
        n, v = project_all(za, zb, pa, pb, k, t0, kq)
        pts += n
        vis += v
    dt = time.perf_counter() - start
    print(json.dumps({"points_per_s": pts / dt, "visible": vis, "seconds": dt}))


if __name__ == "__main__":
    main()
