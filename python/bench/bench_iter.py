#!/usr/bin/env python3
"""Rendered pairs per second of the package itself, in one process: a
``SyntheticPairs`` stream iterated directly, no DataLoader and no torch
(what one DataLoader worker does before torch moves the batch).

Needs only numpy and the package:

    python -m venv /tmp/pv && /tmp/pv/bin/pip install ./python
    /tmp/pv/bin/python python/bench/bench_iter.py out/demo/dataset --pairs 400 --runs 3

Each item renders both 640x480 views of a pair in Rust (fresh draws, or
the stored ``aug.json`` replayed) and hands them to Python as numpy
arrays. Prints JSON: per mode, the best of ``--runs`` rates and every run's
rate (each run opens a new stream with seed 1 + run; its first item, which
opens the first shard, is not timed).
"""
import argparse
import json
import platform
import time

import donkit


def rate(root, fold, fresh, seed, pairs):
    it = iter(donkit.SyntheticPairs(root, fold=fold, split="train", fresh=fresh, seed=seed))
    item = next(it)
    done, t = 0, time.perf_counter()
    for item in it:
        done += 1
        if done >= pairs:
            break
    elapsed = time.perf_counter() - t
    if done < pairs:
        raise SystemExit(f"{root}: fold {fold}'s training split has {done + 1} pairs, fewer than --pairs {pairs}")
    assert item["view1"].ndim == 3 and item["view1"].shape[2] == 3, item["view1"].shape
    return done / elapsed


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--fold", type=int, default=0)
    ap.add_argument("--pairs", type=int, default=400, help="timed pairs per run")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    out = {"arch": platform.machine(), "pairs": a.pairs}
    for name, fresh in (("fresh", True), ("replay", False)):
        runs = [round(rate(a.dataset, a.fold, fresh, 1 + r, a.pairs), 1) for r in range(a.runs)]
        out[name] = {"best_pairs_per_s": max(runs), "runs": runs}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
