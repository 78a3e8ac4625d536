"""The leaderboard's Ray backend: every episode a Ray task, on a local Ray instance or a Ray cluster.

``auv-formation leaderboard --backend ray [--address ADDR]`` (``run_leaderboard(..., backend="ray")``) runs
the same :class:`~.jobs.Job` list as the local process pool, through the same
:func:`~.episode.run_job`, so the records (keys, metrics, statuses, reasons) are the local backend's.
What stays on the driver (the process that runs the command) is what makes a run resumable and
crash-safe: it alone appends records to ``episodes.jsonl`` (one line, one write, fsync; see
:class:`~.store.EpisodeWriter`), holds the output folder's lock and writes the trajectory files (a task
sends its trajectory back as the bytes of the ``.npz``; a worker on another machine never needs the
driver's disk).

Fault tolerance. A task whose worker process or node dies mid-episode (killed, out of memory, node lost)
is retried by Ray (``max_retries``, default 3); nothing of a lost attempt reaches the file, so every
episode is written exactly once. When every attempt of a task fails, the run stops with
:class:`~.workers.WorkerCrashed`; the finished episodes are kept and a rerun resumes. Ctrl-C, SIGTERM or any
error cancels the tasks not yet finished before it propagates.

Where Ray runs. Without ``address`` the backend starts a local Ray instance with ``workers`` CPUs (one
task per CPU) and stops it at the end; with ``address`` (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``)
it joins that cluster, whose CPUs set the parallelism (``workers`` is then unused), and leaves it running.
If Ray is already initialised in this process (``ray.init`` by the caller), that session is used as is.
Every node needs the same Python environment (this package, ``baselines``, ``agents``, the policy's
modules); a ``module:Class`` policy must be importable on the workers (``PYTHONPATH`` or a Ray
``runtime_env``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ..errors import did_you_mean
from .episode import run_job
from .jobs import Job
from .store import trajectory_path
from .workers import WorkerCrashed

__all__ = ["BACKENDS", "DEFAULT_MAX_RETRIES", "RayUnavailableError", "check_backend", "import_ray", "local_runtime_env",
           "ray_session", "run_ray", "write_trajectory"]

BACKENDS = ("local", "ray")
DEFAULT_MAX_RETRIES = 3  # Ray's own default for tasks: a task is retried this many times after a worker death
INSTALL_HINT = "pip install 'auv-formation-env[ray]' (ray[rllib]==2.61.0)"


class RayUnavailableError(ValueError):
    """``backend="ray"`` was asked for but ``ray`` cannot be imported."""


def import_ray() -> Any:
    """The ``ray`` module, or :class:`RayUnavailableError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError(f"backend 'ray' needs the ray package, which cannot be imported ({exc}); "
                                  f"install it with {INSTALL_HINT}") from exc
    return ray


def check_backend(backend: Any, address: Any = None) -> str:
    """``backend`` if it is one of :data:`BACKENDS` and usable here; else a ``ValueError`` naming the
    argument, the allowed values and the closest spelling (:class:`RayUnavailableError` without ray)."""
    if backend not in BACKENDS:
        hint = did_you_mean(backend, BACKENDS) if isinstance(backend, str) else ""
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}{hint}")
    if address is not None and not (isinstance(address, str) and address.strip()):
        raise ValueError(f"address must be a Ray cluster address such as 'auto' or 'HOST:6379', got {address!r}")
    if address is not None and backend != "ray":
        raise ValueError(f"address {address!r} is the Ray cluster to run on: it needs backend 'ray' "
                         f"(--backend ray), got backend {backend!r}")
    if backend == "ray":
        import_ray()
    return backend


def local_runtime_env() -> dict[str, Any]:
    """Workers of a local instance see the driver's ``sys.path`` (as the local pool's workers do), so a
    ``module:Class`` policy the driver can import, the workers can too; one thread per task."""
    paths = [p for p in sys.path if p and os.path.isdir(p)]
    return {"env_vars": {"PYTHONPATH": os.pathsep.join(dict.fromkeys(paths)), "OMP_NUM_THREADS": "1"}}


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, initialised for the block: the caller's session if there is one (left as it is), else the
    cluster at ``address`` (disconnected at the end, left running) or a new local instance with
    ``num_cpus`` CPUs (stopped at the end)."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is not None:
        ray.init(address=address, logging_level=logging.WARNING, include_dashboard=False)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, logging_level=logging.WARNING,
                 runtime_env=local_runtime_env())
    try:
        yield ray
    finally:
        ray.shutdown()


def _episode(task: Job, tol: float) -> tuple[dict, bytes | None]:
    """One episode on a Ray worker: the record and, if the task asks for one, the trajectory file's bytes
    (written to a private temporary folder by the local backend's own code, then read back)."""
    with tempfile.TemporaryDirectory(prefix="auv-leaderboard-") as tmp:
        rec = run_job(task, tmp if task.save_trajectory else None, tol)
        path = trajectory_path(tmp, rec["key"])
        if not os.path.exists(path):
            return rec, None
        with open(path, "rb") as fh:
            return rec, fh.read()


def write_trajectory(out_dir: str, key: str, data: bytes) -> str:
    """Write a task's trajectory bytes to ``out_dir/trajectories/<key>.npz`` atomically (a temporary
    ``.tmp<pid>.npz`` that a later run removes if this process dies first, then ``os.replace``)."""
    path = trajectory_path(out_dir, key)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + f".tmp{os.getpid()}.npz"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)
    return path


def _failure(ray: Any, exc: BaseException, task: Job, n_done: int, n_todo: int, retries: int) -> WorkerCrashed:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, ray.exceptions.RayTaskError):
        what = f"it raised outside the episode's own error handling ({type(exc).__name__}: {first[:300]})"
    else:
        attempts = f"{retries + 1} attempt{'s' if retries else ''}"
        what = f"its Ray worker died ({type(exc).__name__}: {first[:300]}) on all {attempts}"
    return WorkerCrashed(f"the episode {task.key!r} failed on Ray: {what}, after {n_done} of {n_todo} new "
                         "episodes; the finished ones are kept: rerun to resume")


def run_ray(
    todo: Sequence[Job],
    out_dir: str,
    tol: float,
    finish: Callable[[dict], None],
    *,
    workers: int = 2,
    address: str | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
) -> None:
    """Run ``todo`` as Ray tasks, ``finish(record)`` on this process (the driver) as each ends, after its
    trajectory file (if any) is written to ``out_dir``. ``workers``: CPUs of a local instance started here;
    ``address``: a cluster to join instead. See the module docstring for retries and failures."""
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ValueError(f"max_retries must be an integer >= 0, got {max_retries!r}")
    with ray_session(address, workers) as ray:
        remote = ray.remote(num_cpus=1, max_retries=max_retries)(_episode)
        pending: dict[Any, Job] = {remote.remote(task, tol): task for task in todo}
        n_done = 0
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    task = pending.pop(ref)
                    try:
                        rec, trajectory = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise _failure(ray, exc, task, n_done, len(todo), max_retries) from exc
                    if trajectory is not None:
                        write_trajectory(out_dir, rec["key"], trajectory)
                    finish(rec)
                    n_done += 1
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
