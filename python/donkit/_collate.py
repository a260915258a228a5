"""A DataLoader ``collate_fn`` that hands batches from the workers to the
training process through reused shared memory.

torch's default collate stacks each batch of a worker into *new* shared
memory, and the training process frees it after the step. Every batch then
pays for faulting in fresh pages (on the machines we measured, about 1 ms
per MB: 2 ms per pair of 640×480 views, as much as rendering them) and
for freeing them again, on the training process's core. ``donkit.collate``
returns the same batch (a dict of tensors stacked along a new first
dimension, lists for strings, exactly what ``default_collate`` returns for
the pairs' items), but each worker writes it into one of a few shared
buffers that it reuses:

    loader = DataLoader(ds, batch_size=8, num_workers=2, collate_fn=donkit.collate)

The protocol:

- A buffer is a file in ``/dev/shm`` that the worker creates and maps. Its
  first byte says whether it is in use. The worker takes a buffer that is
  not in use (or creates one), sets the byte, and writes the batch after
  the header. What goes through torch's queue is then the buffer's name and
  the layout, a few hundred bytes.
- The training process maps the buffer the first time it sees it, removes
  its name (both processes keep their mappings), and builds the tensors on
  the mapping without a copy.
- When the last tensor (or view of one) of the batch is freed, the training
  process clears the in-use byte, and the worker may write the buffer
  again. A batch that is kept (stored in a list, say) keeps its buffer,
  and the worker makes a new one. The memory is what torch's collate would
  hold, never more: one buffer per live batch.
- At exit the worker marks its buffers closed and removes the names the
  training process has not taken. The training process drops its mapping
  of a closed buffer once no tensor refers to it.

Where it does not apply, it is ``default_collate``: in the main process
(``num_workers=0``), where ``/dev/shm`` is missing, and for batches whose
items are not dicts of arrays, numbers and strings.
"""

from __future__ import annotations

import ctypes
import mmap
import multiprocessing.util
import os
import secrets
import sys
import threading
import weakref
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["collate"]

_HEADER = 64  # byte 0: in use; byte 1: closed (the worker has exited)
_ALIGN = 64
_SHM_DIR = "/dev/shm"


def collate(items: Sequence[Any]) -> Any:
    """``collate_fn`` for torch's DataLoader: ``default_collate``'s batch,
    handed from a worker through one of its reused shared buffers."""
    torch = sys.modules.get("torch")
    if torch is None:
        raise RuntimeError("donkit.collate is a collate_fn for torch's DataLoader: import torch first")
    from torch.utils.data import default_collate, get_worker_info

    if get_worker_info() is None or not _shm_available():
        return default_collate(items)
    batch = _pack(items)
    return default_collate(items) if batch is None else batch


# --- the worker's side -------------------------------------------------------

class _Buffer:
    __slots__ = ("path", "mm", "capacity")

    def __init__(self, path: str, mm: mmap.mmap, capacity: int) -> None:
        self.path, self.mm, self.capacity = path, mm, capacity


class _Pool:
    """The buffers of one worker process (made on first use, after the fork)."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.prefix = f"donkit-{self.pid}-{secrets.token_hex(4)}"
        self.buffers: List[_Buffer] = []
        # At the worker's exit (multiprocessing runs these after the process's
        # target returns): mark every buffer closed, remove the names left.
        multiprocessing.util.Finalize(None, _close_pool, args=(self.buffers,), exitpriority=10)

    def take(self, size: int) -> _Buffer:
        """A buffer of at least `size` bytes after the header, marked in use."""
        best: Optional[_Buffer] = None
        for b in self.buffers:
            if b.mm[0] == 0 and b.capacity >= size and (best is None or b.capacity < best.capacity):
                best = b
        if best is None:
            capacity = -(-size // mmap.PAGESIZE) * mmap.PAGESIZE
            path = os.path.join(_SHM_DIR, f"{self.prefix}-{len(self.buffers)}")
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                os.ftruncate(fd, _HEADER + capacity)
                mm = mmap.mmap(fd, _HEADER + capacity)
            except BaseException:
                os.unlink(path)
                raise
            finally:
                os.close(fd)
            best = _Buffer(path, mm, capacity)
            self.buffers.append(best)
        best.mm[0] = 1
        return best


def _close_pool(buffers: List[_Buffer]) -> None:
    for b in buffers:
        b.mm[1] = 1
        try:
            os.unlink(b.path)
        except FileNotFoundError:  # the training process took the name
            pass


_pool: Optional[_Pool] = None


def _the_pool() -> _Pool:
    global _pool
    if _pool is None or _pool.pid != os.getpid():  # not the parent's pool after a fork
        _pool = _Pool()
    return _pool


def _shm_available() -> bool:
    return os.path.isdir(_SHM_DIR) and os.access(_SHM_DIR, os.W_OK)


def _plan(values: Sequence[Any], offset: List[int], copies: List[Tuple[int, Any]]) -> Optional[Tuple]:
    """The layout of the batch of `values` (one per item), as
    ``default_collate`` would return it: ``("array", offset, shape, dtype)``
    for what goes into the buffer (`copies` gets the sources), ``("value",
    list)`` for strings, ``("dict", fields)`` and ``("list", parts)``. None
    for what ``default_collate`` should handle itself (other types, or items
    that do not agree, which it reports)."""
    first = values[0]
    kind = type(first)
    if any(type(v) is not kind for v in values):
        return None
    if kind is dict:
        keys = list(first)
        if any(list(v) != keys for v in values):
            return None
        fields = []
        for k in keys:
            sub = _plan([v[k] for v in values], offset, copies)
            if sub is None:
                return None
            fields.append((k, sub))
        return ("dict", fields)
    if kind in (tuple, list):
        if any(len(v) != len(first) for v in values):
            return None
        parts = []
        for column in zip(*values):
            sub = _plan(list(column), offset, copies)
            if sub is None:
                return None
            parts.append(sub)
        return ("list", parts)
    if kind is str:
        return ("value", list(values))
    if kind is np.ndarray:  # copied item by item into place, not stacked first
        if first.dtype.kind not in "biuf" or any(v.shape != first.shape or v.dtype != first.dtype for v in values):
            return None
        return _leaf((len(values),) + first.shape, first.dtype, values, offset, copies)
    if kind is bool:
        return _leaf((len(values),), np.dtype(np.bool_), [np.array(values, np.bool_)], offset, copies)
    if kind is int:
        return _leaf((len(values),), np.dtype(np.int64), [np.array(values, np.int64)], offset, copies)
    if kind is float:
        return _leaf((len(values),), np.dtype(np.float64), [np.array(values, np.float64)], offset, copies)
    if isinstance(first, np.generic) and first.dtype.kind in "biuf":  # numpy scalars keep their dtype
        return _leaf((len(values),), first.dtype, [np.array(values, first.dtype)], offset, copies)
    return None


def _leaf(shape: Tuple[int, ...], dtype: np.dtype, sources: Sequence[np.ndarray], offset: List[int], copies: List[Tuple[int, Any]]) -> Tuple:
    at = -(-offset[0] // _ALIGN) * _ALIGN
    offset[0] = at + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    copies.append((at, sources))
    return ("array", at, shape, dtype.str)


def _pack(items: Sequence[Any]) -> Optional["_Batch"]:
    if not items:
        return None
    offset = [0]
    copies: List[Tuple[int, Any]] = []
    layout = _plan(items, offset, copies)
    if layout is None:
        return None
    size = offset[0]
    buf = _the_pool().take(max(size, 1))
    try:
        for at, sources in copies:
            n = sources[0].nbytes
            dst = np.frombuffer(buf.mm, np.uint8, n * len(sources), _HEADER + at).reshape(len(sources), n)
            for i, a in enumerate(sources):
                dst[i] = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
            del dst
    except BaseException:
        buf.mm[0] = 0
        raise
    return _Batch(buf.path, size, layout)


class _Batch:
    """A batch in a worker's buffer; unpickled in the training process as the
    batch itself (tensors on the buffer)."""

    __slots__ = ("path", "size", "layout")

    def __init__(self, path: str, size: int, layout: Tuple) -> None:
        self.path, self.size, self.layout = path, size, layout

    def __reduce__(self) -> Tuple[Any, Tuple[str, int, Tuple]]:
        return (_attach, (self.path, self.size, self.layout))


# --- the training process's side ---------------------------------------------

_lock = threading.Lock()
_mapped: Dict[str, "_Mapping"] = {}  # the buffers this process has taken, by name


class _Mapping:
    """The training process's mapping of a worker's buffer."""

    __slots__ = ("mm", "anchor", "address")

    def __init__(self, mm: mmap.mmap) -> None:
        self.mm = mm
        self.anchor = ctypes.c_char.from_buffer(mm, _HEADER)  # holds the mapping while any tensor is on it
        self.address = ctypes.addressof(self.anchor)


class _Lease:
    """One batch's hold on a buffer. Every array of the batch refers to it
    (through its ``base``), so it is freed with the last of them, and the
    buffer is then given back to the worker."""

    __slots__ = ("mapping", "__weakref__")

    def __init__(self, mapping: _Mapping) -> None:
        self.mapping = mapping


class _Leaf:
    """An array of the batch, for ``np.asarray`` (which keeps it as the
    array's base; ``np.frombuffer`` would keep only a new memoryview)."""

    __slots__ = ("lease", "__array_interface__")

    def __init__(self, lease: _Lease, at: int, shape: Tuple[int, ...], dtype: str) -> None:
        self.lease = lease
        self.__array_interface__ = {
            "data": (lease.mapping.address + at, False),
            "shape": tuple(shape),
            "typestr": dtype,
            "version": 3,
        }


def _attach(path: str, size: int, layout: Tuple) -> Any:
    with _lock:
        mapping = _mapped.get(path)
        if mapping is None:
            for name, m in list(_mapped.items()):  # forget buffers of workers that have exited
                if m.mm[1] == 1:
                    del _mapped[name]  # (their tensors keep the mapping while they live)
            try:
                fd = os.open(path, os.O_RDWR)
            except OSError as e:
                raise RuntimeError(f"donkit.collate: the worker's batch buffer {path} is gone ({e})") from e
            try:
                mm = mmap.mmap(fd, 0)
            finally:
                os.close(fd)
            os.unlink(path)  # both processes keep their mappings; nothing is left behind
            if len(mm) < _HEADER + size:
                raise RuntimeError(f"donkit.collate: the batch buffer {path} has {len(mm)} bytes, the batch needs {_HEADER + size}")
            mapping = _Mapping(mm)
            _mapped[path] = mapping
    lease = _Lease(mapping)
    weakref.finalize(lease, _release, mapping.mm)
    torch = sys.modules.get("torch")
    return _build(layout, lease, torch)


def _release(mm: mmap.mmap) -> None:
    if not mm.closed:
        mm[0] = 0


def _build(layout: Tuple, lease: _Lease, torch: Any) -> Any:
    kind = layout[0]
    if kind == "dict":
        return {k: _build(sub, lease, torch) for k, sub in layout[1]}
    if kind == "list":
        return [_build(sub, lease, torch) for sub in layout[1]]
    if kind == "value":
        return layout[1]
    _, at, shape, dtype = layout
    arr = np.asarray(_Leaf(lease, at, shape, dtype))
    return torch.from_numpy(arr) if torch is not None else arr
