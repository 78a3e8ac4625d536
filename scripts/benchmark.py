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
  ``simple_spread_v3`` (mpe2 1.1), continuous actions, at the same N. mpe2 is single-threaded numpy; ours
  steps one copy on the calling thread alone (numba runs fewer than ``core.sim.PARALLEL_MIN_BATCH`` copies
  serially), so both sides run on one thread;
* batched, at equal thread counts (issue 24): ``AUVFormationVectorEnv(num_envs=B)`` at N = 3 vs VMAS
  ``simple_spread`` and ``navigation`` (CPU, N = 3) at B = 1024 and 4096, on 1 and on 2 threads each side
  (ours: numba's ``set_num_threads``; VMAS: ``torch.set_num_threads``), beside the compiled plant floor of
  the same copies on the same threads (``scripts/_plant_floor.py``: the plant's RK4 alone, the functions the
  step calls), so that every run prints the distance to the hardware (whole step / plant). Beside them, the
  same copies' core without the infos (``FormationSim.step(..., infos=False)``, 0.6.4): what VMAS's ``step``
  computes for these scenarios (observations, rewards, flags; their ``info`` is empty, and neither auto-resets
  here), where the vector env adds 49 info fields an agent, the message tables and fresh output arrays. Each
  row records the thread counts read back after its timed loops;
* the step split at N = 3: ``env._sim.step`` (the simulator core) alone vs the whole ``env.step``; the
  difference is the PettingZoo layer. Of that layer, stacking and checking the actions
  (``env._stack_actions``) and building one step's per-agent dicts of observations, rewards, flags and
  infos (``env._agent_dicts``; of them the lazily built infos alone too) are timed on their own, and
  so is the least env over the same simulator (``layer_floor_loop``: per step what any PettingZoo env over an
  array core must do with no checks, the actions gathered into the core's array, one copy of the
  observations and of the info values, the five dicts of N entries). The layer's floor is that step minus the
  core, as the layer is ``env.step`` minus the core (the five dicts alone from values built beforehand, the
  floor until 0.3.0's development, are a row too). These parts are differences of loops of 10-40 µs a step,
  so the split times them otherwise: all interleaved in 300 rounds of about 1 ms, each part's cost its fastest
  round's (``_bench.time_rounds``; with the medians of 0.5 s windows the same env's layer / floor read 1.7x
  in one run and 3.5x in the next, under a load of 4-5). Issue 9 asks that the dicts do not dominate a step
  (under half of ``env.step``), issue 24 that the layer be at most 1.5x its floor;
* scale: the single env (parallel API) at N = 3, 10, 64, 256 and the vector env at B = 64 ... 16384 x the
  same N on all the threads, each beside its plant floor. A cell is skipped, and says why, when its
  simulator would need more than 1 GiB or its step more than 5 s (estimated from the cell before it).
  Issue 24 asks that N = 256 cost at most 2x N = 10 per agent-step, single and batched (at the largest B
  measured at both);
* start-up, each in a fresh subprocess: ``import auv_formation_env``, and import + first construction +
  reset + first step with an empty numba cache (cold, ``NUMBA_CACHE_DIR`` set to a new folder; once per
  env kind, since a cold compile costs tens of seconds) and then min(R, 3) times with that cache filled
  (warm), for the parallel env at N = 3 and the vector env at B = 1024.

Ours runs the default scenario (acoustic comms, actuator limits) with ``terminate_on_collision=False`` and
no time limit, since MPE2 and VMAS never end an episode here either (an episode that still ends inside a
timed loop is reset, and the reset counts). A peer that is not installed, or fails, is never dropped: its
row says ``missing: <reason>`` and a line goes to stderr. Ratios are ours / peer per agent-step
(agent-steps/s over agent-steps/s). Markdown goes to stdout, JSON to ``--out`` (written atomically).
``--quick`` runs tiny sizes (B = 64 and 128, N = 3 and 10 in the scale table, a few steps, one repeat, the
start-up of the parallel env only) to check that everything runs.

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
from auv_formation_env.scripts._bench import THROUGHPUT_KW, Peer, PeerMissing  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
Loop = Callable[[int], None]  # run(n): n steps of one case
DEFAULT_OUT = Path("outputs/benchmark/benchmark.json")
VMAS_SCENARIOS = ("simple_spread", "navigation")
BATCHED_AGENTS = 3
SPLIT_AGENTS = 3
SPLIT_ROUNDS = 300  # the step split: the fastest of this many rounds of at least SPLIT_ROUND_S each, per part
SPLIT_ROUND_S = 0.001  # a round a preemption seldom hits on a loaded machine (time slices are a few ms)
ACTION_POOL = 64  # pre-drawn random actions cycled through by the parallel-API loops
THREAD_COUNTS = (1, 2)  # the batched rows run ours (numba) and VMAS (torch) at each, equal on both sides
# extra environment of the start-up probes (the smoke tests add NUMBA_DISABLE_JIT=1 to skip a cold compile;
# the row's "compiler" field then says "numba JIT disabled")
PROBE_ENV: dict[str, str] = {}
# targets (ratios ours / peer per agent-step, or of costs per agent-step where the target is "at most"):
PARALLEL_TARGETS = {3: 20.0, 10: 8.0}  # issue 24 (N = 3), issue 9 (N = 10): ours / mpe2
VMAS_TARGET_BATCHES = (1024, 4096)  # issue 24: ours / vmas simple_spread >= 2x here, on every thread count
BATCHED_VS_VMAS_TARGET = 2.0
BATCHED_ABSOLUTE_TARGET = 5e6  # issue 24: agent-steps/s at N = 3, B = 1024 and 4096, on all the threads
FLEET_TARGET = (10, 256, 2.0)  # issue 24: cost per agent-step at N = 256 at most 2x that at N = 10
# the fleet target where the physics allows it: a sparse graph (ring) on consensus_substeps="degree" (0.6.0)
SPARSE_FLEET_KW: dict[str, Any] = {"comm_graph": "ring", "consensus_substeps": "degree"}
SPARSE_FLEET_BATCH = 64
LAYER_FLOOR_TARGET = 1.5  # issue 24: the PettingZoo layer at most 1.5x its floor (bench_split, layer_floor_loop)
DICTS_SHARE_LIMIT = 0.5  # the per-agent dicts must not dominate a step (issue 9): under half of env.step
# seconds each timed loop lasts at least: the 2-core machine's speed changes within seconds (README, Speed), and
# 0.2.4's loops of 400 steps or 40960 // B steps lasted 6-40 ms for ours, so a median of them caught one speed
DEFAULT_WINDOW_S = 0.5
# the scale table (B x N, and the single env at each N): shorter windows and fewer repeats (many cells), and
# cells skipped whose simulator needs more memory, or whose step would take longer, than this
SCALE_BATCHES = (64, 256, 1024, 4096, 16384)
SCALE_AGENTS = (3, 10, 64, 256)
SCALE_WINDOW_S = 0.25
SCALE_REPEATS = 3
SCALE_MAX_BYTES = 2**30  # vector.simulator_bytes of a cell
SCALE_MAX_STEP_S = 5.0  # estimated seconds per batched step, from the cell before it (or the single env): B=64
# N=256 (the fleet target's batched cell) must fit on a loaded machine, where the single env's estimate reads ~2 s


@dataclass(frozen=True)
class Plan:
    """What one run measures."""

    parallel_agents: tuple[int, ...]
    batches: tuple[int, ...]
    threads: tuple[int, ...]  # thread counts of the batched rows (each side's pool: numba, torch)
    repeats: int
    parallel_steps: int  # steps of each loop's calibration run, and the fewest per timed loop
    batched_steps: int | None  # the same for the batched loops; None: 40960 // B (at least 3)
    window_s: float  # each timed loop runs at least this long (_bench.time_loops); 0: exactly the steps above
    scale_batches: tuple[int, ...]
    scale_agents: tuple[int, ...]  # the scale table's N, also the single env's
    scale_repeats: int
    scale_window_s: float
    scale_steps: int | None  # fewest steps per scale loop; None: 8192 // (B N) (at least 1)
    split_rounds: int  # short rounds of the step split, each part's cost its fastest (_bench.time_rounds)
    split_round_s: float  # seconds each round lasts at least; 0: exactly parallel_steps steps
    startup_repeats: int  # warm start-ups per env kind (the cold one runs once)
    startup_specs: tuple[dict[str, Any], ...]
    quick: bool

    def steps_for_batch(self, batch: int) -> int:
        return self.batched_steps if self.batched_steps is not None else max(3, 40960 // batch)

    def steps_for_cell(self, batch: int, n_agents: int) -> int:
        return self.scale_steps if self.scale_steps is not None else max(1, 8192 // (batch * n_agents))


def available_threads() -> tuple[int, ...]:
    """:data:`THREAD_COUNTS` that numba's pool can run here (``NUMBA_NUM_THREADS``, the CPUs by default)."""
    import numba

    return tuple(t for t in THREAD_COUNTS if t <= numba.config.NUMBA_NUM_THREADS) or (1,)


def make_plan(repeats: int | None, steps: int | None, quick: bool, window_s: float | None = None) -> Plan:
    """The full plan, or with ``quick`` tiny batches and loops; ``repeats``/``steps``/``window_s`` override
    either (``steps`` alone: exactly that many steps per timed loop)."""
    reps = repeats if repeats is not None else (1 if quick else 5)
    batches = (64, 128) if quick else VMAS_TARGET_BATCHES  # quick: from 64 copies on, the pool runs
    specs: list[dict[str, Any]] = [{"kind": "parallel", "n_agents": 3}]
    if not quick:  # the batched kernels may compile separately: their cold start is a row of its own
        specs.append({"kind": "vector", "n_agents": BATCHED_AGENTS, "batch": 1024})
    window = window_s if window_s is not None else (0.0 if quick or steps is not None else DEFAULT_WINDOW_S)
    return Plan(
        parallel_agents=(3, 10),
        batches=batches,
        threads=available_threads(),
        repeats=reps,
        parallel_steps=steps if steps is not None else (5 if quick else 400),
        batched_steps=steps if steps is not None else (3 if quick else None),
        window_s=window,
        scale_batches=(64, 128) if quick else SCALE_BATCHES,
        scale_agents=(3, 10) if quick else SCALE_AGENTS,
        scale_repeats=min(reps, SCALE_REPEATS),
        scale_window_s=min(window, SCALE_WINDOW_S),
        scale_steps=steps if steps is not None else (2 if quick else None),
        split_rounds=3 if quick else SPLIT_ROUNDS,
        split_round_s=0.0 if quick or steps is not None else SPLIT_ROUND_S,
        startup_repeats=min(reps, 3),
        startup_specs=tuple(specs),
        quick=quick,
    )


def pin_numba_threads(threads: int) -> Callable[[], None]:
    """``pin()``: the next steps of our batched env (B >= ``core.sim.PARALLEL_MIN_BATCH``) run on ``threads`` of
    numba's threads (the calling thread's ``numba.set_num_threads``, which the simulator's kernels use as it
    is; a row records the count read back after its timed loops: ``threads``)."""
    import numba

    def pin() -> None:
        numba.set_num_threads(threads)

    return pin


def pin_torch_threads(threads: int) -> Callable[[], None]:
    def pin() -> None:
        import torch

        torch.set_num_threads(threads)

    return pin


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


def ours_parallel_loop(n_agents: int, **kw: Any) -> Loop:
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(n_agents=n_agents, **THROUGHPUT_KW, **kw)
    pin_numba_threads(1)()  # a single env steps on the serial kernels: the row's read-back count says 1 as well
    return _parallel_loop(env)


def mpe2_loop(peer: Peer, n_agents: int) -> Loop:
    env = peer.module.parallel_env(N=n_agents, continuous_actions=True, max_cycles=10**9)
    if len(env.possible_agents) != n_agents:
        raise ValueError(f"N={n_agents} gave {len(env.possible_agents)} agents")
    return _parallel_loop(env)


# ------------------------------------------------------------------------------------------ batched


def ours_vector_env(batch: int, n_agents: int = BATCHED_AGENTS, **kw: Any) -> Any:
    from auv_formation_env.vector import AUVFormationVectorEnv

    venv = AUVFormationVectorEnv(num_envs=batch, n_agents=n_agents, **THROUGHPUT_KW, **kw)
    venv.reset(seed=0)
    return venv


def _batched_action_pool(venv: Any) -> np.ndarray:
    """Four pre-drawn random actions (4, B, N, A) of the vector env ``venv``."""
    space, shape = venv.single_action_space, venv.action_shape
    return np.random.default_rng(0).uniform(space.low, space.high, (4, *shape))


def ours_batched_loop(venv: Any, pin: Callable[[], None]) -> Loop:
    """``run(n)``: n steps of our vector env under pre-drawn random actions, on the threads ``pin()`` sets."""
    pool = _batched_action_pool(venv)

    def run(n: int) -> None:
        pin()
        for k in range(n):
            venv.step(pool[k % 4])

    return run


def ours_core_loop(venv: Any, pin: Callable[[], None]) -> Loop:
    """``run(n)``: n steps of ``venv``'s simulator core without the infos (``FormationSim.step(..., infos=False)``,
    the native TorchRL env's step without ``info_keys``) under pre-drawn random actions."""
    sim, pool = venv.sim, _batched_action_pool(venv)

    def run(n: int) -> None:
        pin()
        for k in range(n):
            sim.step(pool[k % 4], infos=False)

    return run


def plant_floor_case_loop(venv: Any, pin: Callable[[], None]) -> Loop:
    """The compiled plant floor (``scripts._plant_floor``) of ``venv``'s simulator, stepped once so that its
    forces are a random action's."""
    from auv_formation_env.scripts._plant_floor import plant_floor_loop

    ours_batched_loop(venv, pin)(1)
    return plant_floor_loop(venv.sim, pin)


def vmas_loop(peer: Peer, scenario: str, batch: int, threads: int = 1) -> Loop:
    env = peer.module.make_env(scenario, num_envs=batch, device="cpu", continuous_actions=True, seed=0,
                               n_agents=BATCHED_AGENTS)
    if env.n_agents != BATCHED_AGENTS:
        raise ValueError(f"n_agents={BATCHED_AGENTS} gave {env.n_agents} agents")
    env.reset()
    pool = [[env.get_random_action(agent) for agent in env.agents] for _ in range(4)]
    pin = pin_torch_threads(threads)

    def run(n: int) -> None:
        pin()  # every loop: numba's OpenMP pool can change torch's count in between
        for k in range(n):
            env.step(pool[k % 4])

    return run


class SharedEnv:
    """One env built on first use for the cases of a group that time it (our step and its plant floor)."""

    def __init__(self, build: Callable[[], Any]) -> None:
        self.build, self.env = build, None

    def __call__(self) -> Any:
        if self.env is None:
            self.env = self.build()
        return self.env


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


def dicts_floor_loop(agents: Sequence[str], outputs: Sequence[Sequence[Any]]) -> Loop:
    """``run(n)``: n times the five per-agent dicts of a step from values built beforehand: each ``dict(zip(agents,
    values))`` (``outputs``: observations, rewards, terminations, truncations, infos, one value per agent each).
    The layer's floor until 0.3.0's development (the *five dicts* row); it leaves out work that every env over an
    array core must do (:func:`layer_floor_loop`)."""
    obs, rewards, terms, truncs, infos = (tuple(v) for v in outputs)
    if any(len(v) != len(agents) for v in (obs, rewards, terms, truncs, infos)):
        raise ValueError(f"the dicts' floor needs one value per agent ({len(agents)}), got "
                         f"{[len(v) for v in outputs]}")

    def run(n: int) -> None:  # plain zips, the cheapest form (AUVFormationParallelEnv._agent_dicts)
        for _ in range(n):
            dict(zip(agents, obs)), dict(zip(agents, rewards)), dict(zip(agents, terms)), \
                dict(zip(agents, truncs)), dict(zip(agents, infos))  # noqa: B905 - lengths checked above

    return run


def layer_floor_loop(sim: Any, agents: Sequence[str], actions: Sequence[dict[str, Any]]) -> Loop:
    """``run(n)``: n steps of the least PettingZoo parallel env over the simulator ``sim``, with no checks and
    nothing else behind it: per step the least work that any env over an array core must do to take a step's
    actions and hand out its five dicts, each part in its cheapest form, beside the same core step as
    ``env.step``'s. The layer's floor is this loop's cost minus the core's (:func:`bench_split`), as the layer is
    ``env.step``'s minus the core's: both then pay for running beside the core (its caches, the branch
    predictor, the allocator; at N = 3 the same work alone costs about a third less). Per step:

    * the actions: the N values gathered from the dict in one C call (``agent_values``, the env's) and converted
      into the core's (1, N, A) float64 array (``np.array``);
    * the observations: one copy of the (N, D) block, an array per agent (an observation handed out is never
      written later, and the simulator writes its block in place at the next step);
    * the rewards as Python floats, the two flags for every agent;
    * the infos: one copy of the step's packed info rows and of its message table (the values the infos hold,
      taken out of the arrays the next step overwrites, as for the observations) and a fresh dict per agent
      (a step's infos are its own).

    The five dicts from values built beforehand (:func:`dicts_floor_loop`) leave out the conversion, the copies
    and the core beside them: a floor that no env handing out this contract can reach.
    """
    from auv_formation_env.auv_formation.auv_formation import agent_values

    values = agent_values(agents)
    pool = tuple(actions)

    def run(n: int) -> None:
        for k in range(n):
            out = sim.step(np.array(values(pool[k % len(pool)]), dtype=np.float64)[None])
            dict(zip(agents, out["obs"][0].copy())), dict(zip(agents, out["reward"].tolist()[0]))  # noqa: B905
            dict.fromkeys(agents, out["terminated"].item()), dict.fromkeys(agents, out["truncated"].item())
            out["info"][0].copy(), out["messages"][0].copy()
            {agent: {} for agent in agents}  # noqa: B018 - built and dropped, as a step's infos

    return run


def bench_split(plan: Plan, n_agents: int = SPLIT_AGENTS) -> dict[str, Any]:
    """Where a step of the parallel API goes, at ``n_agents`` (the benchmark: N = 3), every part timed alone, all
    of them interleaved in ``plan.split_rounds`` short rounds, each part's cost its fastest round's
    (``_bench.time_rounds``: the layer and its floor are differences of loops, which 0.5 s windows leave to the
    machine's load): ``env._sim.step`` (the core), stacking and checking the actions
    (``env._stack_actions``), the per-agent dicts of one step's outputs (``env._agent_dicts``: observations,
    rewards, flags, infos), of those the lazily built infos (``core.info.agent_infos``, as ``_agent_dicts``
    calls it) alone, the least env over the same simulator (:func:`layer_floor_loop`), the five dicts from values built
    beforehand (:func:`dicts_floor_loop`) and the whole ``env.step``. The layer is ``env.step`` minus the core,
    its floor the least env's step minus the core; what the actions and the dicts timed alone leave of the
    layer is the rest (``rest_us_per_step``)."""
    from auv_formation_env import auv_formation_v0

    case = f"auv_formation_v0 step split N={n_agents}"
    meta = {"group": "split", "side": "ours", "n_agents": n_agents}
    env = auv_formation_v0.parallel_env(n_agents=n_agents, **THROUGHPUT_KW)
    sim = getattr(env, "_sim", None)
    if not all(callable(f) for f in (getattr(sim, "step", None), getattr(env, "_agent_dicts", None),
                                     getattr(env, "_stack_actions", None))):
        return _bench.missing_row(case, "the env has no _sim.step(actions), _stack_actions(actions) or "
                                  "_agent_dicts(): split not measured", **meta)
    env.reset(seed=0)
    pool = _action_pool(env)
    arrays = [np.stack([a[name] for name in env.possible_agents]).astype(np.float64)[None] for a in pool]
    outputs = [[d[a] for a in env.possible_agents] for d in env.step(pool[0])]
    for info in outputs[4]:
        dict(info)  # built, as a reader of the infos would see them

    def core(n: int) -> None:
        for k in range(n):
            sim.step(arrays[k % ACTION_POOL])

    def actions(n: int) -> None:
        for k in range(n):
            env._stack_actions(pool[k % ACTION_POOL])

    def full(n: int) -> None:
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(pool[k % ACTION_POOL])

    loops = {"core": core, "actions": actions, "dicts": _repeat_call(env._agent_dicts),
             "infos": _infos_loop(env),
             "least_env": layer_floor_loop(sim, env.possible_agents, pool),
             "five_dicts": dicts_floor_loop(env.possible_agents, outputs), "full": full}
    timed = dict(zip(loops, _bench.time_rounds(list(loops.values()), plan.parallel_steps, plan.split_rounds,
                                               plan.split_round_s), strict=True))
    us = {name: 1e6 * t.seconds_per_step for name, t in timed.items()}
    us["floor"] = us["least_env"] - us["core"]
    layer_us = us["full"] - us["core"]
    full_s = timed["full"].seconds_per_step
    return {
        "case": case, **meta, "steps_per_s": 1.0 / full_s, "agent_steps_per_s": n_agents / full_s,
        "us_per_agent_step": 1e6 * full_s / n_agents, "rounds": plan.split_rounds,
        "steps_per_round": {name: t.steps for name, t in timed.items()}, "threads": _bench.thread_counts(),
        **{f"{name}_us_per_step": value for name, value in us.items()},
        "layer_us_per_step": layer_us, "layer_share": layer_us / us["full"], "dicts_share": us["dicts"] / us["full"],
        "rest_us_per_step": layer_us - us["actions"] - us["dicts"],
        "layer_over_floor": layer_us / us["floor"], "dicts_over_floor": us["dicts"] / us["floor"],
        "layer_over_five_dicts": layer_us / us["five_dicts"],
        **{f"median_round_{name}_us_per_step": 1e6 * t.median_seconds_per_step for name, t in timed.items()},
    }


def _infos_loop(env: Any) -> Loop:
    """``run(n)``: n times one step's lazily built infos of ``env``, as ``env._agent_dicts`` builds them."""
    from auv_formation_env.core.info import agent_infos

    out, agents, privileged = env._sim.out, env.possible_agents, env.config.privileged_info

    def run(n: int) -> None:
        for _ in range(n):
            agent_infos(out["info"][0], out["messages"][0], agents, privileged)

    return run


def _repeat_call(method: Callable[[], Any]) -> Loop:
    """``run(n)``: ``method()`` n times."""
    def run(n: int) -> None:
        for _ in range(n):
            method()

    return run


# ------------------------------------------------------------------------------------------ scale table


def _scale_skip_reason(nbytes: float, step_s: float | None) -> str:
    """Why a scale cell is not run ('' if it is): its simulator's bytes or its estimated seconds a step."""
    if nbytes > SCALE_MAX_BYTES:
        return f"its simulator needs ~{nbytes / 2**30:.1f} GiB (cap {SCALE_MAX_BYTES / 2**30:g} GiB)"
    if step_s is not None and step_s > SCALE_MAX_STEP_S:
        return f"a step would take ~{step_s:.1f} s (cap {SCALE_MAX_STEP_S:g} s)"
    return ""


def single_rows(plan: Plan) -> list[dict[str, Any]]:
    """The single env (parallel API, one copy: numba runs it on the calling thread) at each N of the scale
    table, each interleaved with the plant floor of its simulator (B = 1, one thread)."""
    rows: list[dict[str, Any]] = []
    for n in plan.scale_agents:
        meta = {"group": "single", "n_agents": n, "batch": 1, "threads_requested": 1}
        shared = SharedEnv(lambda n=n: _reset_parallel(n))
        pin = pin_numba_threads(1)
        rows += timed_group([
            Case({"case": f"auv_formation_v0 parallel N={n}", **meta, "side": "ours", "impl": "auv_formation_v0"},
                 n, lambda s=shared: _parallel_loop(s())),
            Case({"case": f"plant floor B=1 N={n}", **meta, "side": "floor", "impl": "scripts._plant_floor"},
                 n, lambda s=shared, pin=pin: _floor_of_parallel(s(), pin)),
        ], plan.steps_for_cell(1, n), plan.scale_repeats, plan.scale_window_s)
    return rows


def _reset_parallel(n_agents: int) -> Any:
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(n_agents=n_agents, **THROUGHPUT_KW)
    env.reset(seed=0)
    return env


def _floor_of_parallel(env: Any, pin: Callable[[], None]) -> Loop:
    """The plant floor of a parallel env's simulator, stepped once so that its forces are a random action's."""
    from auv_formation_env.scripts._plant_floor import plant_floor_loop

    env.step(_action_pool(env)[0])
    return plant_floor_loop(env._sim, pin)


def scale_rows(plan: Plan, single: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Our vector env at every B x N of the plan on all of numba's threads, each cell interleaved with its plant
    floor. A cell is skipped (its row says why) if its simulator would need more than ``SCALE_MAX_BYTES``, or if
    its step would take longer than ``SCALE_MAX_STEP_S``, estimated from the cell before it in its N (or from
    the single env): the cost per agent-step times its B N agents."""
    from auv_formation_env.config import make_config
    from auv_formation_env.vector import simulator_bytes

    threads = max(plan.threads)
    rows: list[dict[str, Any]] = []
    for n in plan.scale_agents:
        cfg = make_config(n_agents=n, **THROUGHPUT_KW)
        known = _find(single, group="single", side="ours", n_agents=n)
        us_per_agent = known.get("us_per_agent_step") if known else None
        for b in plan.scale_batches:
            meta = {"group": "scale", "n_agents": n, "batch": b, "threads_requested": threads}
            row = {"case": f"auv_formation_v0 batched B={b} N={n}", **meta, "side": "ours",
                   "impl": "auv_formation_v0 AUVFormationVectorEnv"}
            floor = {"case": f"plant floor B={b} N={n}", **meta, "side": "floor", "impl": "scripts._plant_floor"}
            estimate = None if us_per_agent is None else 1e-6 * us_per_agent * b * n
            reason = _scale_skip_reason(simulator_bytes(cfg, b), estimate)
            if reason:
                rows += [{**row, "skipped": reason}, {**floor, "skipped": reason}]
                continue
            shared, pin = SharedEnv(lambda b=b, n=n: ours_vector_env(b, n)), pin_numba_threads(threads)
            cell = timed_group([
                Case(row, b * n, lambda s=shared, pin=pin: ours_batched_loop(s(), pin)),
                Case(floor, b * n, lambda s=shared, pin=pin: plant_floor_case_loop(s(), pin)),
            ], plan.steps_for_cell(b, n), plan.scale_repeats, plan.scale_window_s)
            rows += cell
            if "us_per_agent_step" in cell[0]:
                us_per_agent = cell[0]["us_per_agent_step"]
    return rows


def sparse_fleet_agents(plan: Plan) -> tuple[int, int]:
    """The two N of the sparse fleet rows: the fleet target's (10, 256) when the scale table has both, else its
    smallest and largest."""
    small, large, _ = FLEET_TARGET
    agents = plan.scale_agents
    return (small, large) if small in agents and large in agents else (min(agents), max(agents))


def sparse_fleet_rows(plan: Plan) -> list[dict[str, Any]]:
    """The fleet target where the physics allows it (issue 24): a ring on ``consensus_substeps="degree"``
    (``SPARSE_FLEET_KW``) at both N of :func:`sparse_fleet_agents`: the single env (1 thread) at both N
    interleaved, then the vector env at ``SPARSE_FLEET_BATCH`` copies (all of numba's threads) at both N, with
    ``copy=True`` (the default: every step's obs and infos in arrays the program never sees written again, the
    (B, N, N, 10) message table among them, 80 N bytes an agent-step) and ``copy=False`` (views of the
    simulator's arrays), the four interleaved (a group's thread count is read back after its loops: one count
    per group)."""
    threads, agents = max(plan.threads), sparse_fleet_agents(plan)
    meta = {"group": "sparse_fleet", "side": "ours", **SPARSE_FLEET_KW}
    single = [Case({"case": f"auv_formation_v0 parallel ring N={n}", **meta, "n_agents": n, "batch": 1,
                    "threads_requested": 1, "impl": "auv_formation_v0"},
                   n, lambda n=n: ours_parallel_loop(n, **SPARSE_FLEET_KW)) for n in agents]
    batched = []
    for copy in (True, False):
        for n in agents:
            shared = SharedEnv(lambda n=n, copy=copy: ours_vector_env(SPARSE_FLEET_BATCH, n, copy=copy,
                                                                      **SPARSE_FLEET_KW))
            batched.append(Case({"case": f"auv_formation_v0 batched ring B={SPARSE_FLEET_BATCH} N={n}, copy={copy}",
                                 **meta, "n_agents": n, "batch": SPARSE_FLEET_BATCH, "copy": copy,
                                 "threads_requested": threads, "impl": "auv_formation_v0 AUVFormationVectorEnv"},
                                SPARSE_FLEET_BATCH * n,
                                lambda s=shared: ours_batched_loop(s(), pin_numba_threads(threads))))
    return (timed_group(single, plan.steps_for_cell(1, max(agents)), plan.scale_repeats, plan.scale_window_s)
            + timed_group(batched, plan.steps_for_cell(SPARSE_FLEET_BATCH, max(agents)), plan.scale_repeats,
                          plan.scale_window_s))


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
    """Ours and the peers at each size (and, batched, each thread count), each one :func:`timed_group`."""
    rows: list[dict[str, Any]] = []
    for n in plan.parallel_agents:
        meta = {"group": "parallel", "n_agents": n}
        rows += timed_group([
            Case({"case": f"auv_formation_v0 parallel N={n}", **meta, "side": "ours", "impl": "auv_formation_v0",
                  "threads_requested": 1}, n, lambda n=n: ours_parallel_loop(n)),
            Case({"case": f"mpe2 simple_spread parallel N={n}", **meta, "side": "mpe2", "scenario": "simple_spread",
                  **_impl(mpe2)}, n, _peer_make(mpe2, lambda p, n=n: mpe2_loop(p, n))),
        ], plan.parallel_steps, plan.repeats, plan.window_s)
    for b in plan.batches:
        for t in plan.threads:
            rows += timed_group(_batched_cases(b, t, vmas), plan.steps_for_batch(b), plan.repeats, plan.window_s)
    return rows


def _threads_label(threads: int) -> str:
    return f"{threads} thread" + ("s" if threads != 1 else "")


def _batched_cases(batch: int, threads: int, vmas: Peer | PeerMissing) -> list[Case]:
    """Ours, its plant floor and the VMAS scenarios at B copies of N = 3, every side on ``threads`` threads."""
    meta = {"group": "batched", "n_agents": BATCHED_AGENTS, "batch": batch, "threads_requested": threads}
    agents, label = batch * BATCHED_AGENTS, f"B={batch} N={BATCHED_AGENTS}, {_threads_label(threads)}"
    shared, pin = SharedEnv(lambda: ours_vector_env(batch)), pin_numba_threads(threads)
    cases = [
        Case({"case": f"auv_formation_v0 batched {label}", **meta, "side": "ours",
              "impl": "auv_formation_v0 AUVFormationVectorEnv"}, agents, lambda: ours_batched_loop(shared(), pin)),
        Case({"case": f"auv_formation_v0 core without infos {label}", **meta, "side": "core",
              "impl": "FormationSim.step(infos=False)"}, agents, lambda: ours_core_loop(shared(), pin)),
        Case({"case": f"plant floor {label}", **meta, "side": "floor", "impl": "scripts._plant_floor"}, agents,
             lambda: plant_floor_case_loop(shared(), pin)),
    ]
    cases += [Case({"case": f"vmas {scenario} {label} (CPU)", **meta, "side": "vmas", "scenario": scenario,
                    **_impl(vmas)}, agents, _peer_make(vmas, lambda p, s=scenario: vmas_loop(p, s, batch, threads)))
              for scenario in VMAS_SCENARIOS]
    return cases


def _find(rows: Sequence[dict[str, Any]], **meta: Any) -> dict[str, Any] | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in meta.items())), None)


def _unmeasured(label: str, target: float | None, rows: Sequence[dict[str, Any] | None]) -> dict[str, Any] | None:
    """The ratio entry that says why one of ``rows`` has no measurement, or None when all have one."""
    for row in rows:
        if row is None:
            return {"comparison": label, "target": target, "missing": "a row of this comparison was not measured"}
        for key in ("missing", "skipped"):
            if key in row:
                return {"comparison": label, "target": target, key: f"{row['case']}: {row[key]}"}
    return None


def _ratio(label: str, ours: dict | None, peer: dict | None, target: float | None) -> dict[str, Any]:
    """ours / peer agent-steps/s (target: at least), or the reason why one side is missing."""
    entry = _unmeasured(label, target, (ours, peer))
    if entry is not None:
        return entry
    ratio = ours["agent_steps_per_s"] / peer["agent_steps_per_s"]
    return {"comparison": label, "target": target, "ratio": ratio,
            "meets_target": None if target is None else bool(ratio >= target)}


def _cost_ratio(label: str, costly: dict | None, cheap: dict | None, target: float | None,
                key: str = "us_per_agent_step") -> dict[str, Any]:
    """costly / cheap ``key`` (a cost: the target is an upper bound), or the reason why one side is missing."""
    entry = _unmeasured(label, target, (costly, cheap))
    if entry is not None:
        return {**entry, "at_most": True}
    ratio = costly[key] / cheap[key]
    return {"comparison": label, "target": target, "at_most": True, "ratio": ratio,
            "meets_target": None if target is None else bool(ratio <= target)}


def ratios(rows: Sequence[dict[str, Any]], plan: Plan) -> list[dict[str, Any]]:
    out = []
    for n in plan.parallel_agents:
        ours, peer = _find(rows, group="parallel", side="ours", n_agents=n), _find(rows, group="parallel",
                                                                                    side="mpe2", n_agents=n)
        out.append(_ratio(f"parallel N={n}: ours / mpe2 simple_spread (numpy, 1 thread)", ours, peer,
                          PARALLEL_TARGETS.get(n)))
    for b in plan.batches:
        for t in plan.threads:
            out += _batched_ratios(rows, b, t, t == max(plan.threads))
    out += _fleet_ratios(rows)
    out.append(_layer_ratio(_find(rows, group="split")))
    return out


def _batched_ratios(rows: Sequence[dict[str, Any]], batch: int, threads: int, all_threads: bool) -> list[dict]:
    label = f"batched B={batch} N={BATCHED_AGENTS}, {_threads_label(threads)}"
    meta = {"group": "batched", "batch": batch, "threads_requested": threads}
    ours, core = _find(rows, side="ours", **meta), _find(rows, side="core", **meta)
    out = []
    for scenario in VMAS_SCENARIOS:
        peer = _find(rows, side="vmas", scenario=scenario, **meta)
        target = BATCHED_VS_VMAS_TARGET if scenario == "simple_spread" and batch in VMAS_TARGET_BATCHES else None
        out.append(_ratio(f"{label} each side: ours / vmas {scenario}", ours, peer, target))
        if scenario == "simple_spread":  # the same outputs on both sides: observations, rewards, flags
            out.append(_ratio(f"{label} each side: ours without infos / vmas {scenario}", core, peer, target))
    if all_threads and batch in VMAS_TARGET_BATCHES:
        goal = {"case": f"{BATCHED_ABSOLUTE_TARGET / 1e6:g}M agent-steps/s",
                "agent_steps_per_s": BATCHED_ABSOLUTE_TARGET}
        out.append(_ratio(f"{label}: ours / {goal['case']}", ours, goal, 1.0))
        out.append(_ratio(f"{label}: ours without infos / {goal['case']}", core, goal, 1.0))
    out.append(_cost_ratio(f"{label}: whole step / plant floor (distance to the hardware)", ours,
                           _find(rows, side="floor", **meta), None))
    return out


def _fleet_ratios(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Cost per agent-step at the largest N against N = 10 (issue 24's target when that is 256 against 10): the
    single env, and batched at the largest B measured at both N."""
    small, large, target = FLEET_TARGET
    out = []
    single = {r["n_agents"]: r for r in rows if r["group"] == "single" and r["side"] == "ours"}
    if small in single and large in single:
        out.append(_cost_ratio(f"single env N={large} / N={small}, cost per agent-step", single[large], single[small],
                               target))
    cells = {(r["batch"], r["n_agents"]): r for r in rows if r["group"] == "scale" and r["side"] == "ours"}
    measured = [b for (b, n), r in cells.items() if n == large and "us_per_agent_step" in r
                and "us_per_agent_step" in cells.get((b, small), {})]
    batches = sorted({b for b, n in cells if n == large})
    if batches:
        b = max(measured) if measured else batches[0]
        out.append(_cost_ratio(f"batched B={b} N={large} / N={small}, cost per agent-step", cells[b, large],
                               cells.get((b, small)), target))
    sparse = {(r["batch"], r.get("copy"), r["n_agents"]): r for r in rows if r["group"] == "sparse_fleet"}
    ns = sorted({n for _, _, n in sparse})
    kinds = ((1, None, "single env"), (SPARSE_FLEET_BATCH, True, f"batched B={SPARSE_FLEET_BATCH}, copy=True"),
             (SPARSE_FLEET_BATCH, False, f"batched B={SPARSE_FLEET_BATCH}, copy=False"))
    for b, copy, what in kinds:
        if len(ns) == 2 and (b, copy, ns[0]) in sparse:
            out.append(_cost_ratio(f"ring, consensus_substeps=degree: {what} N={ns[1]} / N={ns[0]}, cost per "
                                   "agent-step", sparse.get((b, copy, ns[1])), sparse[b, copy, ns[0]],
                                   target if ns == [small, large] else None))
    return out


def _layer_ratio(split: dict[str, Any] | None) -> dict[str, Any]:
    """The PettingZoo layer's cost over its floor's (:func:`bench_split`; target: at most)."""
    label = f"PettingZoo layer (`env.step` - core) / its floor (`layer_floor_loop`), N={SPLIT_AGENTS}"
    entry = _unmeasured(label, LAYER_FLOOR_TARGET, (split,))
    if entry is not None:
        return {**entry, "at_most": True}
    ratio = split["layer_over_floor"]
    return {"comparison": label, "target": LAYER_FLOOR_TARGET, "at_most": True, "ratio": ratio,
            "meets_target": bool(ratio <= LAYER_FLOOR_TARGET)}


def run_benchmark(plan: Plan) -> dict[str, Any]:
    load_start = _bench.machine_load()
    mpe2, vmas = _bench.load_peer(_bench.load_mpe2_spread), _bench.load_peer(_bench.load_vmas)
    rows = throughput_rows(plan, mpe2, vmas)
    rows.append(bench_split(plan))
    single = single_rows(plan)
    rows += single + scale_rows(plan, single)
    rows += sparse_fleet_rows(plan)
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
    if "skipped" in row:
        return f"skipped: {row['skipped']}"
    return row.get("impl", "")


def _threads_cell(row: dict[str, Any]) -> str:
    """The thread count a row ran on, read back after its timed loops (``threads``), and whose pool it is."""
    if row.get("side") == "mpe2":
        return "numpy, single-threaded"
    pool = {"vmas": "torch"}.get(row.get("side", ""), "numba")
    ran = row.get("threads", {}).get(pool)
    if ran is None:
        want = row.get("threads_requested")
        return "-" if want is None else f"{pool} {want} (asked)"
    return f"{pool} {ran}"


def _throughput_line(row: dict[str, Any]) -> list[str]:
    return [row["case"], _bench.fmt(row.get("agent_steps_per_s")), _bench.fmt(row.get("us_per_agent_step"), 3),
            _threads_cell(row), _note(row)]


def _split_lines(row: dict[str, Any]) -> list[list[str]]:
    if "missing" in row:
        return [["not measured", "-", "-", "-", _note(row)]]
    n = row["n_agents"]
    verdict = "no" if row["dicts_share"] >= DICTS_SHARE_LIMIT else "yes"
    met = "yes" if row["layer_over_floor"] <= LAYER_FLOOR_TARGET else "no"
    parts = [("simulator core `env._sim.step`", row["core_us_per_step"], ""),
             ("PettingZoo layer (`env.step` - core)", row["layer_us_per_step"],
              f"{row['layer_over_floor']:.2f}x its floor; issue 24: at most {LAYER_FLOOR_TARGET:g}x: {met}"),
             ("of it: stacking and checking the actions (`env._stack_actions`)", row["actions_us_per_step"], ""),
             ("of it: the per-agent dicts (`env._agent_dicts`)", row["dicts_us_per_step"],
              f"issue 9: under {100 * DICTS_SHARE_LIMIT:.0f} % of the step: {verdict}"),
             ("of those: the infos, built on first use (`core.info.agent_infos`)", row["infos_us_per_step"], ""),
             ("of it: the rest (bookkeeping, and the parts run beside the core instead of alone)",
              row["rest_us_per_step"], ""),
             ("the least env over the same core: actions to an array, the copies, the five dicts "
              "(`layer_floor_loop`)", row["least_env_us_per_step"], ""),
             ("the layer's floor: the least env's step - core", row["floor_us_per_step"], ""),
             ("the five dicts alone, from values built beforehand (the floor until 0.3.0's development)",
              row["five_dicts_us_per_step"], f"the layer is {row['layer_over_five_dicts']:.2f}x it"),
             ("whole `env.step`", row["full_us_per_step"], "")]
    return [[f"{name}, N={n}", _bench.fmt(us, 2), _bench.fmt(us / n, 2), f"{100 * us / row['full_us_per_step']:.0f} %",
             note] for name, us, note in parts]


def _distance(ours: dict[str, Any] | None, floor: dict[str, Any] | None) -> str:
    """whole step / plant floor per agent-step, as a table cell ('-' when either is not measured)."""
    if not ours or not floor or "us_per_agent_step" not in ours or "us_per_agent_step" not in floor:
        return "-"
    return f"{ours['us_per_agent_step'] / floor['us_per_agent_step']:.1f}x"


def _scale_table(rows: Sequence[dict[str, Any]]) -> str:
    """N down, B across: agent-steps/s of our vector env and, in brackets, whole step / plant floor."""
    cells = [r for r in rows if r["group"] == "scale"]
    batches = sorted({r["batch"] for r in cells})
    agents = sorted({r["n_agents"] for r in cells})
    lines = []
    for n in agents:
        line = [f"N={n}"]
        for b in batches:
            ours = _find(cells, side="ours", batch=b, n_agents=n)
            floor = _find(cells, side="floor", batch=b, n_agents=n)
            if ours is None or "agent_steps_per_s" not in ours:
                line.append("skipped" if ours and "skipped" in ours else "missing" if ours else "-")
            else:
                line.append(f"{_bench.fmt(ours['agent_steps_per_s'])} ({_distance(ours, floor)})")
        lines.append(line)
    threads = sorted({_threads_cell(r) for r in cells if "threads" in r})
    header = [f"agent-steps/s (step / plant floor); {', '.join(threads) or 'threads: -'}", *(f"B={b}" for b in batches)]
    return _bench.markdown_table(header, lines, "l" + "r" * len(batches))


def _scale_notes(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per skipped or missing cell of the scale table (its reason)."""
    return [f"- {r['case']}: {_note(r)}" for r in rows if r["group"] == "scale" and r["side"] == "ours"
            and ("skipped" in r or "missing" in r)]


def _single_line(ours: dict[str, Any], floor: dict[str, Any] | None) -> list[str]:
    us = ours.get("us_per_agent_step")
    per_step = None if us is None else us * ours["n_agents"]
    return [f"single env (parallel API) N={ours['n_agents']}", _bench.fmt(per_step, 1), _bench.fmt(us, 2),
            _bench.fmt((floor or {}).get("us_per_agent_step"), 3), _distance(ours, floor), _threads_cell(ours)]


def _startup_line(row: dict[str, Any]) -> list[str]:
    note = _note(row)
    if "compiler" in row:
        note = row["compiler"]
    return [row["case"], _bench.fmt(row.get("seconds"), 3), _bench.fmt(row.get("import_s"), 3),
            _bench.fmt(row.get("first_step_s"), 3), note]


def _ratio_line(entry: dict[str, Any]) -> list[str]:
    sign = "<=" if entry.get("at_most") else ">="
    target = "-" if entry["target"] is None else f"{sign} {entry['target']:g}x"
    for key in ("missing", "skipped"):
        if key in entry:
            text = f"**missing: {entry[key]}**" if key == "missing" else f"skipped: {entry[key]}"
            return [entry["comparison"], "-", target, text]
    met = {True: "yes", False: "no", None: ""}[entry["meets_target"]]
    return [entry["comparison"], f"{entry['ratio']:.2f}x", target, met]


def markdown_report(result: dict[str, Any]) -> str:
    plan, rows = result["plan"], result["rows"]
    group = {g: [r for r in rows if r["group"] == g]
             for g in ("parallel", "batched", "split", "single", "sparse_fleet", "startup")}
    m = result["machine"]
    steps = plan["parallel_steps"], plan["batched_steps"] or "40960 // B"
    if plan["window_s"] > 0:
        loops = (f"each timed loop runs at least {plan['window_s']:g} s (steps per case from an untimed run of "
                 f"{steps[0]} parallel-API or {steps[1]} batched steps)")
    else:
        loops = f"{steps[0]} steps per parallel-API loop, {steps[1]} per batched loop"
    scale_loops = (f"median of {plan['scale_repeats']} repeats, each at least {plan['scale_window_s']:g} s"
                   if plan["scale_window_s"] > 0 else f"median of {plan['scale_repeats']} repeats")
    single = [(r, _find(group["single"], side="floor", n_agents=r["n_agents"]))
              for r in group["single"] if r["side"] == "ours"]
    parts = [
        "## auv-formation benchmark" + (" (--quick: tiny sizes, not for quoting)" if plan["quick"] else ""),
        "",
        f"- machine: {m['platform']}, Python {m['python']}, {m['cpus']} CPUs; numpy {m['numpy']}, numba "
        f"{m['numba']}, torch {m['torch']}, pettingzoo {m['pettingzoo']}",
        f"- peers: {'; '.join(f'{k}: {v}' for k, v in result['peers'].items())}",
        f"- median of {plan['repeats']} repeats, the cases of a comparison interleaved; {loops}",
        f"- threads: every batched comparison runs at {', '.join(map(str, plan['threads']))} thread(s) on each side "
        "(ours: numba's `set_num_threads`, VMAS: `torch.set_num_threads`); mpe2 is single-threaded numpy; our "
        "single env (one copy) runs on the calling thread alone; each row's count is read back after its loops",
        f"- machine load at start: {_bench.format_load(result['load']['start'])}",
        f"- machine load at end: {_bench.format_load(result['load']['end'])}",
        "",
        _bench.markdown_table(["case", "agent-steps/s", "µs / agent-step", "threads", "implementation"],
                              [_throughput_line(r) for r in group["parallel"] + group["batched"]], "lrrll"),
        "",
        _bench.markdown_table([" / ".join(r["case"] for r in group["split"]), "µs / step", "µs / agent-step", "share",
                               "note"],
                              [line for r in group["split"] for line in _split_lines(r)], "lrrrl"),
        "",
        f"Scale ({scale_loops}; each cell interleaved with the plant's RK4 alone over the same copies on the "
        "same threads, `scripts/_plant_floor.py`):",
        "",
        _scale_table(rows),
        *([""] + _scale_notes(rows) if _scale_notes(rows) else []),
        "",
        _bench.markdown_table(["single env", "µs / step", "µs / agent-step", "plant floor µs / agent-step",
                               "step / plant", "threads"], [_single_line(o, f) for o, f in single], "lrrrrl"),
        "",
        _bench.markdown_table(["sparse fleet: ring, consensus_substeps=degree (interleaved)", "agent-steps/s",
                               "µs / agent-step", "threads", "implementation"],
                              [_throughput_line(r) for r in group["sparse_fleet"]], "lrrll"),
        "",
        _bench.markdown_table(["start-up (fresh subprocess, median)", "total s", "import s", "first env + step s",
                               "note"], [_startup_line(r) for r in group["startup"]], "lrrrl"),
        "",
        _bench.markdown_table(["ratio per agent-step", "ratio", "target", "met"],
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
