#!/usr/bin/env python3
"""Golden data from torchvision itself, for the augmentation geometry and the
colour jitter of `views/src/aug.rs` and `views/src/render.rs`
(formulas: `shared/design/augmentations.md`).

Run by hand, where torch and torchvision are installed; never in CI (they
are deliberately not in `tests/python/requirements.txt`: several GB).
Written against torch 2.15.0 / torchvision 0.29.2 (CPU is enough), e.g. in a
throwaway venv outside the repository:

    python3 -m venv /work/tv-venv
    /work/tv-venv/bin/pip install torch torchvision
    /work/tv-venv/bin/python tests/python/make_torchvision_golden.py geometry \
        --params views.json --out tests/fixtures/torchvision_golden.json

Modes
-----
geometry  --params VIEWS.json --out GOLDEN.json [--grid 16x12] [--random 200]
          [--seed 0] [--dtype float32|float64] [--npz FULL.npz]

    VIEWS.json is a list (or {"cases": [...]}) of
    {"width": W, "height": H, "view": <ViewParams JSON as serialised by
    aug.rs: jitter, affine, perspective, crop>}. For each case a float
    coordinate image of the original W x H is built with three channels:
    u_cont and v_cont of every pixel centre (x + 0.5, y + 0.5) and ones.
    It goes through, each stage only if its "applied" is true,

      F.affine(angle, translate, scale, shear, BILINEAR, fill=0)
      F.perspective(startpoints, endpoints, BILINEAR, fill=0)
      F.resized_crop(top, left, height, width, size, BILINEAR, antialias=False)

    exactly with the stored parameters. One exception, to follow aug.rs: a
    crop with "applied": false whose "size" differs from the input size is
    still a resize to "size" (aug.rs scales to crop.size whether or not the
    crop was applied), done as F.resize(size, BILINEAR, antialias=False);
    the case records it as "crop_mode": "resize_only".

    The ones channel is warped with the coordinates, so after the three
    stages it is 1 where every bilinear tap of every stage was a real pixel
    and < 1 where some tap touched fill. (torchvision's own fill blending,
    img * mask + (1 - mask) * fill, also scales the coordinate channels by
    its per-stage mask, so they are meaningful only where our mask is 1.)

    GOLDEN.json gets, per case, for a deterministic subsample of output
    pixels (a G x R grid, default 16 x 12, plus N distinct pseudo-random
    pixels, default 200, drawn with a self-contained splitmix64 seeded from
    (seed, case index), so the set does not depend on the numpy or torch
    version), in columns:

      u, v          the output pixel, idx (integers)
      orig_u/orig_v the warped coordinate channels converted to idx
                    (cont - 0.5): where that view pixel came from in the
                    original; null where status is "edge" or "fill"
      mask          the warped ones channel
      status        "valid"     mask >= 1 - 1e-6: every tap of every stage
                                was a real pixel; orig_u/orig_v are exact
                                (up to float32 and the resampling below)
                    "near_edge" 0.999 <= mask < 1 - 1e-6: valid by the
                                0.999 rule, but torchvision's fill blending
                                has scaled the coordinates by its mask, so
                                they are biased (about (1 - mask) * |u| px):
                                do not use them for 1e-3 px comparisons
                    "edge"      0 < mask < 0.999: touches fill, invalid
                    "fill"      mask == 0 exactly: clearly fill
      clamped       true where the resize of the crop stage clamped the
                    source position at the crop window's edge (torchvision
                    crops first, then interpolates with edge clamping, so in
                    the outermost output row/column of an enlarged crop the
                    coordinate is the crop edge's, not the homography's)

    torchvision resamples three times, so in the crop stage it linearly
    interpolates the (projective, not linear) coordinate map left by the
    perspective: even on "valid", unclamped pixels the golden values differ
    from the composed homography by that interpolation error, which shrinks
    with the image size (measured with torchvision 0.29.2, float32: up to
    ~5e-3 px at 97 x 61, 1.4e-3 px at 320 x 240, 4.5e-4 px at 640 x 480).
    Use 640 x 480 or larger for 1e-3 px comparisons.

    --npz also writes the full warped channels of every case (u_K, v_K,
    mask_K, idx convention for u/v) for debugging.

jitter    --image IN.png --params P.json --out OUT.png [--npy OUT.npy]
          [--quantize round|torchvision] [--case K]

    Replays the colour jitter: IN.png (rgb8) -> float [0, 1] (x / 255, as
    F.convert_image_dtype) -> F.adjust_brightness / adjust_contrast /
    adjust_saturation / adjust_hue in the stored "order" (0 brightness,
    1 contrast, 2 saturation, 3 hue), only if "applied". P.json may be a
    Jitter object, a ViewParams object (its "jitter"), a case as above, or
    a list of cases (--case picks one, default 0). Writes the float result
    (H x W x 3, float32) to --npy and an rgb8 PNG to --out, quantised by
    round(x * 255) (what render.rs does) or, with --quantize torchvision,
    by F.convert_image_dtype(x, uint8) (trunc(x * 255.999)).

views     --image IN.png --params CASES.json --out-dir DIR [--size 160x120]
          [--input-out DIR/view_input.png] [--prefix view_tv_]

    Full-view replay, what a user does with a pair's stored parameters:
    IN.png (rgb8; first box-downscaled to --size with Pillow if given, and
    then written to --input-out) -> float [0, 1] -> the colour jitter as in
    "jitter" -> affine -> perspective -> resized crop as in "geometry", all
    through torchvision.transforms.v2.functional (BILINEAR, fill=0,
    antialias=True, which only matters where a crop shrinks), with the
    parameters of every case of CASES.json (sized for the image, e.g. from
    `preprocess aug-sample --width 160 --height 120`). A ones channel is
    warped along with the colour. Writes DIR/<prefix>K.png as RGBA: RGB the
    view rounded to rgb8 (round(x * 255)), alpha 255 where the ones channel
    is exactly 1 (no tap of any stage touched fill), else 0. Also prints,
    per case, the agreement of v2 with the v1 functional API (PSNR).

selftest  [--trials 40] [--seed 0]

    Checks the design document's formulas against torchvision directly:
    draws parameters with torchvision's own RandomAffine / RandomPerspective
    / RandomResizedCrop.get_params, warps coordinate images as in
    "geometry", and compares with the composed homography written from
    shared/design/augmentations.md (numpy, float64); compares torchvision's
    mask with the document's per-stage validity rule and with a stricter
    rule that checks every bilinear tap of every stage (tap_valid below);
    then compares ColorJitter's adjust_* with the document's jitter
    formulas. Prints a summary per image size; exits 1 if, at 640 x 480,
    the geometry disagrees by more than 1e-3 px on valid
    (mask == 1), unclamped pixels, or the jitter by more than 1e-4.
"""
import argparse
import colorsys
import json
import math
import sys

import numpy as np
import torch
import torchvision
import torchvision.transforms.functional as F
from torchvision.transforms import InterpolationMode, RandomAffine, RandomPerspective, RandomResizedCrop

BILINEAR = InterpolationMode.BILINEAR
MASK_VALID = 0.999  # below: touches fill (invalid)
MASK_EXACT = 1.0 - 1e-6  # at or above: no tap of any stage touched fill
MASK64 = (1 << 64) - 1


# --------------------------------------------------------------------------
# deterministic sampling of output pixels


class SplitMix64:
    """A tiny portable generator (so the sample set is the same everywhere)."""

    def __init__(self, seed):
        self.state = seed & MASK64

    def next(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    def below(self, n):
        """Uniform in [0, n) (rejection, unbiased)."""
        limit = (1 << 64) - ((1 << 64) % n)
        while True:
            x = self.next()
            if x < limit:
                return x % n


def sample_pixels(w, h, grid, n_random, seed, case_index):
    gx, gy = grid
    pts = []
    seen = set()
    for j in range(gy):
        for i in range(gx):
            p = (min(w - 1, int((i + 0.5) * w / gx)), min(h - 1, int((j + 0.5) * h / gy)))
            if p not in seen:
                seen.add(p)
                pts.append(p)
    rng = SplitMix64((seed * 0x100000001B3) ^ (case_index + 1) * 0x9E3779B97F4A7C15)
    want = min(n_random, w * h - len(pts))
    added = 0
    while added < want:
        k = rng.below(w * h)
        p = (k % w, k // w)
        if p in seen:
            continue
        seen.add(p)
        pts.append(p)
        added += 1
    return pts


# --------------------------------------------------------------------------
# the torchvision replay of one view


def coordinate_image(w, h, dtype):
    img = torch.empty(3, h, w, dtype=torch.float64)
    img[0] = (torch.arange(w, dtype=torch.float64) + 0.5).view(1, w)
    img[1] = (torch.arange(h, dtype=torch.float64) + 0.5).view(h, 1)
    img[2] = 1.0
    return img.to(dtype)


def warp_view(img, view, w, h, antialias=False):
    """affine -> perspective -> resized crop, each only if applied, exactly
    with the stored parameters. Returns (image, stages, crop_mode)."""
    c = img.shape[-3]
    fill = [0.0] * c
    stages = []
    a = view["affine"]
    if a["applied"]:
        img = F.affine(
            img,
            angle=float(a["angle"]),
            translate=[int(t) for t in a["translate"]],
            scale=float(a["scale"]),
            shear=[float(s) for s in a["shear"]],
            interpolation=BILINEAR,
            fill=fill,
        )
        stages.append("affine")
    p = view["perspective"]
    if p["applied"]:
        img = F.perspective(
            img,
            [[int(x), int(y)] for x, y in p["startpoints"]],
            [[int(x), int(y)] for x, y in p["endpoints"]],
            interpolation=BILINEAR,
            fill=fill,
        )
        stages.append("perspective")
    cr = view["crop"]
    size = [int(cr["size"][0]), int(cr["size"][1])]
    if cr["applied"]:
        img = F.resized_crop(
            img, int(cr["top"]), int(cr["left"]), int(cr["height"]), int(cr["width"]), size,
            interpolation=BILINEAR, antialias=antialias,
        )
        stages.append("crop")
        crop_mode = "resized_crop"
    elif size != [h, w]:
        img = F.resize(img, size, interpolation=BILINEAR, antialias=antialias)
        stages.append("resize")
        crop_mode = "resize_only"
    else:
        crop_mode = "none"
    return img, stages, crop_mode


def crop_window(view, w, h):
    """(top, left, height, width, size) of the crop stage as aug.rs sees it."""
    cr = view["crop"]
    if cr["applied"]:
        return int(cr["top"]), int(cr["left"]), int(cr["height"]), int(cr["width"]), cr["size"]
    return 0, 0, h, w, cr["size"]


def clamped_mask(view, w, h):
    """Output pixels whose resize source lies outside the crop window's pixel
    centres (interpolate clamps there): [Hout, Wout] bool."""
    top, left, ch, cw, size = crop_window(view, w, h)
    oh, ow = int(size[0]), int(size[1])
    eps = 1e-9
    sx = (np.arange(ow) + 0.5) * (cw / ow)  # cont, relative to the window
    sy = (np.arange(oh) + 0.5) * (ch / oh)
    cx = (sx < 0.5 - eps) | (sx > cw - 0.5 + eps)
    cy = (sy < 0.5 - eps) | (sy > ch - 0.5 + eps)
    return cy[:, None] | cx[None, :]


def status_of(m):
    if m == 0.0:
        return "fill"
    if m < MASK_VALID:
        return "edge"
    if m < MASK_EXACT:
        return "near_edge"
    return "valid"


def parse_grid(s):
    a, b = s.lower().split("x")
    return int(a), int(b)


def load_cases(path):
    with open(path) as f:
        data = json.load(f)
    if isinstance(data, dict) and "cases" in data:
        data = data["cases"]
    if isinstance(data, dict):
        data = [data]
    return data


def versions():
    return {"torch": torch.__version__, "torchvision": torchvision.__version__, "numpy": np.__version__}


def cmd_geometry(args):
    dtype = {"float32": torch.float32, "float64": torch.float64}[args.dtype]
    grid = parse_grid(args.grid)
    cases = load_cases(args.params)
    out_cases = []
    full = {}
    for k, case in enumerate(cases):
        w, h, view = int(case["width"]), int(case["height"]), case["view"]
        out, stages, crop_mode = warp_view(coordinate_image(w, h, dtype), view, w, h)
        out = out.to(torch.float64).numpy()
        oh, ow = out.shape[-2:]
        clamp = clamped_mask(view, w, h)
        cols = {key: [] for key in ("u", "v", "orig_u", "orig_v", "mask", "status", "clamped")}
        for (x, y) in sample_pixels(ow, oh, grid, args.random, args.seed, k):
            m = float(out[2, y, x])
            st = status_of(m)
            cols["u"].append(x)
            cols["v"].append(y)
            cols["mask"].append(m)
            cols["status"].append(st)
            cols["clamped"].append(bool(clamp[y, x]))
            if st in ("valid", "near_edge"):
                cols["orig_u"].append(float(out[0, y, x]) - 0.5)
                cols["orig_v"].append(float(out[1, y, x]) - 0.5)
            else:
                cols["orig_u"].append(None)
                cols["orig_v"].append(None)
        mask = out[2]
        out_cases.append({
            "index": k,
            "width": w,
            "height": h,
            "output_size": [int(oh), int(ow)],
            "view": view,
            "stages": stages,
            "crop_mode": crop_mode,
            "counts": {
                "valid": int((mask >= MASK_EXACT).sum()),
                "near_edge": int(((mask >= MASK_VALID) & (mask < MASK_EXACT)).sum()),
                "edge": int(((mask > 0) & (mask < MASK_VALID)).sum()),
                "fill": int((mask == 0).sum()),
            },
            "samples": cols,
        })
        if args.npz:
            full[f"u_{k}"] = (out[0] - 0.5).astype(np.float32)
            full[f"v_{k}"] = (out[1] - 0.5).astype(np.float32)
            full[f"mask_{k}"] = out[2].astype(np.float32)
    doc = {
        "generator": "tests/python/make_torchvision_golden.py geometry",
        "versions": versions(),
        "dtype": args.dtype,
        "convention": "u, v, orig_u, orig_v in idx (pixel centre at integers; cont = idx + 0.5)",
        "calls": "F.affine(BILINEAR, fill=0) -> F.perspective(BILINEAR, fill=0) -> "
                 "F.resized_crop(BILINEAR, antialias=False), each only if applied",
        "mask_thresholds": {"edge_below": MASK_VALID, "exact_from": MASK_EXACT},
        "sampling": {"grid": list(grid), "random": args.random, "seed": args.seed, "generator": "splitmix64"},
        "cases": out_cases,
    }
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    if args.npz:
        np.savez_compressed(args.npz, **full)
    print(f"{len(out_cases)} cases -> {args.out}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------
# colour jitter replay


def jitter_params(obj, case_index):
    if isinstance(obj, dict) and "cases" in obj:
        obj = obj["cases"]
    if isinstance(obj, list):
        obj = obj[case_index]
    if "view" in obj:
        obj = obj["view"]
    if "jitter" in obj:
        obj = obj["jitter"]
    return obj


def apply_jitter(img, j):
    """img: float [3, H, W] in [0, 1]; torchvision's adjust_* in j's order."""
    if not j["applied"]:
        return img
    for op in j["order"]:
        op = int(op)
        if op == 0:
            img = F.adjust_brightness(img, float(j["brightness"]))
        elif op == 1:
            img = F.adjust_contrast(img, float(j["contrast"]))
        elif op == 2:
            img = F.adjust_saturation(img, float(j["saturation"]))
        elif op == 3:
            img = F.adjust_hue(img, float(j["hue"]))
        else:
            raise ValueError(f"unknown jitter op {op}")
    return img


def cmd_jitter(args):
    from PIL import Image

    with open(args.params) as f:
        j = jitter_params(json.load(f), args.case)
    rgb8 = F.pil_to_tensor(Image.open(args.image).convert("RGB"))  # uint8 [3, H, W]
    img = F.convert_image_dtype(rgb8, torch.float32)  # x / 255
    out = apply_jitter(img, j)
    if args.npy:
        np.save(args.npy, out.permute(1, 2, 0).contiguous().numpy())
    if args.quantize == "torchvision":
        q = F.convert_image_dtype(out, torch.uint8)
    else:
        q = (out.clamp(0, 1) * 255.0 + 0.5).floor().to(torch.uint8)
    Image.fromarray(q.permute(1, 2, 0).contiguous().numpy(), "RGB").save(args.out)
    print(json.dumps({"versions": versions(), "jitter": j, "out": args.out, "npy": args.npy}), file=sys.stderr)
    return 0


# --------------------------------------------------------------------------
# full-view replay (torchvision.transforms.v2.functional)


def replay_view_v2(img, view, w, h):
    """img: float [3, H, W] in [0, 1]. Jitter, then affine -> perspective ->
    resized crop with v2's functional API; returns [4, Hout, Wout] (RGB and
    the warped ones channel)."""
    import torchvision.transforms.v2.functional as F2

    j = view["jitter"]
    if j["applied"]:
        for op in j["order"]:
            op = int(op)
            if op == 0:
                img = F2.adjust_brightness(img, float(j["brightness"]))
            elif op == 1:
                img = F2.adjust_contrast(img, float(j["contrast"]))
            elif op == 2:
                img = F2.adjust_saturation(img, float(j["saturation"]))
            else:
                img = F2.adjust_hue(img, float(j["hue"]))
    img = torch.cat([img, torch.ones_like(img[:1])], dim=0)
    fill = [0.0] * 4
    a = view["affine"]
    if a["applied"]:
        img = F2.affine(img, angle=float(a["angle"]), translate=[int(t) for t in a["translate"]],
                        scale=float(a["scale"]), shear=[float(x) for x in a["shear"]],
                        interpolation=BILINEAR, fill=fill)
    p = view["perspective"]
    if p["applied"]:
        img = F2.perspective(img, [[int(x), int(y)] for x, y in p["startpoints"]],
                             [[int(x), int(y)] for x, y in p["endpoints"]], interpolation=BILINEAR, fill=fill)
    cr = view["crop"]
    size = [int(cr["size"][0]), int(cr["size"][1])]
    if cr["applied"]:
        img = F2.resized_crop(img, int(cr["top"]), int(cr["left"]), int(cr["height"]), int(cr["width"]), size,
                              interpolation=BILINEAR, antialias=True)
    elif size != [h, w]:
        img = F2.resize(img, size, interpolation=BILINEAR, antialias=True)
    return img


def cmd_views(args):
    import os

    from PIL import Image

    src = Image.open(args.image).convert("RGB")
    if args.size:
        w, h = parse_grid(args.size)
        if src.size != (w, h):
            src = src.resize((w, h), Image.Resampling.BOX)
        if args.input_out:
            src.save(args.input_out, optimize=True)
    w, h = src.size
    rgb8 = F.pil_to_tensor(src)
    img = F.convert_image_dtype(rgb8, torch.float32)
    report = []
    for k, case in enumerate(load_cases(args.params)):
        view = case["view"]
        if (int(case["width"]), int(case["height"])) != (w, h):
            raise SystemExit(f"case {k} is for {case['width']}x{case['height']}, the image is {w}x{h}")
        out = replay_view_v2(img, view, w, h)
        rgb = (out[:3].clamp(0, 1) * 255.0 + 0.5).floor().to(torch.uint8)
        alpha = torch.where(out[3] >= MASK_EXACT, 255, 0).to(torch.uint8)
        rgba = torch.cat([rgb, alpha[None]], dim=0).permute(1, 2, 0).contiguous().numpy()
        path = os.path.join(args.out_dir, f"{args.prefix}{k}.png")
        Image.fromarray(rgba, "RGBA").save(path, optimize=True)
        # The v1 functional API on the same parameters, for the record.
        v1, _, _ = warp_view(torch.cat([apply_jitter(img, view["jitter"]), torch.ones_like(img[:1])]), view, w, h)
        both = (out[3] >= MASK_EXACT) & (v1[3] >= MASK_EXACT)
        mse = float(((out[:3] - v1[:3]) ** 2)[:, both].mean()) if bool(both.any()) else 0.0
        report.append({"case": k, "out": path, "valid": int((out[3] >= MASK_EXACT).sum()),
                       "v1_vs_v2_psnr_db": None if mse == 0 else 10 * math.log10(1 / mse)})
    print(json.dumps({"versions": versions(), "cases": report}, indent=1), file=sys.stderr)
    return 0


# --------------------------------------------------------------------------
# self test: the design document's formulas against torchvision


def doc_affine(a, w, h):
    """A(p) = s R (p - c) + c + t in cont (with the shear block if any)."""
    if not a["applied"]:
        return np.eye(3)
    rot = math.radians(a["angle"])
    sx, sy = math.radians(a["shear"][0]), math.radians(a["shear"][1])
    s = a["scale"]
    m2 = s * np.array([
        [math.cos(rot - sy) / math.cos(sy), -math.cos(rot - sy) * math.tan(sx) / math.cos(sy) - math.sin(rot)],
        [math.sin(rot - sy) / math.cos(sy), -math.sin(rot - sy) * math.tan(sx) / math.cos(sy) + math.cos(rot)],
    ])
    c = np.array([w / 2.0, h / 2.0])
    t = np.array(a["translate"], dtype=float)
    m = np.eye(3)
    m[:2, :2] = m2
    m[:2, 2] = c + t - m2 @ c
    return m


def homography(src, dst):
    rows, rhs = [], []
    for (x, y), (u, v) in zip(src, dst):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        rhs += [u, v]
    hh = np.linalg.solve(np.array(rows, float), np.array(rhs, float))
    return np.append(hh, 1.0).reshape(3, 3)


def doc_perspective(p):
    """P = Hm^-1 with Hm the end -> start homography, on cont coordinates."""
    if not p["applied"]:
        return np.eye(3)
    return np.linalg.inv(homography(p["endpoints"], p["startpoints"]))


def doc_crop(view, w, h):
    top, left, ch, cw, size = crop_window(view, w, h)
    sx, sy = size[1] / cw, size[0] / ch
    return np.array([[sx, 0, -left * sx], [0, sy, -top * sy], [0, 0, 1.0]])


def apply_h(m, pts):
    q = pts @ m.T
    return q[:, :2] / q[:, 2:3]


def doc_valid(view, w, h, orig):
    """The document's per-stage rule: inside [0.5, W-0.5] x [0.5, H-0.5] in
    the original, after A, after P (and after C, always true for pixels)."""
    def inside(q):
        return (q[:, 0] >= 0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= 0.5) & (q[:, 1] <= h - 0.5)
    ones = np.ones((orig.shape[0], 1))
    p0 = orig
    p1 = apply_h(doc_affine(view["affine"], w, h), np.hstack([p0, ones]))
    p2 = apply_h(doc_perspective(view["perspective"]), np.hstack([p1, ones]))
    return inside(p0) & inside(p1) & inside(p2)


def _bilinear_taps(x):
    """The pixel centres (cont) that bilinear sampling at cont points x
    (N x 2) reads with a nonzero weight: (N x 4 x 2 centres, N x 4 used)."""
    i = x - 0.5
    f = np.floor(i)
    fr = i - f
    cen, used = [], []
    for dy in (0, 1):
        for dx in (0, 1):
            cen.append(np.stack([f[:, 0] + dx + 0.5, f[:, 1] + dy + 0.5], axis=1))
            wx = fr[:, 0] if dx else 1 - fr[:, 0]
            wy = fr[:, 1] if dy else 1 - fr[:, 1]
            used.append(wx * wy > 1e-9)
    return np.stack(cen, axis=1), np.stack(used, axis=1)


def tap_valid(view, w, h, out_px):
    """Validity exactly as torchvision's sequential warps produce it (mask
    == 1): every bilinear tap of every stage is a real, non-fill pixel of the
    previous stage. out_px: N x 2 view pixel centres (cont)."""
    def inside(q):
        return (q[:, 0] >= 0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= 0.5) & (q[:, 1] <= h - 0.5)
    a_inv = np.linalg.inv(doc_affine(view["affine"], w, h))
    p_inv = np.linalg.inv(doc_perspective(view["perspective"]))
    c_inv = np.linalg.inv(doc_crop(view, w, h))
    top, left, ch, cw, _ = crop_window(view, w, h)
    ones = lambda n: np.ones((n, 1))  # noqa: E731
    n = out_px.shape[0]
    # crop stage: the resize reads the crop window only, clamped at its edge
    s = apply_h(c_inv, np.hstack([out_px, ones(n)]))
    s[:, 0] = np.clip(s[:, 0], left + 0.5, left + cw - 0.5)
    s[:, 1] = np.clip(s[:, 1], top + 0.5, top + ch - 0.5)
    t2, u2 = _bilinear_taps(s)
    t2 = t2.reshape(-1, 2)
    # perspective stage: its sample point must be in frame, and its taps
    # must be affine-output pixels whose pre-image is in the original frame
    x = apply_h(p_inv, np.hstack([t2, ones(t2.shape[0])]))
    t1, u1 = _bilinear_taps(x)
    pre = apply_h(a_inv, np.hstack([t1.reshape(-1, 2), ones(t1.shape[0] * 4)])).reshape(-1, 4, 2)
    ok1 = (inside(pre.reshape(-1, 2)).reshape(-1, 4) | ~u1).all(axis=1)
    ok2 = (inside(x) & ok1).reshape(-1, 4)
    return (ok2 | ~u2).all(axis=1)


def random_view(w, h, rng_seed, size, shear, translate):
    torch.manual_seed(rng_seed)
    angle, tr, scale, sh = RandomAffine.get_params(
        [0.0, 359.0], [0.1, 0.1] if translate else None, [0.5, 1.0],
        [-10.0, 10.0, -5.0, 5.0] if shear else None, [w, h])
    sp, ep = RandomPerspective.get_params(w, h, 0.4)
    top, left, ch, cw = RandomResizedCrop.get_params(torch.empty(1, h, w), [0.7, 1.0], [3 / 4, 4 / 3])
    return {
        "jitter": {"applied": False, "order": [0, 1, 2, 3], "brightness": 1.0, "contrast": 1.0,
                   "saturation": 1.0, "hue": 0.0},
        "affine": {"applied": True, "angle": angle, "translate": list(tr), "scale": scale, "shear": list(sh)},
        "perspective": {"applied": True, "startpoints": sp, "endpoints": ep},
        "crop": {"applied": True, "top": int(top), "left": int(left), "height": int(ch), "width": int(cw),
                 "size": size},
    }


def check_draw_ranges(view, w, h):
    """The document's sampling ranges hold for torchvision's draws."""
    bw, bh = int(0.4 * (w // 2)) + 1, int(0.4 * (h // 2)) + 1
    e = view["perspective"]["endpoints"]
    ok = (0 <= e[0][0] < bw and 0 <= e[0][1] < bh and w - bw <= e[1][0] < w and 0 <= e[1][1] < bh
          and w - bw <= e[2][0] < w and h - bh <= e[2][1] < h and 0 <= e[3][0] < bw and h - bh <= e[3][1] < h)
    ok &= view["perspective"]["startpoints"] == [[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]]
    c = view["crop"]
    ok &= 0 < c["width"] <= w and 0 < c["height"] <= h and c["top"] + c["height"] <= h and c["left"] + c["width"] <= w
    a = view["affine"]
    ok &= 0.0 <= a["angle"] <= 359.0 and 0.5 <= a["scale"] <= 1.0
    return ok


def doc_jitter(img, j):
    """The document's jitter formulas, float64 numpy (img: H x W x 3)."""
    x = img.astype(np.float64)
    gray = lambda a: 0.2989 * a[..., 0] + 0.587 * a[..., 1] + 0.114 * a[..., 2]  # noqa: E731
    for op in j["order"]:
        if op == 0:
            x = np.clip(x * j["brightness"], 0, 1)
        elif op == 1:
            f = j["contrast"]
            x = np.clip(f * x + (1 - f) * gray(x).mean(), 0, 1)
        elif op == 2:
            f = j["saturation"]
            x = np.clip(f * x + (1 - f) * gray(x)[..., None], 0, 1)
        else:
            flat = x.reshape(-1, 3)
            for i, (r, g, b) in enumerate(flat):
                hh, s, v = colorsys.rgb_to_hsv(r, g, b)
                flat[i] = colorsys.hsv_to_rgb((hh + j["hue"]) % 1.0, s, v)
            x = flat.reshape(x.shape)
    return x


def cmd_selftest(args):
    sizes = [(640, 480), (97, 61), (320, 240), (50, 90)]
    per_size = {}
    ranges_ok = True
    for t in range(args.trials):
        w, h = sizes[t % len(sizes)]
        size = [h, w] if t % 3 else [h // 2 + 7, w // 2 + 3]
        view = random_view(w, h, args.seed * 1000 + t, size, shear=(t % 4 == 1), translate=(t % 2 == 1))
        ranges_ok &= check_draw_ranges(view, w, h)
        out, _, _ = warp_view(coordinate_image(w, h, torch.float32), view, w, h)
        out = out.to(torch.float64).numpy()
        oh, ow = out.shape[-2:]
        m = doc_crop(view, w, h) @ doc_perspective(view["perspective"]) @ doc_affine(view["affine"], w, h)
        ys, xs = np.mgrid[0:oh, 0:ow]
        q = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5, np.ones(xs.size)], axis=1)
        pred = apply_h(np.linalg.inv(m), q)  # original cont seen at each view pixel
        got = np.stack([out[0].ravel(), out[1].ravel()], axis=1)
        mask = out[2].ravel()
        exact = mask >= MASK_EXACT
        clamp = clamped_mask(view, w, h).ravel()
        err = np.abs(pred - got).max(axis=1)
        r = per_size.setdefault(f"{w}x{h}", {
            "geometry_max_err_px": 0.0, "pixels_compared": 0, "crop_edge_clamped_max_err_px": 0.0,
            "near_edge_max_err_px": 0.0, "valid_pixels": 0, "doc_rule_valid_but_mask_lt_1": 0,
            "doc_rule_valid_but_mask_lt_0.999": 0, "mask_1_but_doc_rule_invalid": 0,
            "tap_rule_disagreements": 0})
        sel = exact & ~clamp
        if sel.any():
            r["geometry_max_err_px"] = max(r["geometry_max_err_px"], float(err[sel].max()))
        r["pixels_compared"] += int(sel.sum())
        if (exact & clamp).any():
            r["crop_edge_clamped_max_err_px"] = max(r["crop_edge_clamped_max_err_px"], float(err[exact & clamp].max()))
        near = (mask >= MASK_VALID) & ~exact & ~clamp
        if near.any():
            r["near_edge_max_err_px"] = max(r["near_edge_max_err_px"], float(err[near].max()))
        dv = doc_valid(view, w, h, pred)
        r["valid_pixels"] += int(exact.sum())
        r["doc_rule_valid_but_mask_lt_1"] += int((dv & ~exact).sum())
        r["doc_rule_valid_but_mask_lt_0.999"] += int((dv & (mask < MASK_VALID)).sum())
        r["mask_1_but_doc_rule_invalid"] += int((exact & ~dv).sum())
        r["tap_rule_disagreements"] += int((tap_valid(view, w, h, q[:, :2]) != exact).sum())
    # colour jitter
    gen = torch.Generator().manual_seed(args.seed)
    jit_worst = 0.0
    for t in range(12):
        img = torch.rand(3, 12, 16, generator=gen)
        perm = torch.randperm(4, generator=gen).tolist()
        f = (torch.rand(4, generator=gen) * 0.4 - 0.2).tolist()
        j = {"applied": True, "order": perm, "brightness": 1 + f[0], "contrast": 1 + f[1],
             "saturation": 1 + f[2], "hue": f[3]}
        tv = apply_jitter(img, j).permute(1, 2, 0).numpy()
        ref = doc_jitter(img.permute(1, 2, 0).numpy(), j)
        jit_worst = max(jit_worst, float(np.abs(tv - ref).max()))
    summary = {
        "versions": versions(),
        "trials": args.trials,
        "draw_ranges_as_documented": bool(ranges_ok),
        "per_size": per_size,
        "jitter_max_abs_diff": jit_worst,
    }
    print(json.dumps(summary, indent=1))
    big_ok = all(r["geometry_max_err_px"] <= 1e-3 for k, r in per_size.items() if int(k.split("x")[0]) >= 640)
    return 0 if big_ok and ranges_ok and jit_worst <= 1e-4 else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="mode", required=True)
    g = sub.add_parser("geometry", help="warp coordinate images, write the golden JSON")
    g.add_argument("--params", required=True)
    g.add_argument("--out", required=True)
    g.add_argument("--grid", default="16x12")
    g.add_argument("--random", type=int, default=200)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    g.add_argument("--npz")
    j = sub.add_parser("jitter", help="replay colour jitter on an rgb8 PNG")
    j.add_argument("--image", required=True)
    j.add_argument("--params", required=True)
    j.add_argument("--out", required=True)
    j.add_argument("--npy")
    j.add_argument("--case", type=int, default=0)
    j.add_argument("--quantize", choices=["round", "torchvision"], default="round")
    v = sub.add_parser("views", help="replay full views (jitter + warps) with torchvision v2, write RGBA PNGs")
    v.add_argument("--image", required=True)
    v.add_argument("--params", required=True)
    v.add_argument("--out-dir", required=True)
    v.add_argument("--size")
    v.add_argument("--input-out")
    v.add_argument("--prefix", default="view_tv_")
    s = sub.add_parser("selftest", help="the design document's formulas against torchvision")
    s.add_argument("--trials", type=int, default=40)
    s.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    modes = {"geometry": cmd_geometry, "jitter": cmd_jitter, "views": cmd_views, "selftest": cmd_selftest}
    return modes[args.mode](args)


if __name__ == "__main__":
    sys.exit(main())
