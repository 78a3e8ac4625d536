"""Run policies x scenarios x seeds, one episode per task, in parallel processes, resumably.

Each finished episode becomes one JSON record appended to ``episodes.jsonl`` (one line in one ``write``,
then fsync) by the parent process (the driver) only, so an interrupted run keeps every finished episode
and a resumed run (``resume=True``) skips the keys already in the file. The key is
``scenario|policy|seed|fingerprint|v<RECORD_VERSION>``: the fingerprint hashes the scenario's env keywords
and horizon by content (stable across processes), so ``--quick`` and full runs can share an output folder,
and the version invalidates records of older metric definitions.

Crash safety. On resume every damaged line (invalid UTF-8, truncated or invalid JSON, a field given twice,
missing or wrong-typed fields, a key that does not match its fields, a second record of the same key) is
dropped with an :class:`EpisodeFileWarning` naming the file and line, and its episode is rerun; the file is
then rewritten atomically (temporary file, fsync, ``os.replace``) with the usable lines, the dropped ones
kept in ``episodes.jsonl.rejected``. Workers die with the driver whatever kills it (SIGKILL included: the
Linux parent-death signal, and a thread in each worker watching its parent on every OS); Ctrl-C and SIGTERM
stop the workers and keep what is finished. One run at a time per output folder (a lock file).

Records: ``key``, ``policy``, ``scenario``, ``seed``, ``horizon``, ``fingerprint``, ``status`` (``ok``,
``skipped``: the policy cannot run the scenario, ``error``: it failed mid-episode), ``reason``,
``metrics`` (see :mod:`.metrics`) and ``timing`` (``wall_time_s``, ``cpu_time_s`` of the episode loop,
``wall_time_per_step`` in ms; policy + env step + bookkeeping).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np

from .metrics import DEFAULT_TOL, episode_metrics
from .policies import make_policy
from .scenarios import Scenario

__all__ = [
    "EPISODES_FILE",
    "EpisodeFileWarning",
    "EpisodeWriter",
    "LeaderboardBusyError",
    "LeaderboardTerminated",
    "Task",
    "WorkerCrashed",
    "load_records",
    "make_tasks",
    "record_key",
    "record_problems",
    "run_episode",
    "run_tasks",
    "scan_episode_file",
]

EPISODES_FILE = "episodes.jsonl"
RECORD_VERSION = 2  # bump when a metric definition changes: older records are then not resumed
TRAJ_DIR = "trajectories"
TRAJ_SAMPLES = 400
_SERIES_KEYS = ("pos_error", "formation_error", "consensus_error", "theta", "leader_theta_dot", "truth_theta_leader")
_STEP_KEYS = ("tau", "action", "nu", "collision")
_EXTRA_KEYS = ("heading_error", "min_distance")  # with keep_series (reward re-scoring)


@dataclass(frozen=True)
class Task:
    policy: str
    scenario: Scenario
    seed: int
    save_trajectory: bool = False

    @property
    def key(self) -> str:
        return record_key(self.scenario, self.policy, self.seed)


def record_key(scenario: Scenario, policy: str, seed: int) -> str:
    return f"{scenario.name}|{policy}|{int(seed)}|{scenario.fingerprint()}|v{RECORD_VERSION}"


def make_tasks(policies: Sequence[str], scenarios: Sequence[Scenario]) -> list[Task]:
    """Every policy x scenario x seed; the first seed of each pair also saves its trajectory."""
    return [
        Task(p, s, seed, save_trajectory=(k == 0))
        for s in scenarios
        for p in policies
        for k, seed in enumerate(s.seeds)
    ]


# ---------------------------------------------------------------------------------------------------
# one episode


def _stack_infos(infos: dict, agents: list[str], keys: Iterable[str]) -> dict[str, np.ndarray]:
    return {k: np.array([infos[a][k] for a in agents]) for k in keys}


def run_episode(
    policy_name: str,
    scenario: Scenario,
    seed: int,
    policy: Any = None,
    tol: float = DEFAULT_TOL,
    keep_series: bool = False,
) -> tuple[dict, dict | None]:
    """Run one episode; returns (record, series). ``policy`` may be a pre-built policy object.

    The record has ``status`` ``ok``, ``skipped`` (construction or the first action failed: the policy
    does not support this scenario) or ``error`` (it failed later). ``series`` (with ``keep_series`` or a
    trajectory request) holds the stacked infos arrays.
    """
    from ..auv_formation.auv_formation import parallel_env

    rec: dict[str, Any] = {
        "key": record_key(scenario, policy_name, seed),
        "policy": policy_name,
        "scenario": scenario.name,
        "seed": int(seed),
        "horizon": scenario.horizon,
        "fingerprint": scenario.fingerprint(),
        "status": "ok",
        "reason": "",
    }
    cfg = scenario.config()
    env = parallel_env(config=cfg.replace(privileged_info=True))  # truth_* for the metrics only; policies get cfg
    agents = list(env.possible_agents)
    try:
        if policy is None:
            policy = make_policy(policy_name, cfg)
        t0, c0 = time.perf_counter(), time.process_time()
        obs, infos = env.reset(seed=int(seed))
        reset = getattr(policy, "reset", None)
        if callable(reset):
            reset(seed=int(seed))
        actions = _check_actions(policy(obs, infos), agents, cfg.action_dim)
    except Exception as exc:  # noqa: BLE001 - any failure before the first step: unsupported here
        rec.update(status="skipped", reason=f"{type(exc).__name__}: {exc}"[:500])
        return rec, None
    series_keys = _SERIES_KEYS + (_EXTRA_KEYS if keep_series else ())
    t_list = [float(infos[agents[0]]["t"])]
    rows = {k: [v] for k, v in _stack_infos(infos, agents, series_keys).items()}
    eta = [_stack_infos(infos, agents, ("eta", "eta_d"))]
    step_rows: dict[str, list] = {k: [] for k in _STEP_KEYS + ("reward",)}
    terms: list[dict] = []
    terminated = False
    try:
        while True:
            obs, rew, term, trunc, infos = env.step(actions)
            t_list.append(float(infos[agents[0]]["t"]))
            for k, v in _stack_infos(infos, agents, series_keys).items():
                rows[k].append(v)
            for k, v in _stack_infos(infos, agents, _STEP_KEYS).items():
                step_rows[k].append(v)
            step_rows["reward"].append(np.array([rew[a] for a in agents]))
            eta.append(_stack_infos(infos, agents, ("eta", "eta_d")))
            if keep_series:
                terms.append({a: _reward_terms(infos[a]) for a in agents})
            if not env.agents:
                terminated = bool(term[agents[0]])
                break
            actions = _check_actions(policy(obs, infos), agents, cfg.action_dim)
    except Exception as exc:  # noqa: BLE001
        rec.update(status="error", reason=f"{type(exc).__name__}: {exc}"[:500])
        rec["traceback"] = traceback.format_exc(limit=3)[-2000:]
        return rec, None
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    series: dict[str, Any] = {"t": np.array(t_list), "horizon_s": scenario.horizon * cfg.dt,
                              "horizon_steps": scenario.horizon, "leader_speed": float(cfg.leader_speed)}
    series.update({k: np.array(v, dtype=float) for k, v in rows.items()})
    series.update({k: np.array(v, dtype=float) for k, v in step_rows.items()})
    series["eta"] = np.array([e["eta"] for e in eta])
    series["eta_d"] = np.array([e["eta_d"] for e in eta])
    if keep_series:
        series["reward_terms"] = terms
    rec["metrics"] = episode_metrics(series, cfg.dt, terminated=terminated, tol=tol)
    steps = max(rec["metrics"]["steps"], 1)
    rec["timing"] = {"wall_time_s": wall, "cpu_time_s": cpu, "wall_time_per_step": 1e3 * wall / steps}
    return rec, series


def _reward_terms(info: dict) -> dict[str, float]:
    """The weighted reward terms of one agent's info (flat ``reward_<term>`` keys) as ``{term: value}``."""
    return {k[len("reward_"):]: float(v) for k, v in info.items() if k.startswith("reward_")}


def _check_actions(actions: Any, agents: list[str], dim: int) -> dict:
    if not isinstance(actions, dict):
        raise TypeError(f"policy must return a dict {{agent: action}}, got {type(actions).__name__}")
    missing = [a for a in agents if a not in actions]
    if missing:
        raise ValueError(f"policy returned no action for {missing}")
    for a in agents:
        shape = np.shape(actions[a])
        if shape != (dim,):
            raise ValueError(f"policy action for {a} has shape {shape}; this scenario needs ({dim},)")
    return actions


def _save_trajectory(out_dir: str, key: str, series: dict) -> None:
    folder = os.path.join(out_dir, TRAJ_DIR)
    os.makedirs(folder, exist_ok=True)
    n = series["eta"].shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(n, TRAJ_SAMPLES)).round().astype(int))
    path = os.path.join(folder, safe_name(key) + ".npz")
    tmp = path + f".tmp{os.getpid()}.npz"
    np.savez_compressed(
        tmp, t=series["t"][idx], xy=series["eta"][idx, :, :2], xy_d=series["eta_d"][idx, :, :2],
        pos_error=series["pos_error"][idx],
    )
    os.replace(tmp, path)


def safe_name(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in key)


def trajectory_path(out_dir: str, key: str) -> str:
    return os.path.join(out_dir, TRAJ_DIR, safe_name(key) + ".npz")


# ---------------------------------------------------------------------------------------------------
# workers


_POLICY_CACHE: dict[tuple[str, str], Any] = {}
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


def _one_thread() -> None:
    """One torch thread per worker (the workers are the parallelism); only if torch is already loaded."""
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001
            pass


def _run_task(task: Task, out_dir: str | None, tol: float) -> dict:
    # checkpoints are costly to load and stateless to run: keep them per worker; everything else is
    # built afresh per episode so no state can leak from one episode into the next
    key = (task.policy, task.scenario.fingerprint())  # by content: works for unhashable keyword values too
    policy = _POLICY_CACHE.get(key)
    if policy is None and (task.policy.startswith("agent:") or task.policy.endswith((".zip", ".pt"))):
        try:
            policy = make_policy(task.policy, task.scenario.config())
        except Exception:  # noqa: BLE001 - run_episode turns the same failure into a "skipped" record
            policy = None
        else:
            _POLICY_CACHE[key] = policy
            _one_thread()
    rec, series = run_episode(task.policy, task.scenario, task.seed, policy=policy, tol=tol)
    if task.save_trajectory and series is not None and out_dir is not None:
        _save_trajectory(out_dir, rec["key"], series)
    return rec


# ---------------------------------------------------------------------------------------------------
# the episode file


class EpisodeFileWarning(UserWarning):
    """A damaged line of ``episodes.jsonl`` was dropped on load (its episode is rerun by a resumed run)."""


class LeaderboardBusyError(ValueError):
    """Another leaderboard run holds the output folder's lock."""


STATUSES = ("ok", "skipped", "error")
REJECTED_SUFFIX = ".rejected"  # damaged lines removed by a repair are kept in episodes.jsonl.rejected
_MAX_LINE_WARNINGS = 20  # one warning per dropped line up to this many, then one summary warning
_BASE_FIELDS: dict[str, type] = {
    "key": str, "policy": str, "scenario": str, "seed": int, "horizon": int, "fingerprint": str, "status": str,
    "reason": str,
}
_TIMING_FIELDS = ("wall_time_s", "cpu_time_s", "wall_time_per_step")


class _Damaged(ValueError):
    """Why one line of the episode file cannot be used (the text of a dropped-line warning)."""


def _reject_constant(name: str) -> Any:
    raise _Damaged(f"non-standard JSON constant {name} (records are strict JSON)")


def _unique_members(pairs: list[tuple[str, Any]]) -> dict:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _Damaged(f"field {k!r} appears twice in the record")
        out[k] = v
    return out


def _is_number(x: Any) -> bool:
    """A finite number, a bool, or None (how a non-finite value is written)."""
    return x is None or (isinstance(x, (int, float)) and (isinstance(x, bool) or math.isfinite(x)))


def _metric_value_ok(x: Any) -> bool:
    """A metric is a finite number, a bool, None (not finite) or a list of those (per-AUV values)."""
    if isinstance(x, list):
        return all(_is_number(v) for v in x)
    return _is_number(x)


def _required_metrics() -> tuple[str, ...]:
    from .metrics import METRICS

    return ("steps",) + tuple(m for m in METRICS if m not in _TIMING_FIELDS)


def _base_problems(rec: dict) -> list[str]:
    problems = []
    for name, kind in _BASE_FIELDS.items():
        if name not in rec:
            problems.append(f"no {name!r} field")
        elif not isinstance(rec[name], kind) or (kind is int and isinstance(rec[name], bool)):
            problems.append(f"{name!r} must be {kind.__name__}, got {type(rec[name]).__name__} {rec[name]!r:.40}")
    if problems:
        return problems
    if rec["status"] not in STATUSES:
        problems.append(f"'status' must be one of {', '.join(STATUSES)}, got {rec['status']!r:.40}")
    stem = f"{rec['scenario']}|{rec['policy']}|{rec['seed']}|{rec['fingerprint']}|v"
    if not rec["key"].startswith(stem):
        problems.append(f"'key' {rec['key']!r:.80} does not match its scenario, policy, seed and fingerprint")
    return problems


def _result_problems(rec: dict) -> list[str]:
    """The metrics and timing of an ``ok`` record of the current version (what the report reads)."""
    metrics, timing = rec.get("metrics"), rec.get("timing")
    if not isinstance(metrics, dict):
        got = "" if metrics is None else f", got {type(metrics).__name__}"
        return [f"an 'ok' record needs a 'metrics' object{got}"]
    problems = []
    missing = [m for m in _required_metrics() if m not in metrics]
    if missing:
        problems.append(f"'metrics' lacks {', '.join(missing)}")
    bad = [k for k, v in metrics.items() if not _metric_value_ok(v)]
    if bad:
        problems.append(f"'metrics' values must be numbers, booleans or null: bad {', '.join(map(repr, bad))}")
    if not isinstance(timing, dict) or any(k not in timing or not _is_number(timing[k]) for k in _TIMING_FIELDS):
        problems.append(f"an 'ok' record needs a 'timing' object with numbers {', '.join(_TIMING_FIELDS)}")
    return problems


def record_problems(rec: Any) -> list[str]:
    """Why ``rec`` (one parsed line) is not a usable episode record; empty if it is.

    Every record needs the fields of :data:`_BASE_FIELDS` with their types, a status of
    :data:`STATUSES` and a key made of its own fields. An ``ok`` record of the current
    :data:`RECORD_VERSION` also needs every metric (numbers, booleans, null) and its timing. Records of
    other versions are kept as they are (they are never resumed).
    """
    if not isinstance(rec, dict):
        return [f"not a JSON object (a {type(rec).__name__})"]
    problems = _base_problems(rec)
    if problems:
        return problems
    if rec["status"] == "ok" and rec["key"].endswith(f"|v{RECORD_VERSION}"):
        return _result_problems(rec)
    return []


def _parse_line(raw: bytes, last: bool) -> dict:
    """The record on one line (``_Damaged`` says why it cannot be used)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _Damaged(f"invalid UTF-8 at byte {exc.start + 1}") from None
    try:
        rec = json.loads(text, object_pairs_hook=_unique_members, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        if last:
            raise _Damaged("truncated last line (the run was stopped while writing it)") from None
        raise _Damaged(f"invalid or truncated JSON ({exc.msg} at column {exc.colno})") from None
    except RecursionError:
        raise _Damaged("JSON nested too deeply to be a record") from None
    problems = record_problems(rec)
    if problems:
        key = rec.get("key") if isinstance(rec, dict) else None
        episode = f" (episode {key!r:.120})" if isinstance(key, str) else ""
        raise _Damaged("; ".join(problems) + episode)
    return rec


@dataclass
class EpisodeFileScan:
    """What :func:`scan_episode_file` found: the usable records (first of each key), the raw lines that
    hold them, and the dropped lines as ``(line number, reason, raw bytes)``."""

    path: str
    records: list[dict]
    good_lines: list[bytes]
    dropped: list[tuple[int, str, bytes]]
    clean: bool  # nothing dropped, no blank line, ends with a newline: no rewrite needed


def scan_episode_file(path: str) -> EpisodeFileScan:
    """Read ``episodes.jsonl`` as bytes and sort its lines into usable records and damaged lines (bad
    UTF-8, invalid or truncated JSON, a repeated field, missing or wrong-typed fields, a duplicate key)."""
    if os.path.isdir(path):
        raise ValueError(f"the episode file {path!r} is a folder; remove it or choose another output folder")
    with open(path, "rb") as fh:
        data = fh.read()
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    records, good, dropped, first_line = [], [], [], {}
    blank = False
    for i, raw in enumerate(lines):
        if not raw.strip():
            blank = True
            continue
        try:
            rec = _parse_line(raw, last=(i == len(lines) - 1 and not data.endswith(b"\n")))
        except _Damaged as exc:
            dropped.append((i + 1, str(exc), raw))
            continue
        if rec["key"] in first_line:
            dropped.append((i + 1, f"duplicate of line {first_line[rec['key']]} (same episode {rec['key']!r}); "
                                   "kept that one", raw))
            continue
        first_line[rec["key"]] = i + 1
        records.append(rec)
        good.append(raw)
    clean = not dropped and not blank and (not data or data.endswith(b"\n"))
    return EpisodeFileScan(path, records, good, dropped, clean)


def _warn_dropped(scan: EpisodeFileScan, repaired: bool) -> None:
    where = f"; moved to {scan.path + REJECTED_SUFFIX}" if repaired else ""
    for lineno, reason, _ in scan.dropped[:_MAX_LINE_WARNINGS]:
        rerun = "" if reason.startswith("duplicate") else "; its episode is not counted and a resumed run reruns it"
        warnings.warn(f"{scan.path}:{lineno}: dropped a damaged record: {reason}{rerun}{where}",
                      EpisodeFileWarning, stacklevel=3)
    rest = scan.dropped[_MAX_LINE_WARNINGS:]
    if rest:
        numbers = ", ".join(str(n) for n, _, _ in rest[:20]) + (", ..." if len(rest) > 20 else "")
        warnings.warn(f"{scan.path}: dropped {len(rest)} more damaged line(s) (lines {numbers}); their episodes "
                      f"are rerun{where}", EpisodeFileWarning, stacklevel=3)


def _fsync_dir(folder: str) -> None:
    if os.name != "posix":
        return
    fd = os.open(folder or ".", os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomically(path: str, data: bytes) -> None:
    """Replace ``path`` by ``data``: a temporary file in the same folder, fsync, ``os.replace``."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    _fsync_dir(os.path.dirname(path))


def _repair(scan: EpisodeFileScan) -> None:
    """Keep the dropped lines in ``<file>.rejected`` and rewrite the file with the usable ones only."""
    if scan.dropped:
        with open(scan.path + REJECTED_SUFFIX, "ab") as fh:
            fh.write(b"".join(raw + b"\n" for _, _, raw in scan.dropped))
            fh.flush()
            os.fsync(fh.fileno())
    _write_atomically(scan.path, b"".join(line + b"\n" for line in scan.good_lines))


def load_records(path: str, repair: bool = False) -> list[dict]:
    """The usable records of ``episodes.jsonl`` (none if it does not exist), one per key (the first).

    Every damaged line (see :func:`scan_episode_file`) is dropped with an :class:`EpisodeFileWarning`
    naming the file, the line number and what is wrong. With ``repair`` a file that needed it is
    rewritten atomically with the usable lines only, the dropped ones appended to ``<file>.rejected``.
    """
    if not os.path.exists(path):
        return []
    scan = scan_episode_file(path)
    fix = repair and not scan.clean
    if fix:
        _repair(scan)
    _warn_dropped(scan, repaired=fix)
    return scan.records


class EpisodeWriter:
    """Appends records to the episode file, one line per record in a single ``write`` (``O_APPEND``),
    then fsync: a crash leaves at most one torn last line, which the next load drops."""

    def __init__(self, path: str) -> None:
        self.path = path
        flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_BINARY", 0)
        self.fd = os.open(path, flags, 0o644)

    def append(self, rec: dict) -> None:
        data = (json.dumps(rec, allow_nan=False, default=_json_default) + "\n").encode("utf-8")
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def _folder_lock(out_dir: str) -> Iterator[None]:
    """One run at a time per output folder (POSIX ``flock``, released by the OS even after SIGKILL)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path = os.path.join(out_dir, EPISODES_FILE + ".lock")
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "?"
            raise LeaderboardBusyError(
                f"another leaderboard run (pid {holder}) is writing to {out_dir!r}; wait for it to finish or "
                "choose another output folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _sanitize(x: Any) -> Any:
    """NaN / inf -> None so every line is strict JSON."""
    if isinstance(x, dict):
        return {k: _sanitize(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_sanitize(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def _remove_stale_temporaries(out_dir: str) -> None:
    """Trajectory files half-written by a worker that was killed (``<name>.tmp<pid>.npz``)."""
    folder = os.path.join(out_dir, TRAJ_DIR)
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if ".tmp" in name and name.endswith(".npz"):
                with contextlib.suppress(OSError):
                    os.remove(os.path.join(folder, name))


# ---------------------------------------------------------------------------------------------------
# the driver: signals, the worker pool


class LeaderboardTerminated(SystemExit):
    """Raised in the driver by SIGTERM / SIGHUP: the run stops cleanly (workers stopped, every finished
    episode kept in the file); uncaught, the process exits with status 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + signum)
        self.signum = signum


class WorkerCrashed(RuntimeError):
    """A worker process died while running an episode (killed, out of memory, crashed)."""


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


def _stop_workers(pool: cf.ProcessPoolExecutor) -> None:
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


def _run_pool(todo: Sequence[Task], out_dir: str, tol: float, workers: int, finish: Callable[[dict], None]) -> None:
    """Run ``todo`` on ``workers`` spawned processes, ``finish(record)`` in this process as each ends; on any
    exception (Ctrl-C, SIGTERM, a failed write) the workers are stopped before it propagates."""
    ctx = mp.get_context("spawn")  # torch-safe; workers import what they need
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                  initargs=(list(sys.path), os.getpid(), _USE_PDEATHSIG))
    n_done = 0
    try:
        futures = [pool.submit(_run_task, t, out_dir, tol) for t in todo]
        for fut in cf.as_completed(futures):
            finish(fut.result())
            n_done += 1
    except BrokenProcessPool as exc:
        _stop_workers(pool)
        raise WorkerCrashed(
            f"a leaderboard worker process died while running an episode (killed, out of memory or crashed) "
            f"after {n_done} of {len(todo)} new episodes; the finished ones are kept: rerun to resume"
        ) from exc
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)


def _pending(tasks: Sequence[Task], done: dict[str, dict], max_episodes: int | None) -> list[Task]:
    """The tasks not in ``done``, each key once, long episodes first (load balance), at most ``max_episodes``."""
    seen: set[str] = set(done)
    todo = [t for t in tasks if not (t.key in seen or seen.add(t.key))]
    todo.sort(key=lambda t: -t.scenario.horizon * t.scenario.config().n_agents)
    return todo if max_episodes is None else todo[: max(0, int(max_episodes))]


def run_tasks(
    tasks: Sequence[Task],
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
    with _folder_lock(out_dir), _termination_signals():
        if not resume and os.path.exists(path):
            os.replace(path, path + ".bak")
        done = {r["key"]: r for r in load_records(path, repair=True)}
        _remove_stale_temporaries(out_dir)
        todo = _pending(tasks, done, max_episodes)
        bar = None
        if progress and todo:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo), desc="leaderboard", unit="ep", dynamic_ncols=True)
        with EpisodeWriter(path) as writer:

            def finish(rec: dict) -> None:
                rec = _sanitize(rec)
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
                        finish(_run_task(t, out_dir, tol))
                else:
                    _run_pool(todo, out_dir, tol, workers, finish)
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
    from . import policies as pol
    from .metrics import METRICS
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
    tasks = make_tasks(names, scen)
    records = run_tasks(tasks, out_dir, workers=workers, resume=resume, progress=progress, tol=tol,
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
                   "controller:preset, agent:name, path/to/model.zip (SB3), runs/<run>/policy.pt (an RLlib export with "
                   "its policy.json), module:Class")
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
    from . import policies as pol
    from .scenarios import SCENARIOS, scenario_table

    args = build_parser().parse_args(argv)
    if args.list:
        print("Policies:")
        for name in pol.available_policies():
            print(f"  {name}")
        for why in pol.skipped_sources():
            print(f"  (skipped: {why})")
        print("\nScenarios:\n" + scenario_table(SCENARIOS))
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
