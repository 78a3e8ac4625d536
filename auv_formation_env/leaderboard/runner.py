"""The leaderboard's driver: run policies x scenarios x seeds (resumably, on a backend), report, and its CLI.

:func:`run_jobs` runs the tasks not yet in ``episodes.jsonl`` (:mod:`.store`) on the local process pool
(:mod:`.workers`) or on Ray (:mod:`.ray_backend`), appending each finished record in this process only;
:func:`run_leaderboard` resolves names, runs, and writes the Markdown, CSV, plots (:mod:`.report`) and the
page (:mod:`.page`); :func:`main` is ``auv-formation leaderboard``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from .episode import run_job
from .jobs import Job, make_jobs, pending_jobs
from .metrics import DEFAULT_TOL
from .store import (
    EPISODES_FILE,
    EpisodeFileWarning,
    EpisodeWriter,
    folder_lock,
    load_records,
    remove_stale_temporaries,
    sanitize,
)
from .workers import WorkerCrashed, run_pool

__all__ = ["DEFAULT_OUT", "LeaderboardTerminated", "build_parser", "main", "run_leaderboard", "run_jobs"]


class LeaderboardTerminated(SystemExit):
    """Raised in the driver by SIGTERM / SIGHUP: the run stops cleanly (workers stopped, every finished
    episode kept in the file); uncaught, the process exits with status 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + signum)
        self.signum = signum


@contextlib.contextmanager
def _termination_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`LeaderboardTerminated` in the driver (if they
    have their default action and this is the main thread), so the ``finally`` clauses stop the workers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        raise LeaderboardTerminated(signum)

    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None and signal.getsignal(sig) is signal.SIG_DFL:
            previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run_jobs(
    tasks: Sequence[Job],
    out_dir: str,
    workers: int = 2,
    resume: bool = True,
    progress: bool = True,
    tol: float = DEFAULT_TOL,
    max_episodes: int | None = None,
    on_record: Callable[[dict], None] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> list[dict]:
    """Run the tasks not yet in ``out_dir/episodes.jsonl`` and return the records of *all* ``tasks``.

    ``workers`` <= 1 runs in this process. ``max_episodes`` stops after that many new episodes (used to
    simulate an interrupted run). Without ``resume`` the file is started afresh (the old one is kept as
    ``episodes.jsonl.bak``). Crash safety: only this process writes records; damaged lines of the file
    are dropped with an :class:`EpisodeFileWarning` and their episodes rerun (see :func:`load_records`);
    Ctrl-C, SIGTERM or any error stops the workers before it propagates, and a worker never outlives
    this process, even after SIGKILL. One run at a time may use ``out_dir`` (:class:`LeaderboardBusyError`).
    ``backend="ray"`` runs the episodes as Ray tasks (a local instance of ``workers`` CPUs, or the cluster at
    ``address``) with the same records and file; see :mod:`.ray_backend`.
    """
    from .ray_backend import check_backend, run_ray

    check_backend(backend, address)
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, EPISODES_FILE)
    with folder_lock(out_dir), _termination_signals():
        if not resume and os.path.exists(path):
            os.replace(path, path + ".bak")
        done = {r["key"]: r for r in load_records(path, repair=True)}
        remove_stale_temporaries(out_dir)
        todo = pending_jobs(tasks, done, max_episodes)
        bar = None
        if progress and todo:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo), desc="leaderboard", unit="ep", dynamic_ncols=True)
        with EpisodeWriter(path) as writer:

            def finish(rec: dict) -> None:
                rec = sanitize(rec)
                writer.append(rec)
                done[rec["key"]] = rec
                if on_record is not None:
                    on_record(rec)
                if bar is not None:
                    bar.set_postfix_str(f"{rec['scenario']} {rec['policy']}", refresh=False)
                    bar.update(1)

            try:
                if backend == "ray":
                    run_ray(todo, out_dir, tol, finish, workers=workers, address=address)
                elif workers <= 1 or len(todo) <= 1:
                    for t in todo:
                        finish(run_job(t, out_dir, tol))
                else:
                    run_pool(todo, out_dir, tol, workers, finish)
            finally:
                if bar is not None:
                    bar.close()
    return [done[t.key] for t in tasks if t.key in done]


# ---------------------------------------------------------------------------------------------------
# the whole leaderboard and its command line

DEFAULT_OUT = os.path.join("outputs", "leaderboard")


def run_leaderboard(
    policies: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    *,
    quick: bool = False,
    seeds: int | None = None,
    horizon_scale: float | None = None,
    workers: int = 2,
    out_dir: str = DEFAULT_OUT,
    resume: bool = True,
    primary: str = "rms_error",
    plots: bool = True,
    progress: bool = True,
    max_episodes: int | None = None,
    tol: float = DEFAULT_TOL,
    backend: str = "local",
    address: str | None = None,
) -> dict:
    """Run (or resume) the leaderboard and write ``leaderboard.md``, ``leaderboard.csv``, plots.

    Returns the summary (see :func:`.report.summarize`) with ``markdown``, ``table`` (the ranking table
    alone), ``paths``, ``records`` and ``elapsed_s`` added. Bad policy / scenario names raise before
    anything runs. ``backend``: ``"local"`` (process pool) or ``"ray"`` (Ray tasks, at ``address`` if given).
    """
    from . import registry as pol
    from .metrics import METRICS
    from .page import write_page
    from .ray_backend import check_backend
    from .report import summarize, summary_markdown, to_markdown, write_csv, write_plots
    from .scenarios import resolve_scenarios

    if primary not in METRICS:
        raise ValueError(f"unknown primary metric {primary!r}; allowed: {', '.join(METRICS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    check_backend(backend, address)
    scen = resolve_scenarios(list(scenarios) if scenarios else None, quick=quick, n_seeds=seeds,
                             horizon_scale=horizon_scale)
    names = list(policies) if policies else pol.available_policies()
    for name in names:
        pol.check_policy(name)
    names = list(dict.fromkeys(names))
    skipped = pol.skipped_sources() if not policies else []
    t0 = time.perf_counter()
    tasks = make_jobs(names, scen)
    records = run_jobs(tasks, out_dir, workers=workers, resume=resume, progress=progress, tol=tol,
                        max_episodes=max_episodes, backend=backend, address=address)
    elapsed = time.perf_counter() - t0
    summary = summarize(records, scen, names, primary=primary, skipped_sources=skipped)
    md = to_markdown(summary)
    paths = {
        "episodes": os.path.join(out_dir, EPISODES_FILE),
        "markdown": os.path.join(out_dir, "leaderboard.md"),
        "csv": os.path.join(out_dir, "leaderboard.csv"),
    }
    tmp = paths["markdown"] + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(md + "\n")
    os.replace(tmp, paths["markdown"])
    write_csv(summary, paths["csv"])
    if plots:
        paths["plots"] = write_plots(summary, out_dir, records)
        write_page(summary, out_dir, records, plots=paths["plots"])
    summary.update(markdown=md, table=summary_markdown(summary), paths=paths, records=records, elapsed_s=elapsed,
                   complete=len(records) == len(tasks))
    return summary


@contextlib.contextmanager
def _episode_warnings_on_stderr() -> Iterator[None]:
    """Show each :class:`EpisodeFileWarning` as one ``warning: <file>:<line>: ...`` line on stderr."""
    previous = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int, file: Any = None,
             line: str | None = None) -> None:
        if issubclass(category, EpisodeFileWarning):
            print(f"warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", EpisodeFileWarning)
        warnings.showwarning = show
        yield


def _split(values: Sequence[str] | None) -> list[str] | None:
    if not values:
        return None
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    return out or None


def build_parser():
    import argparse

    from ..errors import ArgumentParser
    from .metrics import METRICS

    p = ArgumentParser(
        prog="auv-formation leaderboard",
        description="Run policies x scenarios x seeds of auv_formation_v0 and rank them on metrics computed from "
        "the infos (not the shaped reward). Writes episodes.jsonl (resumable), leaderboard.md/.csv and plots.",
    )
    p.add_argument("--policies", "-p", action="append", metavar="NAMES",
                   help="comma-separated policy names (default: every available one; see --list): zero, random, "
                   "controller:preset, agent:name, path/to/model.zip (SB3), path/to/policy.pt (a policy export with "
                   "its .json: RLlib, BenchMARL, ES), module:Class")
    p.add_argument("--scenarios", "-s", action="append", metavar="NAMES",
                   help="comma-separated scenario names (default: all, or the quick subset)")
    p.add_argument("--quick", action="store_true",
                   help="a small subset (4 scenarios, 2 seeds, horizons x 0.25), about a minute")
    p.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default: the scenario's)")
    p.add_argument("--horizon-scale", type=float, default=None, help="multiply every scenario horizon")
    p.add_argument("--workers", "-j", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--backend", default="local", help="local: a process pool on this machine (default); ray: "
                   "Ray tasks on a local Ray instance of --workers CPUs, or on the cluster at --address")
    p.add_argument("--address", default=None, help="Ray cluster to run on with --backend ray: auto, HOST:6379 "
                   "or ray://HOST:10001 (default: start a local Ray instance)")
    p.add_argument("--out", "-o", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="skip episodes already in OUT/episodes.jsonl (default on)")
    p.add_argument("--primary", default="rms_error", choices=list(METRICS), help="ranking metric")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--max-episodes", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--list", action="store_true", help="list the available policies and scenarios and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``auv-formation leaderboard`` / ``python scripts/leaderboard.py``."""
    from . import registry as pol
    from .scenarios import LEADERBOARD_SCENARIOS, scenario_table

    args = build_parser().parse_args(argv)
    if args.list:
        print("Policies:")
        for name in pol.available_policies():
            print(f"  {name}")
        for why in pol.skipped_sources():
            print(f"  (skipped: {why})")
        print("\nScenarios:\n" + scenario_table(LEADERBOARD_SCENARIOS))
        return 0
    episodes = os.path.join(args.out, EPISODES_FILE)
    try:
        with _episode_warnings_on_stderr():
            summary = run_leaderboard(
                _split(args.policies), _split(args.scenarios), quick=args.quick, seeds=args.seeds,
                horizon_scale=args.horizon_scale, workers=args.workers, out_dir=args.out, resume=args.resume,
                primary=args.primary, plots=not args.no_plots, progress=not args.no_progress,
                max_episodes=args.max_episodes, backend=args.backend, address=args.address,
            )
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except WorkerCrashed as exc:
        print(f"error: {exc} (episodes in {episodes})", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, LeaderboardTerminated) as exc:
        why = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"stopped by signal {exc.signum}"
        print(f"\n{why}: every finished episode is kept in {episodes}; run the same command again to resume",
              file=sys.stderr)
        return 130 if isinstance(exc, KeyboardInterrupt) else int(exc.code)
    print(summary["table"])
    n_skip = sum(1 for r in summary["records"] if r["status"] != "ok")
    if n_skip:
        print(f"{n_skip} episode(s) skipped or failed: see the 'Skipped' section of {summary['paths']['markdown']}")
    cpu = sum(r.get("timing", {}).get("cpu_time_s", 0.0) or 0.0 for r in summary["records"])
    print(f"\n{len(summary['records'])} episodes ({cpu:.0f} s of episode CPU time in all) in "
          f"{summary['elapsed_s']:.1f} s; wrote "
          + ", ".join(v for k, v in summary["paths"].items() if k != "plots")
          + f" and {len(summary['paths'].get('plots', []))} plots")
    return 0
