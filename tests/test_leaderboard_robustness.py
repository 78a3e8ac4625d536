"""Leaderboard crash safety: damaged episode files, workers that die with the driver, stable fingerprints."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from collections.abc import Callable

import pytest

from auv_formation_env.leaderboard import jobs as T
from auv_formation_env.leaderboard import runner as R
from auv_formation_env.leaderboard import store as S
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, Scenario, canonical, resolve_scenarios

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
POLICIES = ["zero", "random"]
HAS_PROC = os.path.isdir("/proc/self")


def _tasks() -> list[T.Job]:
    return T.make_jobs(POLICIES, resolve_scenarios(["payload_step"], n_seeds=2, horizon_scale=0.02))


def _strip_timing(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "timing"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[list[bytes], dict[str, dict]]:
    """A clean episode file of 4 real episodes (its lines) and its records by key."""
    out = str(tmp_path_factory.mktemp("reference"))
    records = R.run_jobs(_tasks(), out, workers=1, progress=False)
    assert len(records) == 4 and all(r["status"] == "ok" for r in records)
    with open(os.path.join(out, S.EPISODES_FILE), "rb") as fh:
        lines = fh.read().split(b"\n")[:-1]
    return lines, {r["key"]: r for r in records}


def _resume(out: str) -> tuple[list[dict], list[str]]:
    """Resume the reference run in ``out``; returns (records of all tasks, keys run anew)."""
    rerun: list[str] = []
    records = R.run_jobs(_tasks(), out, workers=1, progress=False, on_record=lambda r: rerun.append(r["key"]))
    return records, rerun


def _key(line: bytes) -> str:
    return json.loads(line)["key"]


def _edit(line: bytes, change: Callable[[dict], None]) -> bytes:
    rec = json.loads(line)
    change(rec)
    return json.dumps(rec).encode()


# each case: (lines of the clean file) -> (damaged file bytes, damaged line number, reason regex, rerun keys)
def _bad_utf8(lines):
    raw = lines[1].replace(b'"reason": ""', b'"reason": "\xff\xfe"')
    assert raw != lines[1]
    return b"\n".join([lines[0], raw, *lines[2:]]) + b"\n", 2, r"invalid UTF-8 at byte \d+", [_key(lines[1])]


def _truncated_middle(lines):
    return (b"\n".join([lines[0], lines[1][: len(lines[1]) // 2], *lines[2:]]) + b"\n", 2,
            r"invalid or truncated JSON", ["?"])


def _truncated_last(lines):
    return b"\n".join([*lines[:3], lines[3][:40]]), 4, r"truncated last line", [_key(lines[3])]


def _without_metrics(lines):
    raw = _edit(lines[2], lambda r: r.pop("metrics"))
    reason = r"needs a 'metrics' object \(episode " + re.escape(repr(_key(lines[2]))) + r"\)"
    return b"\n".join([*lines[:2], raw, lines[3]]) + b"\n", 3, reason, [_key(lines[2])]


def _metric_missing(lines):
    raw = _edit(lines[2], lambda r: r["metrics"].pop("rms_error"))
    return b"\n".join([*lines[:2], raw, lines[3]]) + b"\n", 3, r"'metrics' lacks rms_error", [_key(lines[2])]


def _wrong_type_seed(lines):
    raw = _edit(lines[0], lambda r: r.update(seed=str(r["seed"])))
    return b"\n".join([raw, *lines[1:]]) + b"\n", 1, r"'seed' must be int, got str", [_key(lines[0])]


def _wrong_type_metric(lines):
    raw = _edit(lines[0], lambda r: r["metrics"].update(rms_error="small"))
    return b"\n".join([raw, *lines[1:]]) + b"\n", 1, r"'metrics' values must be numbers.*'rms_error'", [_key(lines[0])]


def _metrics_not_object(lines):
    raw = _edit(lines[0], lambda r: r.update(metrics=[1, 2]))
    return b"\n".join([raw, *lines[1:]]) + b"\n", 1, r"needs a 'metrics' object, got list", [_key(lines[0])]


def _bad_status(lines):
    raw = _edit(lines[3], lambda r: r.update(status="okay"))
    return b"\n".join([*lines[:3], raw]) + b"\n", 4, r"'status' must be one of ok, skipped, error", [_key(lines[3])]


def _key_mismatch(lines):
    raw = _edit(lines[3], lambda r: r.update(seed=r["seed"] + 50))
    return b"\n".join([*lines[:3], raw]) + b"\n", 4, r"'key' .* does not match", [_key(lines[3])]


def _missing_key(lines):
    raw = _edit(lines[1], lambda r: r.pop("key"))
    return b"\n".join([lines[0], raw, *lines[2:]]) + b"\n", 2, r"no 'key' field", [_key(lines[1])]


def _repeated_field(lines):
    raw = lines[1][:-1] + b', "seed": 12345}'
    return b"\n".join([lines[0], raw, *lines[2:]]) + b"\n", 2, r"field 'seed' appears twice", [_key(lines[1])]


def _nan_constant(lines):
    raw = re.sub(rb'"rms_error": [^,]+', b'"rms_error": NaN', lines[1])
    return b"\n".join([lines[0], raw, *lines[2:]]) + b"\n", 2, r"non-standard JSON constant NaN", [_key(lines[1])]


def _not_an_object(lines):
    return b"\n".join([lines[0], b"[1, 2, 3]", *lines[1:]]) + b"\n", 2, r"not a JSON object \(a list\)", []


def _deeply_nested(lines):
    return b"\n".join([*lines, b"[" * 200_000 + b"]" * 200_000]) + b"\n", 5, r"nested too deeply", []


def _duplicate_record(lines):
    return b"\n".join([*lines, lines[1]]) + b"\n", 5, r"duplicate of line 2 .*kept that one", []


DAMAGES = [_bad_utf8, _truncated_middle, _truncated_last, _without_metrics, _metric_missing, _wrong_type_seed,
           _wrong_type_metric, _metrics_not_object, _bad_status, _key_mismatch, _missing_key, _repeated_field,
           _nan_constant, _not_an_object, _deeply_nested, _duplicate_record]


@pytest.mark.parametrize("damage", DAMAGES, ids=lambda f: f.__name__.strip("_"))
def test_resume_recovers_from_a_damaged_line(tmp_path, reference, damage):
    lines, ref = reference
    data, lineno, reason, rerun_keys = damage(lines)
    if rerun_keys == ["?"]:  # a torn line: its key cannot be read, but it is the one of the clean line
        rerun_keys = [_key(lines[lineno - 1])]
    out = str(tmp_path)
    path = os.path.join(out, S.EPISODES_FILE)
    with open(path, "wb") as fh:
        fh.write(data)
    with pytest.warns(S.EpisodeFileWarning) as caught:
        records, rerun = _resume(out)
    messages = [str(w.message) for w in caught if issubclass(w.category, S.EpisodeFileWarning)]
    assert len(messages) == 1, messages
    assert messages[0].startswith(f"{path}:{lineno}: dropped a damaged record: ")
    assert re.search(reason, messages[0]), messages[0]
    assert sorted(rerun) == sorted(rerun_keys)  # exactly the dropped episode was run again
    assert {r["key"]: _strip_timing(r) for r in records} == {k: _strip_timing(r) for k, r in ref.items()}
    # the file was rewritten with one valid line per episode, the damaged line kept aside
    scan = S.scan_episode_file(path)
    assert scan.clean and not scan.dropped and sorted(r["key"] for r in scan.records) == sorted(ref)
    with open(path + S.REJECTED_SUFFIX, "rb") as fh:
        assert fh.read() == data.split(b"\n")[lineno - 1] + b"\n"
    with warnings.catch_warnings():
        warnings.simplefilter("error", S.EpisodeFileWarning)
        records, rerun = _resume(out)  # repaired: a second resume warns about nothing and runs nothing
    assert rerun == [] and len(records) == 4


def test_clean_file_is_not_rewritten(tmp_path, reference):
    lines, _ = reference
    path = tmp_path / S.EPISODES_FILE
    path.write_bytes(b"\n".join(lines) + b"\n")
    before = os.stat(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", S.EpisodeFileWarning)
        records, rerun = _resume(str(tmp_path))
    after = os.stat(path)
    assert rerun == [] and len(records) == 4
    assert (after.st_ino, after.st_mtime_ns, after.st_size) == (before.st_ino, before.st_mtime_ns, before.st_size)
    assert not (tmp_path / (S.EPISODES_FILE + S.REJECTED_SUFFIX)).exists()


def test_load_without_repair_warns_and_leaves_the_file(tmp_path, reference):
    lines, _ = reference
    path = tmp_path / S.EPISODES_FILE
    data = b"\n".join([lines[0], b"\x80garbage", *lines[1:]]) + b"\n"
    path.write_bytes(data)
    with pytest.warns(S.EpisodeFileWarning, match=re.escape(f"{path}:2: dropped") + ".*invalid UTF-8 at byte 1"):
        records = S.load_records(str(path))
    assert [r["key"] for r in records] == [_key(x) for x in lines]
    assert path.read_bytes() == data


def test_blank_lines_and_missing_final_newline_are_repaired_silently(tmp_path, reference):
    lines, _ = reference
    path = tmp_path / S.EPISODES_FILE
    path.write_bytes(b"\n".join([lines[0], b"", b"   ", *lines[1:]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", S.EpisodeFileWarning)
        assert len(S.load_records(str(path), repair=True)) == 4
    assert path.read_bytes() == b"\n".join(lines) + b"\n"


def test_many_damaged_lines_give_a_bounded_number_of_warnings(tmp_path, reference):
    lines, _ = reference
    path = tmp_path / S.EPISODES_FILE
    garbage = [b"{not json %d" % i for i in range(50)]
    path.write_bytes(b"\n".join([*garbage, *lines]) + b"\n")
    with pytest.warns(S.EpisodeFileWarning) as caught:
        records = S.load_records(str(path), repair=True)
    messages = [str(w.message) for w in caught]
    assert len(records) == 4
    assert len(messages) == S._MAX_LINE_WARNINGS + 1
    assert messages[0].startswith(f"{path}:1: dropped")
    assert re.search(rf"dropped {50 - S._MAX_LINE_WARNINGS} more damaged line\(s\) \(lines 21, 22, ", messages[-1])
    assert path.read_bytes() == b"\n".join(lines) + b"\n"


def test_episode_file_that_is_a_folder_is_named(tmp_path):
    (tmp_path / S.EPISODES_FILE).mkdir()
    with pytest.raises(ValueError, match=re.escape(repr(str(tmp_path / S.EPISODES_FILE))) + " is a folder"):
        S.load_records(str(tmp_path / S.EPISODES_FILE))


def test_every_record_is_one_write_of_one_line(tmp_path, monkeypatch, reference):
    _, ref = reference
    writes: list[bytes] = []
    real_write = os.write
    path = str(tmp_path / S.EPISODES_FILE)
    with S.EpisodeWriter(path) as writer:
        monkeypatch.setattr(os, "write", lambda fd, data: (writes.append(bytes(data)), real_write(fd, data))[1])
        for rec in ref.values():
            writer.append({**rec, "reason": "x" * 100_000})  # larger than any stdio buffer
        monkeypatch.undo()
    assert len(writes) == len(ref)
    assert all(w.endswith(b"\n") and w.count(b"\n") == 1 for w in writes)
    assert [r["key"] for r in S.load_records(path)] == list(ref)


@pytest.mark.skipif(os.name != "posix", reason="the folder lock is POSIX flock")
def test_one_run_at_a_time_per_folder(tmp_path):
    with S.folder_lock(str(tmp_path)):
        with pytest.raises(S.LeaderboardBusyError, match=rf"another leaderboard run \(pid {os.getpid()}\)"):
            R.run_jobs(_tasks(), str(tmp_path), workers=1, progress=False)
    assert len(R.run_jobs(_tasks(), str(tmp_path), workers=1, progress=False)) == 4  # released


# ---------------------------------------------------------------------------------------------------
# the driver dies: no worker survives it

DRIVER = """
import sys
from auv_formation_env.leaderboard import runner as R
from auv_formation_env.leaderboard import workers as W
W._USE_PDEATHSIG = sys.argv[1] == "pdeathsig"
raise SystemExit(R.main(sys.argv[2:]))
"""


def _proc_state(pid: int) -> str | None:
    """The /proc state letter of ``pid``, None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0].decode()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None


def _alive(pid: int) -> bool:
    return _proc_state(pid) not in (None, "Z", "X")  # a zombie has exited, only its entry is left


def _children(pid: int) -> dict[int, str]:
    """pid -> command line of the live children of ``pid``."""
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                ppid = int(fh.read().rsplit(b")", 1)[1].split()[1])
            if ppid == pid and _alive(int(name)):
                with open(f"/proc/{name}/cmdline", "rb") as fh:
                    out[int(name)] = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
            continue
    return out


def _wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _start_driver(out: str, death_signal: str = "pdeathsig") -> tuple[subprocess.Popen, dict[int, str]]:
    """A 2-worker leaderboard run (long enough not to finish) with both workers running episodes."""
    argv = ["--policies", "zero,random", "--scenarios", "payload_step", "--seeds", "60", "--horizon-scale", "0.5",
            "--workers", "2", "--no-plots", "--no-progress", "--out", out]
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, death_signal, *argv], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    path = os.path.join(out, S.EPISODES_FILE)

    def running() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"the driver exited early ({proc.returncode}): {proc.stderr.read().decode()}")
        return os.path.exists(path) and os.path.getsize(path) > 0

    _wait_for(running, 180.0, "the first finished episode")
    workers = {p: c for p, c in _children(proc.pid).items() if "spawn_main" in c}
    assert len(workers) == 2, _children(proc.pid)
    return proc, _children(proc.pid)  # the workers and multiprocessing's resource tracker


def _assert_all_gone(pids: dict[int, str]) -> None:
    try:
        _wait_for(lambda: not any(_alive(p) for p in pids), 15.0, "the driver's children to exit")
    finally:
        for p in pids:  # never leave a stray process behind, even when the test fails
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def _assert_file_clean(path: str) -> int:
    scan = S.scan_episode_file(path)
    assert scan.clean and not scan.dropped, scan.dropped
    return len(scan.records)


@pytest.mark.skipif(not HAS_PROC, reason="finds the driver's children in /proc (Linux)")
@pytest.mark.parametrize("death_signal", ["pdeathsig", "watch-thread"])
def test_sigkill_of_the_driver_leaves_no_worker(tmp_path, death_signal):
    proc, children = _start_driver(str(tmp_path), death_signal)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    _assert_all_gone(children)
    path = str(tmp_path / S.EPISODES_FILE)
    with warnings.catch_warnings():  # the torn last line (if any) is dropped with a warning
        warnings.simplefilter("ignore", S.EpisodeFileWarning)
        n = len(S.load_records(path, repair=True))
    assert n >= 1 and _assert_file_clean(path) == n


@pytest.mark.skipif(not HAS_PROC, reason="finds the driver's children in /proc (Linux)")
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_sigterm_and_ctrl_c_stop_the_workers_and_keep_the_episodes(tmp_path, sig, status):
    proc, children = _start_driver(str(tmp_path))
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err.decode()
    assert "run the same command again to resume" in err.decode()
    _assert_all_gone(children)
    n = _assert_file_clean(str(tmp_path / S.EPISODES_FILE))  # stopped between records: no torn line
    assert 1 <= n < 240


@pytest.mark.skipif(not HAS_PROC, reason="finds the driver's children in /proc (Linux)")
def test_a_worker_killed_mid_run_stops_the_run_with_a_clear_error(tmp_path):
    proc, children = _start_driver(str(tmp_path))
    os.kill(next(p for p, cmd in children.items() if "spawn_main" in cmd), signal.SIGKILL)  # e.g. the OOM killer
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err.decode()
    assert "a leaderboard worker process died while running an episode" in err.decode()
    assert "rerun to resume" in err.decode()
    _assert_all_gone(children)
    _assert_file_clean(str(tmp_path / S.EPISODES_FILE))


# ---------------------------------------------------------------------------------------------------
# fingerprints: by content, equal in every process

USER_MODULE = """
import dataclasses
import functools

import numpy as np


def reward(terms):
    return -terms["tracking"]


def make_reward(weight):
    def weighted(terms):
        return -weight * terms["tracking"]
    return weighted


class Scaled:
    def __init__(self, k):
        self.k = k

    def __call__(self, terms):
        return -self.k * terms["tracking"]


@dataclasses.dataclass(frozen=True)
class Weights:
    tracking: float = 1.0
    effort: float = 0.1


lam = lambda terms: -2.0 * terms["tracking"]  # noqa: E731

VALUES = {
    "function": reward,
    "closure": make_reward(2.0),
    "other_closure": make_reward(3.0),
    "lambda": lam,
    "partial": functools.partial(max, 0.0),
    "callable_object": Scaled(0.5),
    "dataclass": Weights(),
    "array": np.linspace(0.0, 1.0, 5),
    "set": frozenset({"auv_0", "auv_1", "auv_2", "auv_3"}),
    "method": Scaled(2.0).__call__,
    "numpy_function": np.sum,
    "class": Scaled,
}
"""

FINGERPRINTS = """
import json, sys
sys.path.insert(0, sys.argv[1])
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, Scenario, resolve_scenarios
import lb_user_module as m
out = {s.name: s.fingerprint() for s in LEADERBOARD_SCENARIOS.values()}
out.update({"quick_" + s.name: s.fingerprint() for s in resolve_scenarios(quick=True)})
out.update({k: Scenario("custom", "", (("reward_fn", v),)).fingerprint() for k, v in m.VALUES.items()})
print(json.dumps(out))
"""


def _fingerprints_in_fresh_process(folder: str, hash_seed: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed,
           "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    res = subprocess.run([sys.executable, "-c", FINGERPRINTS, folder], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_fingerprints_are_equal_across_fresh_processes(tmp_path):
    (tmp_path / "lb_user_module.py").write_text(textwrap.dedent(USER_MODULE))
    a = _fingerprints_in_fresh_process(str(tmp_path), "1")
    b = _fingerprints_in_fresh_process(str(tmp_path), "2")
    assert a == b
    custom = {k: v for k, v in a.items() if k in ("function", "closure", "other_closure", "lambda", "partial",
                                                   "callable_object", "dataclass", "array", "set", "method",
                                                   "numpy_function", "class")}
    assert len(set(custom.values())) == len(custom)  # different values, different fingerprints
    # the same function with other code hashes differently (its records are not resumed)
    (tmp_path / "lb_user_module.py").write_text(textwrap.dedent(USER_MODULE).replace("-terms[", "-0.5 * terms[", 1))
    c = _fingerprints_in_fresh_process(str(tmp_path), "3")
    assert c["function"] != a["function"]
    assert {k: v for k, v in c.items() if k != "function"} == {k: v for k, v in a.items() if k != "function"}


def test_fingerprints_of_plain_scenarios_are_unchanged():
    """Plain keywords hash as the JSON they are, as before content hashing: existing episode files resume."""
    for s in [*LEADERBOARD_SCENARIOS.values(), *resolve_scenarios(quick=True)]:
        blob = json.dumps([sorted(s.env_items, key=lambda kv: kv[0]), s.horizon], default=repr)
        assert s.fingerprint() == hashlib.sha1(blob.encode()).hexdigest()[:10], s.name


def test_canonical_form_has_no_memory_address():
    def local(terms, k=2.0):
        return k * terms["tracking"]

    class Opaque:
        __slots__ = ()

    values = [local, functools.partial(local, k=3.0), Opaque(), object(), print, {1: local, "a": (local,)}]
    blob = json.dumps(canonical(values))
    assert not re.search(r"0x[0-9a-fA-F]{4,}", blob), blob
    assert canonical(local) != canonical(lambda terms, k=2.0: k * terms["tracking"])
    cyclic: list = [1]
    cyclic.append(cyclic)
    assert canonical(cyclic) == [1, "<cycle>"]


def _neg_tracking(terms):
    return -terms["tracking"]


def callable_scenario_tasks() -> list[T.Job]:
    """One short episode of a scenario with a ``reward_fn`` keyword (a module-level function)."""
    base = resolve_scenarios(["payload_step"], n_seeds=1, horizon_scale=0.02)[0]
    items = tuple(sorted([*base.env_items, ("reward_fn", _neg_tracking)]))
    return T.make_jobs(["zero"], [Scenario(base.name, base.description, items, base.seeds, base.horizon)])


RESUME_IN_FRESH_PROCESS = """
import importlib, sys
from auv_formation_env.leaderboard import runner as R
sys.path.insert(0, sys.argv[2])
tests = importlib.import_module(sys.argv[3])  # under the module name pytest gave it (part of the hash)
new = []
R.run_jobs(tests.callable_scenario_tasks(), sys.argv[1], workers=1, progress=False, on_record=new.append)
print(len(new))
"""


def test_scenario_with_a_callable_resumes_in_a_fresh_process(tmp_path):
    """The records of a scenario with a callable keyword are found again by a new run in a new process."""
    assert len(R.run_jobs(callable_scenario_tasks(), str(tmp_path), workers=1, progress=False)) == 1
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    argv = [str(tmp_path), os.path.dirname(os.path.abspath(__file__)), __name__]
    res = subprocess.run([sys.executable, "-c", RESUME_IN_FRESH_PROCESS, *argv], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "0"  # nothing rerun: same key in the new process
