"""The episode store: ``episodes.jsonl`` (one JSON record per finished episode) and the trajectory files.

Only the driver writes records: one line in one ``write``, then fsync (:class:`EpisodeWriter`), so an
interrupted run keeps every finished episode and a resumed run skips the keys already in the file.

Crash safety. On load (:func:`load_records`) every damaged line (invalid UTF-8, truncated or invalid JSON, a
field given twice, missing or wrong-typed fields, a key that does not match its fields, a second record of the
same key) is dropped with an :class:`EpisodeFileWarning` naming the file and line, and its episode is rerun;
with ``repair`` the file is then rewritten atomically (temporary file, fsync, ``os.replace``) with the usable
lines, the dropped ones kept in ``episodes.jsonl.rejected``. One run at a time per output folder
(:func:`folder_lock`).

Records: ``key``, ``policy``, ``scenario``, ``seed``, ``horizon``, ``fingerprint``, ``status`` (``ok``,
``skipped``, ``error``), ``reason``, ``metrics`` and ``timing`` (see :mod:`.episode`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from .jobs import RECORD_VERSION

__all__ = [
    "EPISODES_FILE",
    "EpisodeFileScan",
    "EpisodeFileWarning",
    "EpisodeWriter",
    "LeaderboardBusyError",
    "TRAJ_DIR",
    "folder_lock",
    "json_default",
    "load_records",
    "record_problems",
    "remove_stale_temporaries",
    "safe_name",
    "sanitize",
    "save_trajectory",
    "scan_episode_file",
    "trajectory_path",
    "write_atomically",
]

EPISODES_FILE = "episodes.jsonl"
TRAJ_DIR = "trajectories"
TRAJ_SAMPLES = 400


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


def write_atomically(path: str | os.PathLike, data: bytes) -> None:
    """Replace ``path`` by ``data``: a temporary file in the same folder, fsync, ``os.replace``."""
    path = os.fspath(path)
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
    write_atomically(scan.path, b"".join(line + b"\n" for line in scan.good_lines))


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
        data = (json.dumps(rec, allow_nan=False, default=json_default) + "\n").encode("utf-8")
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
def folder_lock(out_dir: str) -> Iterator[None]:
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


def json_default(x: Any) -> Any:
    """``json.dumps``' ``default=``: NumPy scalars and arrays as Python values."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def sanitize(x: Any) -> Any:
    """NaN / inf -> None so every line is strict JSON."""
    if isinstance(x, dict):
        return {k: sanitize(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [sanitize(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def remove_stale_temporaries(out_dir: str) -> None:
    """Trajectory files half-written by a worker that was killed (``<name>.tmp<pid>.npz``)."""
    folder = os.path.join(out_dir, TRAJ_DIR)
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if ".tmp" in name and name.endswith(".npz"):
                with contextlib.suppress(OSError):
                    os.remove(os.path.join(folder, name))


def save_trajectory(out_dir: str, key: str, series: dict) -> None:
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
