"""The arrays the compiled step works on, grouped in four namedtuples the kernels read by field name.

* ``Params`` (P): constants of one configuration, shared by every copy (SI units).
* ``State`` (S): everything that evolves, copy-first ``(B, ...)``; one copy's slices are contiguous.
* ``Outputs`` (O): what the task layer computes each step (reference, errors, observation, reward, flags).
* ``Work`` (W): scratch per copy, or per chunk of copies (``core.chunks``), so a step allocates nothing.

All are plain arrays; ``snapshot()`` and :func:`restore` support the transactional step.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .channel import N_FIELDS, ChannelParams
from .chunks import n_chunks
from .consensus import substep_count
from .formation import formation_offsets
from .graph import adjacency_spans, comm_graph_matrix, leader_access_vector
from .info import N_COLUMNS
from .paths import BuiltinPath, leader_rate, make_path
from .task import REWARD_TERMS, message_template, observation_dim
from .vehicle import hydro_coefficients, mass_diagonal

if TYPE_CHECKING:
    from ..config import EnvConfig

__all__ = ["Outputs", "Params", "State", "Work", "build_path", "channel_params", "comm_graph_matrix",
           "leader_access_vector", "make_outputs", "make_params", "make_state", "make_work", "n_chunks", "restore"]


class Params(NamedTuple):
    dt: float  # control period (s)
    substeps: int  # plant RK4 steps per control period
    h_plant: float  # dt / substeps (s)
    gamma: float  # consensus gains (Eq. 16)
    beta: float
    eps: float
    n_sub_consensus: int  # consensus RK4 sub-steps per control period
    speed: float  # U_0 (m/s)
    path_kind: int
    path_prm: np.ndarray  # (4,)
    const_rate: float  # U_0 / |p'| on constant-speed paths (1/s), NaN otherwise
    offsets: np.ndarray  # (N, 3) designation vectors (m, m, rad)
    graph: np.ndarray  # (N, N) bool a_ij (receiver, sender)
    # (2, 2, N) int64, graph.adjacency_spans: receiver i's senders lie in range(spans[0, 0, i], spans[0, 1, i]),
    # sender j's receivers in range(spans[1, 0, j], spans[1, 1, j]). One array, not four: every per-copy unit that
    # takes P is passed its fields by value, and four more arrays made the batched N = 3 step about 9 % slower
    spans: np.ndarray
    access: np.ndarray  # (N,) float a_i0
    tau_pos: np.ndarray  # (3,) force per unit action for a >= 0 (N, N, N m)
    tau_neg: np.ndarray  # (3,) for a < 0
    action_dim: int
    m_diag: np.ndarray  # (3,) diag(M) without payload (kg, kg, kg m^2)
    rp2: float  # payload gyration radius^2 (m^2)
    hc: np.ndarray  # (9,) Table-6 force coefficients
    has_current: bool
    gauss_markov: bool
    gm_a: float  # exp(-dt / tau_c)
    gm_b: float  # sigma sqrt(1 - a^2) (m/s)
    ch_period: float  # s between broadcasts of one vehicle
    ch_range: float  # m (inf: unlimited)
    ch_distance_rule: bool
    ch_sound_speed: float  # m/s
    ch_latency: float  # s
    ch_loss: float  # packet loss probability p0
    ch_loss_grows: bool
    ch_offsets: np.ndarray  # (N,) s broadcast phases
    timeout: float  # s
    theta_rule: bool
    consensus_range: float
    n_obs: int  # observed neighbour slots K
    weights: np.ndarray  # (6,) reward weights, REWARD_TERMS order
    tracking_scale: float
    formation_scale: float
    safety_radius: float
    terminate_on_collision: bool
    divergence_bound: float
    max_cycles: int
    chunk_shift: int  # log2 of the copies per chunk of the batched step (core.chunks)


class State(NamedTuple):
    x: np.ndarray  # (B, 6 N) per vehicle x, y, psi, u, v, r
    cos_psi: np.ndarray  # (B, N) cos, sin of each heading psi (physics_chunk -> broadcast, observation)
    sin_psi: np.ndarray  # (B, N)
    theta: np.ndarray  # (B, N)
    theta0: np.ndarray  # (B,)
    theta0_dot: np.ndarray  # (B,) U_0 / |p'(theta_0)| (1/s)
    sender_rate: np.ndarray  # (B, N) the rate each vehicle broadcasts (1/s)
    t: np.ndarray  # (B,) s
    step: np.ndarray  # (B,) int64
    keys: np.ndarray  # (B,) uint64 episode keys
    dm: np.ndarray  # (B, N) payload (kg)
    minv: np.ndarray  # (B, N, 3)
    ev_time: np.ndarray  # (B, E) s (inf once applied)
    ev_agent: np.ndarray  # (B, E) int64
    ev_mass: np.ndarray  # (B, E) kg
    cur_mean: np.ndarray  # (B, 2) m/s
    cur_w: np.ndarray  # (B, 2) m/s
    action: np.ndarray  # (B, N, 3) applied normalised action
    prev_action: np.ndarray  # (B, N, 3)
    tau: np.ndarray  # (B, N, 3)
    table: np.ndarray  # (B, N, N, F) last received messages
    pending: np.ndarray  # (B, N sender, D, F)
    arrival: np.ndarray  # (B, N, N, D) s
    next_send: np.ndarray  # (B, N) s
    count: np.ndarray  # (B, N) int64
    cons: np.ndarray  # (B, N, 4) a0, s0, s1, deg
    valid: np.ndarray  # (B, N, N) bool
    age: np.ndarray  # (B, N, N) s
    n_heard: np.ndarray  # (B, N) int64
    xi: np.ndarray  # (B, N)
    theta_dot: np.ndarray  # (B, N)
    theta_ddot: np.ndarray  # (B, N)

    def snapshot(self) -> State:
        return State(*(a.copy() for a in self))


class Outputs(NamedTuple):
    obs: np.ndarray  # (B, N, D) float32
    reward: np.ndarray  # (B, N)
    costs: np.ndarray  # (B, N, 6) reward costs in [0, 1], REWARD_TERMS order
    terms: np.ndarray  # (B, N, 6) weighted terms -w c
    ref: np.ndarray  # (B, N, 9) eta_d, eta_d_dot, eta_d_ddot
    pos_error: np.ndarray
    heading_error: np.ndarray
    formation_error: np.ndarray
    min_distance: np.ndarray
    collision: np.ndarray  # (B, N) bool
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray
    diverged: np.ndarray
    nonfinite: np.ndarray
    messages: np.ndarray  # (B, N, N, 10) the infos' message table
    info: np.ndarray  # (B, N, core.info.N_COLUMNS) packed per-agent info fields

    def snapshot(self) -> Outputs:
        return Outputs(*(a.copy() for a in self))


RATE_MEMO_SLOTS = 4  # thetas per sender that physics.received_rate remembers


class Work(NamedTuple):
    """Scratch. The (C, ...) arrays are one per chunk of copies (index ``chunks.chunk_of``), used by one copy at a time
    within one unit (a chunk runs on one thread): they stay in cache instead of a cold row per copy (1 KB per
    copy at N = 3). The (B, ...) arrays carry values from one unit of a copy's step to a later one."""

    rk: np.ndarray  # (C, 5, 1) RK4 stages of the leader's theta_0 (the plant and consensus use rkc)
    d8: np.ndarray  # (C, 8) path derivatives
    leader: np.ndarray  # (C, 1)
    deg: np.ndarray  # (B, N)
    p: np.ndarray
    q: np.ndarray
    fire: np.ndarray  # (C, N) bool
    msg: np.ndarray  # (C, N, F - 1)
    key: np.ndarray  # (C, N)
    order: np.ndarray  # (C, K) int64
    feat: np.ndarray  # (C, D) float64
    ref9: np.ndarray  # (C, 9) one agent's reference (initial poses)
    slope: np.ndarray  # (B, N) d theta_dot / d xi of the consensus law (consensus law -> feed-forward)
    he_sin: np.ndarray  # (B, N) sin, cos of each heading error (task.task_chunk -> observation, reward)
    he_cos: np.ndarray  # (B, N)
    path_sin: np.ndarray  # (B, N) sin, cos of each theta's paths.path_angle (task.task_chunk -> reference)
    path_cos: np.ndarray  # (B, N)
    rkc: np.ndarray  # (C, 5, chunk 6 N) RK4 stages of a chunk's plant, and of its consensus
    plant: np.ndarray  # (C, chunk 14 N) a chunk's plant state, tau, 1/diag(M~), current, by component; after the
    # physics the task reuses it: the reference (task.chunk_reference: 9 N a copy), then the errors (task.errors: 6 N
    # a copy, and a copy alone of a large fleet 4 N + 1 more as the int64 strips of task.nearest_by_strips)
    blown: np.ndarray  # (B,) bool: the plant's step left PLANT_BOUND and was undone (physics -> termination)
    rate_memo: np.ndarray  # (C, N, 2, M) a cache of consensus_terms: each sender's last M thetas and nominal rates


def restore(target: State | Outputs, saved: State | Outputs) -> None:
    """Copy a ``snapshot()`` back into the arrays it was taken from."""
    for mine, theirs in zip(target, saved, strict=True):
        mine[...] = theirs


# ---------------------------------------------------------------------------------------------- builders
def build_path(cfg: EnvConfig) -> BuiltinPath:
    """The configured path object (spec §4)."""
    if isinstance(cfg.path, BuiltinPath):
        return cfg.path
    if not isinstance(cfg.path, str):
        raise TypeError(
            f"path must be one of the built-in names or a built-in Path instance (Circle, Sinusoid, StraightLine, "
            f"Lemniscate); the compiled core cannot step a {type(cfg.path).__name__}"
        )
    kwargs = {
        "circle": {"radius": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "sinusoid": {"amplitude": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "sinusoid_sin": {"amplitude": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "line": {"heading": cfg.line_heading},
        "lemniscate": {"scale": cfg.path_scale, "wavelength": cfg.path_wavelength},
    }[cfg.path]
    return make_path(cfg.path, **kwargs)  # type: ignore[return-value]


def channel_params(cfg: EnvConfig, graph: np.ndarray) -> ChannelParams:
    if cfg.comms == "perfect":
        return ChannelParams(
            period=cfg.dt, comm_range=np.inf, distance_rule=False, sound_speed=np.inf,
            latency=0.0, loss_prob=0.0, loss_grows_with_distance=False, graph=graph, stagger=False,
        )
    return ChannelParams(
        period=cfg.comm_period,
        comm_range=cfg.comm_range,
        distance_rule=cfg.comm_range_rule == "distance",
        sound_speed=cfg.sound_speed,
        latency=cfg.modem_latency,
        loss_prob=cfg.packet_loss,
        loss_grows_with_distance=cfg.packet_loss_model == "distance",
        graph=graph,
        stagger=cfg.comm_stagger,
    )


def make_params(cfg: EnvConfig, path: BuiltinPath, channel: ChannelParams, n_obs: int, chunk: int) -> Params:
    if chunk < 1 or chunk & (chunk - 1):
        raise ValueError(f"chunk must be a power of 2 (core.chunks.chunk_of shifts), got {chunk}")
    kind, prm = path.kernel_code()
    const_rate = float(leader_rate(path, np.zeros(1), cfg.leader_speed)[0][0]) if path.constant_speed else math.nan
    tau_pos, tau_neg = cfg.tau_scale()
    gm_a = math.exp(-cfg.dt / cfg.current_tau)
    weights = cfg.weights
    graph = np.ascontiguousarray(channel.graph & ~np.eye(cfg.n_agents, dtype=bool))
    return Params(
        dt=float(cfg.dt), substeps=int(cfg.substeps), h_plant=cfg.dt / cfg.substeps,
        gamma=float(cfg.consensus_gamma), beta=float(cfg.consensus_beta), eps=float(cfg.consensus_eps),
        n_sub_consensus=substep_count(cfg.consensus_substeps, graph, leader_access_vector(cfg), cfg.dt,
                                      cfg.consensus_gamma, cfg.consensus_beta, cfg.consensus_eps),
        speed=float(cfg.leader_speed), path_kind=int(kind), path_prm=prm, const_rate=const_rate,
        offsets=np.ascontiguousarray(formation_offsets(cfg.formation, cfg.n_agents, cfg.formation_spacing)),
        graph=graph, spans=np.ascontiguousarray(np.array([adjacency_spans(graph), adjacency_spans(graph.T)])),
        access=leader_access_vector(cfg).astype(float),
        tau_pos=np.asarray(tau_pos, float), tau_neg=np.asarray(tau_neg, float), action_dim=int(cfg.action_dim),
        m_diag=mass_diagonal(cfg.vehicle, 0.0), rp2=float(cfg.vehicle.payload_gyration_radius) ** 2,
        hc=hydro_coefficients(cfg.vehicle), has_current=cfg.current != "none",
        gauss_markov=cfg.current == "gauss_markov", gm_a=gm_a,
        gm_b=float(cfg.current_sigma) * math.sqrt(1.0 - gm_a * gm_a),
        ch_period=float(channel.period), ch_range=float(channel.comm_range),
        ch_distance_rule=bool(channel.distance_rule), ch_sound_speed=float(channel.sound_speed),
        ch_latency=float(channel.latency), ch_loss=float(channel.loss_prob),
        ch_loss_grows=bool(channel.loss_grows_with_distance), ch_offsets=channel.offsets(cfg.n_agents),
        timeout=float(cfg.message_timeout),
        theta_rule=cfg.comm_range_rule == "theta", consensus_range=float(cfg.consensus_range), n_obs=int(n_obs),
        weights=np.array([weights.get(k, 0.0) for k in REWARD_TERMS], dtype=float),
        tracking_scale=float(cfg.tracking_scale), formation_scale=float(cfg.formation_scale),
        safety_radius=float(cfg.safety_radius), terminate_on_collision=bool(cfg.terminate_on_collision),
        divergence_bound=float(cfg.divergence_bound), max_cycles=int(cfg.max_cycles),
        chunk_shift=int(chunk).bit_length() - 1,
    )


def make_state(b: int, n: int, n_events: int, depth: int) -> State:
    f = N_FIELDS
    return State(
        x=np.zeros((b, 6 * n)), cos_psi=np.zeros((b, n)), sin_psi=np.zeros((b, n)), theta=np.zeros((b, n)),
        theta0=np.zeros(b), theta0_dot=np.zeros(b), sender_rate=np.zeros((b, n)),
        t=np.zeros(b), step=np.zeros(b, dtype=np.int64), keys=np.zeros(b, dtype=np.uint64),
        dm=np.zeros((b, n)), minv=np.zeros((b, n, 3)), ev_time=np.full((b, n_events), np.inf),
        ev_agent=np.zeros((b, n_events), dtype=np.int64), ev_mass=np.zeros((b, n_events)),
        cur_mean=np.zeros((b, 2)), cur_w=np.zeros((b, 2)), action=np.zeros((b, n, 3)),
        prev_action=np.zeros((b, n, 3)), tau=np.zeros((b, n, 3)), table=np.zeros((b, n, n, f)),
        pending=np.zeros((b, n, depth, f)), arrival=np.full((b, n, n, depth), np.inf),
        next_send=np.zeros((b, n)), count=np.zeros((b, n), dtype=np.int64), cons=np.zeros((b, n, 4)),
        valid=np.zeros((b, n, n), dtype=bool), age=np.full((b, n, n), np.inf), n_heard=np.zeros((b, n), dtype=np.int64),
        xi=np.zeros((b, n)), theta_dot=np.zeros((b, n)), theta_ddot=np.zeros((b, n)),
    )


def make_outputs(b: int, n: int, obs_dim: int) -> Outputs:
    flag = np.zeros(b, dtype=bool)
    return Outputs(
        obs=np.zeros((b, n, obs_dim), dtype=np.float32), reward=np.zeros((b, n)), costs=np.zeros((b, n, 6)),
        terms=np.zeros((b, n, 6)),
        ref=np.zeros((b, n, 9)), pos_error=np.zeros((b, n)), heading_error=np.zeros((b, n)),
        formation_error=np.zeros((b, n)), min_distance=np.zeros((b, n)), collision=np.zeros((b, n), dtype=bool),
        terminated=flag.copy(), truncated=flag.copy(), diverged=flag.copy(), nonfinite=flag.copy(),
        messages=message_template((b, n, n, 10)), info=np.zeros((b, n, N_COLUMNS)),
    )


def make_work(b: int, n: int, n_obs: int, chunk: int) -> Work:
    c = n_chunks(b, chunk)
    return Work(
        rk=np.zeros((c, 5, 1)), d8=np.zeros((c, 8)), leader=np.zeros((c, 1)),
        deg=np.zeros((b, n)), p=np.zeros((b, n)), q=np.zeros((b, n)), fire=np.zeros((c, n), dtype=bool),
        msg=np.zeros((c, n, N_FIELDS - 1)), key=np.zeros((c, n)),
        order=np.zeros((c, max(n_obs, 1)), dtype=np.int64),
        feat=np.zeros((c, observation_dim(n_obs))), ref9=np.zeros((c, 9)), slope=np.zeros((b, n)),
        he_sin=np.zeros((b, n)), he_cos=np.zeros((b, n)),
        path_sin=np.zeros((b, n)), path_cos=np.zeros((b, n)), rkc=np.zeros((c, 5, chunk * 6 * n)),
        plant=np.zeros((c, chunk * 14 * n)), blown=np.zeros(b, dtype=bool),
        rate_memo=np.full((c, n, 2, RATE_MEMO_SLOTS), np.nan),
    )
