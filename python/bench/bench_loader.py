#!/usr/bin/env python3
"""Rendered pairs per second through torch's DataLoader, against the
README's torchvision replay of aug.json, measured in the same run.

Needs torch and torchvision (never in CI: run it in a venv of your own):

    python -m venv /work/tv-venv && /work/tv-venv/bin/pip install torch torchvision pillow ./python
    /work/tv-venv/bin/python python/bench/bench_loader.py out/demo/dataset --pairs 600

Prints JSON: pairs/s for donkit (fresh draws and stored replay) with 1 and
2 workers, with torch's default collate and with ``donkit.collate``, and
for the torchvision replay in one process; and the ratios.
Also the DataLoader's own ceiling: a worker that yields constant arrays of
the same shapes (no reading, no rendering), so what remains is torch moving
the batches (collate into fresh shared memory, the queue).
"""
import argparse
import io
import json
import os
import platform
import time

import numpy as np
import torch
import torchvision
from torch.utils.data import DataLoader
from torchvision.io import decode_image

import donkit
from donkit.reference import replay  # the README's replay


def torchvision_rate(root, shard, pairs):
    """The README's loop in one process: webdataset-style decode, then both views replayed."""
    import tarfile

    samples = {}
    with tarfile.open(os.path.join(root, shard)) as tf:
        for m in tf.getmembers():
            key, suffix = m.name.split(".", 1)
            if suffix in ("rgb.png", "aug.json", "corr.npy"):
                samples.setdefault(key, {})[suffix] = tf.extractfile(m).read()
    keys = sorted(samples)
    done, t = 0, time.perf_counter()
    while done < pairs:
        s = samples[keys[done % len(keys)]]
        corr = np.load(io.BytesIO(s["corr.npy"]), allow_pickle=False)
        aug = json.loads(s["aug.json"])
        img = decode_image(torch.frombuffer(bytearray(s["rgb.png"]), dtype=torch.uint8)).float() / 255
        p = done % len(aug)
        v1, v2 = replay(img, aug[p]["view1"]), replay(img, aug[p]["view2"])
        _ = (v1, v2, torch.from_numpy(corr[p, : aug[p]["count"]]))
        done += 1
    return done / (time.perf_counter() - t)


def donkit_rate(root, fold, workers, pairs, fresh, batch, collate=None):
    ds = donkit.SyntheticPairs(root, fold=fold, split="train", fresh=fresh, seed=1)
    dl = DataLoader(
        ds, batch_size=batch, num_workers=workers, persistent_workers=False, prefetch_factor=4, collate_fn=collate
    )
    done, t, first = 0, None, None
    for b in dl:
        if t is None:  # the first batch includes the workers' start
            t, first = time.perf_counter(), b["view1"].shape[0]
            continue
        done += b["view1"].shape[0]
        if done >= pairs:
            break
    assert b["corr"].shape[-2:] == (2048, 4) and b["view1"].shape[1:] == (480, 640, 3), (b["corr"].shape, b["view1"].shape)
    return done / (time.perf_counter() - t)


class _Constant(torch.utils.data.IterableDataset):
    """Items of the pairs' shapes with no work at all: what torch's
    DataLoader alone costs to move a batch from a worker (collate into fresh
    shared memory, the queue), the ceiling of any dataset's rate per worker."""

    def __iter__(self):
        v = np.zeros((480, 640, 3), np.uint8)
        c = np.zeros((2048, 4), np.float32)
        while True:
            yield {"view1": v.copy(), "view2": v.copy(), "corr": c.copy(), "count": 0, "key": "k", "pair": 0}


def transfer_rate(workers, pairs, batch, collate=None):
    dl = DataLoader(_Constant(), batch_size=batch, num_workers=workers, prefetch_factor=4, collate_fn=collate)
    it = iter(dl)
    next(it)
    done, t = 0, time.perf_counter()
    while done < pairs:
        done += next(it)["view1"].shape[0]
    return done / (time.perf_counter() - t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--fold", type=int, default=0)
    ap.add_argument("--pairs", type=int, default=600)
    ap.add_argument("--tv-pairs", type=int, default=40)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--collate", choices=("both", "default", "donkit"), default="both")
    a = ap.parse_args()
    torch.set_num_threads(1)  # one core per process, as in the DataLoader workers
    folds = json.load(open(os.path.join(a.dataset, "folds.json")))
    shard = folds["folds"][a.fold]["shards"]["train"][0]
    out = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
        "size": [480, 640],
        "correspondences": 2048,
    }
    collates = {"default": None, "donkit": donkit.collate}
    if a.collate != "both":
        collates = {a.collate: collates[a.collate]}
    for cname, cfn in collates.items():
        out[f"dataloader_transfer_only_1_worker_{cname}_collate_pairs_per_s"] = round(
            transfer_rate(1, a.pairs, a.batch, cfn), 1
        )
    tv = torchvision_rate(a.dataset, shard, a.tv_pairs)
    out["torchvision_replay_pairs_per_s"] = round(tv, 2)
    for cname, cfn in collates.items():
        for fresh in (True, False):
            name = f"{'fresh' if fresh else 'replay'}_{cname}_collate"
            for w in (1, 2):
                r = donkit_rate(a.dataset, a.fold, w, a.pairs, fresh, a.batch, cfn)
                out[f"donkit_{name}_{w}_workers_pairs_per_s"] = round(r, 1)
            out[f"donkit_{name}_vs_torchvision"] = round(out[f"donkit_{name}_1_workers_pairs_per_s"] / tv, 1)
            out[f"donkit_{name}_2_vs_1_workers"] = round(
                out[f"donkit_{name}_2_workers_pairs_per_s"] / out[f"donkit_{name}_1_workers_pairs_per_s"], 2
            )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
