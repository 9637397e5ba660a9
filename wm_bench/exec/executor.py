"""One executor interface over local worker processes or a Ray cluster.

``make_executor(kind, workers)`` returns an `Executor` whose ``map(fn, items)`` yields results in
item order and ``map_unordered(fn, items)`` yields ``(index, result)`` as tasks finish. A task must
be a pure function of its arguments (a picklable module-level function and picklable items): then
the local and the Ray executor give identical results by construction, whatever the scheduling.

Both kinds run one thread per worker (OMP/MKL/OpenBLAS/numba thread counts set to 1 in the worker's
environment before it imports numpy), so N workers on N cores never oversubscribe them.
``kind="local", workers=0`` runs the tasks in the calling process (for debugging and profiling).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterable, Iterator

# Read by numpy's BLAS, OpenMP and numba when they are first imported, hence set at spawn time.
THREAD_ENV = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                     "NUMBA_NUM_THREADS", "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")}
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _init_worker(parent: int) -> None:
    """Worker initializer: pin thread pools to one thread (repeats the spawn-time environment, for
    anything that reads it later), and end with the parent process."""
    os.environ.update(THREAD_ENV)
    _exit_with_parent(parent)


def _exit_with_parent(parent: int) -> None:
    """Ask Linux for SIGTERM when the process that spawned this one dies. A study or a generation
    run killed by `kill` or a scheduler (not Ctrl-C, which signals the whole process group) would
    otherwise leave its workers running their queued episodes, beside the run started again to
    resume it. Elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request was in place
        os._exit(1)


class Executor:
    """Runs a pure function over items. Use as a context manager, or call `close()`."""

    kind: str = "serial"
    workers: int = 0

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(items[index]))`` in completion order."""
        for i, item in enumerate(items):
            yield i, fn(item)

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        """Yield ``fn(item)`` for each item, in item order (buffers results that finish early)."""
        pending: dict[int, Any] = {}
        nxt = 0
        for i, res in self.map_unordered(fn, items):
            pending[i] = res
            while nxt in pending:
                yield pending.pop(nxt)
                nxt += 1

    def close(self) -> None:
        pass

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalExecutor(Executor):
    """`ProcessPoolExecutor` with the spawn context and one thread per worker.

    Workers are spawned on demand while tasks are submitted, so the thread limits are placed in
    this process's environment for the executor's lifetime (they do not change threads already
    running here) and restored by `close()`.
    """

    kind = "local"

    def __init__(self, workers: int, start_method: str = "spawn") -> None:
        if workers < 1:
            raise ValueError(f"LocalExecutor needs workers >= 1, got {workers}")
        self.workers = workers
        self._saved = {k: os.environ.get(k) for k in THREAD_ENV}
        os.environ.update(THREAD_ENV)
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(start_method),
                                         initializer=_init_worker, initargs=(os.getpid(),))

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        # At most 2 tasks in flight per worker: bounded memory for long item lists, no idle worker.
        it = enumerate(items)
        futures: dict[Future, int] = {}

        def submit_one() -> bool:
            try:
                i, item = next(it)
            except StopIteration:
                return False
            futures[self._pool.submit(fn, item)] = i
            return True

        while len(futures) < 2 * self.workers and submit_one():
            pass
        try:
            while futures:
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=futures.__getitem__):
                    i = futures.pop(fut)
                    yield i, fut.result()
                    submit_one()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        for k, v in self._saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def init_ray(num_cpus: int, object_store_mb: int = 200, temp_dir: str | None = None) -> bool:
    """Start a loopback-only local Ray cluster unless one is already up; True if this call started it.

    Loopback: without RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 Ray binds the machine's external address.
    Ray reads that variable when it is imported, so when it was imported before this call (without
    the variable) the constant it derived is set as well.
    """
    os.environ[RAY_LOOPBACK_ENV] = "0"
    import ray
    from ray._private import ray_constants

    if ray.is_initialized():
        return False
    ray_constants.ENABLE_RAY_CLUSTER = False
    kwargs: dict[str, Any] = {}
    if temp_dir is not None:
        kwargs["_temp_dir"] = temp_dir
    ray.init(num_cpus=num_cpus, include_dashboard=False, object_store_memory=object_store_mb * 1024**2,
             log_to_driver=False, runtime_env={"env_vars": dict(THREAD_ENV)}, **kwargs)
    return True


class RayExecutor(Executor):
    """Ray tasks (one CPU each) on a local loopback cluster, or on the cluster already initialised.

    A cluster this executor started is shut down by `close()`; one that was running is left alone.
    """

    kind = "ray"

    def __init__(self, workers: int, object_store_mb: int = 200, temp_dir: str | None = None) -> None:
        import ray

        if workers < 1:
            raise ValueError(f"RayExecutor needs workers >= 1, got {workers}")
        self.workers = workers
        self._owned = init_ray(workers, object_store_mb, temp_dir)
        self._ray = ray

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        it = enumerate(items)
        refs: dict[Any, int] = {}

        def submit_one() -> bool:
            try:
                i, item = next(it)
            except StopIteration:
                return False
            refs[remote.remote(item)] = i
            return True

        while len(refs) < 2 * self.workers and submit_one():
            pass
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    i = refs.pop(ref)
                    yield i, ray.get(ref)
                    submit_one()
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False


def make_executor(kind: str = "local", workers: int = 2, **options: Any) -> Executor:
    """An executor by kind: ``"local"`` (processes; ``workers=0`` runs in this process) or ``"ray"``.

    Options: ``start_method`` (local: "spawn" | "forkserver"), ``object_store_mb`` and ``temp_dir``
    (ray).
    """
    if kind == "local":
        return Executor() if workers == 0 else LocalExecutor(workers, **options)
    if kind == "ray":
        return RayExecutor(workers, **options)
    raise ValueError(f"unknown executor kind {kind!r}; expected 'local' or 'ray'")

