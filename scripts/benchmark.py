"""Simulation throughput of auv_formation_v0 against MPE2 and VMAS, measured in the same run.

    auv-formation benchmark [--repeats R] [--steps S] [--window W] [--quick] [--out PATH]
    auv-formation benchmark --train ...        SB3 PPO timesteps/s and where the time goes (benchmark_train.py)

Rows (one run, one machine; the median of R timed loops, after a warm-up loop, with pre-drawn random
actions; the load average is printed at the start and the end). Each timed loop lasts at least W seconds
(default 0.5): an untimed run of S steps tells how many steps fill W for that case, so that every case,
ours and the peers, is timed over windows of the same length (until 0.2.4 each loop ran a fixed S steps,
6-40 ms for ours: on a machine whose speed changes within seconds that caught one speed at a time). With
``--steps`` alone, every loop runs exactly S steps. The cases that a ratio compares (ours and the peers at
one N, or at one B) are timed interleaved, repeat by repeat, so that a change of the machine's load hits
each alike (until 0.2.2 each case ran its R loops in turn):

* parallel PettingZoo API: ours at N = 3 and 10 vs mpe2 ``simple_spread_v4`` (mpe2 >= 1.2) or
  ``simple_spread_v3`` (mpe2 1.1), continuous actions, at the same N;
* batched: ``AUVFormationVectorEnv(num_envs=B)`` at N = 3 vs VMAS ``simple_spread`` and ``navigation``
  (CPU, torch 1 thread, N = 3) at B = 1024 and 4096; each row records the numba / torch thread counts
  (ours runs numba's default pool);
* the step split at N = 3: ``env._sim.step`` (the simulator core) alone vs the whole ``env.step``; the
  difference is the PettingZoo layer (action stacking and checks, per-agent dicts, bookkeeping). Of that
  layer, building one step's per-agent dicts of observations, rewards, flags and infos
  (``env._agent_dicts``) is timed on its own too: issue 9 asks that it does not dominate a step (its note
  says whether it is under half of ``env.step``);
* start-up, each in a fresh subprocess: ``import auv_formation_env``, and import + first construction +
  reset + first step with an empty numba cache (cold, ``NUMBA_CACHE_DIR`` set to a new folder; once per
  env kind, since a cold compile costs tens of seconds) and then min(R, 3) times with that cache filled
  (warm), for the parallel env at N = 3 and the vector env at B = 1024.

Ours runs the default scenario (acoustic comms, actuator limits) with ``terminate_on_collision=False`` and
no time limit, since MPE2 and VMAS never end an episode here either (an episode that still ends inside a
timed loop is reset, and the reset counts). A peer that is not installed, or fails, is never dropped: its
row says ``missing: <reason>`` and a line goes to stderr. Ratios are ours / peer per agent-step
(agent-steps/s over agent-steps/s). Markdown goes to stdout, JSON to ``--out`` (written atomically).
``--quick`` runs tiny sizes (B = 16 and 64, a few steps, one repeat, the start-up of the parallel env
only) to check that everything runs.

OpenMP's idle threads wait in this run as ``auv_formation_env`` asks on import (a short spin, then sleep:
``core.jit.set_openmp_wait_default``), set here before anything loads OpenMP: the peers load torch, and
with it OpenMP, before ours runs, and numba's pool shares that runtime.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from auv_formation_env.core.jit import set_openmp_wait_default  # noqa: E402

set_openmp_wait_default()  # module docstring (also run by that import)

import numpy as np  # noqa: E402
from auv_formation_env.scripts import _bench  # noqa: E402
from auv_formation_env.scripts._bench import Peer, PeerMissing  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
Loop = Callable[[int], None]  # run(n): n steps of one case
DEFAULT_OUT = Path("outputs/benchmark/benchmark.json")
# Default scenario, but random actions must not end episodes inside the timed window (the peers never do).
THROUGHPUT_KW: dict[str, Any] = {"max_cycles": 10**9, "terminate_on_collision": False, "divergence_bound": 1e9}
VMAS_SCENARIOS = ("simple_spread", "navigation")
BATCHED_AGENTS = 3
SPLIT_AGENTS = 3
ACTION_POOL = 64  # pre-drawn random actions cycled through by the parallel-API loops
# extra environment of the start-up probes (the smoke tests add NUMBA_DISABLE_JIT=1 to skip a cold compile;
# the row's "compiler" field then says "numba JIT disabled")
PROBE_ENV: dict[str, str] = {}
# targets of issue 9 (ratios ours / peer per agent-step; the absolute one as ours / 3M agent-steps/s)
PARALLEL_TARGETS = {3: 4.0, 10: 8.0}
BATCHED_VS_VMAS_TARGETS = {4096: 1.0}
BATCHED_ABSOLUTE_TARGET = {1024: 3e6}
DICTS_SHARE_LIMIT = 0.5  # the per-agent dicts must not dominate a step (issue 9): under half of env.step
# seconds each timed loop lasts at least: the 2-core machine's speed changes within seconds (README, Speed), and
# 0.2.4's loops of 400 steps or 40960 // B steps lasted 6-40 ms for ours, so a median of them caught one speed
DEFAULT_WINDOW_S = 0.5


@dataclass(frozen=True)
class Plan:
    """What one run measures."""

    parallel_agents: tuple[int, ...]
    batches: tuple[int, ...]
    repeats: int
    parallel_steps: int  # steps of each loop's calibration run, and the fewest per timed loop
    batched_steps: int | None  # the same for the batched loops; None: 40960 // B (at least 3)
    window_s: float  # each timed loop runs at least this long (_bench.time_loops); 0: exactly the steps above
    startup_repeats: int  # warm start-ups per env kind (the cold one runs once)
    startup_specs: tuple[dict[str, Any], ...]
    quick: bool

    def steps_for_batch(self, batch: int) -> int:
        return self.batched_steps if self.batched_steps is not None else max(3, 40960 // batch)


def make_plan(repeats: int | None, steps: int | None, quick: bool, window_s: float | None = None) -> Plan:
    """The full plan, or with ``quick`` tiny batches and loops; ``repeats``/``steps``/``window_s`` override
    either (``steps`` alone: exactly that many steps per timed loop)."""
    reps = repeats if repeats is not None else (1 if quick else 5)
    batches = (16, 64) if quick else (1024, 4096)
    specs: list[dict[str, Any]] = [{"kind": "parallel", "n_agents": 3}]
    if not quick:  # the batched kernels may compile separately: their cold start is a row of its own
        specs.append({"kind": "vector", "n_agents": BATCHED_AGENTS, "batch": 1024})
    return Plan(
        parallel_agents=(3, 10),
        batches=batches,
        repeats=reps,
        parallel_steps=steps if steps is not None else (5 if quick else 400),
        batched_steps=steps if steps is not None else (3 if quick else None),
        window_s=window_s if window_s is not None else (0.0 if quick or steps is not None else DEFAULT_WINDOW_S),
        startup_repeats=min(reps, 3),
        startup_specs=tuple(specs),
        quick=quick,
    )


# ------------------------------------------------------------------------------------------ parallel API


def _parallel_loop(env: Any) -> Loop:
    """``run(n)``: n steps of a PettingZoo parallel env under pre-drawn uniform random actions."""
    env.reset(seed=0)
    pool = _action_pool(env)

    def run(n: int) -> None:
        for k in range(n):
            if not env.agents:  # an episode that ended inside the loop restarts (the reset counts)
                env.reset()
            env.step(pool[k % ACTION_POOL])

    return run


def _action_pool(env: Any) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    spaces = {a: env.action_space(a) for a in env.agents}
    return [{a: rng.uniform(s.low, s.high).astype(s.dtype) for a, s in spaces.items()} for _ in range(ACTION_POOL)]


def ours_parallel_loop(n_agents: int) -> Loop:
    from auv_formation_env import auv_formation_v0

    return _parallel_loop(auv_formation_v0.parallel_env(n_agents=n_agents, **THROUGHPUT_KW))


def mpe2_loop(peer: Peer, n_agents: int) -> Loop:
    env = peer.module.parallel_env(N=n_agents, continuous_actions=True, max_cycles=10**9)
    if len(env.possible_agents) != n_agents:
        raise ValueError(f"N={n_agents} gave {len(env.possible_agents)} agents")
    return _parallel_loop(env)


# ------------------------------------------------------------------------------------------ batched


def ours_batched_loop(batch: int) -> Loop:
    from auv_formation_env.vector import AUVFormationVectorEnv

    venv = AUVFormationVectorEnv(num_envs=batch, n_agents=BATCHED_AGENTS, **THROUGHPUT_KW)
    venv.reset(seed=0)
    space = venv.single_action_space
    rng = np.random.default_rng(0)
    pool = rng.uniform(space.low, space.high, (4, batch, BATCHED_AGENTS, *space.shape))

    def run(n: int) -> None:
        for k in range(n):
            venv.step(pool[k % 4])

    return run


def vmas_loop(peer: Peer, scenario: str, batch: int) -> Loop:
    import torch

    env = peer.module.make_env(scenario, num_envs=batch, device="cpu", continuous_actions=True, seed=0,
                               n_agents=BATCHED_AGENTS)
    if env.n_agents != BATCHED_AGENTS:
        raise ValueError(f"n_agents={BATCHED_AGENTS} gave {env.n_agents} agents")
    env.reset()
    pool = [[env.get_random_action(agent) for agent in env.agents] for _ in range(4)]

    def run(n: int) -> None:
        torch.set_num_threads(1)  # every loop: numba's OpenMP pool can change torch's count in between
        for k in range(n):
            env.step(pool[k % 4])

    return run


# ------------------------------------------------------------------------------------------ timed groups


@dataclass(frozen=True)
class Case:
    """One row of a group timed together: ``make()`` builds its loop (or raises :class:`PeerMissing`, or fails)."""

    row: dict[str, Any]  # case, group, side, ... (impl of a peer: its label)
    agents_per_step: int
    make: Callable[[], Loop]


class _Guarded:
    """A case's loop that stops running after its first failure (a peer's failure must not stop the others)."""

    def __init__(self, run: Loop) -> None:
        self.run, self.error = run, ""

    def __call__(self, n: int) -> None:
        if self.error:
            return
        try:
            self.run(n)
        except Exception as exc:  # noqa: BLE001 - reported in the row
            self.error = f"failed while running ({type(exc).__name__}: {exc})"


def timed_group(cases: Sequence[Case], n_steps: int, repeats: int, window_s: float = 0.0) -> list[dict[str, Any]]:
    """Rows of cases that are compared with each other: every loop is built first, then they are timed
    interleaved, repeat by repeat (``_bench.time_loops``), so that a change of the machine's load hits each
    alike. A case whose peer is missing, or that fails, gives a ``missing`` row and the others still run."""
    rows: list[dict[str, Any] | None] = []
    loops: list[tuple[int, _Guarded]] = []
    for case in cases:
        try:
            loops.append((len(rows), _Guarded(case.make())))
            rows.append(None)
        except PeerMissing as exc:
            rows.append(_bench.missing_row(case.row["case"], exc.reason, **_meta(case.row)))
        except Exception as exc:  # noqa: BLE001 - a peer's own failure must not take our rows down with it
            reason = f"{case.row.get('impl', case.row['case'])} failed ({type(exc).__name__}: {exc})"
            rows.append(_bench.missing_row(case.row["case"], reason, **_meta(case.row)))
    times = _bench.time_loops([g for _, g in loops], n_steps, repeats, window_s) if loops else []
    together = [cases[k].row["case"] for k, _ in loops]
    for (k, guard), timing in zip(loops, times, strict=True):
        row = cases[k].row
        if guard.error:
            rows[k] = _bench.missing_row(row["case"], f"{row.get('impl', row['case'])} {guard.error}", **_meta(row))
        else:
            rows[k] = {**row, **_bench.rates(timing, cases[k].agents_per_step), "interleaved_with": together}
    return [r for r in rows if r is not None]


def _meta(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k != "case"}


def _peer_make(peer: Peer | PeerMissing, build: Callable[[Peer], Loop]) -> Callable[[], Loop]:
    def make() -> Loop:
        if isinstance(peer, PeerMissing):
            raise peer
        return build(peer)

    return make


def _impl(peer: Peer | PeerMissing) -> dict[str, str]:
    return {} if isinstance(peer, PeerMissing) else {"impl": peer.label}


# ------------------------------------------------------------------------------------------ step split


def bench_split(plan: Plan) -> dict[str, Any]:
    """``env._sim.step`` alone, building the per-agent dicts of one step's outputs alone (``env._agent_dicts``:
    observations, rewards, flags, infos), and the whole ``env.step`` at N = 3, interleaved repeat by repeat."""
    from auv_formation_env import auv_formation_v0

    case = f"auv_formation_v0 step split N={SPLIT_AGENTS}"
    meta = {"group": "split", "side": "ours", "n_agents": SPLIT_AGENTS}
    env = auv_formation_v0.parallel_env(n_agents=SPLIT_AGENTS, **THROUGHPUT_KW)
    sim = getattr(env, "_sim", None)
    if not callable(getattr(sim, "step", None)) or not callable(getattr(env, "_agent_dicts", None)):
        return _bench.missing_row(case, "the env has no _sim.step(actions) or _agent_dicts(): split not measured",
                                  **meta)
    env.reset(seed=0)
    pool = _action_pool(env)
    arrays = [np.stack([a[name] for name in env.possible_agents]).astype(np.float64)[None] for a in pool]

    def core(n: int) -> None:
        for k in range(n):
            sim.step(arrays[k % ACTION_POOL])

    def dicts(n: int) -> None:
        for _ in range(n):
            env._agent_dicts()

    def full(n: int) -> None:
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(pool[k % ACTION_POOL])

    core_t, dicts_t, full_t = _bench.time_loops([core, dicts, full], plan.parallel_steps, plan.repeats,
                                                plan.window_s)
    core_s, dicts_s, full_s = core_t.seconds_per_step, dicts_t.seconds_per_step, full_t.seconds_per_step
    core_us, full_us = 1e6 * statistics.median(core_s), 1e6 * statistics.median(full_s)
    dicts_us = 1e6 * statistics.median(dicts_s)
    return {
        "case": case, **meta, **_bench.rates(full_t, SPLIT_AGENTS), "core_steps_per_loop": core_t.steps,
        "core_us_per_step": core_us, "full_us_per_step": full_us, "layer_us_per_step": full_us - core_us,
        "layer_share": (full_us - core_us) / full_us, "dicts_us_per_step": dicts_us, "dicts_share": dicts_us / full_us,
        "repeats_dicts_us_per_step": [1e6 * s for s in dicts_s],
        "repeats_core_us_per_step": [1e6 * s for s in core_s], "repeats_full_us_per_step": [1e6 * s for s in full_s],
    }


# ------------------------------------------------------------------------------------------ start-up


def run_probe(spec: dict[str, Any], cache_dir: Path) -> dict[str, Any]:
    """Run :func:`scripts._bench.startup_probe` in a fresh interpreter with ``NUMBA_CACHE_DIR=cache_dir``."""
    env = {**os.environ, **PROBE_ENV, "NUMBA_CACHE_DIR": str(cache_dir)}
    # run _bench.py as a file: ``-m auv_formation_env.scripts._bench`` would import the package before the probe
    # starts its clock (the import time would read 0)
    cmd = [sys.executable, str(Path(_bench.__file__)), "probe", json.dumps(spec)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"start-up probe {spec} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _spec_label(spec: dict[str, Any]) -> str:
    if spec["kind"] == "parallel":
        return f"parallel N={spec['n_agents']}"
    return f"vector B={spec['batch']} N={spec['n_agents']}"


def bench_startup(plan: Plan) -> list[dict[str, Any]]:
    """One cold (empty numba cache) and ``startup_repeats`` warm (cache filled by the cold run) start-ups of
    each env kind, plus the import time of the warm ones."""
    probes: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for spec in plan.startup_specs:
        with tempfile.TemporaryDirectory(prefix="auv-numba-cache-") as cache:
            probes["cold", _spec_label(spec)] = [run_probe(spec, Path(cache))]
            probes["warm", _spec_label(spec)] = [run_probe(spec, Path(cache)) for _ in range(plan.startup_repeats)]
    warm_imports = [p["import_s"] for (start, _), runs in probes.items() if start == "warm" for p in runs]
    rows = [{"case": "import auv_formation_env (fresh process)", "group": "startup", "side": "ours",
             "start": "warm", "seconds": statistics.median(warm_imports), "repeats_s": warm_imports}]
    for (start, label), runs in probes.items():
        cache_note = "empty numba cache" if start == "cold" else "numba cache filled"
        rows.append({
            "case": f"{start} start {label}: import + construct + reset + first step ({cache_note})",
            "group": "startup", "side": "ours", "start": start,
            "seconds": statistics.median(p["total_s"] for p in runs),
            "import_s": statistics.median(p["import_s"] for p in runs),
            "first_step_s": statistics.median(p["first_step_s"] for p in runs),
            "repeats_s": [p["total_s"] for p in runs], "compiler": ", ".join(sorted({p["compiler"] for p in runs})),
        })
    return rows


# ------------------------------------------------------------------------------------------ the run


def throughput_rows(plan: Plan, mpe2: Peer | PeerMissing, vmas: Peer | PeerMissing) -> list[dict[str, Any]]:
    """Ours and the peers at each size, each size one :func:`timed_group`."""
    rows: list[dict[str, Any]] = []
    for n in plan.parallel_agents:
        meta = {"group": "parallel", "n_agents": n}
        rows += timed_group([
            Case({"case": f"auv_formation_v0 parallel N={n}", **meta, "side": "ours", "impl": "auv_formation_v0"},
                 n, lambda n=n: ours_parallel_loop(n)),
            Case({"case": f"mpe2 simple_spread parallel N={n}", **meta, "side": "mpe2", "scenario": "simple_spread",
                  **_impl(mpe2)}, n, _peer_make(mpe2, lambda p, n=n: mpe2_loop(p, n))),
        ], plan.parallel_steps, plan.repeats, plan.window_s)
    for b in plan.batches:
        meta = {"group": "batched", "n_agents": BATCHED_AGENTS, "batch": b}
        agents = b * BATCHED_AGENTS
        cases = [Case({"case": f"auv_formation_v0 batched B={b} N={BATCHED_AGENTS}", **meta, "side": "ours",
                       "impl": "auv_formation_v0 AUVFormationVectorEnv"}, agents, lambda b=b: ours_batched_loop(b))]
        cases += [Case({"case": f"vmas {scenario} B={b} N={BATCHED_AGENTS} (CPU)", **meta, "side": "vmas",
                        "scenario": scenario, **_impl(vmas)}, agents,
                       _peer_make(vmas, lambda p, s=scenario, b=b: vmas_loop(p, s, b)))
                  for scenario in VMAS_SCENARIOS]
        rows += timed_group(cases, plan.steps_for_batch(b), plan.repeats, plan.window_s)
    return rows


def _find(rows: Sequence[dict[str, Any]], **meta: Any) -> dict[str, Any] | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in meta.items())), None)


def _ratio(label: str, ours: dict | None, peer: dict | None, target: float | None) -> dict[str, Any]:
    """ours / peer agent-steps/s, or the reason why one side is missing."""
    entry: dict[str, Any] = {"comparison": label, "target": target}
    for row in (ours, peer):
        if row is None:
            entry["missing"] = "a row of this comparison was not measured"
            return entry
        if "missing" in row:
            entry["missing"] = f"{row['case']}: {row['missing']}"
            return entry
    entry["ratio"] = ours["agent_steps_per_s"] / peer["agent_steps_per_s"]
    entry["meets_target"] = None if target is None else bool(entry["ratio"] >= target)
    return entry


def ratios(rows: Sequence[dict[str, Any]], plan: Plan) -> list[dict[str, Any]]:
    out = []
    for n in plan.parallel_agents:
        ours, peer = _find(rows, group="parallel", side="ours", n_agents=n), _find(rows, group="parallel",
                                                                                    side="mpe2", n_agents=n)
        out.append(_ratio(f"parallel N={n}: ours / mpe2 simple_spread", ours, peer, PARALLEL_TARGETS.get(n)))
    for b in plan.batches:
        ours = _find(rows, group="batched", side="ours", batch=b)
        for scenario in VMAS_SCENARIOS:
            peer = _find(rows, group="batched", side="vmas", scenario=scenario, batch=b)
            target = BATCHED_VS_VMAS_TARGETS.get(b) if scenario == "simple_spread" else None
            out.append(_ratio(f"batched B={b} N={BATCHED_AGENTS}: ours / vmas {scenario}", ours, peer, target))
        if b in BATCHED_ABSOLUTE_TARGET:
            goal = BATCHED_ABSOLUTE_TARGET[b]
            goal_row = {"case": f"{goal / 1e6:g}M agent-steps/s", "agent_steps_per_s": goal}
            out.append(_ratio(f"batched B={b} N={BATCHED_AGENTS}: ours / {goal_row['case']}", ours, goal_row, 1.0))
    return out


def run_benchmark(plan: Plan) -> dict[str, Any]:
    load_start = _bench.machine_load()
    mpe2, vmas = _bench.load_peer(_bench.load_mpe2_spread), _bench.load_peer(_bench.load_vmas)
    rows = throughput_rows(plan, mpe2, vmas)
    rows.append(bench_split(plan))
    rows += bench_startup(plan)
    return {
        "machine": _bench.machine_info("numpy", "numba", "torch", "mpe2", "vmas", "pettingzoo"),
        "load": {"start": load_start, "end": _bench.machine_load()},
        "plan": asdict(plan),
        "peers": dict(_peer_summary(p) for p in (mpe2, vmas)),
        "rows": rows,
        "ratios": ratios(rows, plan),
    }


def _peer_summary(peer: Peer | PeerMissing) -> tuple[str, str]:
    if isinstance(peer, PeerMissing):
        return peer.peer, f"missing: {peer.reason}"
    return peer.name, peer.label


# ------------------------------------------------------------------------------------------ report


def _note(row: dict[str, Any]) -> str:
    if "missing" in row:
        return f"**missing: {row['missing']}**"
    threads = row.get("threads", {})
    pool = {"vmas": "torch", "ours": "numba"}.get(row.get("side", ""))
    if row.get("group") == "batched" and threads.get(pool) is not None:
        return f"{row['impl']}; {pool} threads: {threads[pool]}"
    return row.get("impl", "")


def _throughput_line(row: dict[str, Any]) -> list[str]:
    return [row["case"], _bench.fmt(row.get("agent_steps_per_s")), _bench.fmt(row.get("us_per_agent_step"), 2),
            _note(row)]


def _split_lines(row: dict[str, Any]) -> list[list[str]]:
    if "missing" in row:
        return [["not measured", "-", "-", "-", _note(row)]]
    n = row["n_agents"]
    verdict = "no" if row["dicts_share"] >= DICTS_SHARE_LIMIT else "yes"
    parts = [("simulator core `env._sim.step`", row["core_us_per_step"], ""),
             ("PettingZoo layer (`env.step` - core)", row["layer_us_per_step"], ""),
             ("of it: the per-agent dicts (`env._agent_dicts`)", row["dicts_us_per_step"],
              f"issue 9: under {100 * DICTS_SHARE_LIMIT:.0f} % of the step: {verdict}"),
             ("whole `env.step`", row["full_us_per_step"], "")]
    return [[f"{name}, N={n}", _bench.fmt(us, 1), _bench.fmt(us / n, 2), f"{100 * us / row['full_us_per_step']:.0f} %",
             note] for name, us, note in parts]


def _startup_line(row: dict[str, Any]) -> list[str]:
    note = _note(row)
    if "compiler" in row:
        note = row["compiler"]
    return [row["case"], _bench.fmt(row.get("seconds"), 3), _bench.fmt(row.get("import_s"), 3),
            _bench.fmt(row.get("first_step_s"), 3), note]


def _ratio_line(entry: dict[str, Any]) -> list[str]:
    target = "-" if entry["target"] is None else f">= {entry['target']:g}x"
    if "missing" in entry:
        return [entry["comparison"], "-", target, f"**missing: {entry['missing']}**"]
    met = {True: "yes", False: "no", None: ""}[entry["meets_target"]]
    return [entry["comparison"], f"{entry['ratio']:.2f}x", target, met]


def markdown_report(result: dict[str, Any]) -> str:
    plan, rows = result["plan"], result["rows"]
    group = {g: [r for r in rows if r["group"] == g] for g in ("parallel", "batched", "split", "startup")}
    m = result["machine"]
    steps = plan["parallel_steps"], plan["batched_steps"] or "40960 // B"
    if plan["window_s"] > 0:
        loops = (f"each timed loop runs at least {plan['window_s']:g} s (steps per case from an untimed run of "
                 f"{steps[0]} parallel-API or {steps[1]} batched steps)")
    else:
        loops = f"{steps[0]} steps per parallel-API loop, {steps[1]} per batched loop"
    parts = [
        "## auv-formation benchmark" + (" (--quick: tiny sizes, not for quoting)" if plan["quick"] else ""),
        "",
        f"- machine: {m['platform']}, Python {m['python']}, {m['cpus']} CPUs; numpy {m['numpy']}, numba "
        f"{m['numba']}, torch {m['torch']}, pettingzoo {m['pettingzoo']}",
        f"- peers: {'; '.join(f'{k}: {v}' for k, v in result['peers'].items())}",
        f"- median of {plan['repeats']} repeats, the cases of a comparison interleaved; {loops}",
        f"- machine load at start: {_bench.format_load(result['load']['start'])}",
        f"- machine load at end: {_bench.format_load(result['load']['end'])}",
        "",
        _bench.markdown_table(["case", "agent-steps/s", "µs / agent-step", "implementation"],
                              [_throughput_line(r) for r in group["parallel"] + group["batched"]], "lrrl"),
        "",
        _bench.markdown_table([" / ".join(r["case"] for r in group["split"]), "µs / step", "µs / agent-step", "share",
                               "note"],
                              [line for r in group["split"] for line in _split_lines(r)], "lrrrl"),
        "",
        _bench.markdown_table(["start-up (fresh subprocess, median)", "total s", "import s", "first env + step s",
                               "note"], [_startup_line(r) for r in group["startup"]], "lrrrl"),
        "",
        _bench.markdown_table(["ratio per agent-step", "ours / peer", "target", "met"],
                              [_ratio_line(e) for e in result["ratios"]], "lrrl"),
    ]
    return "\n".join(parts)


# ------------------------------------------------------------------------------------------ CLI


def build_parser() -> _bench.BenchParser:
    parser = _bench.BenchParser(prog="auv-formation benchmark", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=_bench.positive_int, default=None,
                        help="timed loops per case, median reported (default 5; 1 with --quick)")
    parser.add_argument("--steps", type=_bench.positive_int, default=None,
                        help="steps per timed loop, every case (alone: exactly that many; with --window: the "
                             "fewest, and the calibration run; default 400 parallel-API, 40960 // B batched)")
    parser.add_argument("--window", type=_bench.non_negative_float, default=None,
                        help=f"seconds each timed loop lasts at least (default {DEFAULT_WINDOW_S:g}; 0 with --quick "
                             "or --steps; 0: exactly --steps steps)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check that every row runs")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON output (default {DEFAULT_OUT})")
    parser.add_argument("--train", action="store_true",
                        help="SB3 PPO training throughput instead (see auv-formation benchmark --train --help)")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--train" in argv:
        from auv_formation_env.scripts.benchmark_train import main as train_main

        return train_main([a for a in argv if a != "--train"])
    args = build_parser().parse_args(argv)
    result = run_benchmark(make_plan(args.repeats, args.steps, args.quick, args.window))
    print(markdown_report(result))
    _bench.write_json_atomic(args.out, result)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
