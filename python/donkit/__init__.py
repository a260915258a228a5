"""Training pairs for dense visual descriptors, from a donkit dataset.

The datasets are read and the views rendered by the Rust core (the format
crate and the renderer of ``preprocess --render-views``), so a replayed view
is byte-identical to the one ``--render-views`` writes, and fresh pairs are
drawn in Rust at hundreds of pairs per second per core.

    import donkit, torch
    ds = donkit.SyntheticPairs("out/demo/dataset", fold=0, split="train", fresh=True, seed=1)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=2, collate_fn=donkit.collate)
    for epoch in range(10):
        ds.set_epoch(epoch)
        for batch in loader:
            view1, view2, corr = batch["view1"], batch["view2"], batch["corr"]

Every item is a dict of numpy arrays (the rendered views are handed over
without a copy): ``view1``, ``view2`` uint8 H×W×3; ``corr`` float32 (N, 4),
columns u′, v′, u″, v″ in idx pixels (x = column, y = row, pixel centres at
integers), NaN past ``count``; ``count``; ``key`` (and ``key_b``), ``scene``,
``pair`` and ``frames``.

``collate_fn=donkit.collate`` is torch's default collate, except that a
worker hands its batches to the training process through shared buffers it
reuses instead of new shared memory per batch (see ``donkit.collate``); at
640×480 that is about half of what a worker spends per pair.

Under a DataLoader with workers, and under DDP, every item of an epoch is
served exactly once across all workers of all ranks: the shards are put in
an order seeded by (seed, epoch), each rank takes a contiguous slice of it
and each of its workers a contiguous part of that, shuffled within a buffer
of ``buffer`` frames. ``worker`` and ``rank`` take (index, count); when None
they come from torch's worker info and from torch.distributed (or the
``RANK`` and ``WORLD_SIZE`` variables). No
thread and no file is opened before a worker starts iterating, so the
dataset is safe to fork and to pickle (``spawn``).

A dataset may be a bucket's URL (``"s3://bucket/prefix"``, ``gs://``,
``az://``; credentials and endpoint from ``AWS_*`` and ``~/.aws``, as the
AWS CLI takes them). The manifest and the small files are fetched when the
dataset is made; each worker fetches the shards it reads into a local cache
shared by the workers and ranks of a machine (``cache_dir``, default
``$DONKIT_CACHE`` or ``~/.cache/donkit``), each file checked against the
manifest's blake3, at most ``cache_bytes`` of shards kept (least recently
used go first). The coverage is the same: every item once per epoch. Each
process makes its own store client (after a fork, a new one).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any, Dict, Iterator, Optional, Sequence, Tuple

from . import _native
from ._native import DatasetError, FORMAT_VERSION
from ._collate import collate

__all__ = [
    "DatasetError",
    "FORMAT_VERSION",
    "GeometricPairs",
    "MatchTable",
    "SyntheticPairs",
    "collate",
    "evaluate",
    "local_copy",
]

try:  # Subclass torch's IterableDataset when torch is there, so DataLoader treats it as iterable.
    from torch.utils.data import IterableDataset as _Base
except ImportError:  # pragma: no cover - torch is optional
    _Base = object  # type: ignore[assignment,misc]


def _worker_info() -> Tuple[int, int]:
    torch = sys.modules.get("torch")
    if torch is None:
        return (0, 1)
    info = torch.utils.data.get_worker_info()
    return (info.id, info.num_workers) if info is not None else (0, 1)


def _rank_info() -> Tuple[int, int]:
    torch = sys.modules.get("torch")
    if torch is not None:
        dist = torch.distributed
        if dist.is_available() and dist.is_initialized():
            return (dist.get_rank(), dist.get_world_size())
    rank, world = os.environ.get("RANK"), os.environ.get("WORLD_SIZE")
    if rank is not None and world is not None:
        return (int(rank), int(world))
    return (0, 1)


def _pair(name: str, value: Optional[Tuple[int, int]]) -> Optional[Tuple[int, int]]:
    if value is None:
        return None
    index, count = (int(v) for v in value)
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"{name}=({index}, {count}): want (index, count) with 0 <= index < count")
    return (index, count)


class _Pairs(_Base):  # type: ignore[misc,valid-type]
    _kind = ""

    def __init__(
        self,
        dataset: "os.PathLike[str] | str",
        fold: Optional[int] = None,
        split: str = "train",
        size: Optional[Tuple[int, int]] = None,
        fresh: bool = False,
        seed: int = 0,
        epoch: int = 0,
        worker: Optional[Tuple[int, int]] = None,
        rank: Optional[Tuple[int, int]] = None,
        shuffle: bool = True,
        buffer: int = 8,
        aug: Optional[Dict[str, Any]] = None,
        cache_dir: "Optional[os.PathLike[str] | str]" = None,
        cache_bytes: Optional[int] = None,
    ) -> None:
        # A bucket's URL (s3://, gs://, az://) is kept as it is: each worker
        # fetches its shards into the local cache (cache_dir, default
        # $DONKIT_CACHE or ~/.cache/donkit; at most cache_bytes of shards).
        self.dataset = dataset if isinstance(dataset, str) else os.fspath(dataset)
        self.cache_dir = None if cache_dir is None else os.fspath(cache_dir)
        self.cache_bytes = None if cache_bytes is None else int(cache_bytes)
        self.fold = fold
        self.split = split
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.fresh = bool(fresh)
        self.seed = int(seed)
        self.epoch = int(epoch)
        self.worker = _pair("worker", worker)
        self.rank = _pair("rank", rank)
        self.shuffle = bool(shuffle)
        self.buffer = int(buffer)
        self.aug = None if aug is None else json.dumps(dict(aug))
        self._len: Optional[Tuple[Tuple[int, int], int]] = None
        # Check the options against the dataset now (a clear error before any
        # worker starts); the stream itself is opened in each worker.
        self._stream((0, 1), (0, 1))

    def set_epoch(self, epoch: int) -> None:
        """The epoch of the next iteration (the shard order and fresh draws depend on it)."""
        self.epoch = int(epoch)

    def consumer(self) -> Tuple[Tuple[int, int], Tuple[int, int]]:
        """((rank, ranks), (worker, workers)) of the calling process."""
        rank = self.rank if self.rank is not None else _rank_info()
        worker = self.worker if self.worker is not None else _worker_info()
        return (rank, worker)

    def _stream(self, rank: Tuple[int, int], worker: Tuple[int, int]) -> Any:
        return _native.PairStream(
            self.dataset,
            self._kind,
            self.fold,
            self.split,
            self.size,
            self.fresh,
            self.seed,
            self.epoch,
            self.shuffle,
            self.buffer,
            rank,
            worker,
            self.aug,
            self.cache_dir,
            self.cache_bytes,
        )

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        rank, worker = self.consumer()
        return iter(self._stream(rank, worker))

    def __len__(self) -> int:
        """Items this rank serves in one epoch, all its workers together (the
        split among ranks does not depend on the number of workers)."""
        rank = self.rank if self.rank is not None else _rank_info()
        if self._len is None or self._len[0] != rank:  # the same every epoch: only the order changes
            self._len = (rank, len(self._stream(rank, (0, 1))))
        return self._len[1]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.dataset!r}, fold={self.fold}, split={self.split!r}, "
            f"fresh={self.fresh}, seed={self.seed}, epoch={self.epoch})"
        )


class SyntheticPairs(_Pairs):
    """Synthetic correspondence pairs: two augmented views of one frame.

    ``fresh=False`` replays the stored pairs (``aug.json`` and ``corr.npy``);
    ``fresh=True`` draws new views and correspondences with the dataset's
    augmentation settings, deterministic in (seed, epoch, frame, pair);
    ``size=(H, W)`` sets the views' size of fresh draws (replayed views keep
    the stored size); ``aug={...}`` replaces fields of the dataset's
    augmentation settings for fresh draws (``AugSettings`` names, e.g.
    ``{"jitter": [0.2, 0.2, 0.2, 0.0]}`` for no hue shift).
    """

    _kind = "synthetic"


class GeometricPairs(_Pairs):
    """Geometric correspondence pairs of ``geometric/<scene>.npz``: the
    colour frames A and B and their correspondences (u_a, v_a, u_b, v_b).

    ``augmented=True`` serves them the way the method's geometric baseline
    trains: view 1 of frame A and view 2 of frame B, each augmentation
    applied with p = 0.5 (``settings.tables.augment``), and the
    correspondences carried through both views (u′, v′, u″, v″).
    ``fresh=False`` replays ``geometric_aug/<scene>.npz``; ``fresh=True``
    draws new views per epoch, deterministic in (seed, epoch, scene, pair),
    and ``aug={...}`` replaces fields of those samplers' settings."""

    _kind = "geometric"

    def __init__(
        self,
        dataset: "os.PathLike[str] | str",
        fold: Optional[int] = None,
        split: str = "train",
        augmented: bool = False,
        **kw: Any,
    ):
        # (fresh=True without augmented=True is refused by the stream itself,
        # with the manifest's path.)
        self.augmented = bool(augmented)
        self._kind = "geometric_aug" if self.augmented else "geometric"
        super().__init__(dataset, fold=fold, split=split, **kw)


class MatchTable:
    """The ground-truth match table of a scene (``matches/<scene>.npz``, or
    the table of ``role`` in fold ``fold``) as numpy arrays: ``frame_a``,
    ``frame_b`` (M,), ``uv_a``, ``uv_b`` (M, K, 2), ``z_a``, ``z_b``,
    ``valid`` (M, K), ``motion`` (M, 3: twist_deg, tilt_deg, zoom)."""

    def __init__(self, dataset: "os.PathLike[str] | str", scene: str, fold: Optional[int] = None, role: str = "test"):
        d = _native.match_table(os.fspath(dataset), scene, fold, role)
        self.scene = scene
        self.path: str = d.pop("path")
        for name, value in d.items():
            setattr(self, name, value)

    def __len__(self) -> int:
        return int(self.frame_a.shape[0])

    @property
    def keypoints(self) -> int:
        return int(self.uv_a.shape[1])

    def __repr__(self) -> str:
        return f"MatchTable({self.path!r}: {len(self)} pairs x {self.keypoints} keypoints)"


def local_copy(
    dataset: "os.PathLike[str] | str",
    files: Sequence[str] = (),
    cache_dir: "Optional[os.PathLike[str] | str]" = None,
    cache_bytes: Optional[int] = None,
) -> str:
    """The dataset as a local directory, for code that reads its files
    itself (``folds.json``, ``frames/<scene>.json``, a shard's members): a
    local path is returned as it is; a bucket's URL gives the cache's copy,
    with the manifest and the small files, and each of ``files`` (paths
    relative to the dataset, e.g. ``"shards/seq-00-000000.tar"``) fetched
    and checked against the manifest's blake3; ``files="*"`` fetches
    every listed file. The shards of a copy may be evicted by later fetches
    beyond ``cache_bytes``: ask for a shard again before reading it."""
    wanted = ["*"] if files == "*" else [os.fspath(f) for f in files]
    return _native.local_copy(
        os.fspath(dataset),
        wanted,
        None if cache_dir is None else os.fspath(cache_dir),
        None if cache_bytes is None else int(cache_bytes),
    )


def evaluate(
    dataset: "os.PathLike[str] | str",
    predictions: "Optional[os.PathLike[str] | str]" = None,
    descriptors: "Optional[os.PathLike[str] | str]" = None,
    baseline: Optional[str] = None,
    random: Optional[int] = None,
    truth: bool = False,
    folds: Optional[Sequence[int]] = None,
    val: bool = False,
    scenes: Optional[Sequence[str]] = None,
    round_truth: bool = False,
    threads: int = 0,
    set: Optional[str] = None,
) -> Dict[str, Any]:
    """The ``evaluate`` binary's report (what its ``--json`` writes), for
    exactly one source: a directory of ``predictions`` or ``descriptors``,
    ``baseline="patch"``, ``random=seed`` or ``truth=True``; ``set`` picks
    an evaluation set by role (``"folds"``, ``"novel"``, ``"holdout"``,
    ``"invariance"`` or ``"invariance:<twist|zoom|tilt>"``)."""
    sources = [
        (name, value)
        for name, value in (
            ("predictions", predictions),
            ("descriptors", descriptors),
            ("patch", baseline),
            ("random", random),
            ("truth", truth or None),
        )
        if value is not None
    ]
    if len(sources) != 1:
        raise ValueError(f"give exactly one of predictions, descriptors, baseline, random, truth ({len(sources)} given)")
    (source, value), = sources
    if source == "patch" and value != "patch":
        raise ValueError(f"baseline={value!r}: the built-in baseline is 'patch'")
    path = os.fspath(value) if source in ("predictions", "descriptors") else None
    seed = int(value) if source == "random" else 0
    text = _native.evaluate_json(
        os.fspath(dataset),
        source,
        path,
        None if folds is None else [int(f) for f in folds],
        bool(val),
        None if scenes is None else list(scenes),
        bool(round_truth),
        seed,
        int(threads),
        set,
    )
    return json.loads(text)
