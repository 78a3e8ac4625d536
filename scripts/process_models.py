"""Process-model probes and the speed of the threading choices: ``python -m auv_formation_env.scripts.process_models``.

Each probe runs in a fresh interpreter (``NUMBA_THREADING_LAYER`` set per variant) and reports JSON:

* ``fork``: the parent steps a single env and a batched one (B = 64, the pool's size), then a ``fork`` pool of
  2 workers builds and steps both; ``supersuit``: ``concat_vec_envs_v1(..., num_cpus=2)`` (forked workers)
  after the parent used an env; ``forkserver`` and ``spawn`` pools; ``threads``: 4 threads each stepping
  their own env, compared bit for bit with the same episodes stepped one after the other.
* ``speed``: steps per second of the vector env at B = 1024 and B = 4096 (N = 3) and of the parallel API at
  N = 3, the variants alternated round by round (``--rounds``), with the load average before and after.

Nothing waits forever: a pool's workers get ``POOL_TIMEOUT_S`` (then the probe fails with "pool workers hung"),
a child that is still running ``DUMP_AFTER_S`` after its start writes every thread's Python stack to stderr
and exits (``faulthandler``), and the parent kills it at ``PROBE_TIMEOUT_S``; a hung probe is reported with the
last lines of what it wrote. ``--repeat N`` runs every probe N times and counts the failures (a rare hang).

Used to choose the design documented in ``docs/reliability.md``; the test suite runs the same process
models for real (``tests/test_process_models.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np

PROBE_TIMEOUT_S = 120.0  # the parent kills a probe's interpreter after this long
DUMP_AFTER_S = PROBE_TIMEOUT_S - 15.0  # a child still running then dumps its threads' stacks and exits
POOL_TIMEOUT_S = PROBE_TIMEOUT_S - 40.0  # a pool probe waits this long for its workers' results


def _step_envs(seed: int) -> float:
    """Build and step a single env and a batched one (B = 64); a checksum of their observations."""
    from auv_formation_env import auv_formation_v0
    from auv_formation_env.vector import AUVFormationVectorEnv

    env = auv_formation_v0.parallel_env(max_cycles=20)
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(5):
        obs, *_ = env.step({a: np.full(3, 0.3) for a in env.agents})
    total += float(sum(o.sum() for o in obs.values()))
    venv = AUVFormationVectorEnv(num_envs=64, max_cycles=20)
    venv.reset(seed=seed)
    for _ in range(3):
        o, *_ = venv.step(np.full(venv.action_shape, 0.3))
    return total + float(o.sum())


def _pool_probe(method: str) -> dict[str, Any]:
    import multiprocessing as mp

    _step_envs(0)  # the parent uses the env first
    start = time.perf_counter()
    with mp.get_context(method).Pool(2) as pool:  # leaving the block terminates the workers, hung or not
        try:
            result = pool.map_async(_step_envs, [0, 1]).get(timeout=POOL_TIMEOUT_S)
        except mp.TimeoutError:
            return {"ok": False, "error": f"pool workers hung: no result within {POOL_TIMEOUT_S:g} s"}
    ok = result[0] == _step_envs(0)
    return {"ok": bool(ok), "seconds": time.perf_counter() - start}


def _supersuit_probe() -> dict[str, Any]:
    import supersuit as ss

    from auv_formation_env import auv_formation_v0

    _step_envs(0)
    env = ss.pettingzoo_env_to_vec_env_v1(auv_formation_v0.parallel_env(max_cycles=20))
    venv = ss.concat_vec_envs_v1(env, 2, num_cpus=2, base_class="gymnasium")
    start = time.perf_counter()
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((venv.num_envs, 3), dtype=np.float32))
    venv.close()
    return {"ok": True, "seconds": time.perf_counter() - start}


def _episode(seed: int) -> np.ndarray:
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(max_cycles=40)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trace = [np.stack(list(obs.values()))]
    while env.agents:
        obs, *_ = env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})
        trace.append(np.stack(list(obs.values())))
    return np.stack(trace)


def _threads_probe() -> dict[str, Any]:
    import threading

    serial = [_episode(s) for s in range(4)]
    results: dict[int, np.ndarray] = {}
    threads = [threading.Thread(target=lambda s=s: results.__setitem__(s, _episode(s))) for s in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(PROBE_TIMEOUT_S)
    ok = all(s in results and np.array_equal(results[s], serial[s]) for s in range(4))
    return {"ok": bool(ok)}


def _speed_once(kind: str, window_s: float) -> float:
    """Steps per second of one loop (``b1024``, ``b4096``: vector env steps; ``parallel``: parallel API)."""
    if kind == "parallel":
        from auv_formation_env import auv_formation_v0

        env = auv_formation_v0.parallel_env(max_cycles=10**9)
        env.reset(seed=0)
        action = {a: np.full(3, 0.1, dtype=np.float32) for a in env.agents}

        def step() -> None:
            env.step(action)
    else:
        from auv_formation_env.vector import AUVFormationVectorEnv

        venv = AUVFormationVectorEnv(num_envs=int(kind[1:]), max_cycles=10**9)
        venv.reset(seed=0)
        a = np.full(venv.action_shape, 0.1)

        def step() -> None:
            venv.step(a)
    for _ in range(3):
        step()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < window_s:
        step()
        n += 1
    return n / (time.perf_counter() - start)


PROBES = {
    "fork": lambda: _pool_probe("fork"),
    "forkserver": lambda: _pool_probe("forkserver"),
    "spawn": lambda: _pool_probe("spawn"),
    "supersuit": _supersuit_probe,
    "threads": _threads_probe,
}


def run_child(probe: str, variant: str, extra: list[str] | None = None,
              other_code: str | None = None) -> dict[str, Any]:
    """Run one probe in a fresh interpreter. ``variant``: a ``NUMBA_THREADING_LAYER`` value (``default``: the
    package's choice), prefixed ``other:`` to import the package from ``other_code`` (``PYTHONPATH``; e.g. a
    copy of the previous release with its numba cache, for before/after timings in one run)."""
    env = dict(os.environ)
    env.pop("NUMBA_THREADING_LAYER", None)
    layer = variant.removeprefix("other:")
    if variant.startswith("other:"):
        if not other_code:
            raise ValueError(f"variant {variant!r} needs --other-code")
        env["PYTHONPATH"] = other_code
    if layer != "default":
        env["NUMBA_THREADING_LAYER"] = layer
    cmd = [sys.executable, __file__, "--child", probe, *(extra or [])]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        return {"ok": False, "error": f"hung: killed after {PROBE_TIMEOUT_S:g} s; {_tail(exc.stderr)}"}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"ok": False, "error": f"exit {proc.returncode}: {_tail(proc.stderr)}"}
    return json.loads(lines[-1])


def _tail(stderr: str | bytes | None, n: int = 30) -> str:
    """The last ``n`` lines a child wrote to stderr (with ``faulthandler``'s stacks of a hung one), one string."""
    if isinstance(stderr, bytes):
        stderr = stderr.decode(errors="replace")
    lines = (stderr or "").strip().splitlines()
    return " | ".join(lines[-n:]) if lines else "no output"


def repeated(probe: str, variant: str, times: int, other_code: str | None = None) -> dict[str, Any]:
    """:func:`run_child` ``times`` times: its result for one run, else the count of runs that were ok, their
    median seconds and every failure's error."""
    if times == 1:
        return run_child(probe, variant, other_code=other_code)
    runs = [run_child(probe, variant, other_code=other_code) for _ in range(times)]
    ok = [r for r in runs if r.get("ok")]
    seconds = [r["seconds"] for r in ok if "seconds" in r]
    return {"ok": len(ok) == times, "runs": times, "ok_runs": len(ok),
            "median_seconds": statistics.median(seconds) if seconds else None,
            "errors": [r.get("error", "not ok") for r in runs if not r.get("ok")]}


def _child(probe: str, window_s: float) -> None:
    import faulthandler

    faulthandler.dump_traceback_later(DUMP_AFTER_S, exit=True)  # a hang says where it is, then ends
    if probe.startswith("speed:"):
        out: dict[str, Any] = {"ok": True, "steps_per_s": _speed_once(probe.split(":")[1], window_s)}
    else:
        try:
            out = PROBES[probe]()
        except Exception as exc:  # noqa: BLE001 - reported as the probe's result
            out = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    import numba

    try:
        out["layer"] = numba.threading_layer()
    except ValueError:
        out["layer"] = "none launched"
    print(json.dumps(out))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layers", default="default,tbb,workqueue",
                        help="comma-separated NUMBA_THREADING_LAYER values ('default': the package's choice); "
                        "'other:LAYER' runs the code at --other-code")
    parser.add_argument("--other-code", default=None, help="PYTHONPATH of another version (the 'other:' variants)")
    parser.add_argument("--probes", default="fork,supersuit,threads,forkserver,spawn")
    parser.add_argument("--speed", default="b1024,b4096,parallel", help="speed loops ('' for none)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=1, help="runs of every probe (failures are counted)")
    parser.add_argument("--window", type=float, default=2.0, help="seconds per speed loop")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child, args.window)
        return 0
    layers = [v.strip() for v in args.layers.split(",") if v.strip()]
    report: dict[str, Any] = {"load_before": os.getloadavg(), "probes": {}, "speed": {}}
    for probe in [p for p in args.probes.split(",") if p]:
        report["probes"][probe] = {v: repeated(probe, v, args.repeat, args.other_code) for v in layers}
    loops = [k for k in args.speed.split(",") if k]
    for _ in range(args.rounds):  # alternate the variants round by round (the machine is shared)
        for kind in loops:
            for v in layers:
                r = run_child(f"speed:{kind}", v, ["--window", str(args.window)], args.other_code)
                report["speed"].setdefault(kind, {}).setdefault(v, []).append(r.get("steps_per_s", float("nan")))
    report["load_after"] = os.getloadavg()
    report["median_steps_per_s"] = {k: {v: statistics.median(xs) for v, xs in row.items()}
                                    for k, row in report["speed"].items()}
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
