#!/usr/bin/env python3
"""Checks of the Python package `donkit` on a dataset made with
--render-views and --folds, against independent readers (tarfile, Pillow,
numpy) and, where it is installed, torchvision and torch's DataLoader.

usage: check_package.py DATASET SCRATCH_DIR
Prints JSON with what was checked; any failure raises (non-zero exit).
"""
import io
import json
import multiprocessing as mp
import os
import shutil
import sys
import tarfile

import numpy as np
from PIL import Image

import donkit


def stored_samples(root):
    """Every sample of every shard, read with tarfile: key -> {suffix: bytes}."""
    out = {}
    for name in sorted(os.listdir(os.path.join(root, "shards"))):
        if not name.endswith(".tar"):
            continue
        with tarfile.open(os.path.join(root, "shards", name)) as tf:
            for m in tf.getmembers():
                base = m.name.rsplit("/", 1)[-1]
                key, suffix = base.split(".", 1)
                out.setdefault(key, {})[suffix] = tf.extractfile(m).read()
    return out


def stored_samples_key(root, key):
    """The stored colour of sample `key` (rgb.png), read with tarfile."""
    for name in sorted(os.listdir(os.path.join(root, "shards"))):
        if name.endswith(".tar"):
            with tarfile.open(os.path.join(root, "shards", name)) as tf:
                try:
                    return tf.extractfile(f"{key}.rgb.png").read()
                except KeyError:
                    continue
    raise KeyError(key)


def png(b):
    return np.asarray(Image.open(io.BytesIO(b)).convert("RGB"))


def check_views(root, samples):
    """Replayed views equal the stored --render-views PNGs byte for byte, corr equals corr.npy."""
    n = 0
    for item in donkit.SyntheticPairs(root, split="all", shuffle=False):
        s = samples[item["key"]]
        p = item["pair"]
        a, b = png(s[f"v{p}a.png"]), png(s[f"v{p}b.png"])
        assert item["view1"].dtype == np.uint8 and item["view1"].shape == a.shape, (item["view1"].shape, a.shape)
        assert np.array_equal(item["view1"], a), f"{item['key']} pair {p} view 1 differs from v{p}a.png"
        assert np.array_equal(item["view2"], b), f"{item['key']} pair {p} view 2 differs from v{p}b.png"
        corr = np.load(io.BytesIO(s["corr.npy"]))
        count = json.loads(s["aug.json"])[p]["count"]
        assert item["count"] == count
        assert item["corr"].dtype == np.float32 and item["corr"].shape == (corr.shape[1], 4)
        np.testing.assert_array_equal(item["corr"][:count], corr[p, :count, :4])
        assert np.isnan(item["corr"][count:]).all()
        n += 1
    want = sum(len(json.loads(s["aug.json"])) for s in samples.values())
    assert n == want, (n, want)
    return n


def collect(ds, rank, worker):
    ds.rank, ds.worker = rank, worker
    return [(it["key"], it["pair"]) for it in ds]


def _consumer(args):
    ds, rank, worker = args
    return collect(ds, rank, worker)


def check_loader(root, kind, fold):
    """2 workers x 2 ranks serve every item once, under fork and under spawn
    (torch's DataLoader when torch is installed; multiprocessing otherwise)."""
    cls = donkit.SyntheticPairs if kind == "synthetic" else donkit.GeometricPairs
    ds = cls(root, fold=fold, split="train", seed=3, epoch=1)
    everything = collect(cls(root, fold=fold, split="train", seed=3, epoch=1), (0, 1), (0, 1))
    assert len(everything) == len(set(everything)) and everything, "one consumer: each item once"
    results = {}
    try:
        import torch  # noqa: F401
        from torch.utils.data import DataLoader
    except ImportError:
        torch = None
    for method in ("fork", "spawn"):
        got = []
        for r in range(2):
            if torch is not None:
                ds.rank, ds.worker = (r, 2), None
                dl = DataLoader(ds, batch_size=None, num_workers=2, multiprocessing_context=method)
                part = [(it["key"], int(it["pair"])) for it in dl]
                assert len(part) == len(ds), (len(part), len(ds))
                got += part
            else:
                with mp.get_context(method).Pool(2) as pool:
                    for part in pool.map(_consumer, [(ds, (r, 2), (w, 2)) for w in range(2)]):
                        got += part
        assert len(got) == len(set(got)), f"{method}: {len(got) - len(set(got))} items served twice"
        assert sorted(got) == sorted(everything), f"{method}: {len(set(everything) - set(got))} items missing"
        results[method] = len(got)
    return {"items": len(everything), "by": "torch DataLoader" if torch is not None else "multiprocessing", **results}


def _collate_worker(root, batch, batches, out, acks):
    """A DataLoader worker's part of donkit.collate: pack batches of the
    stream into the pool's buffers, one in flight at a time (the loader's
    prefetch limit), then report the pool and exit."""
    from donkit import _collate

    items = iter(donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=7))
    for i in range(batches):
        chunk = [next(items) for _ in range(batch if i < batches - 1 else batch - 1)]  # the last one short
        b = _collate._pack(chunk)
        assert b is not None, "the pairs' items are packed"
        out.put(b)
        acks.get()
    pool = _collate._the_pool()
    out.put({"prefix": pool.prefix, "buffers": len(pool.buffers)})


def _stacked(chunk):
    return {
        "view1": np.stack([it["view1"] for it in chunk]),
        "view2": np.stack([it["view2"] for it in chunk]),
        "corr": np.stack([it["corr"] for it in chunk]),
        "count": np.array([it["count"] for it in chunk], np.int64),
        "key": [it["key"] for it in chunk],
        "frames": [np.array([it["frames"][j] for it in chunk], np.int64) for j in range(2)],
    }


def _same_batch(got, want, where):
    for k in ("view1", "view2", "corr", "count"):
        g, w = np.asarray(got[k]), want[k]
        assert g.shape == w.shape and g.dtype == w.dtype, (where, k, g.shape, w.shape, g.dtype, w.dtype)
        assert np.array_equal(g, w, equal_nan=k == "corr"), (where, k)
    assert got["key"] == want["key"], where
    assert all(np.array_equal(np.asarray(g), w) for g, w in zip(got["frames"], want["frames"])), where


def check_collate(root):
    """donkit.collate's shared buffers: a worker process packs batches, the
    training process gets default_collate's batch on them (numpy without
    torch), a buffer is written again only once the batch that held it is
    freed, a kept batch is never overwritten, and nothing is left in
    /dev/shm when the worker exits. With torch: the batches of a DataLoader
    with 2 workers equal default_collate's, under fork and spawn."""
    from donkit import _collate

    ref = donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=7)
    batch, batches = 2, min(6, (len(ref) + 1) // 2)  # the last batch one short
    assert batches >= 3, f"{len(ref)} items: too few for a kept batch and two after it"
    ref = iter(ref)
    want = [_stacked([next(ref) for _ in range(batch if i < batches - 1 else batch - 1)]) for i in range(batches)]
    report = {}
    for method in ("fork", "spawn"):
        ctx = mp.get_context(method)
        out, acks = ctx.Queue(), ctx.Queue()
        p = ctx.Process(target=_collate_worker, args=(root, batch, batches, out, acks))
        p.start()
        kept = out.get(timeout=120)  # held to the end: its buffer must not be reused
        _same_batch(kept, want[0], f"{method} batch 0")
        acks.put(0)
        for i in range(1, batches):
            got = out.get(timeout=120)
            _same_batch(got, want[i], f"{method} batch {i}")
            del got  # frees the buffer before the worker packs the next batch
            acks.put(i)
        pool = out.get(timeout=120)
        p.join(timeout=60)
        assert p.exitcode == 0, (method, p.exitcode)
        assert pool["buffers"] == 2, f"{method}: {pool['buffers']} buffers for one kept and one in flight at a time"
        _same_batch(kept, want[0], f"{method} batch 0 at the end")
        left = [f for f in os.listdir("/dev/shm") if f.startswith(pool["prefix"])]
        assert not left, (method, left)
        mine = [m for name, m in _collate._mapped.items() if os.path.basename(name).startswith(pool["prefix"])]
        assert mine and all(m.mm[1] == 1 for m in mine), f"{method}: the exited worker's buffers are marked closed"
        report[method] = {"batches": batches, "buffers": pool["buffers"]}
        del kept
    try:
        _collate._attach("/dev/shm/donkit-gone-0", 64, ("dict", []))
    except RuntimeError as e:
        assert "/dev/shm/donkit-gone-0" in str(e), str(e)
        report["gone"] = str(e)
    else:
        raise AssertionError("a missing buffer was attached")
    try:
        import torch
        from torch.utils.data import DataLoader, default_collate
    except ImportError:
        return report
    for method in ("fork", "spawn"):
        ds = donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=7)
        runs = [
            list(DataLoader(ds, batch_size=batch, num_workers=2, collate_fn=c, multiprocessing_context=method))
            for c in (default_collate, donkit.collate)
        ]
        assert len(runs[0]) == len(runs[1]), (method, len(runs[0]), len(runs[1]))
        for i, (a, b) in enumerate(zip(*runs)):
            assert a.keys() == b.keys(), (method, i)
            for k in a:
                x, y = a[k], b[k]
                if isinstance(x, torch.Tensor):
                    assert isinstance(y, torch.Tensor) and x.dtype == y.dtype and x.shape == y.shape, (method, i, k)
                    assert torch.equal(x.nan_to_num(-1), y.nan_to_num(-1)) if x.is_floating_point() else torch.equal(x, y), (method, i, k)
                elif isinstance(x, list) and x and isinstance(x[0], torch.Tensor):
                    assert all(torch.equal(p, q) for p, q in zip(x, y)), (method, i, k)
                else:
                    assert x == y, (method, i, k)
        report[f"dataloader_{method}"] = len(runs[0])
    return report


def check_fresh(root):
    def run(epoch, seed=5):
        ds = donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=seed, epoch=epoch, size=(60, 80))
        return [(it["key"], it["pair"], it["view1"].tobytes(), it["view2"].tobytes(), it["corr"].tobytes()) for it in ds]

    a, again, other, reseeded = run(0), run(0), run(1), run(0, seed=6)
    assert a == again, "fresh draws are deterministic in (seed, epoch)"
    assert sorted(x[:2] for x in a) == sorted(x[:2] for x in other), "every epoch serves every item"
    by_item = lambda r: {x[:2]: x[2:] for x in r}  # noqa: E731
    ea, eo, er = by_item(a), by_item(other), by_item(reseeded)
    differ = sum(ea[k] != eo[k] for k in ea)
    assert differ == len(ea), f"epoch 1 repeats {len(ea) - differ} of epoch 0's pairs"
    assert all(ea[k] != er[k] for k in ea), "another seed draws other pairs"
    it = next(iter(donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=5, size=(60, 80))))
    assert it["view1"].shape == (60, 80, 3) and it["view2"].shape == (60, 80, 3)
    c = it["corr"][: it["count"]]
    assert it["count"] > 0 and np.isfinite(c).all()
    assert (c[:, 0] >= 0).all() and (c[:, 0] <= 79).all() and (c[:, 1] >= 0).all() and (c[:, 1] <= 59).all()
    # No augmentation at all: both views are the frame itself, and each
    # correspondence joins a pixel to itself.
    plain = donkit.SyntheticPairs(root, fold=0, split="train", fresh=True, seed=5, aug={"p": [0, 0, 0, 0]}, shuffle=False)
    it = next(iter(plain))
    frame = png(stored_samples_key(root, it["key"]))
    assert np.array_equal(it["view1"], frame) and np.array_equal(it["view2"], frame)
    c = it["corr"][: it["count"]]
    np.testing.assert_array_equal(c[:, :2], c[:, 2:])
    try:
        donkit.SyntheticPairs(root, fold=0, fresh=True, aug={"jiter": [0, 0, 0, 0]})
    except donkit.DatasetError as e:
        assert "jiter" in str(e), str(e)
    else:
        raise AssertionError("an unknown augmentation setting was accepted")
    return {"items": len(a), "epochs_differ": differ}


def check_damage(root, scratch):
    """A damaged shard raises donkit.DatasetError naming the file (and the byte)."""
    out = {}
    shard_name = sorted(n for n in os.listdir(os.path.join(root, "shards")) if n.endswith(".tar"))[0]
    for how in ("header", "truncated"):
        copy = os.path.join(scratch, f"damaged-{how}")
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(root, copy)
        path = os.path.join(copy, "shards", shard_name)
        data = bytearray(open(path, "rb").read())
        if how == "header":
            # One byte of the second member's name: its header checksum fails.
            size = int(bytes(data[124:136]).rstrip(b"\0 ").decode(), 8)
            second = 512 + (size + 511) // 512 * 512
            data[second + 10] ^= 0x55
        else:
            data = data[: len(data) // 2]
        open(path, "wb").write(bytes(data))
        try:
            for _ in donkit.SyntheticPairs(copy, split="all", shuffle=False):
                pass
        except donkit.DatasetError as e:
            assert shard_name in str(e), f"the message names the shard: {e}"
            assert e.path.endswith(shard_name), e.path
            assert "byte" in str(e), f"the message gives the offset: {e}"
            out[how] = str(e)
        else:
            raise AssertionError(f"a {how} shard was read without an error")
    try:
        donkit.SyntheticPairs(root, fold=99, split="train")
    except donkit.DatasetError as e:
        assert "folds.json" in str(e) and "fold 99" in str(e), str(e)
        out["fold"] = str(e)
    else:
        raise AssertionError("fold 99 accepted")
    try:
        next(iter(donkit.SyntheticPairs(root, split="all", size=(7, 9))))
    except donkit.DatasetError as e:
        assert "fresh=True" in str(e), str(e)
    else:
        raise AssertionError("a replay at another size than stored was accepted")
    try:
        donkit.GeometricPairs(root, split="all", fresh=True)
    except donkit.DatasetError as e:
        assert "augmented=True" in str(e) and "manifest.json" in str(e), str(e)
    else:
        raise AssertionError("fresh un-augmented geometric pairs accepted")
    return out


def bilinear(img, u, v):
    """``img`` (H, W, 3) sampled at idx points (u, v), as float."""
    h, w = img.shape[:2]
    x0 = np.clip(np.floor(u).astype(int), 0, w - 1)
    y0 = np.clip(np.floor(v).astype(int), 0, h - 1)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (u - x0)[:, None], (v - y0)[:, None]
    f = img.astype(np.float64)
    top = f[y0, x0] * (1 - fx) + f[y0, x1] * fx
    bottom = f[y1, x0] * (1 - fx) + f[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def check_geometric_aug(root):
    """GeometricPairs(augmented=True): the replay serves geometric_aug/<scene>.npz
    (its corr, its views' sizes), its views show frame A and B where the
    correspondences say (colour at u′, v′ = colour of the geometric row in
    A, for views without colour jitter); fresh draws are deterministic and
    differ between epochs; with no augmentation they are the frames."""
    tables, geo = {}, {}
    items, compared, diffs = 0, 0, []
    for it in donkit.GeometricPairs(root, split="all", augmented=True, shuffle=False):
        scene, m = it["scene"], it["pair"]
        if scene not in tables:
            tables[scene] = np.load(os.path.join(root, "geometric_aug", f"{scene}.npz"))
            geo[scene] = np.load(os.path.join(root, "geometric", f"{scene}.npz"))
        z, g = tables[scene], geo[scene]
        params = json.loads(bytes(z["aug"]).decode())[m]
        count = int(z["count"][m])
        assert it["count"] == count == params["count"], (it["count"], count)
        np.testing.assert_array_equal(it["corr"][:count], z["corr"][m, :count])
        assert np.isnan(it["corr"][count:]).all()
        assert it["view1"].shape == (*params["view1"]["crop"]["size"], 3)
        assert it["view2"].shape == (*params["view2"]["crop"]["size"], 3)
        assert (int(z["frame_a"][m]), int(z["frame_b"][m])) == tuple(it["frames"])
        rows = z["row"][m, :count]
        for k, view, uv in ((0, it["view1"], g["uv_a"][m, rows]), (2, it["view2"], g["uv_b"][m, rows])):
            if params["view1" if k == 0 else "view2"]["jitter"]["applied"] or count == 0:
                continue
            key = it["key"] if k == 0 else it["key_b"]
            frame = png(stored_samples_key(root, key))
            c = it["corr"][:count]
            seen, want = bilinear(view, c[:, k], c[:, k + 1]), bilinear(frame, uv[:, 0], uv[:, 1])
            # Against a control: the same pixels joined to the wrong rows.
            wrong = np.roll(want, max(1, count // 2), axis=0)
            diffs.append((np.abs(seen - want).ravel(), np.abs(seen - wrong).ravel()))
            compared += 1
        items += 1
    assert items > 0 and compared > 0, (items, compared)
    # The views shrink these small frames (prefiltered), so colours agree up
    # to blur: far better than with the wrong rows, in every view.
    right = float(np.median(np.concatenate([r for r, _ in diffs])))
    control = float(np.median(np.concatenate([w for _, w in diffs])))
    assert right < 8.0 and right < 0.4 * control, f"median colour difference {right}, with the wrong rows {control}"

    def run(epoch, seed=5, **kw):
        ds = donkit.GeometricPairs(root, fold=0, split="train", augmented=True, fresh=True, seed=seed, epoch=epoch, **kw)
        return {(it["key"], it["pair"]): (it["view1"].tobytes(), it["view2"].tobytes(), it["corr"].tobytes(), it["count"]) for it in ds}

    a, again, other = run(0), run(0), run(1)
    assert a == again, "fresh draws are deterministic in (seed, epoch)"
    assert a.keys() == other.keys(), "every epoch serves every pair"
    differ = sum(a[k][:3] != other[k][:3] for k in a)
    assert differ == len(a), f"epoch 1 repeats {len(a) - differ} of epoch 0's views"
    plain = donkit.GeometricPairs(root, fold=0, split="train", augmented=True, fresh=True, aug={"p": [0, 0, 0, 0]}, shuffle=False)
    it = next(iter(plain))
    assert np.array_equal(it["view1"], png(stored_samples_key(root, it["key"])))
    assert np.array_equal(it["view2"], png(stored_samples_key(root, it["key_b"])))
    z = np.load(os.path.join(root, "geometric", f"{it['scene']}.npz"))
    n = int(z["count"][it["pair"]])
    assert it["count"] == n
    np.testing.assert_array_equal(it["corr"][:n, :2], z["uv_a"][it["pair"], :n])
    np.testing.assert_array_equal(it["corr"][:n, 2:], z["uv_b"][it["pair"], :n])
    return {"items": items, "views_compared": compared, "median_diff": right, "median_diff_wrong_rows": control, "fresh_items": len(a), "epochs_differ": differ}


def check_tables(root):
    t = donkit.MatchTable(root, "seq-a", fold=None)
    z = np.load(os.path.join(root, "matches", "seq-a.npz"))
    for name in ("frame_a", "frame_b", "uv_a", "uv_b", "z_a", "z_b", "valid", "motion"):
        np.testing.assert_array_equal(getattr(t, name), z[name], err_msg=name)
        assert getattr(t, name).dtype == z[name].dtype, name
    return {"pairs": len(t), "keypoints": t.keypoints}


def check_torchvision(root, samples):
    """Where torchvision is installed: the package's replayed views against the
    README's torchvision replay of aug.json (PSNR on clean pixels)."""
    try:
        import torch
        import torchvision  # noqa: F401
        from donkit.reference import replay
    except ImportError:
        return "skipped: torchvision is not installed (the committed golden fixtures cover the renderer)"

    def blur(x):  # σ = 1.5 px Gaussian (radius 4), separable, zero outside
        t = torch.from_numpy(np.ascontiguousarray(x)).permute(2, 0, 1)[:, None].float()
        k = torch.exp(-torch.arange(-4, 5).float() ** 2 / (2 * 1.5**2))
        k /= k.sum()
        t = torch.nn.functional.conv2d(t, k.view(1, 1, 1, 9), padding=(0, 4))
        t = torch.nn.functional.conv2d(t, k.view(1, 1, 9, 1), padding=(4, 0))
        return t[:, 0].permute(1, 2, 0).numpy()

    def erode(m, r):
        t = torch.from_numpy(~m)[None, None].float()
        return ~(torch.nn.functional.max_pool2d(t, 2 * r + 1, 1, r)[0, 0].numpy() > 0)

    def psnr(a, b, sel):
        return float(10 * np.log10(255.0**2 / max(float(np.mean((a - b)[sel] ** 2)), 1e-12)))

    # Judged as the design note and preprocess/tests/torchvision_golden.rs judge a
    # replay: the interior of the valid region (torchvision's mask exactly 1, and
    # ours, eroded by 1 px), plain and after a σ = 1.5 px blur of both.
    plain, blurred = [], []
    for i, item in enumerate(donkit.SyntheticPairs(root, split="all", shuffle=False)):
        s = samples[item["key"]]
        orig = torch.from_numpy(png(s["rgb.png"]).copy()).permute(2, 0, 1).float() / 255
        v = json.loads(s["aug.json"])[item["pair"]]
        for view, ours in (("view1", item["view1"]), ("view2", item["view2"])):
            tv = replay(orig, v[view]).permute(1, 2, 0).numpy() * 255
            mask = replay(torch.ones_like(orig), v[view], jitter=False).permute(1, 2, 0).numpy().min(-1) >= 1.0
            inner = erode(mask & (ours.max(-1) > 0), 1)
            if inner.sum() < 200:
                continue
            o = ours.astype(np.float32)
            plain.append(psnr(o, tv, inner))
            blurred.append(psnr(blur(o), blur(tv), erode(inner, 4)))
        if i >= 30:
            break
    out = {
        "views": len(plain),
        "psnr_db_min_median": [round(min(plain), 1), round(float(np.median(plain)), 1)],
        "blurred_psnr_db_min_median": [round(min(blurred), 1), round(float(np.median(blurred)), 1)],
    }
    # The design note's acceptance (≥ 30 dB, ≥ 40 dB blurred), on the median view:
    # the test's frames are rendered at 160×120 without antialiasing, so the
    # worst views (strong shrinking) show torchvision's aliasing, not ours.
    assert np.median(plain) >= 30.0 and np.median(blurred) >= 40.0, out
    return out


def check_sets(root):
    """`set=` selects tables by role: the fold set is the default selection;
    unknown names and `all` are errors that say why."""
    base = donkit.evaluate(root, random=3)
    folds = donkit.evaluate(root, random=3, set="folds")
    assert folds["set"] == "folds" and "set" not in base, (folds.get("set"), base.get("set"))
    assert folds["overall"] == base["overall"] and folds["scenes"] == base["scenes"]
    errors = {}
    for bad, want in (("nope", "unknown evaluation set `nope`"), ("all", "one set per call")):
        try:
            donkit.evaluate(root, random=3, set=bad)
        except ValueError as e:
            assert want in str(e), (bad, str(e))
            errors[bad] = str(e)
        else:
            raise AssertionError(f"set={bad!r} was accepted")
    return {"fold_set_scenes": len(folds["scenes"]), "errors": sorted(errors)}


def main():
    root, scratch = sys.argv[1], sys.argv[2]
    samples = stored_samples(root)
    report = {
        "views": check_views(root, samples),
        "loader_synthetic": check_loader(root, "synthetic", 0),
        "loader_geometric": check_loader(root, "geometric", 0),
        "collate": check_collate(root),
        "fresh": check_fresh(root),
        "geometric_aug": check_geometric_aug(root),
        "damage": check_damage(root, scratch),
        "tables": check_tables(root),
        "torchvision": check_torchvision(root, samples),
        "evaluate_random_3": donkit.evaluate(root, random=3),
        "sets": check_sets(root),
        "format_version": donkit.FORMAT_VERSION,
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
