"""The batched formation simulator: one compiled code path for a single env (B = 1) and B copies.

``FormationSim(cfg, B)`` owns the arrays of ``core.state`` and steps them with one fused kernel. The copies
are cut into chunks of consecutive copies (``core.chunks``); per chunk it runs the physics
(``core.physics``: per copy, then the plant and consensus integrations of the whole chunk in one loop), then
per copy :func:`task.task_copy` and :func:`info.info_copy` (see those modules for the order of a step).
Chunks run in parallel over numba's threads (``prange``) from ``PARALLEL_MIN_BATCH`` copies on, as many as the
calling thread's ``numba.get_num_threads()``: the whole pool (``NUMBA_NUM_THREADS``) unless the caller set
fewer with ``numba.set_num_threads`` (until 0.6.5 the first batched step of each calling thread reset the count
to the whole pool, a leftover of 0.2.0's single env, which stepped on the pool cut to one thread). Below, and
in a process forked from one that had started GNU OpenMP, the same loop runs compiled without the thread
pool (``core.jit.njit_serial``: same chunks, same bits), so that a single env never starts a threading layer:
it works in forked children, in several threads at once and under spawn/forkserver
(``core.jit``, "process models"; ``docs/reliability.md`` has the measurements).

A task changes the compiled task layer without editing the simulator: ``task=`` a :class:`Task` (the core's
hook; users subclass the public ``auv_formation_env.Task``, which the envs bind to one). Its
``after_reset(sim, mask)`` and ``after_step(sim)`` run after the compiled layer (fused with the physics as
without a task) and may overwrite the reward and the flags, write their own observation into ``sim.task_obs``
(``obs_dim`` wide) and extra infos into ``sim.task_info``. ``evaluate(sim)``, overridden, replaces the
compiled layer instead (it then runs in Python after the physics; ``sim.default_task()`` computes the
built-in values). ``reward_fn`` (config) replaces the reward sum, before ``after_*``. If any of them raises or
returns something invalid, the step is rolled back: the simulator is exactly as before the call
(transactional step).

``out`` is a dict of (B, N, ...) arrays (views of the simulator's arrays: copy what you keep).
"""

from __future__ import annotations

import ctypes
import sys
import weakref
from typing import TYPE_CHECKING, Any, NamedTuple

import numba
import numpy as np

from . import channel, rng
from .chunks import chunk_bounds, chunk_of, chunk_size
from .current import initial_current
from .info import C_CURRENT, info_copy
from .jit import (
    announce_cold_start,
    njit,
    njit_kernel,
    njit_parallel,
    njit_serial,
    njit_unit,
    pool_usable,
    prange,
    unmanaged,
)
from .mathfn import sincos_array
from .paths import path_derivs, reference_from_derivs, wrap
from .physics import (
    consensus_state,
    finite_actions,
    physics_actions,
    physics_chunk,
    physics_head,
    physics_tail,
    sense_chunk,
)
from .state import (
    Outputs,
    Params,
    State,
    build_path,
    channel_params,
    comm_graph_matrix,
    leader_access_vector,
    make_outputs,
    make_params,
    make_state,
    make_work,
    restore,
)
from .task import MESSAGE_ROW_UNHEARD, REWARD_TERMS, observation_dim, task_chunk, task_copy
from .vehicle import inverse_mass

if TYPE_CHECKING:
    from ..config import EnvConfig

__all__ = ["PARALLEL_MIN_BATCH", "FormationSim", "NonFiniteActions", "Task", "build_path", "comm_graph_matrix",
           "leader_access_vector", "non_finite_message"]

PARALLEL_MIN_BATCH = 64  # copies from which a step spreads over numba's thread pool
_RENEWED = ("obs", "info")  # the outputs FormationSim.renew_outputs gives other arrays (and messages, laid out)
MAX_INIT_TRIES = 64  # rejection-sampling rounds for initial poses at least 2 safety radii apart
_INIT_STREAM = rng.STREAMS["init"]
_PAYLOAD_STREAM = rng.STREAMS["payload"]
_NU_DRAW_STEP = 10_000  # counter of the initial-speed draw (the pose draws use 0 .. MAX_INIT_TRIES - 1)


class NonFiniteActions(ValueError):
    """:meth:`FormationSim.step` refused actions holding a NaN or an inf, before any change. ``where``: the
    (copy, agent) pairs with a non-finite entry, a (K, 2) int array; the message names the first eight
    (:func:`non_finite_message`, with the agents as ``agent i``: the envs name them their own way)."""

    def __init__(self, action: np.ndarray) -> None:
        self.where = np.argwhere(~np.isfinite(action).all(axis=-1))
        super().__init__(non_finite_message(self.where, [f"agent {i}" for i in range(action.shape[-2])]))


def non_finite_message(where: np.ndarray, agent_names: list[str]) -> str:
    """The error for the non-finite actions at ``where``: rows (copy, agent), or (agent,) for one copy's
    actions, as ``np.argwhere`` gives them; the first eight named, the others counted."""
    bad = [f"copy {w[0]} {agent_names[w[1]]}" if len(w) == 2 else agent_names[w[0]] for w in where[:8]]
    more = f" and {len(where) - 8} more" if len(where) > 8 else ""
    return f"non-finite (NaN or inf) action for {', '.join(bad)}{more}; actions must be finite"


class ResetParams(NamedTuple):
    """Constants of the initial-state distribution (EnvConfig fields of the same names, SI units)."""

    theta_init: np.ndarray  # (N,) initial path parameters
    fixed_events: np.ndarray  # (K, 3) time s, agent, mass kg
    random_mass: float
    horizon: float  # max_cycles * dt (s)
    current_speed: float
    current_direction: float  # rad, NaN: random per episode
    current_sigma: float
    pos_noise: float
    heading_noise: float
    speed: float
    speed_noise: float
    min_separation: float  # 2 safety_radius (m)


# ---------------------------------------------------------------------------------------------- kernels
@njit_unit
def _step_chunk(P, S, O, W, lo: int, hi: int, action, with_task: bool, with_infos: bool, rk, plant) -> None:
    """Copies lo..hi-1's step: the physics (per copy, then the chunk's integrations at once, core.physics),
    then (unless a user task replaces it) the task layer and (``with_infos``) the infos."""
    physics_actions(P, S, lo, hi, action)
    for b in range(lo, hi):
        physics_head(P, S, W, b)
    physics_chunk(P, S, W, lo, hi, rk, plant)
    physics_tail(P, S, W, lo, hi)
    if with_task:
        task_chunk(P, S, O, W, lo, hi, with_infos)
        if with_infos:
            for b in range(lo, hi):
                info_copy(P, S, O, b)


def _step_loop(P, S, O, W, action, with_task: bool, with_infos: bool) -> bool:
    """One control step of every copy, chunk by chunk: the physics, then (unless a user task replaces it) the
    task layer, and the infos unless ``with_infos`` is False (:meth:`FormationSim.step`'s ``infos``). False,
    before any change, if an action is NaN or inf (:func:`physics.finite_actions`)."""
    if not finite_actions(action):
        return False
    n_copies = S.t.shape[0]
    for c in prange(W.rkc.shape[0]):
        lo, hi = chunk_bounds(P, c, n_copies)
        _step_chunk(P, S, O, W, lo, hi, action, with_task, with_infos, W.rkc[c], W.plant[c])
    return True


_step_copies = njit_parallel(_step_loop)
step_kernel_serial = njit_serial(_step_loop)  # below PARALLEL_MIN_BATCH copies: no thread pool (module docstring)


@njit_kernel
def step_kernel(P, S, O, W, action, with_task: bool, with_infos: bool) -> bool:
    """:func:`_step_loop` over numba's thread pool."""
    return _step_copies(unmanaged(P), unmanaged(S), unmanaged(O), unmanaged(W), unmanaged(action), with_task,
                        with_infos)


@njit_unit
def _initial_payload(P, R, S, b: int) -> None:
    n = S.dm.shape[1]
    k = R.fixed_events.shape[0]
    S.dm[b, :] = 0.0
    for e in range(k):
        S.ev_time[b, e] = R.fixed_events[e, 0]
        S.ev_agent[b, e] = np.int64(R.fixed_events[e, 1])
        S.ev_mass[b, e] = R.fixed_events[e, 2]
    if R.random_mass > 0.0:
        for i in range(n):
            S.ev_time[b, k + i] = rng.uniform_at(S.keys[b], 0, _PAYLOAD_STREAM, i) * R.horizon
            S.ev_agent[b, k + i] = i
            S.ev_mass[b, k + i] = (2.0 * rng.uniform_at(S.keys[b], 0, _PAYLOAD_STREAM, n + i) - 1.0) * R.random_mass
    inverse_mass(P.m_diag, P.rp2, S.dm[b], S.minv[b])


@njit
def _too_close(x, n: int, min_separation: float) -> bool:
    if n < 2 or min_separation <= 0.0:
        return False
    for i in range(n):
        for j in range(n):
            if i != j:
                dx, dy = x[6 * i] - x[6 * j], x[6 * i + 1] - x[6 * j + 1]
                if dx * dx + dy * dy < min_separation * min_separation:
                    return True
    return False


@njit_unit
def _initial_state(P, R, S, W, b: int, eta, nu) -> None:
    """Fixed poses/velocities where given (eta/nu of shape (N, 3)), else uniform around the slots."""
    n = S.theta.shape[1]
    c = chunk_of(P, b)  # the scratch of b's chunk
    x, key, d, ref = S.x[b], S.keys[b], W.d8[c], W.ref9[c]
    if eta.shape[0] == n:
        for i in range(n):
            for k in range(3):
                x[6 * i + k] = eta[i, k]
    else:
        for attempt in range(MAX_INIT_TRIES):
            for i in range(n):
                path_derivs(P.path_kind, P.path_prm, S.theta[b, i], d)
                off = P.offsets[i]
                reference_from_derivs(d, 0.0, 0.0, off[0], off[1], off[2], ref)
                radius = R.pos_noise * np.sqrt(rng.uniform_at(key, attempt, _INIT_STREAM, i))
                angle = 2.0 * np.pi * rng.uniform_at(key, attempt, _INIT_STREAM, n + i)
                x[6 * i] = ref[0] + radius * np.cos(angle)
                x[6 * i + 1] = ref[1] + radius * np.sin(angle)
                u = rng.uniform_at(key, attempt, _INIT_STREAM, 2 * n + i)
                x[6 * i + 2] = wrap(ref[2] + R.heading_noise * (2.0 * u - 1.0))
            if not _too_close(x, n, R.min_separation):
                break
    if nu.shape[0] == n:
        for i in range(n):
            for k in range(3):
                x[6 * i + 3 + k] = nu[i, k]
    else:
        for i in range(n):
            u = rng.uniform_at(key, _NU_DRAW_STEP, _INIT_STREAM, i)
            x[6 * i + 3] = R.speed + R.speed_noise * (2.0 * u - 1.0)
            x[6 * i + 4] = 0.0
            x[6 * i + 5] = 0.0


@njit_unit
def _reset_copy(P, R, S, O, W, b: int, eta, nu) -> None:
    n = S.theta.shape[1]
    S.t[b] = 0.0
    S.step[b] = 0
    S.theta0[b] = 0.0
    for i in range(n):
        S.theta[b, i] = R.theta_init[i]
    _initial_payload(P, R, S, b)
    if P.has_current:
        initial_current(S.keys[b], R.current_speed, R.current_direction, R.current_sigma, P.gauss_markov,
                        S.cur_mean[b], S.cur_w[b])
    else:
        S.cur_mean[b] = 0.0
        S.cur_w[b] = 0.0
    _initial_state(P, R, S, W, b, eta, nu)
    S.action[b] = 0.0
    W.blown[b] = False
    S.prev_action[b] = 0.0
    S.tau[b] = 0.0
    channel.reset(S.table[b], S.pending[b], S.arrival[b], S.next_send[b], S.count[b], 0.0, P.ch_offsets)
    sincos_array(S.x[b][2::6], S.sin_psi[b], S.cos_psi[b])
    sense_copy_rates(P, S, W, b)
    sense_chunk(P, S, W, b, b + 1)


@njit_unit
def sense_copy_rates(P, S, W, b: int) -> None:
    """The rate each vehicle broadcasts first: its consensus rate from the empty channel at reset."""
    consensus_state(P, S, W, b)
    for i in range(S.theta.shape[1]):
        S.sender_rate[b, i] = S.theta_dot[b, i]


@njit_unit
def _reset_one(P, R, S, O, W, b: int, eta, nu, with_task: bool) -> None:
    _reset_copy(P, R, S, O, W, b, eta, nu)
    if with_task:
        task_copy(P, S, O, W, b)
        info_copy(P, S, O, b)


def _reset_loop(P, R, S, O, W, mask, eta, nu, with_task: bool) -> None:
    """New episodes in the copies of ``mask``: initial state, first exchange, task layer."""
    n_copies = S.t.shape[0]
    for c in prange(W.rkc.shape[0]):  # by chunk: the copies of a chunk share its scratch (core.chunks)
        lo, hi = chunk_bounds(P, c, n_copies)
        for b in range(lo, hi):
            if mask[b]:
                _reset_one(P, R, S, O, W, b, eta, nu, with_task)


_reset_copies = njit_parallel(_reset_loop)
reset_kernel_serial = njit_serial(_reset_loop)


@njit_kernel
def reset_kernel(P, R, S, O, W, mask, eta, nu, with_task: bool) -> None:
    """:func:`_reset_loop` over numba's thread pool."""
    _reset_copies(unmanaged(P), unmanaged(R), unmanaged(S), unmanaged(O), unmanaged(W), unmanaged(mask),
                  unmanaged(eta), unmanaged(nu), with_task)


def entry_point(kernel: Any, args: tuple) -> Any:
    """The compiled ``kernel`` for the types of ``args``, callable without numba's dispatch.

    numba's dispatcher types every argument on every call: ~10 us for the core's namedtuples, three times
    the work of a B = 1 step. A simulator's arguments keep their types, so :meth:`FormationSim.step` resolves
    the overload once (compiling or loading it) and calls it directly. Under ``NUMBA_DISABLE_JIT`` the
    plain Python function.
    """
    if not isinstance(kernel, numba.core.dispatcher.Dispatcher):
        return kernel
    return kernel.compile(tuple(numba.typeof(a) for a in args))


def _plain_array(a: np.ndarray, ndim: int) -> bool:
    """``a`` (C-contiguous float64 already) has the type the resolved step kernel was compiled for."""
    return a.ndim == ndim and a.flags.writeable and a.flags.aligned


_M_TOP_PAD = -2  # glibc mallopt parameters
_M_MMAP_THRESHOLD = -3
_MAX_MMAP_THRESHOLD = 32 * 2**20  # glibc's upper limit on 64-bit systems
_HEAP = {"pad": 0, "mmap_threshold": 0}  # what this module last asked glibc for (bytes)


def keep_heap_pages(nbytes: int, largest: int) -> None:
    """Ask glibc to keep ``nbytes`` of freed memory with the process, and to serve blocks of up to ``largest``
    bytes from its heap instead of fresh ``mmap`` pages.

    A batched env hands out fresh arrays of its outputs every step (the vector env's ``copy=True``): about
    2.4 MB at B = 1024, N = 3, the largest the 1.2 MB of packed infos. glibc gives the freed top of its heap
    back to the OS as soon as it exceeds about twice the largest block freed so far, so every step faulted
    the same pages back in (562 minor faults, 0.7 ms of a 4 ms step at B = 1024; 40 % of the step at
    B = 4096): ``M_TOP_PAD`` keeps that much memory. Setting it also freezes glibc's mmap threshold (the
    size from which a block gets its own fresh pages, normally raised to the largest block freed), so blocks
    above the threshold of the moment, 2-5 MB at B = 4096, were mapped and faulted in anew on every step
    (930 faults, 2 ms of system time per step): ``M_MMAP_THRESHOLD`` goes above ``largest`` (at most glibc's
    32 MiB). Only raises either setting; nothing else changes; other C libraries are left alone.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return
    threshold = min(2 * int(largest), _MAX_MMAP_THRESHOLD)
    if threshold > _HEAP["mmap_threshold"] and mallopt(_M_MMAP_THRESHOLD, threshold) == 1:
        _HEAP["mmap_threshold"] = threshold
    if nbytes > _HEAP["pad"] and mallopt(_M_TOP_PAD, min(int(nbytes), 2**30)) == 1:
        _HEAP["pad"] = int(nbytes)


@njit_kernel
def task_kernel(P, S, O, W) -> None:
    task_chunk(unmanaged(P), unmanaged(S), unmanaged(O), unmanaged(W), 0, S.t.shape[0], True)


def _fill_loop(rows, row) -> None:
    """Every row of ``rows`` (R, K) set to ``row`` (K,), the rows spread over the caller's numba threads: the
    unheard pairs of a sparse graph's renewed message table (:meth:`FormationSim._renewed_messages`). A fill of
    fresh memory is bound by its bandwidth, which two cores share: 15 ms on two threads against 25 ms on one for
    the ring's 335 MB at N = 256, B = 64."""
    for r in prange(rows.shape[0]):
        for k in range(row.shape[0]):
            rows[r, k] = row[k]


_fill_rows = njit_parallel(_fill_loop)


@njit_kernel
def fill_kernel(rows, row) -> None:
    """:func:`_fill_loop` over numba's thread pool."""
    _fill_rows(unmanaged(rows), unmanaged(row))


@njit_kernel
def info_kernel(P, S, O) -> None:
    pu, su, ou = unmanaged(P), unmanaged(S), unmanaged(O)
    for b in range(su.t.shape[0]):
        info_copy(pu, su, ou, b)


# ---------------------------------------------------------------------------------------------- task
class Task:
    """The simulator's hook around its compiled task layer (reference, observation, reward, termination of
    ``core.task``). Users subclass the public ``auv_formation_env.Task``; the envs bind it to one of these.

    Each method that a subclass overrides is detected by comparing it with this class's:

    * :meth:`after_reset` and :meth:`after_step` run after the compiled layer, which stays fused with the
      physics. They may overwrite ``sim.outputs.reward``, ``.terminated`` and ``.truncated``, write their own
      observation into ``sim.task_obs`` (present when :attr:`obs_dim` is set; it then is ``out["obs"]``) and
      extra infos into ``sim.task_info``.
    * :meth:`evaluate` replaces the compiled layer: the kernel runs the physics alone and ``evaluate(sim)``
      fills ``sim.outputs`` (``sim.default_task()`` computes the built-in values first).
    """

    obs_dim: int | None = None  # width of sim.task_obs, the observation the hooks write; None: none

    @property
    def compiled(self) -> bool:
        """The compiled task layer runs fused with the physics (``evaluate`` is not overridden)."""
        return type(self).evaluate is Task.evaluate

    @property
    def hooked(self) -> bool:
        """``after_reset`` or ``after_step`` is overridden (the step then snapshots the simulator)."""
        cls = type(self)
        return cls.after_reset is not Task.after_reset or cls.after_step is not Task.after_step

    def evaluate(self, sim: FormationSim) -> None:
        sim.default_task()

    def after_reset(self, sim: FormationSim, mask: np.ndarray) -> None:
        """After the new episodes of the copies in ``mask`` (B,) bool have their compiled task values."""

    def after_step(self, sim: FormationSim) -> None:
        """After every copy's step has its compiled task values (and ``reward_fn``'s reward)."""


# ---------------------------------------------------------------------------------------------- simulator
class FormationSim:
    """B copies of an N-AUV formation scenario, stepped in lock-step."""

    def __init__(self, cfg: EnvConfig, n_batch: int = 1, task: Task | None = None) -> None:
        if not isinstance(n_batch, (int, np.integer)) or isinstance(n_batch, bool) or n_batch < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {n_batch!r}")
        self.cfg = cfg
        self.B, self.N = int(n_batch), cfg.n_agents
        self.A = cfg.action_dim
        self.task = Task() if task is None else task
        self.compiled = bool(self.task.compiled)
        self.hooked = bool(getattr(self.task, "hooked", False))
        # user code runs in a step or reset: snapshot what it may leave half-written, for the rollback
        self.guarded = not self.compiled or self.hooked or cfg.reward_fn is not None
        obs_dim = getattr(self.task, "obs_dim", None)
        self.task_obs: np.ndarray | None = None  # the hooks' observation, out["obs"] where present
        if obs_dim is not None:
            self.task_obs = np.zeros((self.B, self.N, int(obs_dim)), dtype=np.float32)
        self.task_info: dict[str, np.ndarray] = {}  # the hooks' extra infos, (B, N, ...) arrays
        self.path = build_path(cfg)
        self.graph = comm_graph_matrix(cfg)
        self.access = leader_access_vector(cfg)
        self.channel_params = channel_params(cfg, self.graph)
        self.n_obs = cfg.n_neighbors_observed
        chunk = chunk_size(self.B, numba.config.NUMBA_NUM_THREADS)
        self.params: Params = make_params(cfg, self.path, self.channel_params, self.n_obs, chunk)
        self.offsets = self.params.offsets
        cols = np.arange(self.N)
        hear_lo, hear_hi = self.params.spans[0]
        self._unheard = np.nonzero((cols[None, :] < hear_lo[:, None]) | (cols[None, :] >= hear_hi[:, None]))
        self._unheard_row = np.tile(MESSAGE_ROW_UNHEARD, self.N)  # (10 N,) a receiver's row of unheard pairs
        self.reset_params = self._reset_params()
        n_events = len(cfg.payload_events) + (self.N if cfg.payload_random_mass > 0 else 0)
        self.state: State = make_state(self.B, self.N, n_events, self.channel_params.depth)
        self.outputs: Outputs = make_outputs(self.B, self.N, observation_dim(self.n_obs))
        self.work = make_work(self.B, self.N, self.n_obs, chunk)
        self.serial = self.B < PARALLEL_MIN_BATCH
        announce_cold_start((step_kernel_serial, reset_kernel_serial) if self.serial else
                            (step_kernel, reset_kernel, fill_kernel))
        if not self.serial:  # the per-step fresh output arrays of a batched env, twice (keep_heap_pages)
            keep_heap_pages(2 * sum(a.nbytes for a in self.outputs), max(a.nbytes for a in self.outputs))
        self.seeds = np.zeros(self.B, dtype=np.uint64)
        self.episode = np.full(self.B, -1, dtype=np.int64)
        self._no_pose = np.zeros((0, 3))
        self._step_entry: Any = None  # step_kernel resolved for this simulator's argument types (entry_point)
        self._spares: dict[str, np.ndarray] = {}  # each renewed output's retired array (_spare_or_new)
        self.out: dict[str, Any] = self._views()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["out"]  # views: rebuilt on the unpickled arrays
        state["_step_entry"] = None  # compiled code: resolved again on the first step
        state["_spares"] = {}  # retired arrays: nothing to carry over
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.out = self._views()

    # ------------------------------------------------------------------ views of the state
    @property
    def x(self) -> np.ndarray:
        """(6, B, N) component-first fleet state (a copy)."""
        return self.state.x.reshape(self.B, self.N, 6).transpose(2, 0, 1).copy()

    @property
    def t(self) -> np.ndarray:
        return self.state.t

    @property
    def theta0(self) -> np.ndarray:
        """(B,) the virtual leader's path parameter."""
        return self.state.theta0

    @property
    def step_count(self) -> np.ndarray:
        return self.state.step

    def true_current(self) -> np.ndarray:
        """(B, 2) every copy's true earth-frame current over the last step (m/s; zero without a current) from the
        state: the sum ``info.info_copy`` writes into ``truth_current`` and the plant feels, also after a step
        with ``infos=False``."""
        if not self.params.has_current:
            return np.zeros((self.B, 2))
        return self.state.cur_mean + self.state.cur_w

    @property
    def keys(self) -> np.ndarray:
        return self.state.keys

    @property
    def channel(self) -> _ChannelView:
        return _ChannelView(self)

    def messages(self) -> np.ndarray:
        """(B, N receiver, N sender, 10) last received messages (``infos["messages"]`` layout)."""
        return self.outputs.messages

    def _reset_params(self) -> ResetParams:
        c = self.cfg
        events = np.array([[float(t), float(a), float(m)] for t, a, m in c.payload_events]).reshape(-1, 3)
        return ResetParams(
            theta_init=self._initial_theta(), fixed_events=events, random_mass=float(c.payload_random_mass),
            horizon=float(c.max_cycles * c.dt), current_speed=float(c.current_speed),
            current_direction=np.nan if c.current_direction is None else float(c.current_direction),
            current_sigma=float(c.current_sigma), pos_noise=float(c.init_pos_noise),
            heading_noise=float(c.init_heading_noise), speed=float(c.init_speed),
            speed_noise=float(c.init_speed_noise), min_separation=2.0 * float(c.safety_radius),
        )

    def _initial_theta(self) -> np.ndarray:
        """theta_i(0): the spec's steady initialisation theta_0 - xi* (L + A_0)^-1 1, or zero (§3.4)."""
        from .consensus import steady_lag
        from .paths import leader_rate

        if self.cfg.theta_init == "zero":
            return np.zeros(self.N)
        c = self.cfg
        rate0 = leader_rate(self.path, np.zeros(1), c.leader_speed)[0][0]
        xi_star = float(steady_lag(rate0, c.consensus_gamma, c.consensus_beta, c.consensus_eps))
        lap = np.diag(self.graph.sum(1)) - self.graph.astype(float) + np.diag(self.access.astype(float))
        lag = np.linalg.lstsq(lap, np.ones(self.N), rcond=None)[0] * xi_star
        return -lag

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        mask: np.ndarray | None = None,
        seeds: np.ndarray | None = None,
        eta: np.ndarray | None = None,
        nu: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """Start new episodes in the copies of ``mask`` (default all).

        ``seeds`` (B,) int: reseed those copies (episode counter back to 0); None continues each copy's
        seed with the next episode (a never-seeded copy draws its seed from OS entropy). ``eta``/``nu``
        (N, 3): fixed initial poses / body velocities for these copies (else the config's, else random).
        With a task or ``reward_fn``, a reset that fails restores the simulator as it was.
        """
        m = np.ones(self.B, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        before = (self._snapshot(), self.seeds.copy(), self.episode.copy(), self.task_info) if self.guarded else None
        try:
            self._reset(m, seeds, eta, nu)
        except BaseException:
            if before is not None:
                self._restore(before[0])
                self.seeds[...], self.episode[...], self.task_info = before[1], before[2], before[3]
            raise
        return self.out

    def _reset(self, m: np.ndarray, seeds: np.ndarray | None, eta: np.ndarray | None, nu: np.ndarray | None) -> None:
        if seeds is not None:
            self.seeds[m] = np.asarray(seeds, dtype=np.uint64)[m]
            self.episode[m] = 0
        else:
            fresh = m & (self.episode < 0)
            if fresh.any():
                self.seeds[fresh] = np.random.SeedSequence().generate_state(int(fresh.sum()), dtype=np.uint64)
            self.episode[m] += 1
        self.state.keys[m] = rng.episode_keys(self.seeds[m], self.episode[m])
        c = self.cfg
        eta = self._pose(eta if eta is not None else c.init_eta)
        nu = self._pose(nu if nu is not None else c.init_nu)
        kernel = reset_kernel_serial if self._serial_now() else reset_kernel
        kernel(self.params, self.reset_params, self.state, self.outputs, self.work, m, eta, nu, self.compiled)
        if not self.compiled:
            self.task.evaluate(self)
            info_kernel(self.params, self.state, self.outputs)
        self._finish()
        if self.hooked:
            self.task.after_reset(self, m)

    def _pose(self, value: Any) -> np.ndarray:
        return self._no_pose if value is None else np.ascontiguousarray(np.asarray(value, dtype=float))

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray, renew_outputs: bool = False, infos: bool = True) -> dict[str, Any]:
        """Advance every copy by one control period under ``action`` (B, N, A), normalised to [-1, 1].

        An action with a NaN or inf is refused by the kernel before it changes anything
        (:class:`NonFiniteActions`, naming the copies and agents); out-of-range actions are clipped here. If
        the task or ``reward_fn`` fails, the simulator is restored and the error re-raised. ``renew_outputs``:
        write the observations (``task_obs`` too), the packed infos and the message tables into other arrays
        (:meth:`renew_outputs`).

        ``infos=False`` (0.6.4) skips the infos: the step writes neither the packed info rows nor the message
        tables (``outputs.info``, ``outputs.messages``; in ``out``: ``info``, ``messages``, ``truth_current``),
        which keep what the last step or reset that wrote them left, and ``renew_outputs`` renews the
        observations alone. Everything else (the state, observations, rewards, costs, flags) is the same bits as
        with the infos (``tests/test_vector.py``): a consumer that reads no infos (the native TorchRL env without
        ``info_keys``) saves their cost. A user task's ``after_step`` then sees those stale infos.
        """
        a = np.ascontiguousarray(action, dtype=np.float64)
        before = self._snapshot() if self.guarded else None
        previous = (self.outputs, self.task_obs, self.task_info)
        infos = bool(infos)
        if renew_outputs:  # evaluate need not write every row: it then starts from the old values
            self.renew_outputs(keep=None if self.compiled else np.ones(self.B, dtype=bool), infos=infos)
        try:
            kernel = step_kernel_serial if self._serial_now() else step_kernel
            args = (self.params, self.state, self.outputs, self.work, a, self.compiled, infos)
            if not _plain_array(a, 3):
                stepped = kernel(*args)
            else:
                if self._step_entry is None or self._step_entry[0] is not kernel:
                    self._step_entry = (kernel, entry_point(kernel, args))
                stepped = self._step_entry[1](*args)
            if not stepped:
                raise NonFiniteActions(a)
            if not self.compiled:
                self.task.evaluate(self)
                if infos:
                    info_kernel(self.params, self.state, self.outputs)
            self._finish()
            if self.hooked:
                self.task.after_step(self)
        except BaseException:
            self.task_obs, self.task_info = previous[1], previous[2]
            self._use_outputs(previous[0])
            if before is not None:
                self._restore(before)
            raise
        return self.out

    def _snapshot(self) -> tuple[State, Outputs, np.ndarray | None]:
        """Copies of everything a step writes (for :meth:`_restore`)."""
        task_obs = None if self.task_obs is None else self.task_obs.copy()
        return self.state.snapshot(), self.outputs.snapshot(), task_obs

    def _restore(self, saved: tuple[State, Outputs, np.ndarray | None]) -> None:
        """Write a :meth:`_snapshot` back into the arrays in use."""
        restore(self.state, saved[0])
        restore(self.outputs, saved[1])
        if saved[2] is not None:
            self.task_obs[...] = saved[2]

    def _serial_now(self) -> bool:
        """Step on the calling thread alone: below ``PARALLEL_MIN_BATCH`` copies, or in a forked child whose
        parent had started GNU OpenMP (``core.jit.pool_usable``)."""
        return self.serial or not pool_usable()

    def renew_outputs(self, keep: np.ndarray | None = None, infos: bool = True) -> None:
        """Give ``outputs.obs``, ``outputs.info`` and ``outputs.messages`` (and their views in ``out``) other
        arrays, so that the old ones can be handed out without a copy: the simulator never writes them again
        while anything outside it holds them (:meth:`_spare_or_new`: a new array, or one nothing holds).

        Every step of the compiled task writes every row of the three (of ``messages`` each receiver's span of
        senders: the other pairs are laid out here, :meth:`_renewed_messages`); ``keep`` (B,) bool copies those
        copies' rows over (for a reset of the other copies, which writes only theirs). Without ``keep`` the new
        arrays hold garbage until the next step. ``infos=False``: the observations alone (for a step without
        the infos, :meth:`step`).
        """
        o = self.outputs
        new = {k: self._renewed(k, getattr(o, k), keep) for k in (_RENEWED if infos else ("obs",))}
        if infos:
            new["messages"] = self._renewed_messages(keep)
        if self.task_obs is not None:
            self.task_obs = self._renewed("task_obs", self.task_obs, keep)
        self._use_outputs(o._replace(**new))

    def _renewed(self, name: str, a: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
        """The array that takes over from ``a`` (output ``name``), holding ``a``'s rows of ``keep`` (B,) bool
        (garbage elsewhere; all garbage without ``keep``): :meth:`_spare_or_new`."""
        new = self._spare_or_new(name, a)
        if keep is not None:
            new[keep] = a[keep]
        return new

    def _spare_or_new(self, name: str, a: np.ndarray) -> np.ndarray:
        """An array like ``a`` to write output ``name`` into from now on, and ``a`` retired (0.6.6).

        The one that output's renewal before this retired, if nothing outside the simulator holds it any more
        (:func:`_unshared`: no name, view, buffer, tensor or weak reference, so no program can see what is
        written into it), else a new one. In a loop that keeps only the latest step's outputs, each renewal
        writes into the arrays of two steps ago, as the arrays handed out are never written again: an array of
        over 32 MiB (glibc's largest ``keep_heap_pages`` threshold) otherwise came as fresh pages on every
        step, each faulted in and zeroed (the large fleets' message tables: 335 MB at B = 64, N = 256)."""
        reused = name in self._spares and _unshared(self._spares, name)  # no local name for it before the count
        new = self._spares[name] if reused else np.empty_like(a)
        self._spares[name] = a
        return new

    def _renewed_messages(self, keep: np.ndarray | None) -> np.ndarray:
        """The (B, N, N, 10) message table that takes over (:meth:`_spare_or_new`): the rows of ``keep`` copied
        over (:meth:`_renewed`), and the pairs that no step writes (``task.message_table`` writes each receiver's
        span of senders, ``Params.spans``) set to ``task.MESSAGE_ROW_UNHEARD``: one pair a copy at each end of the
        complete graph's diagonal, most of a sparse graph's (then one plain fill before the kept rows, 1.5x as
        fast as a masked copy, from a receiver's whole row of unheard pairs, so that the inner loop runs over
        10 N contiguous floats; on the pool's threads in a batched simulator, :func:`fill_kernel`)."""
        rows, senders = self._unheard
        if 2 * rows.size <= self.N * self.N:
            messages = self._renewed("messages", self.outputs.messages, keep)
            if rows.size:
                messages[:, rows, senders] = MESSAGE_ROW_UNHEARD
            return messages
        messages = self._spare_or_new("messages", self.outputs.messages)
        receivers = messages.reshape(self.B * self.N, -1)  # a receiver's row of pairs: 1.4x as fast as (10,) rows
        if self._serial_now():
            receivers[...] = self._unheard_row
        else:
            fill_kernel(receivers, self._unheard_row)
        if keep is not None:
            messages[keep] = self.outputs.messages[keep]
        return messages

    def _use_outputs(self, outputs: Outputs) -> None:
        self.outputs = outputs
        self.out.update(obs=outputs.obs if self.task_obs is None else self.task_obs, default_obs=outputs.obs,
                        info=outputs.info, messages=outputs.messages,
                        truth_current=outputs.info[:, 0, C_CURRENT:C_CURRENT + 2])

    def default_task(self) -> None:
        """Run the compiled task layer over every copy (for a user Task that starts from the defaults)."""
        task_kernel(self.params, self.state, self.outputs, self.work)

    # ------------------------------------------------------------------ outputs
    def _finish(self) -> None:
        """Apply ``reward_fn`` (if any); ``out`` (views of the simulator's arrays) is then current."""
        if self.cfg.reward_fn is not None:
            self.outputs.reward[...] = self._user_reward()

    def _views(self) -> dict[str, Any]:
        """The ``out`` dict: named (B, N, ...) views of the state and outputs, built once. ``obs`` is the task's
        observation (``task_obs``) where it has one, ``default_obs`` always the compiled layout."""
        o, s = self.outputs, self.state
        x = s.x.reshape(self.B, self.N, 6)
        return {
            "obs": o.obs if self.task_obs is None else self.task_obs, "default_obs": o.obs,
            "reward": o.reward, "terminated": o.terminated, "truncated": o.truncated,
            "eta": x[..., 0:3], "nu": x[..., 3:6],
            "eta_d": o.ref[..., 0:3], "eta_d_dot": o.ref[..., 3:6], "eta_d_ddot": o.ref[..., 6:9],
            "theta": s.theta, "theta_dot": s.theta_dot, "theta_ddot": s.theta_ddot,
            "tau": s.tau, "action": s.action, "pos_error": o.pos_error, "heading_error": o.heading_error,
            "formation_error": o.formation_error, "consensus_error": s.xi, "n_heard": s.n_heard,
            "min_distance": o.min_distance, "collision": o.collision, "diverged": o.diverged,
            "nonfinite": o.nonfinite, "t": s.t, "terms": {name: o.terms[..., k] for k, name in enumerate(REWARD_TERMS)},
            "messages": o.messages, "info": o.info, "truth_payload": s.dm,
            "truth_current": o.info[:, 0, C_CURRENT:C_CURRENT + 2], "truth_theta0": s.theta0,
        }

    def _user_reward(self) -> np.ndarray:
        o = self.outputs
        ctx: dict[str, np.ndarray] = {f"cost_{k}": o.costs[..., j] for j, k in enumerate(REWARD_TERMS)}
        ctx.update({
            "pos_error": o.pos_error, "heading_error": o.heading_error, "formation_error": o.formation_error,
            "min_distance": o.min_distance, "action": self.state.action, "prev_action": self.state.prev_action,
        })
        r = np.asarray(self.cfg.reward_fn(ctx), dtype=float)
        if r.shape != (self.B, self.N) or not np.all(np.isfinite(r)):
            raise ValueError(f"reward_fn must return a finite array of shape {(self.B, self.N)} (batch, agents), "
                             f"got shape {r.shape}")
        return r


def _references(holder: dict[str, np.ndarray], name: str) -> int:
    """The reference count of ``holder[name]`` as seen from here (:data:`_ALONE` calibrates it)."""
    return sys.getrefcount(holder[name])


_ALONE = _references({"a": np.empty(1)}, "a")  # the count of an array that only a dict holds


def _unshared(holder: dict[str, np.ndarray], name: str) -> bool:
    """Whether ``holder[name]`` is held by ``holder`` alone: no other name, container, view (a NumPy view holds
    its base), buffer (``memoryview``, ``np.frombuffer``), tensor (``torch.from_numpy``, DLPack) or weak
    reference. Only a raw address (``ctypes``, ``__array_interface__``) escapes the count, as it escapes the
    freeing of any NumPy array."""
    return _references(holder, name) == _ALONE and weakref.getweakrefcount(holder[name]) == 0


class _ChannelView:
    """The ``sim.channel`` attributes the renderer and adapters read: ``p``, ``table`` (F, B, N, N)."""

    def __init__(self, sim: FormationSim) -> None:
        self.p = sim.channel_params
        self.table = sim.state.table.transpose(3, 0, 1, 2)
        self._sim = sim

    def messages(self, t: np.ndarray, timeout: float) -> np.ndarray:
        return self._sim.outputs.messages
