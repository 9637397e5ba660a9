"""Batches from DataLoader workers through a ring of reused shared buffers.

A worker hands a batch to the main process by moving every tensor's storage into a fresh shared-
memory segment and passing one file descriptor per tensor. An `AgentBatch` has 14 tensors; on
this machine that made one worker deliver 2,540 samples/s where the main process alone extracted
5,800 (numpy arrays pickled through the worker's pipe were slower still: the pipe moves 64 KB at a
time). Most of the cost is the fresh segments: creating them and faulting in their pages.

So a worker copies all of a batch's CPU tensors into one buffer of a small ring of shared buffers
that it keeps (`pack`), and the main process copies the batch out into an ordinary tensor as soon
as it arrives (`unpack`, one copy of the region), before anything else can hold it. The ring is
long enough for that: a DataLoader keeps at most `prefetch_factor` batches per worker dispatched
beyond the one it is returning, dealing indices round-robin, so a worker's ring of
`prefetch_factor + 2` buffers never overwrites a batch the main process has not copied yet. A
buffer crosses (as a file descriptor) only the first time its slot is used; later batches name
the slot, and the main process keeps the buffers it was sent.

A collate function that takes an `alloc` keyword (`wm_bench.data.batch.Allocator`, as
`collate_agents` does) is handed one that lays its tensors out in the ring's next buffer, so the
worker writes the batch once, straight into shared memory, and `pack` copies nothing: that copy
was 0.6 ms of a worker's 10-11 ms per batch of 64 on the full Alignment store.
`BatchLoader` does all this when it has workers and is not pinning memory (pinned batches go
torch's way).
"""

from __future__ import annotations

import dataclasses
import inspect
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch.utils.data import DataLoader, get_worker_info
from torch.utils.data.dataloader import _MultiProcessingDataLoaderIter

# Batches each worker may have ready ahead of the one being consumed (DataLoader's prefetch_factor).
# A worker stops for a while whenever it decodes its stream's next shard; the DataLoader takes
# batches from its workers in turn, so with torch's 2 the other worker soon idles too. On the full
# Alignment store, 2 workers gave 1.01-1.17x the samples/s of 0 workers with 2 and 1.28-1.74x with
# 16 (1.51x of the medians; docs/benchmarks.md); each worker keeps prefetch + 2 shared buffers.
PREFETCH_BATCHES = 16

_ALIGN = 64  # every tensor starts on a 64-byte boundary of the buffer (any dtype's view is aligned)


@dataclasses.dataclass(frozen=True)
class _Tensor:
    """Where a tensor lies in the buffer."""

    offset: int
    dtype: torch.dtype
    shape: tuple[int, ...]

    @property
    def nbytes(self) -> int:
        n = self.dtype.itemsize
        for d in self.shape:
            n *= d
        return n

    @property
    def end(self) -> int:
        """Where the next tensor may start."""
        return self.offset + -(-self.nbytes // _ALIGN) * _ALIGN


def _left_to_torch(t: torch.Tensor) -> bool:
    """Tensors that no buffer carries: torch transfers them its own way."""
    return t.device.type != "cpu" or t.requires_grad


@dataclasses.dataclass(frozen=True)
class _Object:
    cls: type
    fields: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Packed:
    """A batch whose CPU tensors were copied into buffer `slot` of ring `ring` (`pack`); the buffer
    itself crosses only the first time that slot is used (or after it grew), so later batches
    cost no file descriptor at all."""

    structure: Any
    ring: str
    slot: int
    nbytes: int
    buffer: torch.Tensor | None


_ATOMS = (str, int, float, bool, type(None))


def _plain(obj: tuple | list) -> bool:
    """Only strings and numbers in it (ids): nothing to walk into."""
    return all(type(x) in _ATOMS for x in obj)


def _walk(obj: Any, tensor: Callable[[torch.Tensor], Any]) -> Any:
    """`obj` with each tensor replaced by tensor(t), and each dataclass by an `_Object` (so that it
    rebuilds without its __init__), through named and plain tuples, lists and dicts."""
    if type(obj) in _ATOMS:
        return obj
    if isinstance(obj, torch.Tensor):
        return tensor(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _Object(type(obj), {f.name: _walk(getattr(obj, f.name), tensor) for f in dataclasses.fields(obj)})
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return type(obj)(*(_walk(x, tensor) for x in obj))
    if isinstance(obj, (tuple, list)):
        return obj if _plain(obj) else type(obj)(_walk(x, tensor) for x in obj)
    if isinstance(obj, dict):
        return {k: _walk(v, tensor) for k, v in obj.items()}
    return obj


def pack(batch: Any, ring: _Ring, placed: _Placed | None = None) -> Packed:
    """Copy every CPU tensor of `batch` into the ring's next buffer (module doc). With `placed`, the
    batch's tensors already lie in that slot's buffer (`_RingAllocator`) and nothing is copied."""
    slots: list[tuple[torch.Tensor, _Tensor]] = []
    end = 0

    def place(t: torch.Tensor) -> Any:
        nonlocal end
        if _left_to_torch(t):
            return t
        slots.append((t, _Tensor(end, t.dtype, tuple(t.shape))))
        end = slots[-1][1].end
        return slots[-1][1]

    def located(t: torch.Tensor) -> Any:
        if _left_to_torch(t):
            return t
        if t.numel() == 0:  # holds no bytes (its data pointer may be anything)
            return _Tensor(0, t.dtype, tuple(t.shape))
        where = _Tensor(t.data_ptr() - placed.buffer.data_ptr(), t.dtype, tuple(t.shape))
        if not (t.is_contiguous() and 0 <= where.offset and where.offset + where.nbytes <= placed.nbytes):
            raise ValueError(f"collate {placed.collate!r} returned a tensor {tuple(t.shape)} {t.dtype} that is not "
                             "one its allocator handed out: a collate that takes `alloc` must make every tensor with it")
        return where

    if placed is not None:
        structure = _walk(batch, located)
        return Packed(structure, ring.token, placed.slot, placed.nbytes, placed.buffer if placed.fresh else None)
    structure = _walk(batch, place)
    slot, buffer, fresh = ring.next(end)
    for t, where in slots:
        _view(buffer, where).copy_(t)
    return Packed(structure, ring.token, slot, end, buffer if fresh else None)


@dataclasses.dataclass(frozen=True)
class _Placed:
    """The ring slot a collate's tensors were allocated in."""

    slot: int
    buffer: torch.Tensor
    fresh: bool
    nbytes: int
    collate: Any


class _RingAllocator:
    """A `wm_bench.data.batch.Allocator` laying a batch's tensors out in the ring's next buffer, as
    `pack` would have copied them (one call per batch)."""

    def __init__(self, ring: _Ring, collate: Any) -> None:
        self.ring, self.collate = ring, collate
        self.placed: _Placed | None = None

    def __call__(self, specs: Any) -> list[torch.Tensor]:
        if self.placed is not None:
            raise RuntimeError(f"collate {self.collate!r} called its allocator twice for one batch")
        where, end = [], 0
        for shape, dtype in specs:
            where.append(_Tensor(end, dtype, tuple(int(d) for d in shape)))
            end = where[-1].end
        slot, buffer, fresh = self.ring.next(end)
        self.placed = _Placed(slot, buffer, fresh, end, self.collate)
        return [_view(buffer, w) for w in where]


class _Ring:
    """A worker's shared buffers, used in turn; one is replaced by a quarter larger when a batch
    needs more."""

    def __init__(self, size: int) -> None:
        self.buffers: list[torch.Tensor | None] = [None] * size
        self.count = 0
        self.token = uuid.uuid4().hex  # tells a restarted worker's ring from its predecessor's

    def next(self, nbytes: int) -> tuple[int, torch.Tensor, bool]:
        """(slot, its buffer, whether the main process has not seen this buffer yet)."""
        k = self.count % len(self.buffers)
        self.count += 1
        buf, fresh = self.buffers[k], False
        if buf is None or buf.numel() < nbytes:
            size = max(nbytes + nbytes // 4, 1)
            buf = self.buffers[k] = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(size))
            fresh = True
        return k, buf, fresh


def _view(buffer: torch.Tensor, where: _Tensor) -> torch.Tensor:
    return buffer[where.offset : where.offset + where.nbytes].view(where.dtype).view(where.shape)


def _rebuild(obj: Any, tensor: Callable[[_Tensor], torch.Tensor]) -> Any:
    """The inverse of `_walk`: each `_Tensor` replaced by tensor(place), each `_Object` by its instance."""
    if type(obj) in _ATOMS:
        return obj
    if isinstance(obj, _Tensor):
        return tensor(obj)
    if isinstance(obj, _Object):
        new = obj.cls.__new__(obj.cls)
        for k, v in obj.fields.items():  # frozen dataclasses: set the fields as their __init__ would
            object.__setattr__(new, k, _rebuild(v, tensor))
        return new
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return type(obj)(*(_rebuild(x, tensor) for x in obj))
    if isinstance(obj, (tuple, list)):
        return obj if _plain(obj) else type(obj)(_rebuild(x, tensor) for x in obj)
    if isinstance(obj, dict):
        return {k: _rebuild(v, tensor) for k, v in obj.items()}
    return obj


def unpack(packed: Packed, buffer: torch.Tensor) -> Any:
    """The batch `pack` was given, copied out of its shared buffer (which the worker will reuse):
    one copy of the whole region, the tensors views of that copy."""
    copy = buffer[: packed.nbytes].clone()
    return _rebuild(packed.structure, lambda w: _view(copy, w))


def _takes_alloc(collate: Any) -> bool:
    """Whether `collate` accepts an `alloc` keyword (`wm_bench.data.batch.Allocator`)."""
    try:
        return "alloc" in inspect.signature(collate).parameters
    except (TypeError, ValueError):  # no signature to read (a builtin)
        return False


class PackingCollate:
    """A collate function that packs its batch into a ring of `ring` buffers when it runs in a
    DataLoader worker (each worker process has its own copy, hence its own ring)."""

    def __init__(self, collate: Callable[[list[Any]], Any], ring: int) -> None:
        self.collate, self.ring_size = collate, ring
        self._ring: _Ring | None = None
        self._into = _takes_alloc(collate)

    def __call__(self, items: list[Any]) -> Any:
        if get_worker_info() is None:
            return self.collate(items)
        if self._ring is None:
            self._ring = _Ring(self.ring_size)
        if not self._into:
            return pack(self.collate(items), self._ring)
        alloc = _RingAllocator(self._ring, self.collate)
        batch = self.collate(items, alloc=alloc)
        return pack(batch, self._ring, alloc.placed)

    def __getstate__(self) -> dict:  # a spawned worker starts with a ring of its own
        return {"collate": self.collate, "ring_size": self.ring_size, "_ring": None, "_into": self._into}


class BatchLoader(DataLoader):
    """A DataLoader whose workers send batches through reused shared buffers (module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._packing = self.num_workers > 0 and not self.pin_memory and not isinstance(self.collate_fn, PackingCollate)
        if self._packing:
            self.collate_fn = PackingCollate(self.collate_fn, ring=int(self.prefetch_factor) + 2)
        # The workers' ring buffers by (ring, slot); rings of workers that were replaced age out.
        self._buffers: OrderedDict[tuple[str, int], torch.Tensor] = OrderedDict()
        self._keep = 2 * (int(self.prefetch_factor or 0) + 2) * max(self.num_workers, 1)

    def _get_iterator(self) -> Any:
        return _ReceivingIter(self) if self._packing else super()._get_iterator()

    def _receive(self, packed: Packed) -> None:
        """Keep the buffer a batch brings, as it arrives: also for batches torch then drops."""
        if packed.buffer is not None:
            self._buffers[(packed.ring, packed.slot)] = packed.buffer
            while len(self._buffers) > self._keep:
                self._buffers.popitem(last=False)

    def __iter__(self) -> Iterator[Any]:
        for batch in super().__iter__():
            if isinstance(batch, Packed):
                key = (batch.ring, batch.slot)
                self._buffers.move_to_end(key)
                batch = unpack(batch, self._buffers[key])
            yield batch


class _ReceivingIter(_MultiProcessingDataLoaderIter):
    """torch's multi-process iterator, showing the loader every batch when it arrives. A persistent
    worker's batches still in flight when a new epoch's iterator starts (a loop stopped early:
    Lightning's sanity check, `limit_*_batches`) are fetched and dropped inside torch's `_reset`;
    the first batch of a slot brings its buffer, and later batches of that slot only name it, so
    the buffer must be kept even from a dropped batch. `_get_data` is where every batch arrives
    (torch internals, checked by tests/data/test_worker_batches.py)."""

    def __init__(self, loader: BatchLoader) -> None:
        self._receiving = loader
        super().__init__(loader)

    def _get_data(self) -> Any:
        idx, data = super()._get_data()
        if isinstance(data, Packed):
            self._receiving._receive(data)
        return idx, data
