#!/usr/bin/env python3
"""Independent reader of a dataset written by `preprocess shard`: iterate
every shard with the `webdataset` package, load every array with numpy
(allow_pickle=False) and every JSON with json, check shapes, dtypes and
ranges against the format, and check the wids index and manifest.

Prints a JSON summary on stdout (per scene: samples, keys; totals); exits 1
on any problem.

usage: check_shards.py DATASET_DIR
"""
import io
import json
import os
import sys

import numpy as np
import webdataset as wds


def fail(msg):
    print(f"check_shards: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    root = sys.argv[1]
    manifest = json.load(open(os.path.join(root, "manifest.json")))
    index = json.load(open(os.path.join(root, "shards", "index.json")))
    if index.get("__kind__") != "wids-shard-index-v1":
        fail("index.json is not a wids shard index")
    listed = {o["path"]: o for o in manifest["outputs"]}
    n_pairs = manifest["pairs_per_frame"]
    n_corr = manifest["settings"]["correspondences"]
    out = {"scenes": {}, "samples": 0, "pairs": 0, "valid_rows": 0}
    for entry in index["shardlist"]:
        path = os.path.join(root, "shards", entry["url"])
        rel = "shards/" + entry["url"]
        if rel not in listed or os.path.getsize(path) != entry["filesize"]:
            fail(f"{rel}: not in the manifest or wrong size")
        ds = wds.WebDataset(path, shardshuffle=False)
        count = 0
        for sample in ds:
            count += 1
            key = sample["__key__"]
            if "." in key:
                fail(f"{key}: dot in key")
            meta = json.loads(sample["meta.json"])
            if meta["key"] != key:
                fail(f"{key}: meta key {meta['key']}")
            corr = np.load(io.BytesIO(sample["corr.npy"]), allow_pickle=False)
            vfo = np.load(io.BytesIO(sample["vfo.npy"]), allow_pickle=False)
            aug = json.loads(sample["aug.json"])
            if corr.dtype != np.float32 or corr.shape != (n_pairs, n_corr, 6):
                fail(f"{key}: corr {corr.dtype} {corr.shape}")
            if vfo.dtype != np.float64 or vfo.shape != (n_pairs, 2, 3, 3):
                fail(f"{key}: vfo {vfo.dtype} {vfo.shape}")
            if not np.allclose(vfo[:, :, 2, 2], 1.0):
                fail(f"{key}: vfo not normalised")
            if len(aug) != n_pairs:
                fail(f"{key}: aug has {len(aug)} entries")
            w, h = meta["width"], meta["height"]
            for p in range(n_pairs):
                c = aug[p]["count"]
                rows = corr[p, :c]
                if np.isnan(rows).any() or not np.isnan(corr[p, c:]).all():
                    fail(f"{key}: pair {p}: count {c} does not match the NaN padding")
                size = aug[p]["view2"]["crop"]["size"]
                if (rows[:, 0] % 1 != 0).any():
                    fail(f"{key}: u' not integer")
                if rows[:, 2].min() < 0 or rows[:, 2].max() > size[1] - 1 or rows[:, 3].min() < 0 or rows[:, 3].max() > size[0] - 1:
                    fail(f"{key}: pair {p}: view-2 coordinates out of range")
                if rows[:, 4].min() < 0 or rows[:, 4].max() > w - 1 or rows[:, 5].min() < 0 or rows[:, 5].max() > h - 1:
                    fail(f"{key}: pair {p}: original coordinates out of range")
                # view_from_orig maps the original point to both views (idx convention).
                ones = np.ones((c, 1))
                src = np.hstack([rows[:, 4:6].astype(np.float64), ones])
                for v, cols in ((0, slice(0, 2)), (1, slice(2, 4))):
                    q = src @ vfo[p, v].T
                    q = q[:, :2] / q[:, 2:3]
                    err = np.abs(q - rows[:, cols]).max() if c else 0.0
                    if err > 2e-3:
                        fail(f"{key}: pair {p} view {v + 1}: vfo disagrees with corr by {err}")
                out["pairs"] += 1
                out["valid_rows"] += int(c)
            if "depth.npy" in sample:
                d = np.load(io.BytesIO(sample["depth.npy"]), allow_pickle=False)
                want = {"mm": np.uint16, "m": np.float32}[meta["depth_unit"]]
                if d.dtype != want or d.shape != (h, w):
                    fail(f"{key}: depth {d.dtype} {d.shape}")
            img_key = "rgb.png" if "rgb.png" in sample else "rgb.jpg"
            from PIL import Image
            im = Image.open(io.BytesIO(sample[img_key]))
            if im.size != (w, h):
                fail(f"{key}: image {im.size} vs meta {(w, h)}")
            s = out["scenes"].setdefault(meta["scene"], {"samples": 0, "first": key})
            s["samples"] += 1
        if count != entry["nsamples"]:
            fail(f"{rel}: {count} samples, index says {entry['nsamples']}")
        out["samples"] += count
    json.dump(out, sys.stdout, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
