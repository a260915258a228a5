#!/usr/bin/env python3
"""Independent side of tests/format_interop.rs: numpy and webdataset against
donkit-format's encoders, both ways.

  check_format.py read DIR   numpy loads every `*.npy` and `*.npz` that Rust
                             wrote in DIR (one per dtype, and a zip64 .npz);
                             webdataset reads `members.tar`. Prints what it
                             found as JSON.
  check_format.py write DIR  numpy writes one `<dtype>.npy` per dtype and
                             `savez.npz`, for Rust to read. Prints the values.
"""
import json
import os
import sys

import numpy as np

DTYPES = ["|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"]


def values(dtype):
    """Six values of `dtype` in shape (2, 3), exercising its range."""
    d = np.dtype(dtype)
    if d.kind == "b":
        return np.array([[True, False, True], [False, False, True]])
    if d.kind in "ui":
        info = np.iinfo(d)
        return np.array([[0, 1, info.max], [info.min, 7, info.max - 1]], dtype=d)
    return np.array([[0.0, -1.5, 65504.0], [0.25, -0.0, 3.0]], dtype=d)


def main():
    mode, root = sys.argv[1], sys.argv[2]
    out = {}
    if mode == "write":
        for dt in DTYPES:
            name = dt.replace("|", "b").replace("<", "l")
            np.save(os.path.join(root, f"{name}.npy"), values(dt))
            out[name] = values(dt).astype(np.float64).ravel().tolist()
        np.savez(os.path.join(root, "savez.npz"), a=values("<f2"), b=values("<i8"))
    else:
        for f in sorted(os.listdir(root)):
            p = os.path.join(root, f)
            if f.endswith(".npy"):
                a = np.load(p, allow_pickle=False)
                out[f] = {"dtype": a.dtype.str, "shape": list(a.shape), "values": a.astype(np.float64).ravel().tolist()}
            elif f.endswith(".npz"):
                with np.load(p, allow_pickle=False) as z:
                    out[f] = {k: {"dtype": z[k].dtype.str, "values": z[k].astype(np.float64).ravel().tolist()}
                              for k in z.files}
        import webdataset as wds
        samples = list(wds.WebDataset(os.path.join(root, "members.tar"), shardshuffle=False))
        out["members.tar"] = [{k: (v.decode() if isinstance(v, bytes) else v) for k, v in s.items() if k != "__url__"}
                              for s in samples]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
