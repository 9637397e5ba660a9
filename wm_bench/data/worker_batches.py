"""Batches from DataLoader workers through a ring of reused shared buffers.

A worker hands a batch to the main process by moving every tensor's storage into a fresh shared-
memory segment and passing one file descriptor per tensor. An `AgentBatch` has 14 tensors; on
this machine that made one worker deliver 2,540 samples/s where the main process alone extracted
5,800 (numpy arrays pickled through the worker's pipe were slower still: the pipe moves 64 KB at a
time). Most of the cost is the fresh segments: creating them and faulting in their pages.

So a worker writes all of a batch's CPU tensors into one buffer of a small ring of shared buffers
that it keeps (`pack`), and the main process hands the batch out as views of that buffer
(`unpack`). A buffer crosses (as a file descriptor) only the first time its slot is used; later
batches name the slot, and the main process keeps the buffers it was sent.

A worker writes a slot again only once the main process has released the batch it held. Each
ring has two shared counters a slot, each with one writer: the worker's `filled` (the serial of
the batch it last wrote there) and the main process's `released` (the serial of the last batch of
that slot that nothing holds any more: no tensor views its buffer, by the storage's use count,
checked whenever the caller asks for a batch). A slot still held when its turn comes gets a new
buffer, and the held one lives on with the batch that has it. The ring is long enough for a
caller that holds a few batches: a DataLoader keeps at most `prefetch_factor` batches per worker
dispatched beyond the one it is returning, so with `prefetch_factor + 4` buffers a slot's batch
was handed out 4 batches of that worker before its turn comes again (a loop holds the batch before
the one it asks for; Lightning's fetcher holds one more). The main process used to copy each
batch out instead (2.6-3.6 MB: 0.4-0.6 ms of its 1.0-1.3 ms a batch with 2 workers on the full
Alignment store, on the cores the workers need). So the batches are in shared memory
(`is_shared()`): one sent on to another process must be cloned first, since this process's use
count cannot see that process's hold on it.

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

import numpy as np
import torch
from torch.utils.data import DataLoader, get_worker_info
from torch.utils.data.dataloader import _MultiProcessingDataLoaderIter

# Batches each worker may have ready ahead of the one being consumed (DataLoader's prefetch_factor).
# A worker stops for a while whenever it decodes its stream's next shard; the DataLoader takes
# batches from its workers in turn, so with torch's 2 the other worker soon idles too. On the full
# Alignment store, 2 workers gave 1.01-1.17x the samples/s of 0 workers with 2 and 1.28-1.74x with
# 16 (1.51x of the medians; docs/benchmarks.md); each worker keeps prefetch + `HELD_BATCHES` shared
# buffers.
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
    serial: int
    nbytes: int
    buffer: torch.Tensor | None
    states: torch.Tensor | None  # the ring's [2, slots] counters (module doc), with a new buffer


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
        return ring.packed(structure, placed.slot, placed.serial, placed.nbytes, placed.buffer, placed.fresh)
    structure = _walk(batch, place)
    slot, serial, buffer, fresh = ring.next(end)
    for t, where in slots:
        _view(buffer, where).copy_(t)
    return ring.packed(structure, slot, serial, end, buffer, fresh)


@dataclasses.dataclass(frozen=True)
class _Placed:
    """The ring slot a collate's tensors were allocated in."""

    slot: int
    serial: int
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
        slot, serial, buffer, fresh = self.ring.next(end)
        self.placed = _Placed(slot, serial, buffer, fresh, end, self.collate)
        return [_view(buffer, w) for w in where]


FILLED, RELEASED = 0, 1  # rows of a ring's counters (module doc)


class _Ring:
    """A worker's shared buffers, used in turn; one is replaced by a new one, a quarter larger, when
    a batch needs more, and by a new one when the main process still holds its batch."""

    def __init__(self, size: int) -> None:
        self.buffers: list[torch.Tensor | None] = [None] * size
        self.count = 0
        self.token = uuid.uuid4().hex  # tells a restarted worker's ring from its predecessor's
        self.states = torch.zeros(2, size, dtype=torch.int64).share_memory_()
        self._counts = self.states.numpy()  # the same memory: a numpy scalar access is ~50x cheaper

    def next(self, nbytes: int) -> tuple[int, int, torch.Tensor, bool]:
        """(slot, the batch's serial, the slot's buffer, whether the main process has not seen this
        buffer yet)."""
        k = self.count % len(self.buffers)
        self.count += 1
        buf, fresh = self.buffers[k], False
        # A stale read of `released` only makes a held slot look held: it gets a new buffer, safely.
        held = buf is not None and self._counts[RELEASED, k] != self._counts[FILLED, k]
        if buf is None or held or buf.numel() < nbytes:
            size = max(nbytes + nbytes // 4, 1)
            buf = self.buffers[k] = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(size))
            fresh = True
        self._counts[FILLED, k] = self.count  # serials start at 1: a slot never filled reads 0
        return k, self.count, buf, fresh

    def packed(self, structure: Any, slot: int, serial: int, nbytes: int, buffer: torch.Tensor, fresh: bool) -> Packed:
        """What crosses to the main process: the buffer and the counters only with a new buffer."""
        return Packed(structure, self.token, slot, serial, nbytes, buffer if fresh else None,
                      self.states if fresh else None)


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


def _strides(shape: tuple[int, ...]) -> tuple[int, ...]:
    out, n = [], 1
    for d in reversed(shape):
        out.append(n)
        n *= max(d, 1)
    return tuple(reversed(out))


def unpack(packed: Packed, buffer: torch.Tensor) -> Any:
    """The batch `pack` was given, its tensors views of `buffer` (the slot's, uint8): nothing copied.
    One view of the region per dtype, then one `as_strided` a tensor (every offset is aligned, and
    the region ends on `_ALIGN`): a third of the cost of slicing and viewing each."""
    typed: dict[torch.dtype, torch.Tensor] = {}

    def view(w: _Tensor) -> torch.Tensor:
        t = typed.get(w.dtype)
        if t is None:
            t = typed[w.dtype] = buffer[: packed.nbytes].view(w.dtype)
        return t.as_strided(w.shape, _strides(w.shape), w.offset // w.dtype.itemsize)

    return _rebuild(packed.structure, view)


_use_count = getattr(torch._C, "_storage_Use_Count", None)  # private; without it batches are copied out


@dataclasses.dataclass(frozen=True)
class _Lent:
    """A batch handed out as views of `storage`, slot `slot` of the ring whose counters are `states`."""

    storage: torch.UntypedStorage
    states: np.ndarray
    slot: int
    serial: int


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


# Slots beyond `prefetch_factor` in a worker's ring: batches the caller may hold (module doc).
HELD_BATCHES = 4


class BatchLoader(DataLoader):
    """A DataLoader whose workers send batches through reused shared buffers (module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._packing = self.num_workers > 0 and not self.pin_memory and not isinstance(self.collate_fn, PackingCollate)
        ring = int(self.prefetch_factor or 0) + HELD_BATCHES
        if self._packing:
            self.collate_fn = PackingCollate(self.collate_fn, ring=ring)
        # The workers' ring buffers by (ring, slot) and counters by ring; rings of workers that
        # were replaced age out (a batch handed out keeps its own buffer and counters in `_lent`).
        self._buffers: OrderedDict[tuple[str, int], torch.UntypedStorage] = OrderedDict()
        self._states: OrderedDict[str, np.ndarray] = OrderedDict()  # numpy views of the shared counters
        self._keep = 2 * ring * max(self.num_workers, 1)
        self._lent: list[_Lent] = []
        self.new_buffers = 0  # shared buffers received: one a slot, unless the caller held batches

    def _get_iterator(self) -> Any:
        return _ReceivingIter(self) if self._packing else super()._get_iterator()

    def _receive(self, packed: Packed) -> Any:
        """The batch, as views of its slot's buffer, as it arrives: also for batches torch then
        drops (a buffer or counters it brings are kept, and a dropped batch is soon released)."""
        key = (packed.ring, packed.slot)
        if packed.buffer is not None:
            self.new_buffers += 1
            self._buffers[key] = packed.buffer.untyped_storage()
            self._states[packed.ring] = packed.states.numpy()
            while len(self._buffers) > self._keep:
                self._buffers.popitem(last=False)
            while len(self._states) > self._keep:
                self._states.popitem(last=False)
        self._buffers.move_to_end(key)
        storage, states = self._buffers[key], self._states[packed.ring]
        view = torch.empty(0, dtype=torch.uint8).set_(storage, 0, (packed.nbytes,))
        if _use_count is None:  # no way to tell when the caller lets go: copy out, release at once
            batch = unpack(packed, view.clone())
            states[RELEASED, packed.slot] = packed.serial
            return batch
        self._lent.append(_Lent(storage, states, packed.slot, packed.serial))
        return unpack(packed, view)

    def _release(self) -> None:
        """Tell the workers which lent batches nothing holds any more: a storage only `_lent` and
        `_buffers` reference (one Python object, one count) has no tensor viewing it."""
        held = []
        for lent in self._lent:
            if _use_count(lent.storage._cdata) == 1:
                lent.states[RELEASED, lent.slot] = lent.serial
            else:
                held.append(lent)
        self._lent = held

    def __iter__(self) -> Iterator[Any]:
        for batch in super().__iter__():
            if self._packing:
                self._release()
            yield batch


class _ReceivingIter(_MultiProcessingDataLoaderIter):
    """torch's multi-process iterator, with each batch unpacked by the loader as it arrives. A
    persistent worker's batches still in flight when a new epoch's iterator starts (a loop stopped
    early: Lightning's sanity check, `limit_*_batches`) are fetched and dropped inside torch's
    `_reset`; the first batch of a slot brings its buffer, and later batches of that slot only name
    it, so the buffer must be kept even from a dropped batch, and the dropped batch released.
    `_get_data` is where every batch arrives (torch internals, checked by
    tests/data/test_worker_batches.py)."""

    def __init__(self, loader: BatchLoader) -> None:
        self._receiving = loader
        super().__init__(loader)

    def _get_data(self) -> Any:
        idx, data = super()._get_data()
        if isinstance(data, Packed):
            data = self._receiving._receive(data)
        return idx, data
