"""The local backend's worker processes: a spawned process pool whose workers never outlive the driver.

Workers die with the driver whatever kills it (SIGKILL included): the Linux parent-death signal, and a thread
in each worker watching its parent on every OS. Ctrl-C and SIGTERM reach the driver, which stops the workers
(:func:`stop_workers`) and keeps what is finished.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool

from .episode import run_job
from .jobs import Job

__all__ = ["WorkerCrashed", "run_pool", "stop_workers"]

_USE_PDEATHSIG = True  # Linux: the kernel kills a worker when the driver dies; the watch thread is the fallback
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_PARENT_POLL_S = 0.2


def _init_worker(sys_path: list[str], parent_pid: int, use_pdeathsig: bool = True) -> None:
    for p in reversed(sys_path):
        if p not in sys.path:
            sys.path.insert(0, p)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the driver stops us
    _die_with_parent(parent_pid, use_pdeathsig)


def _set_parent_death_signal() -> bool:
    """Linux: have the kernel SIGKILL this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _parent_alive(parent_pid: int) -> bool:
    """POSIX: a dead parent's children are re-parented, so ``getppid`` changes (elsewhere: unknown, True)."""
    return os.name != "posix" or os.getppid() == parent_pid


def _die_with_parent(parent_pid: int, use_pdeathsig: bool = True) -> None:
    """Make sure no worker outlives the driver, whatever ends the driver (SIGKILL included): the Linux
    parent-death signal where available, and on every OS a daemon thread that exits the process as soon
    as the parent is gone."""
    if use_pdeathsig:
        _set_parent_death_signal()
    if not _parent_alive(parent_pid):  # the driver died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="leaderboard-parent-watch", daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    """Wait on the parent's multiprocessing sentinel (ready when the parent dies, any OS), then exit; on
    POSIX, also poll ``getppid`` (in case the sentinel is closed while the parent lives on)."""
    import multiprocessing.connection

    sentinel = getattr(mp.parent_process(), "sentinel", None)
    if sentinel is not None:
        with contextlib.suppress(OSError, ValueError):
            multiprocessing.connection.wait([sentinel])
            if os.name != "posix" or not _parent_alive(parent_pid):
                os._exit(1)
    while _parent_alive(parent_pid):
        time.sleep(_PARENT_POLL_S)
    os._exit(1)


class WorkerCrashed(RuntimeError):
    """A worker process died while running an episode (killed, out of memory, crashed)."""


def stop_workers(pool: cf.ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (terminate, then kill what is left)."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the pool's own list before that
    pool.shutdown(wait=False, cancel_futures=True)
    if callable(stop):
        with contextlib.suppress(Exception):
            stop()
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5.0)
        if p.is_alive():
            p.kill()
            p.join(timeout=1.0)


def run_pool(todo: Sequence[Job], out_dir: str, tol: float, workers: int, finish: Callable[[dict], None]) -> None:
    """Run ``todo`` on ``workers`` spawned processes, ``finish(record)`` in this process as each ends; on any
    exception (Ctrl-C, SIGTERM, a failed write) the workers are stopped before it propagates."""
    ctx = mp.get_context("spawn")  # torch-safe; workers import what they need
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                  initargs=(list(sys.path), os.getpid(), _USE_PDEATHSIG))
    n_done = 0
    try:
        futures = [pool.submit(run_job, t, out_dir, tol) for t in todo]
        for fut in cf.as_completed(futures):
            finish(fut.result())
            n_done += 1
    except BrokenProcessPool as exc:
        stop_workers(pool)
        raise WorkerCrashed(
            f"a leaderboard worker process died while running an episode (killed, out of memory or crashed) "
            f"after {n_done} of {len(todo)} new episodes; the finished ones are kept: rerun to resume"
        ) from exc
    except BaseException:
        stop_workers(pool)
        raise
    pool.shutdown(wait=True)
