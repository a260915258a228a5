#!/usr/bin/env python3
"""The Python package `donkit` reading a dataset from a bucket
(tests/bucket_readers.rs starts the server and sets AWS_*).

usage: check_bucket.py serve URL LOCAL CACHE BUDGET
       check_bucket.py deleted URL CACHE
`serve`: the bucket's items equal the local copy's item for item (views,
correspondences, keys), 2 ranks x 2 workers forked from one dataset object
serve every item once, the cache holds at most BUDGET bytes of shards plus
one in use, MatchTable and evaluate give the local figures, local_copy
gives the local files. `deleted`:
with a shard deleted from the bucket, a fresh cache gives a DatasetError
naming its URL. Prints JSON; any failure raises.
"""
import json
import multiprocessing as mp
import os
import sys

import numpy as np

import donkit


def items(ds):
    return [
        (it["key"], int(it["pair"]), it["view1"].tobytes(), it["view2"].tobytes(), it["corr"].tobytes())
        for it in ds
    ]


def _consumer(args):
    ds, rank, worker = args
    ds.rank, ds.worker = rank, worker
    return [(it["key"], int(it["pair"])) for it in ds]


def shard_bytes(cache):
    total, largest = 0, 0
    for dirpath, _, files in os.walk(cache):
        if os.sep + "data" + os.sep + "shards" not in dirpath + os.sep:
            continue
        for f in files:
            if f.endswith(".tar"):
                n = os.path.getsize(os.path.join(dirpath, f))
                total, largest = total + n, max(largest, n)
    return total, largest


def serve(url, local, cache, budget):
    kw = dict(split="all", seed=4, epoch=2)
    remote = donkit.SyntheticPairs(url, cache_dir=cache, cache_bytes=budget, **kw)
    got, want = items(remote), items(donkit.SyntheticPairs(local, **kw))
    assert len(got) == len(want) and got, (len(got), len(want))
    for g, w in zip(got, want):
        assert g == w, f"{g[0]} pair {g[1]} differs between the bucket and the local copy"
    held, largest = shard_bytes(cache)
    assert held <= budget + largest, f"the cache holds {held} bytes of shards, budget {budget}"
    # Forked consumers of the one dataset object (made, and its store client
    # with it, in this process): every item once.
    everything = sorted((k, p) for k, p, *_ in want)
    served = []
    for r in range(2):
        with mp.get_context("fork").Pool(2) as pool:
            for part in pool.map(_consumer, [(remote, (r, 2), (w, 2)) for w in range(2)]):
                served += part
    assert len(served) == len(set(served)), f"{len(served) - len(set(served))} items served twice"
    assert sorted(served) == everything, f"{len(set(everything) - set(served))} items missing"
    scene = sorted({k.rsplit("-", 1)[0] for k, *_ in want})[0]
    mt_r, mt_l = donkit.MatchTable(url, scene), donkit.MatchTable(local, scene)
    for name in ("frame_a", "frame_b", "uv_a", "uv_b", "valid"):
        assert np.array_equal(getattr(mt_r, name), getattr(mt_l, name)), name
    # local_copy: a local path as it is; the bucket's small files, and a shard asked for, in the cache.
    assert donkit.local_copy(local) == local
    shard = json.load(open(os.path.join(local, "frames", f"{scene}.json")))["frames"][0]["shard"]
    root = donkit.local_copy(url, [shard], cache_dir=cache, cache_bytes=budget)
    for rel in ("folds.json", f"frames/{scene}.json", shard):
        with open(os.path.join(root, rel), "rb") as a, open(os.path.join(local, rel), "rb") as b:
            assert a.read() == b.read(), f"local_copy: {rel} differs from the local dataset's"
    try:
        donkit.local_copy(url, ["shards/none.tar"], cache_dir=cache)
        raise AssertionError("a file the manifest does not list was fetched")
    except donkit.DatasetError as e:
        assert "shards/none.tar" in str(e), str(e)
    ev_r, ev_l = donkit.evaluate(url, random=3), donkit.evaluate(local, random=3)
    assert ev_r == ev_l, "evaluate on the bucket differs from the local dataset's"
    return {"items": len(got), "forked": len(served), "cache_shard_bytes": held, "budget": budget,
            "match_table": scene}


def deleted(url, cache):
    try:
        list(donkit.SyntheticPairs(url, split="all", cache_dir=cache))
    except donkit.DatasetError as e:
        return {"error": str(e)}
    raise AssertionError("a deleted shard was not reported")


def main():
    what = sys.argv[1]
    if what == "serve":
        out = serve(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]))
    elif what == "deleted":
        out = deleted(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown check {what}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
