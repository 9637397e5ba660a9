"""The executor interface: order, indices, errors, thread limits, and Ray on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests._ray import ray_cluster  # noqa: F401 - session fixture
from wm_bench.exec import make_executor
from wm_bench.exec.executor import THREAD_ENV


def square_with_env(x: int) -> tuple[int, int, dict[str, str | None]]:
    return x, x * x, {k: os.environ.get(k) for k in THREAD_ENV}


def fail_on_three(x: int) -> int:
    if x == 3:
        raise RuntimeError("task 3 failed")
    return x


def _check(results: list, n: int) -> None:
    assert [r[:2] for r in results] == [(i, i * i) for i in range(n)]


def test_serial_runs_in_process() -> None:
    with make_executor("local", 0) as ex:
        assert list(ex.map(lambda x: x + 1, [1, 2])) == [2, 3]


def test_local_order_indices_and_thread_limits() -> None:
    before = {k: os.environ.get(k) for k in THREAD_ENV}
    with make_executor("local", 2) as ex:
        res = list(ex.map(square_with_env, range(7)))
        _check(res, 7)
        assert all(env == THREAD_ENV for *_, env in res)
        unordered = list(ex.map_unordered(square_with_env, range(5)))
        assert sorted(i for i, _ in unordered) == list(range(5))
        assert all(r[1] == i * i for i, r in unordered)
        with pytest.raises(RuntimeError, match="task 3 failed"):
            list(ex.map(fail_on_three, range(6)))
    assert {k: os.environ.get(k) for k in THREAD_ENV} == before  # restored


def test_ray_gives_the_same_results(ray_cluster) -> None:  # noqa: F811
    with make_executor("ray", 2) as ex:
        res = list(ex.map(square_with_env, range(7)))
        _check(res, 7)
        assert all(env["OMP_NUM_THREADS"] == "1" and env["NUMBA_NUM_THREADS"] == "1" for *_, env in res)
        with pytest.raises(RuntimeError, match="task 3 failed"):
            list(ex.map(fail_on_three, range(6)))
    assert ray_cluster.is_initialized()  # a cluster it did not start is left running
    nodes = ray_cluster.nodes()
    assert [n["NodeManagerAddress"] for n in nodes] == ["127.0.0.1"]


_ORPHAN_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from wm_bench.exec import make_executor
    def task(path):
        with open(path, "w") as f:
            f.write(str(os.getpid()))
        time.sleep(120)
    if __name__ == "__main__":
        with make_executor("local", 1) as ex:
            list(ex.map(task, [sys.argv[1]]))
""")


def _alive(pid: int) -> bool:
    """Running, or stopped, but not gone and not a zombie (Linux's /proc)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_local_workers_end_with_a_killed_parent(tmp_path) -> None:
    """A run killed by a signal to its process alone (kill, a scheduler) takes its workers with it,
    instead of leaving them to run their queued episodes beside the run that resumes it."""
    script, pid_file = tmp_path / "orphan.py", tmp_path / "worker.pid"
    script.write_text(_ORPHAN_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script), str(pid_file)], cwd=Path(__file__).parents[2],
                              stderr=subprocess.DEVNULL)  # the dead parent's resource tracker warns
    try:
        deadline = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        worker = int(pid_file.read_text())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the worker outlived its parent"
    finally:
        parent.kill()
        if pid_file.exists() and pid_file.read_text() and _alive(int(pid_file.read_text())):
            os.kill(int(pid_file.read_text()), signal.SIGKILL)


def test_unknown_kind() -> None:
    with pytest.raises(ValueError, match="unknown executor kind"):
        make_executor("dask", 2)
