"""Batches from DataLoader workers through a ring of reused shared buffers.

A worker hands a batch to the main process by moving every tensor's storage into a fresh shared-
memory segment and passing one file descriptor per tensor. An `AgentBatch` has 14 tensors; on
this machine that made one worker deliver 2,540 samples/s where the main process alone extracted
5,800 (numpy arrays pickled through the worker's pipe were slower still: the pipe moves 64 KB at a
time). Most of the cost is the fresh segments: creating them and faulting in their pages.

So a worker copies all of a batch's CPU tensors into one buffer of a small ring of shared buffers
that it keeps (`pack`). A buffer crosses (as a file descriptor) only the first time its slot is
used; later batches name the slot, and the main process keeps the buffers it was sent. The main
process hands the batch out as views of that buffer (`unpack`), without a copy: the views share one
storage whose last reference, whenever the caller lets go of the batch and of every slice of it,
counts the slot as released in a small shared array of the ring. A worker refills a slot only when
every batch it put there has been released, and otherwise gives that slot a new buffer, so a batch
a caller keeps is never overwritten. A DataLoader keeps at most `prefetch_factor` batches per
worker dispatched beyond the one it is returning, so a ring of `prefetch_factor` + 4 buffers is
reused in turn while the caller holds a batch or two at a time (Lightning holds one ahead).
Copying each batch out instead took a sixth of the main process's time with two workers.
`BatchLoader` does all this when it has workers and is not pinning memory (pinned batches go
torch's way).
"""

from __future__ import annotations

import dataclasses
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, get_worker_info

# Batches each worker may have ready ahead of the one being consumed (DataLoader's prefetch_factor).
# A worker stops for a while whenever it decodes its stream's next shard; the DataLoader takes
# batches from its workers in turn, so with torch's 2 the other worker soon idles too. On the full
# Alignment store, 2 workers gave 1.01-1.17x the samples/s of 0 workers with 2 and 1.28-1.74x with
# 16 (1.51x of the medians; docs/benchmarks.md); each worker keeps prefetch + 4 shared buffers.
PREFETCH_BATCHES = 16
RING_SPARE = 4  # buffers of a ring beyond prefetch_factor (module doc)

_ALIGN = 64  # every tensor starts on a 64-byte boundary of the buffer (any dtype's view is aligned)


@dataclasses.dataclass(frozen=True)
class _Tensor:
    """Where a tensor lies in the buffer."""

    offset: int
    dtype: torch.dtype
    shape: tuple[int, ...]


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
    released: torch.Tensor | None = None  # the ring's release counts, with its first batch only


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


def pack(batch: Any, ring: _Ring) -> Packed:
    """Copy every CPU tensor of `batch` into the ring's next buffer (module doc)."""
    slots: list[tuple[torch.Tensor, _Tensor]] = []
    end = 0

    def place(t: torch.Tensor) -> Any:
        nonlocal end
        if t.device.type != "cpu" or t.requires_grad:
            return t  # left to torch's own transfer
        slots.append((t, _Tensor(end, t.dtype, tuple(t.shape))))
        end += -(-t.numel() * t.element_size() // _ALIGN) * _ALIGN
        return slots[-1][1]

    structure = _walk(batch, place)
    slot, buffer, fresh = ring.next(end)
    for t, where in slots:
        _view(buffer, where).copy_(t)
    first = ring.count == 1
    return Packed(structure, ring.token, slot, end, buffer if fresh else None, ring.released if first else None)


class _Ring:
    """A worker's shared buffers, used in turn. A slot whose batches are not all released yet, or
    whose buffer is too small, gets a new buffer (a quarter larger than the batch)."""

    def __init__(self, size: int) -> None:
        self.buffers: list[torch.Tensor | None] = [None] * size
        self.issued = [0] * size  # batches put in each slot
        self.released = torch.zeros(size, dtype=torch.int64).share_memory_()  # bumped by the main process
        self._released = self.released.numpy()
        self.count = 0
        self.token = uuid.uuid4().hex  # tells a restarted worker's ring from its predecessor's

    def next(self, nbytes: int) -> tuple[int, torch.Tensor, bool]:
        """(slot, its buffer, whether the main process has not seen this buffer yet)."""
        k = self.count % len(self.buffers)
        self.count += 1
        buf, fresh = self.buffers[k], False
        held = int(self._released[k]) < self.issued[k]
        if buf is None or held or buf.numel() < nbytes:
            size = max(nbytes + nbytes // 4, 1)
            buf = self.buffers[k] = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(size))
            fresh = True
        self.issued[k] += 1
        return k, buf, fresh


class _Held(np.ndarray):
    """The main process's numpy view of a batch's region of a ring buffer: the storage of every
    tensor of the batch holds it, so it is deleted with the last of them, and then counts its slot
    as released."""

    def __del__(self) -> None:
        release = getattr(self, "_release", None)
        if release is not None:
            counts, slot = release
            counts[slot] += 1


def _view(buffer: torch.Tensor, where: _Tensor) -> torch.Tensor:
    n = where.dtype.itemsize
    for d in where.shape:
        n *= d
    return buffer[where.offset : where.offset + n].view(where.dtype).view(where.shape)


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


def unpack(packed: Packed, buffer: torch.Tensor, released: np.ndarray | None = None) -> Any:
    """The batch `pack` was given, its tensors views of `buffer`'s region, which the worker leaves
    alone until they are all gone and `released` (the ring's counts) says so (module doc). Without
    `released`: a copy of the region, owned by the caller."""
    region = buffer[: packed.nbytes]
    if released is None:
        base = region.clone()
    else:
        held = region.numpy().view(_Held)
        held._release = (released, packed.slot)
        base = torch.from_numpy(held)
    return _rebuild(packed.structure, lambda w: _view(base, w))


class PackingCollate:
    """A collate function that packs its batch into a ring of `ring` buffers when it runs in a
    DataLoader worker (each worker process has its own copy, hence its own ring)."""

    def __init__(self, collate: Callable[[list[Any]], Any], ring: int) -> None:
        self.collate, self.ring_size = collate, ring
        self._ring: _Ring | None = None

    def __call__(self, items: list[Any]) -> Any:
        batch = self.collate(items)
        if get_worker_info() is None:
            return batch
        if self._ring is None:
            self._ring = _Ring(self.ring_size)
        return pack(batch, self._ring)

    def __getstate__(self) -> dict:  # a spawned worker starts with a ring of its own
        return {"collate": self.collate, "ring_size": self.ring_size, "_ring": None}


class BatchLoader(DataLoader):
    """A DataLoader whose workers send batches through reused shared buffers (module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._packing = self.num_workers > 0 and not self.pin_memory and not isinstance(self.collate_fn, PackingCollate)
        if self._packing:
            self.collate_fn = PackingCollate(self.collate_fn, ring=int(self.prefetch_factor) + RING_SPARE)
        # The workers' ring buffers by (ring, slot), and each ring's release counts; rings of
        # workers that were replaced age out.
        self._buffers: OrderedDict[tuple[str, int], torch.Tensor] = OrderedDict()
        self._released: OrderedDict[str, np.ndarray] = OrderedDict()
        self._keep = 2 * (int(self.prefetch_factor or 0) + RING_SPARE) * max(self.num_workers, 1)

    def __iter__(self) -> Iterator[Any]:
        for batch in super().__iter__():
            if isinstance(batch, Packed):
                key = (batch.ring, batch.slot)
                if batch.buffer is not None:
                    self._buffers[key] = batch.buffer
                    while len(self._buffers) > self._keep:
                        self._buffers.popitem(last=False)
                if batch.released is not None:
                    self._released[batch.ring] = batch.released.numpy()
                    while len(self._released) > 2 * max(self.num_workers, 1):
                        self._released.popitem(last=False)
                self._buffers.move_to_end(key)
                batch = unpack(batch, self._buffers[key], self._released[batch.ring])
            yield batch
