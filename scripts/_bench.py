"""Helpers shared by ``scripts/benchmark.py`` and ``scripts/benchmark_train.py``.

* **Peers that cannot vanish**: :func:`load_mpe2_spread` (``simple_spread_v4`` of mpe2 >= 1.2, else the
  ``simple_spread_v3`` of mpe2 1.1), :func:`load_vmas` and :func:`load_supersuit` return a :class:`Peer`
  or raise :class:`PeerMissing` with the reason; :func:`missing_row` turns that into a table row marked
  ``missing`` and says so on stderr. A peer is never dropped silently.
* Timing (:func:`time_loops`: loops interleaved, each over a window of a given length; :func:`time_rounds`: the
  fastest of many short interleaved rounds, for costs taken as differences), machine
  description and load (:func:`machine_info`, :func:`machine_load`), an argparse parser whose errors are
  one line and exit 2 (:class:`BenchParser`), atomic JSON output (:func:`write_json_atomic`) and Markdown
  tables (:func:`markdown_table`).
* ``python -m auv_formation_env.scripts._bench probe SPEC``: the start-up probe the benchmark runs in fresh subprocesses
  (:func:`startup_probe`); this module imports only the standard library at the top so the probe's
  ``import auv_formation_env`` time is the package's own.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

MPE2_SPREAD_VERSIONS = ("simple_spread_v4", "simple_spread_v3")  # newest first: mpe2 1.2 ships only v4
# The default scenario, but random actions must not end episodes inside a timed window (the peers never do):
# the keywords of every timed env and simulator of the benchmark scripts.
THROUGHPUT_KW: dict[str, Any] = {"max_cycles": 10**9, "terminate_on_collision": False, "divergence_bound": 1e9}


class PeerMissing(Exception):
    """A peer simulator that cannot be used in this run (not installed, or broken); ``reason`` says why."""

    def __init__(self, peer: str, reason: str) -> None:
        super().__init__(f"{peer}: {reason}")
        self.peer = peer
        self.reason = reason


@dataclass(frozen=True)
class Peer:
    """A loaded peer: ``label`` names the exact version that ran (e.g. ``mpe2 1.2.0 simple_spread_v4``)."""

    name: str
    label: str
    module: Any


def _dist_version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "unknown version"


def _import(module: str) -> Any:
    """Import ``module``; a peer that is installed but fails to import is as unusable as a missing one."""
    try:
        return importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 - ImportError, or a broken install raising anything else
        raise PeerMissing(module.split(".")[0], f"import {module} failed ({type(exc).__name__}: {exc})") from exc


def load_mpe2_spread() -> Peer:
    """mpe2's simple_spread: ``simple_spread_v4`` (mpe2 >= 1.2) or ``simple_spread_v3`` (mpe2 1.1)."""
    reasons = []
    for version in MPE2_SPREAD_VERSIONS:
        try:
            module = _import(f"mpe2.{version}")
        except PeerMissing as exc:
            reasons.append(exc.reason)
            continue
        return Peer("mpe2", f"mpe2 {_dist_version('mpe2')} {version}", module)
    raise PeerMissing("mpe2", "; ".join(reasons) + " (install mpe2: pip install 'mpe2>=1.1')")


def load_vmas() -> Peer:
    """VMAS on CPU (the benchmark limits torch to one thread before each VMAS case)."""
    module = _import("vmas")
    torch = _import("torch")
    return Peer("vmas", f"vmas {_dist_version('vmas')} (CPU, torch {torch.__version__})", module)


def load_supersuit() -> Peer:
    module = _import("supersuit")
    return Peer("supersuit", f"SuperSuit {_dist_version('supersuit')}", module)


def load_peer(loader: Callable[[], Peer]) -> Peer | PeerMissing:
    """The loaded peer, or the :class:`PeerMissing` that explains why it is not there (never raised)."""
    try:
        return loader()
    except PeerMissing as exc:
        return exc


def warn_missing(case: str, reason: str) -> None:
    print(f"benchmark: MISSING {case}: {reason}", file=sys.stderr)


def missing_row(case: str, reason: str, **meta: Any) -> dict[str, Any]:
    """A table row that says loudly that ``case`` did not run (and one line on stderr)."""
    warn_missing(case, reason)
    return {"case": case, **meta, "missing": reason}


# ------------------------------------------------------------------------------------------ timing


@dataclass(frozen=True)
class Timing:
    """One loop's timed repeats: seconds per step of each, and the steps each ran."""

    seconds_per_step: list[float]
    steps: int


def window_steps(step: Callable[[int], None], n_steps: int, window_s: float) -> int:
    """Steps that make one timed loop last at least ``window_s`` seconds, from one untimed run of ``n_steps``
    (never fewer than ``n_steps``; exactly ``n_steps`` when ``window_s`` is 0)."""
    if window_s <= 0.0:
        return n_steps
    t0 = time.perf_counter()
    step(n_steps)
    elapsed = max(time.perf_counter() - t0, 1e-9)
    return max(n_steps, min(math.ceil(n_steps * window_s / elapsed), n_steps * 10**6))


def time_loops(steps: Sequence[Callable[[int], None]], n_steps: int, repeats: int,
               window_s: float = 0.0) -> list[Timing]:
    """Time several loops interleaved, repeat by repeat, so that load changes hit each alike.

    Each loop is warmed up, then runs ``n_steps`` steps per repeat, or with ``window_s`` > 0 as many as fill
    ``window_s`` seconds (:func:`window_steps`, counted per loop), so that every side is timed over windows
    of the same length. On a shared machine whose speed changes within seconds, a window of a few
    milliseconds catches one speed only, and a median of a few of them is the luck of the draw.
    """
    counts, times = _interleaved(steps, n_steps, repeats, window_s)
    return [Timing(t, c) for t, c in zip(times, counts, strict=True)]


def _interleaved(steps: Sequence[Callable[[int], None]], n_steps: int, repeats: int, window_s: float
                 ) -> tuple[list[int], list[list[float]]]:
    """Warm every loop up, size its window (:func:`window_steps`), then time ``repeats`` windows of each,
    interleaved; returns the steps per window and the seconds per step of every window, per loop."""
    for step in steps:
        step(min(n_steps, 20))  # warm-up
    counts = [window_steps(step, n_steps, window_s) for step in steps]
    times: list[list[float]] = [[] for _ in steps]
    for _ in range(repeats):
        for step, count, out in zip(steps, counts, times, strict=True):
            t0 = time.perf_counter()
            step(count)
            out.append((time.perf_counter() - t0) / count)
    return counts, times


@dataclass(frozen=True)
class RoundTiming:
    """One loop timed in short rounds: seconds per step of its fastest round (its cost) and of its median round,
    the steps each round ran and the rounds."""

    seconds_per_step: float
    median_seconds_per_step: float
    steps: int
    rounds: int


def time_rounds(steps: Sequence[Callable[[int], None]], n_steps: int, rounds: int,
                round_s: float = 0.0) -> list[RoundTiming]:
    """Time several loops in many short rounds, interleaved round by round; each loop's cost is its fastest round.

    For costs that are taken as differences of loops (the PettingZoo layer: ``env.step`` minus the core) the
    windows of :func:`time_loops` do not serve on a shared machine: a 0.5 s window holds tens of preemptions,
    and with the median of five such windows the same env's layer / floor ratio read 1.7x in one run and 3.5x
    in the next (load 4-5 on 2 cores). A round of ``round_s`` seconds (``n_steps`` each with ``round_s`` 0; at
    least ``n_steps``, :func:`window_steps`) is mostly not preempted, and the fastest of a few hundred is the
    loop's own cost: stable to a few per cent under that load, and the same estimator on every side.
    """
    counts, times = _interleaved(steps, n_steps, rounds, round_s)
    return [RoundTiming(min(t), statistics.median(t), c, rounds) for t, c in zip(times, counts, strict=True)]


def rates(timing: Timing, agents_per_step: int) -> dict[str, Any]:
    """Throughput fields of a row from its loop's timing (medians, every repeat's cost, the steps per loop),
    and the thread counts just after the timed loops."""
    seconds_per_step = timing.seconds_per_step
    sec = statistics.median(seconds_per_step)
    return {
        "steps_per_loop": timing.steps,
        "steps_per_s": 1.0 / sec,
        "agent_steps_per_s": agents_per_step / sec,
        "us_per_agent_step": 1e6 * sec / agents_per_step,
        "repeats_us_per_agent_step": [1e6 * s / agents_per_step for s in seconds_per_step],
        "threads": thread_counts(),
    }


# ------------------------------------------------------------------------------------------ machine


def machine_load() -> dict[str, Any]:
    """1, 5 and 15 minute load averages and the CPU count, now."""
    return {"loadavg": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count(), "time": time.time()}


def format_load(load: dict[str, Any]) -> str:
    one, five, fifteen = load["loadavg"]
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min) on {load['cpus']} CPUs"


def thread_counts() -> dict[str, int | None]:
    """Threads numba (our compiled core's ``prange`` pool) and torch (VMAS, SB3) may use now; None: not loaded.

    Both may sit on the same OpenMP runtime, so one can change the other's count: read it after the work.
    """
    numba, torch = sys.modules.get("numba"), sys.modules.get("torch")
    return {"numba": numba.get_num_threads() if numba else None, "torch": torch.get_num_threads() if torch else None}


def format_threads(threads: dict[str, int | None]) -> str:
    """``torch threads: 1, numba threads: 2`` for the libraries that are loaded."""
    return ", ".join(f"{name} threads: {n}" for name, n in threads.items() if n is not None)


def machine_info(*dists: str) -> dict[str, Any]:
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()}
    info.update({d: _dist_version(d) for d in dists})
    return info


# ------------------------------------------------------------------------------------------ CLI


class BenchParser(argparse.ArgumentParser):
    """argparse with one-line errors (exit status 2) that suggest the closest flag for a misspelt one."""

    def error(self, message: str) -> NoReturn:
        prefix = "unrecognized arguments: "
        if message.startswith(prefix):
            message += _flag_suggestions(message[len(prefix):].split(), self._option_string_actions)
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _flag_suggestions(tokens: list[str], known: Sequence[str]) -> str:
    from auv_formation_env.errors import close_matches  # stdlib only: cheap, and this module imports no env

    hints = []
    for token in tokens:
        close = close_matches(token.split("=")[0], known)
        if token.startswith("-") and close:
            hints.append(f"{close[0]} (not {token})")
    return f"; did you mean {', '.join(hints)}?" if hints else ""


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


# ------------------------------------------------------------------------------------------ output


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file and ``os.replace`` (no half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def fmt(value: float | None, digits: int = 0) -> str:
    """Thousands-separated number for a table cell; '-' for None, NaN or infinity."""
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:,.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: str) -> str:
    """A Markdown table; ``align`` has one letter per column, ``l`` (left) or ``r`` (right)."""
    rule = ["---:" if a == "r" else "---" for a in align]
    lines = [header, rule, *rows]
    return "\n".join("| " + " | ".join(cells) + " |" for cells in lines)


# ------------------------------------------------------------------------------------------ start-up probe


def startup_probe(spec: dict[str, Any]) -> dict[str, Any]:
    """In a fresh interpreter: time ``import auv_formation_env``, then env construction + reset + first step.

    ``spec``: ``{"kind": "parallel", "n_agents": N}`` or ``{"kind": "vector", "n_agents": N, "batch": B}``.
    """
    t0 = time.perf_counter()
    import auv_formation_env  # noqa: F401

    t1 = time.perf_counter()
    import numpy as np

    if spec["kind"] == "parallel":
        from auv_formation_env import auv_formation_v0

        env = auv_formation_v0.parallel_env(n_agents=spec["n_agents"])
        env.reset(seed=0)
        env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})
    else:
        from auv_formation_env.vector import AUVFormationVectorEnv

        venv = AUVFormationVectorEnv(num_envs=spec["batch"], n_agents=spec["n_agents"])
        venv.reset(seed=0)
        venv.step(np.zeros((venv.num_envs, venv.n_agents, venv.single_action_space.shape[0])))
    t2 = time.perf_counter()
    return {"import_s": t1 - t0, "first_step_s": t2 - t1, "total_s": t2 - t0, "compiler": _compiler()}


def _compiler() -> str:
    """How this process ran the core: ``numba``, ``numba JIT disabled`` or ``numba not loaded``."""
    numba = sys.modules.get("numba")
    if numba is None:
        return "numba not loaded"
    return "numba JIT disabled" if numba.config.DISABLE_JIT else "numba"


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "probe":
        raise SystemExit("usage: python -m auv_formation_env.scripts._bench probe "
                         "'{\"kind\": \"parallel\", \"n_agents\": 3}'")
    print(json.dumps(startup_probe(json.loads(sys.argv[2]))))
