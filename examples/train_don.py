#!/usr/bin/env python3
"""Train a dense descriptor network (D = 16) the way the method does, on a
donkit dataset, one model per fold, and write descriptor images of each
fold's test frames for `evaluate --desc`.

    # once, outside the repository (torch is never installed in CI)
    python -m venv /work/tv-venv && /work/tv-venv/bin/pip install torch pillow ./python
    cargo run -p donkit-cell-tools --bin donkit-demo            # the simulated cell's dataset
    /work/tv-venv/bin/python examples/train_don.py out/demo/dataset --method synthetic --out out/don-synthetic
    cargo run --release -p donkit-dataset-tools --bin evaluate -- out/demo/dataset --desc out/don-synthetic/desc

The dataset may be a bucket's URL (``s3://lab/datasets/v1``, credentials in
``AWS_*``): the pairs stream from it through the local cache, and the test
frames' shards are fetched for the descriptor images (``donkit.local_copy``).

- ``--method synthetic``: ``donkit.SyntheticPairs(fresh=True)``, two views of
  one frame with the dataset's augmentations, new ones every epoch.
- ``--method geometric``: ``donkit.GeometricPairs``, frames A and B of a
  registered sequence with depth-derived correspondences (the baseline).
- ``--method geometric-aug``: ``donkit.GeometricPairs(augmented=True,
  fresh=True)``, the same pairs through views drawn every epoch with the
  synthetic augmentations at p = 0.5 each (the method's geometric baseline).

Loss: NT-Xent (InfoNCE both ways, τ = 0.07) over the correspondences of each
pair (up to 2048), descriptors sampled bilinearly at the sub-pixel
positions. The network is a small U-Net, fully convolutional, trained at
the views' size (``--size``, default 120×160) and applied to the frames
resized to the same scale; its descriptors are upsampled to the frame's
size and L2-normalised. CUDA is used when present; nothing needs it.
"""
import argparse
import json
import os
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image

import donkit


def block(cin, cout, stride=1):
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class DescriptorNet(nn.Module):
    """A small U-Net: three scales down, skip connections up, D channels out."""

    def __init__(self, dim=16, width=24):
        super().__init__()
        w = width
        self.e1, self.e2, self.e3 = block(3, w), block(w, 2 * w, 2), block(2 * w, 4 * w, 2)
        self.e4 = block(4 * w, 4 * w, 2)
        self.d3, self.d2, self.d1 = block(8 * w, 4 * w), block(6 * w, 2 * w), block(3 * w, w)
        self.out = nn.Conv2d(w, dim, 1)

    def forward(self, x):
        x = (x - 0.45) / 0.25
        a = self.e1(x)
        b = self.e2(a)
        c = self.e3(b)
        d = self.e4(c)
        up = lambda t, s: F.interpolate(t, size=s.shape[-2:], mode="bilinear", align_corners=False)  # noqa: E731
        c = self.d3(torch.cat([up(d, c), c], 1))
        b = self.d2(torch.cat([up(c, b), b], 1))
        a = self.d1(torch.cat([up(b, a), a], 1))
        return F.normalize(self.out(a), dim=1)


def sample(desc, uv):
    """Descriptors (N, D) of one image (D, H, W) at idx positions uv (N, 2)."""
    _, h, w = desc.shape
    g = torch.stack([uv[:, 0] / (w - 1) * 2 - 1, uv[:, 1] / (h - 1) * 2 - 1], -1)
    return F.grid_sample(desc[None], g[None, None], mode="bilinear", align_corners=True)[0, :, 0].t()


def nt_xent(d1, d2, tau):
    """InfoNCE both ways: row i of d1 matches row i of d2, every other row is a negative."""
    logits = d1 @ d2.t() / tau
    target = torch.arange(len(d1), device=d1.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.t(), target))


def to_small(img_u8, size):
    """uint8 (B, H, W, 3) → float (B, 3, h, w) at `size`, area-averaged."""
    x = img_u8.permute(0, 3, 1, 2).float() / 255
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=size, mode="area")
    return x


def scale_uv(uv, src_hw, dst_hw):
    """idx pixels of an image of src_hw in one of dst_hw (centres at integers)."""
    sx, sy = dst_hw[1] / src_hw[1], dst_hw[0] / src_hw[0]
    return torch.stack([(uv[..., 0] + 0.5) * sx - 0.5, (uv[..., 1] + 0.5) * sy - 0.5], -1)


def batches(args, fold, epoch_seed):
    kw = dict(fold=fold, split="train", seed=args.seed, epoch=epoch_seed)
    if args.method == "synthetic":
        aug = json.loads(args.aug) if args.aug else None
        ds = donkit.SyntheticPairs(args.dataset, fresh=True, size=tuple(args.size), aug=aug, **kw)
    elif args.method == "geometric-aug":
        aug = json.loads(args.aug) if args.aug else None
        ds = donkit.GeometricPairs(args.dataset, augmented=True, fresh=True, size=tuple(args.size), aug=aug, **kw)
    else:
        ds = donkit.GeometricPairs(args.dataset, **kw)
    return torch.utils.data.DataLoader(
        ds, batch_size=args.batch, num_workers=args.workers, drop_last=True, collate_fn=donkit.collate
    )


def train(args, fold, device):
    torch.manual_seed(args.seed + fold)
    net = DescriptorNet(args.dim, args.width).to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps, pct_start=0.1)
    step, epoch, t0, losses = 0, 0, time.time(), []
    size = tuple(args.size)
    while step < args.steps:
        for b in batches(args, fold, epoch):
            v1 = to_small(b["view1"], size).to(device)
            v2 = to_small(b["view2"], size).to(device)
            corr = b["corr"]
            if args.method == "geometric":  # frames at full size: correspondences scaled to the network's input
                hw = tuple(b["view1"].shape[1:3])
                corr = torch.cat([scale_uv(corr[..., :2], hw, size), scale_uv(corr[..., 2:], hw, size)], -1)
            d1, d2 = net(v1), net(v2)
            loss = 0.0
            for i in range(len(corr)):
                n = int(b["count"][i])
                if n < 8:
                    continue
                c = corr[i, :n].to(device)
                if n > args.corr:
                    c = c[torch.randperm(n, device=device)[: args.corr]]
                loss = loss + nt_xent(sample(d1[i], c[:, :2]), sample(d2[i], c[:, 2:]), args.tau)
            loss = loss / len(corr)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            step += 1
            if step % 100 == 0:
                print(f"fold {fold} step {step}/{args.steps} loss {np.mean(losses[-100:]):.3f} "
                      f"({(time.time() - t0) / step:.2f} s/step)", flush=True)
            if step >= args.steps:
                break
        epoch += 1
    return net, {"steps": step, "epochs": epoch, "final_loss": float(np.mean(losses[-100:])),
                 "seconds": round(time.time() - t0, 1)}


@torch.no_grad()
def write_descriptors(args, net, fold, device):
    """H×W×D float16 descriptor images of every frame the fold's test tables use."""
    net.eval()
    root = donkit.local_copy(args.dataset)  # a bucket's URL: its small files in the cache
    folds = json.load(open(os.path.join(root, "folds.json")))
    entry = next(f for f in folds["folds"] if f["fold"] == fold)
    out = os.path.join(args.out, "desc", f"fold{fold}")
    os.makedirs(out, exist_ok=True)
    written, local = 0, {}
    for scene in entry["test"]:
        table = donkit.MatchTable(args.dataset, scene, fold=fold)
        frames = sorted(set(table.frame_a.tolist()) | set(table.frame_b.tolist()))
        rows = json.load(open(os.path.join(root, "frames", f"{scene}.json")))["frames"]
        for f in frames:
            key, shard = rows[f]["key"], rows[f]["shard"]
            if shard not in local:
                local[shard] = os.path.join(donkit.local_copy(args.dataset, [shard]), shard)
            rgb = read_rgb(local[shard], key).copy()
            x = to_small(torch.from_numpy(rgb)[None], tuple(args.size)).to(device)
            d = net(x)
            d = F.normalize(F.interpolate(d, size=rgb.shape[:2], mode="bilinear", align_corners=False), dim=1)
            np.save(os.path.join(out, f"{key}.npy"), d[0].permute(1, 2, 0).cpu().numpy().astype(np.float16))
            written += 1
    net.train()
    return written


_shards = {}


def read_rgb(shard_path, key):
    import tarfile

    if shard_path not in _shards:
        _shards.clear()
        _shards[shard_path] = tarfile.open(shard_path)
    tf = _shards[shard_path]
    for suffix in ("rgb.png", "rgb.jpg"):
        try:
            m = tf.getmember(f"{key}.{suffix}")
        except KeyError:
            continue
        return np.asarray(Image.open(tf.extractfile(m)).convert("RGB"))
    raise KeyError(f"{shard_path}: no colour member for {key}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--method", choices=["synthetic", "geometric", "geometric-aug"], default="synthetic")
    ap.add_argument("--out", required=True)
    ap.add_argument("--folds", type=int, nargs="*", help="folds to train (default: all of folds.json)")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=4, help="pairs per step")
    ap.add_argument("--corr", type=int, default=2048, help="correspondences per pair in the loss")
    ap.add_argument("--tau", type=float, default=0.07)
    ap.add_argument("--dim", type=int, default=16)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--size", type=int, nargs=2, default=[120, 160], metavar=("H", "W"))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--aug", help='synthetic, geometric-aug: augmentation settings to change, JSON (e.g. \'{"jitter": [0.2, 0.2, 0.2, 0]}\')')
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    folds = json.load(open(os.path.join(donkit.local_copy(args.dataset), "folds.json")))
    todo = args.folds if args.folds else [f["fold"] for f in folds["folds"]]
    os.makedirs(args.out, exist_ok=True)
    log = {"method": args.method, "device": str(device), "args": vars(args), "folds": {}}
    for fold in todo:
        net, info = train(args, fold, device)
        info["descriptor_images"] = write_descriptors(args, net, fold, device)
        torch.save(net.state_dict(), os.path.join(args.out, f"fold{fold}.pt"))
        log["folds"][fold] = info
        print(json.dumps({"fold": fold, **info}), flush=True)
        with open(os.path.join(args.out, "train.json"), "w") as f:
            json.dump(log, f, indent=1)


if __name__ == "__main__":
    main()
