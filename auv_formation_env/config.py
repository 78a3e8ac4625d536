"""Frozen configuration of ``auv_formation_v0`` and the scenario presets (pure Python, no PettingZoo).

Every keyword of ``auv_formation_v0.env()/parallel_env()/raw_env()`` and of the batched
``vector.AUVFormationVectorEnv`` is a field of :class:`EnvConfig`. :func:`make_config` applies a scenario
preset first and the explicit keywords on top; an unknown keyword raises ``TypeError`` listing the
allowed ones (closest spellings first), and a value of the wrong type or out of range raises
``TypeError``/``ValueError`` naming the field and its allowed values; a misspelt name (``path="circel"``)
gets the closest valid spellings.

Beyond types and ranges the validator checks what the model can represent (see ``_validate``): the total
mass stays positive through every payload event; the consensus sub-steps per control step and the
acoustic channel's message buffers stay bounded; the plant's RK4 step is stable for the configured speeds,
currents and payloads (:func:`max_stable_plant_step`); every accepted configuration gives finite
observations from ``reset``. A rejected call changes nothing (the config is frozen).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .core.channel import N_FIELDS, UNLIMITED_RANGE_FOR_BUFFER, buffer_depth
from .core.consensus import SUBSTEP_RULES, consensus_substeps, degree_bound, substep_count
from .core.formation import FORMATION_SHAPES, formation_offsets
from .core.graph import comm_graph_matrix, leader_access_vector
from .core.paths import PATH_NAMES, BuiltinPath, Path
from .core.task import REWARD_TERMS  # defined with the reward it names; re-exported here
from .core.vehicle import VehicleParams
from .errors import close_matches

__all__ = [
    "ACTION_MODES",
    "REWARD_TERMS",
    "SCENARIOS",
    "EnvConfig",
    "channel_buffer_bytes",
    "consensus_substep_count",
    "make_config",
    "max_stable_plant_step",
    "message_buffer_depth",
    "payload_mass_range",
    "plant_fastest_mode",
    "speed_envelope",
    "steady_lag_bound",
]

ACTION_MODES = ("force", "thrust_yaw")
DEFAULT_REWARD_WEIGHTS = {
    "tracking": 1.0,
    "heading": 0.2,
    "formation": 0.5,
    "effort": 0.05,
    "rate": 0.05,
    "collision": 5.0,
}
UNLIMITED_TAU = 1.0e6  # N (N m): action scale when actuator_limits=False ("effectively unlimited"); max |tau|
RENDER_CAMERAS = ("path", "fleet")
RENDER_MODES = ("human", "rgb_array")
MAX_AGENTS = 256
MAX_SUBSTEPS = 1000
MAX_SPEED = 10.0  # m/s: leader, initial and relative speeds (an AUV's terminal speed is 2.66 m/s)
MAX_YAW_RATE = 5.0  # rad/s, initial yaw rate
MIN_CONSENSUS_EPS = 1e-9  # theta units: keeps 1 / consensus_eps finite (the sub-step bound usually binds first)
MAX_CONSENSUS_SUBSTEPS = 10_000  # consensus RK4 sub-steps per control step
MAX_CONSENSUS_LAG = 1.0e4  # theta units: largest steady lag of a follower behind the leader
MIN_COMM_PERIOD = 1e-3  # s: an acoustic modem sends at most ~1000 packets/s (and the schedule stays finite)
MAX_MESSAGE_TIMEOUT = 1.0e6  # s: finite, or messages never received (age inf) would count as valid
MAX_PAYLOAD_MASS = 1.0e4  # kg, per event and for payload_random_mass
MAX_PAYLOAD_EVENTS = 1000
MAX_WEIGHT = 1.0e6  # largest reward weight
# Acoustic channel buffers (core/channel.py), float64: per sender and slot the message fields (N_FIELDS), per
# (receiver, sender) pair and slot an arrival time; sized for BUFFER_RANGE_WHEN_UNLIMITED when comm_range is inf.
CHANNEL_BYTES_PER_MESSAGE = N_FIELDS * 8
CHANNEL_BYTES_PER_ARRIVAL = 8
BUFFER_RANGE_WHEN_UNLIMITED = UNLIMITED_RANGE_FOR_BUFFER  # m
MAX_CHANNEL_BUFFER_BYTES = 64 * 2**20  # per env copy (a vector env holds num_envs of them)
# Plant integrator (see max_stable_plant_step): RK4 is stable inside the left half-disc |lambda h| <= 2.6;
# PLANT_MARGIN keeps the fastest linearised mode a safety factor inside it. MAX_PLANT_STEP caps h anyway.
RK4_DISC_RADIUS = 2.6
PLANT_MARGIN = 0.8
MAX_PLANT_STEP = 1.0  # s
# Relative speed envelope with actuator_limits=False (surge m/s, sway m/s, yaw rad/s), where the actuators
# could reach 168 m/s: the paper presets' SMC / ASMC / passivity baselines (paper and tuned gains, 600 s)
# peak at 3.6 m/s, 5.5 m/s and 0.50 rad/s; the caps add a margin. A controller that drives the vehicle
# faster than this with unlimited forces is outside the validated envelope.
UNLIMITED_SPEED_CAP = (6.0, 6.0, 0.6)


@dataclass(frozen=True)
class EnvConfig:
    """All settings of one AUV-formation environment. Units: SI (m, s, rad, kg, N, N m)."""

    # fleet, time ---------------------------------------------------------------------------------
    n_agents: int = 3
    dt: float = 0.5  # control period (s); the action is held over it
    substeps: int = 1  # RK4 steps of the plant per control period
    max_cycles: int = 1000  # truncation horizon (control steps)
    scenario: str = "default"
    # path and leader (spec §3.1, §4) -------------------------------------------------------------
    path: str | Path = "circle"
    path_scale: float = 100.0  # circle radius / sinusoid amplitude / lemniscate size A (m)
    path_wavelength: float = 625.0  # theta units per lap / period (k = 2 pi / wavelength)
    line_heading: float = 0.0  # straight line direction (rad)
    leader_speed: float = 1.0  # U_0 (m/s), Eq. 79
    # formation (spec §4.5) ---------------------------------------------------------------------------
    formation: str | tuple = "wedge"
    formation_spacing: float = 15.0  # m
    # consensus (spec §3.3-3.4) -------------------------------------------------------------------
    consensus_gamma: float = 1.0
    consensus_beta: float = 1.5
    consensus_eps: float = 0.5  # boundary layer of tanh(xi / eps)
    leader_access: str | tuple = "all"  # "all", "first", or N booleans a_i0
    theta_init: str = "steady"  # "steady" (spec §3.4) or "zero"
    consensus_range: float = 50.0  # R of the paper's |theta_i - theta_j| < R rule (theta units)
    consensus_substeps: str | int = "n_agents"  # "n_agents", "degree" or a count (consensus_substep_count)
    # acoustic channel ----------------------------------------------------------------------------
    comms: str = "acoustic"  # "acoustic" or "perfect"
    comm_period: float = 1.0  # s between broadcasts of one vehicle
    comm_range: float = 1000.0  # m (math.inf = unlimited)
    comm_range_rule: str = "distance"  # "distance" (m) or "theta" (paper: |theta_i - theta_j| < R)
    comm_graph: str | tuple = "complete"  # "complete", "ring", "chain", or an N x N 0/1 matrix
    sound_speed: float = 1500.0  # m/s
    modem_latency: float = 0.1  # s
    packet_loss: float = 0.1  # probability p0 in [0, 1)
    packet_loss_model: str = "constant"  # "constant" or "distance"
    message_timeout: float = 10.0  # s after which a neighbour's message is dropped from the graph
    comm_stagger: bool = True  # TDMA offsets j * period / N
    # vehicle and actuators (spec §1, §1.6) -----------------------------------------------------
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    actuator_limits: bool = True
    tau_max: tuple[float, float, float] = (250.0, 250.0, 500.0)  # X (N), Y (N), N (N m)
    tau_min: tuple[float, float, float] = (-125.0, -250.0, -500.0)
    action_mode: str = "force"  # "force" (X, Y, N) or "thrust_yaw" (X, N; Y = 0)
    # ocean current ---------------------------------------------------------------------------------
    current: str = "none"  # "none", "constant", "gauss_markov"
    current_speed: float = 0.2  # mean speed (m/s)
    current_direction: float | None = None  # rad; None: uniform random per episode
    current_sigma: float = 0.05  # Gauss-Markov stationary std per axis (m/s)
    current_tau: float = 300.0  # Gauss-Markov time constant (s)
    # payload (spec §2) ------------------------------------------------------------------------------
    payload_events: tuple = ()  # ((time s, agent index, delta mass kg), ...)
    payload_random_mass: float = 0.0  # kg; > 0: one random event per agent, mass U(-m, m)
    # initial state -----------------------------------------------------------------------------------
    init_eta: tuple | None = None  # fixed N x 3 initial poses (else random around the slots)
    init_nu: tuple | None = None  # fixed N x 3 initial body velocities
    init_pos_noise: float = 10.0  # m, radius of the uniform disc around each slot
    init_heading_noise: float = 0.5  # rad, uniform +- around the path heading
    init_speed: float = 1.0  # m/s, mean initial surge speed
    init_speed_noise: float = 0.2  # m/s, uniform +-
    # observation ---------------------------------------------------------------------------------
    n_neighbors: int = 3  # K neighbour slots in the observation, nearest first (unused slots: zero, invalid)
    # reward and termination ----------------------------------------------------------------------
    reward_weights: tuple = tuple(DEFAULT_REWARD_WEIGHTS.items())
    tracking_scale: float = 10.0  # m: tracking cost e / (e + scale)
    formation_scale: float = 10.0  # m
    reward_fn: Callable | None = None
    safety_radius: float = 3.0  # m, centre distance counted as a collision
    terminate_on_collision: bool = True
    divergence_bound: float = 500.0  # m, position error that ends the episode
    # info ------------------------------------------------------------------------------------------
    privileged_info: bool = False  # add the truth_* fields (payload, current, leader) to the infos
    # rendering -------------------------------------------------------------------------------------
    render_mode: str | None = None
    render_camera: str = "path"  # "path": keep the reference path in view; "fleet": close-up
    render_size: int = 512  # px
    render_fps: int = 10

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # NumPy scalars -> Python (no int8 overflow, stable repr and JSON)
            value = getattr(self, f.name)
            if isinstance(value, np.generic):
                object.__setattr__(self, f.name, value.item())
        _validate(self)

    # derived --------------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return 3 if self.action_mode == "force" else 2

    @property
    def weights(self) -> dict[str, float]:
        return dict(self.reward_weights)

    @property
    def n_neighbors_observed(self) -> int:
        """K observation slots: n_neighbors at every fleet size (slots beyond N - 1 stay zero and invalid)."""
        return self.n_neighbors

    def tau_scale(self) -> tuple[np.ndarray, np.ndarray]:
        """Force per unit action for a >= 0 and a < 0, (3,) each (N, N, N m)."""
        if not self.actuator_limits:
            big = np.full(3, UNLIMITED_TAU)
            return big, big
        return np.asarray(self.tau_max, float), -np.asarray(self.tau_min, float)

    def replace(self, **changes: Any) -> EnvConfig:
        return make_config(base=self, **changes)


# ---------------------------------------------------------------------------------------------------
# Validation
#
# Every error names the field, says what is allowed (type and range) and shows what it got; a misspelt
# name gets the closest valid spellings. Types are strict: booleans are ``bool`` (or NumPy bool),
# integers are integers (not 3.0, not True), real numbers are int/float (NumPy scalars included, not
# bool, not str), names are str.

_REAL_TYPES = (int, float, np.integer, np.floating)
_INT_TYPES = (int, np.integer)
_BOOL_TYPES = (bool, np.bool_)


def _got(value: object) -> str:
    text = repr(value)
    if len(text) > 120:
        text = text[:117] + "..."
    return f"{type(value).__name__} {text}"


def _suggest(value: object, allowed: tuple[str, ...] | list[str]) -> str:
    """' (did you mean 'x'?)' for a misspelt name, '' when nothing is close."""
    close = close_matches(value, allowed, n=3, prefixes=True)  # a truncation ("rgb" for "rgb_array") too
    return " (did you mean " + " or ".join(map(repr, close)) + "?)" if close else ""


def _is_real(value: object) -> bool:
    return isinstance(value, _REAL_TYPES) and not isinstance(value, _BOOL_TYPES)


def _is_int(value: object) -> bool:
    return isinstance(value, _INT_TYPES) and not isinstance(value, _BOOL_TYPES)


def _interval(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo}, {hi}]"


def check_real(name: str, value: object, lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> None:
    """A real number in [lo, hi] (or (lo, hi]); NaN, bool and str are rejected."""
    where = _interval(lo, hi, lo_open) + (f" {unit}" if unit else "")
    if not _is_real(value):
        raise TypeError(f"{name} must be a real number in {where}, got {_got(value)}")
    v = float(value)
    if math.isnan(v) or (v <= lo if lo_open else v < lo) or v > hi:
        raise ValueError(f"{name} must be a real number in {where}, got {value!r}")


def check_int(name: str, value: object, lo: int, hi: int) -> None:
    """An integer (int or NumPy integer, not bool, not 3.0) in [lo, hi]."""
    if not _is_int(value):
        raise TypeError(f"{name} must be an integer in [{lo}, {hi}], got {_got(value)}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def check_bool(name: str, value: object) -> None:
    """A bool or NumPy bool (truthy strings and ints are rejected)."""
    if not isinstance(value, _BOOL_TYPES):
        raise TypeError(f"{name} must be a bool (True or False), got {_got(value)}")


def check_name(name: str, value: object, allowed: tuple[str, ...], alternative: str = "") -> None:
    """One of the names in ``allowed``; a misspelling gets the closest valid spellings."""
    what = f"one of {allowed}" + (f" {alternative}" if alternative else "")
    if not isinstance(value, str):
        raise TypeError(f"{name} must be {what}, got {_got(value)}")
    if value not in allowed:
        raise ValueError(f"{name} must be {what}, got {value!r}{_suggest(value, allowed)}")


def _is_seq(value: object) -> bool:
    return isinstance(value, (tuple, list, np.ndarray))


def check_real_array(
    name: str, value: object, shapes: tuple[tuple[int, ...], ...], bounds: tuple, what: str
) -> np.ndarray:
    """A finite real array of one of ``shapes``; column j within +- bounds[j]. Returns it as float64.

    ``what`` describes the allowed value for the message, e.g. "an array of shape (3, 3) as (x m, y m, psi rad)".
    """
    try:
        arr = np.asarray(value) if _is_seq(value) else None
    except ValueError:  # ragged nesting
        arr = None
    if arr is None or arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be {what} (real numbers, not str or bool), got {_got(value)}")
    if arr.shape not in shapes:
        raise ValueError(f"{name} must be {what}, got shape {arr.shape}: {value!r}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {what} (finite numbers), got {value!r}")
    limit = np.asarray(bounds[: arr.shape[-1]], dtype=float)
    if np.any(np.abs(arr) > limit):
        raise ValueError(f"{name} must be {what} with |column j| <= {tuple(limit.tolist())}, got {value!r}")
    return arr


def _validate(cfg: EnvConfig) -> None:
    """Field by field (types and ranges), then the checks that combine fields (physics and resources)."""
    for check in (_check_fleet_and_time, _check_path, _check_formation, _check_consensus, _check_comms,
                  _check_vehicle, _check_current, _check_payload, _check_initial_state, _check_reward,
                  _check_render):
        check(cfg)
    _check_consensus_cost(cfg)
    _check_channel_buffer(cfg)
    _check_plant_step(cfg)


def _check_fleet_and_time(cfg: EnvConfig) -> None:
    check_int("n_agents", cfg.n_agents, 1, MAX_AGENTS)
    check_real("dt", cfg.dt, 0.0, 10.0, lo_open=True, unit="s")
    check_int("substeps", cfg.substeps, 1, MAX_SUBSTEPS)
    check_int("max_cycles", cfg.max_cycles, 1, 10**9)
    check_name("scenario", cfg.scenario, tuple(SCENARIOS))


def _check_path(cfg: EnvConfig) -> None:
    if isinstance(cfg.path, Path) and not isinstance(cfg.path, BuiltinPath):
        raise TypeError(
            f"path must be one of {PATH_NAMES} or a built-in path instance (core.paths.Circle, Sinusoid, "
            f"StraightLine, Lemniscate), got a {type(cfg.path).__name__}: the compiled core evaluates the "
            "built-in paths only"
        )
    if not isinstance(cfg.path, Path):
        check_name("path", cfg.path, PATH_NAMES, "or a built-in core.paths.Path instance (Circle, Sinusoid, ...)")
    check_real("path_scale", cfg.path_scale, 1e-3, 1e7, unit="m")
    check_real("path_wavelength", cfg.path_wavelength, 1e-3, 1e7, unit="theta units")
    check_real("line_heading", cfg.line_heading, -1e3, 1e3, unit="rad")
    check_real("leader_speed", cfg.leader_speed, 0.0, MAX_SPEED, lo_open=True, unit="m/s")


def _check_formation(cfg: EnvConfig) -> None:
    n = cfg.n_agents
    if isinstance(cfg.formation, str):
        check_name("formation", cfg.formation, FORMATION_SHAPES, f"or an array of shape ({n}, 2) or ({n}, 3)")
    else:
        check_real_array("formation", cfg.formation, ((n, 2), (n, 3)), (1e7, 1e7, 1e3),
                         f"one of {FORMATION_SHAPES} or an array of shape ({n}, 2) or ({n}, 3) as "
                         "[l_x m, l_y m(, l_psi rad)]")
    check_real("formation_spacing", cfg.formation_spacing, 0.0, 1e7, lo_open=True, unit="m")


def _check_consensus(cfg: EnvConfig) -> None:
    check_real("consensus_gamma", cfg.consensus_gamma, 0.0, 1e4, unit="1/s")
    check_real("consensus_beta", cfg.consensus_beta, 0.0, 1e4, unit="theta units/s")
    check_real("consensus_eps", cfg.consensus_eps, MIN_CONSENSUS_EPS, 1e4, unit="theta units")
    check_real("consensus_range", cfg.consensus_range, 0.0, math.inf, lo_open=True, unit="theta units")
    check_name("theta_init", cfg.theta_init, ("steady", "zero"))
    if cfg.consensus_gamma == 0 and cfg.consensus_beta == 0:
        raise ValueError("consensus_gamma and consensus_beta must not both be 0 (the path parameters would never "
                         "move): set consensus_gamma > 0 (linear gain) and/or consensus_beta > 0 (switching gain)")
    _check_followers_keep_up(cfg)
    _check_leader_access(cfg)


def steady_lag_bound(gamma: float, beta: float, eps: float, rate: float) -> float:
    """Upper bound on the lag xi solving gamma xi + beta tanh(xi / eps) = rate (inf: no solution).

    The left side is increasing in xi and at least gamma xi, so xi <= rate / gamma; if beta > rate the
    tanh term alone reaches the rate at xi = eps atanh(rate / beta).
    """
    bounds = [rate / gamma] if gamma > 0 else []
    if beta > rate:
        bounds.append(eps * math.atanh(rate / beta))
    return min(bounds, default=math.inf)


def _check_followers_keep_up(cfg: EnvConfig) -> None:
    """The followers' consensus must be able to move at the leader's path rate with a bounded lag."""
    rate = _max_leader_rate(cfg)
    if rate is None:
        return
    g, b, e = cfg.consensus_gamma, cfg.consensus_beta, cfg.consensus_eps
    lag = steady_lag_bound(g, b, e, rate)
    if lag <= MAX_CONSENSUS_LAG:
        return
    raise ValueError(
        f"the followers cannot keep up with the leader: on this path (path, path_scale, path_wavelength) the leader's "
        f"rate leader_speed / |p'| reaches {rate:.6g} theta units/s, and consensus_gamma xi + consensus_beta "
        f"tanh(xi / consensus_eps) = that rate needs a lag xi of up to {lag:.4g} theta units (limit "
        f"{MAX_CONSENSUS_LAG:g}), with consensus_gamma = {g:g}, consensus_beta = {b:g}: they would fall behind; raise "
        f"consensus_gamma to at least {_round_sig(rate / MAX_CONSENSUS_LAG, True):.3g} or consensus_beta above "
        f"{rate:.6g}, or lower leader_speed"
    )


def _max_leader_rate(cfg: EnvConfig) -> float | None:
    """Largest nominal leader rate U_0 / |p'(theta)| (1/s) of a named path; None for a Path instance."""
    if isinstance(cfg.path, Path) or not isinstance(cfg.path, str):
        return None
    k = 2.0 * math.pi / cfg.path_wavelength
    min_speed = {  # min over theta of |p'(theta)| (core/paths.py)
        "circle": cfg.path_scale * k,
        "sinusoid": 1.0,
        "sinusoid_sin": 1.0,
        "line": 1.0,
        "lemniscate": cfg.path_scale * k * _LEMNISCATE_MIN_SPEED,
    }[cfg.path]
    return cfg.leader_speed / min_speed


# min over s of |(cos s, cos 2s)|: the lemniscate's slowest point per unit A k
_LEMNISCATE_MIN_SPEED = float(np.min(np.hypot(np.cos(_s := np.linspace(0.0, 2.0 * np.pi, 20001)), np.cos(2 * _s))))


def _check_leader_access(cfg: EnvConfig) -> None:
    n = cfg.n_agents
    what = f"'all', 'first' or a sequence of {n} bools (a_i0: which agents know the virtual leader)"
    if isinstance(cfg.leader_access, str):
        check_name("leader_access", cfg.leader_access, ("all", "first"), f"or a sequence of {n} bools")
        return
    if not _is_seq(cfg.leader_access):
        raise TypeError(f"leader_access must be {what}, got {_got(cfg.leader_access)}")
    if len(cfg.leader_access) != n:
        raise ValueError(f"leader_access must be {what}, got {len(cfg.leader_access)} entries: {cfg.leader_access!r}")
    if not all(isinstance(a, _BOOL_TYPES) for a in cfg.leader_access):
        raise TypeError(f"leader_access must be {what}; entries must be bool, got {cfg.leader_access!r}")
    if not any(cfg.leader_access):
        raise ValueError(f"leader_access must give at least one agent the leader (all False: the formation never "
                         f"moves along the path); allowed: {what}")


def _check_comms(cfg: EnvConfig) -> None:
    check_name("comms", cfg.comms, ("acoustic", "perfect"))
    check_real("comm_period", cfg.comm_period, MIN_COMM_PERIOD, 1e4, unit="s")
    check_real("comm_range", cfg.comm_range, 0.0, math.inf, lo_open=True, unit="m (inf = unlimited)")
    check_name("comm_range_rule", cfg.comm_range_rule, ("distance", "theta"))
    check_real("sound_speed", cfg.sound_speed, 0.0, 1e5, lo_open=True, unit="m/s")
    check_real("modem_latency", cfg.modem_latency, 0.0, 1e3, unit="s")
    check_real("packet_loss", cfg.packet_loss, 0.0, 0.999999)
    check_name("packet_loss_model", cfg.packet_loss_model, ("constant", "distance"))
    check_real("message_timeout", cfg.message_timeout, 0.0, MAX_MESSAGE_TIMEOUT, lo_open=True, unit="s")
    if cfg.comms == "acoustic" and cfg.message_timeout < cfg.dt:
        raise ValueError(
            f"message_timeout = {cfg.message_timeout} s is shorter than dt = {cfg.dt} s: with comms='acoustic' a "
            f"message is at least one control period old when it is used, so no message would ever count; "
            f"message_timeout must be in [dt, {MAX_MESSAGE_TIMEOUT}] s"
        )
    check_bool("comm_stagger", cfg.comm_stagger)
    _check_comm_graph(cfg)


def _check_comm_graph(cfg: EnvConfig) -> None:
    n = cfg.n_agents
    if isinstance(cfg.comm_graph, str):
        check_name("comm_graph", cfg.comm_graph, ("complete", "ring", "chain"), f"or a {n} x {n} 0/1 matrix")
    else:
        what = f"one of ('complete', 'ring', 'chain') or a {n} x {n} matrix of 0/1 (int or bool; row i hears column j)"
        try:
            g = np.asarray(cfg.comm_graph) if _is_seq(cfg.comm_graph) else None
        except ValueError:
            g = None
        if g is None or g.dtype.kind not in "biu":
            raise TypeError(f"comm_graph must be {what}, got {_got(cfg.comm_graph)}")
        if g.shape != (n, n) or not np.all(np.isin(g, (0, 1))):
            raise ValueError(f"comm_graph matrix must be {n} x {n} with 0/1 entries: {what}, got {cfg.comm_graph!r}")
    _check_leader_reachable(cfg)


def _check_leader_reachable(cfg: EnvConfig) -> None:
    """Every agent must hear, directly or through others, an agent that knows the leader."""
    hears = comm_graph_matrix(cfg)
    anchored = leader_access_vector(cfg)
    for _ in range(cfg.n_agents):
        grown = anchored | (hears & anchored[None, :]).any(axis=1)
        if np.array_equal(grown, anchored):
            break
        anchored = grown
    if not anchored.all():
        lost = np.flatnonzero(~anchored).tolist()
        raise ValueError(
            f"agents {lost} can never learn the leader's path parameter: comm_graph gives them no path to an agent "
            f"with leader_access (their consensus would never move); connect them in comm_graph or grant them "
            "leader_access"
        )


def _check_vehicle(cfg: EnvConfig) -> None:
    if not isinstance(cfg.vehicle, VehicleParams):
        raise TypeError(f"vehicle must be an auv_formation_env.core.vehicle.VehicleParams(...), "
                        f"got {_got(cfg.vehicle)}")
    check_bool("actuator_limits", cfg.actuator_limits)
    _check_tau(cfg, "tau_max", +1)
    _check_tau(cfg, "tau_min", -1)
    check_name("action_mode", cfg.action_mode, ACTION_MODES)


def _check_tau(cfg: EnvConfig, name: str, sign: int) -> None:
    side = f"in (0, {UNLIMITED_TAU:g}]" if sign > 0 else f"in [-{UNLIMITED_TAU:g}, 0)"
    what = f"3 real numbers (X N, Y N, N N m), each {side}"
    arr = check_real_array(name, getattr(cfg, name), ((3,),), (UNLIMITED_TAU,) * 3, what)
    if np.any(arr * sign <= 0):
        raise ValueError(f"{name} must be {what}: entries must all be {'> 0' if sign > 0 else '< 0'}, "
                         f"got {getattr(cfg, name)!r}")


def _check_current(cfg: EnvConfig) -> None:
    check_name("current", cfg.current, ("none", "constant", "gauss_markov"))
    check_real("current_speed", cfg.current_speed, 0.0, 10.0, unit="m/s")
    if cfg.current_direction is not None:
        check_real("current_direction", cfg.current_direction, -1e3, 1e3, unit="rad (or None: random per episode)")
    check_real("current_sigma", cfg.current_sigma, 0.0, 10.0, unit="m/s")
    check_real("current_tau", cfg.current_tau, 0.0, 1e9, lo_open=True, unit="s")


def _check_payload(cfg: EnvConfig) -> None:
    check_real("payload_random_mass", cfg.payload_random_mass, 0.0, MAX_PAYLOAD_MASS, unit="kg")
    n = cfg.n_agents
    what = (f"a sequence of at most {MAX_PAYLOAD_EVENTS} (time s, agent index, delta mass kg) triples: time a finite "
            f"real number >= 0, agent an integer in [0, {n - 1}], delta mass a real number in "
            f"[-{MAX_PAYLOAD_MASS:g}, {MAX_PAYLOAD_MASS:g}]")
    events = cfg.payload_events
    if not _is_seq(events) or isinstance(events, np.ndarray) and events.dtype.kind not in "iuf":
        raise TypeError(f"payload_events must be {what}, got {_got(events)}")
    if len(events) > MAX_PAYLOAD_EVENTS:
        raise ValueError(f"payload_events must be {what}, got {len(events)} events")
    for ev in events:
        ok = _is_seq(ev) and len(ev) == 3
        if ok:
            t, agent, mass = ev
            if not (_is_real(t) and _is_int(agent) and _is_real(mass)):
                raise TypeError(f"payload_events entries must be (time s, agent index, delta mass kg): {what}; "
                                f"got {ev!r} with types ({', '.join(type(x).__name__ for x in ev)})")
            ok = math.isfinite(t) and t >= 0 and 0 <= agent < n and abs(mass) <= MAX_PAYLOAD_MASS
        if not ok:
            raise ValueError(f"payload_events entries must be (time >= 0 s, agent in [0, {n - 1}], delta mass kg "
                             f"in [-{MAX_PAYLOAD_MASS:g}, {MAX_PAYLOAD_MASS:g}]): {what}; got {ev!r}")
    lo, _ = payload_mass_range(cfg)
    _check_mass_stays_positive(cfg, lo)


def payload_mass_range(cfg: EnvConfig) -> tuple[float, float]:
    """Smallest and largest payload dm (kg) any agent can carry at any time.

    The events of one agent add up in time order (events at the same time together); the random event
    (``payload_random_mass`` > 0: U(-m, m) at a random time) can come on top of any of these sums.
    """
    lo = hi = 0.0
    by_agent: dict[int, dict[float, float]] = {}
    for t, agent, mass in cfg.payload_events:
        times = by_agent.setdefault(int(agent), {})
        times[float(t)] = times.get(float(t), 0.0) + float(mass)
    for times in by_agent.values():
        total = 0.0
        for t in sorted(times):
            total += times[t]
            lo, hi = min(lo, total), max(hi, total)
    return lo - cfg.payload_random_mass, hi + cfg.payload_random_mass


def _check_mass_stays_positive(cfg: EnvConfig, dm_min: float) -> None:
    if dm_min >= 0:
        return
    v = cfg.vehicle
    masses = {
        "m + dm": v.m,
        "m11 + dm": v.m11,
        "m22 + dm": v.m22,
        "m33 + dm r_p^2": v.m33 / max(v.payload_gyration_radius**2, 1e-300),
    }
    floor = min(masses.values())
    if dm_min <= -floor:
        which = min(masses, key=masses.get)
        raise ValueError(
            f"payload_events / payload_random_mass would take the vehicle's mass negative: the lowest total payload "
            f"an agent can reach is dm = {dm_min:g} kg (the events of one agent summed in time order, minus "
            f"payload_random_mass = {cfg.payload_random_mass:g}), but {which} must stay > 0 (vehicle.m = {v.m:g} kg, "
            f"m11 = {v.m11:g} kg, m22 = {v.m22:g} kg, m33 = {v.m33:g} kg m^2, r_p = {v.payload_gyration_radius:g} m); "
            f"allowed: dm > {-floor:g} kg at all times"
        )


def _check_initial_state(cfg: EnvConfig) -> None:
    n = cfg.n_agents
    if cfg.init_eta is not None:
        check_real_array("init_eta", cfg.init_eta, ((n, 3),), (1e7, 1e7, 1e3),
                         f"None or an array of shape ({n}, 3) as (x m, y m, psi rad)")
    if cfg.init_nu is not None:
        check_real_array("init_nu", cfg.init_nu, ((n, 3),), (MAX_SPEED, MAX_SPEED, MAX_YAW_RATE),
                         f"None or an array of shape ({n}, 3) as (u m/s, v m/s, r rad/s)")
    check_real("init_pos_noise", cfg.init_pos_noise, 0.0, 1e6, unit="m")
    check_real("init_heading_noise", cfg.init_heading_noise, 0.0, math.pi, unit="rad (pi: any heading)")
    check_real("init_speed", cfg.init_speed, -MAX_SPEED, MAX_SPEED, unit="m/s")
    check_real("init_speed_noise", cfg.init_speed_noise, 0.0, MAX_SPEED, unit="m/s")
    check_int("n_neighbors", cfg.n_neighbors, 0, MAX_AGENTS)


def _check_reward(cfg: EnvConfig) -> None:
    what = f"a mapping (or (name, weight) pairs) of names in {REWARD_TERMS} to real weights in [0, {MAX_WEIGHT:g}]"
    try:
        w = dict(cfg.reward_weights) if isinstance(cfg.reward_weights, Mapping) or _is_seq(cfg.reward_weights) else None
    except (TypeError, ValueError):
        w = None
    if w is None:
        raise TypeError(f"reward_weights must be {what}, got {_got(cfg.reward_weights)}")
    for name, value in w.items():
        if name not in REWARD_TERMS:
            raise ValueError(f"reward_weights has unknown term {name!r}{_suggest(name, REWARD_TERMS)}; "
                             f"allowed: {what}")
        if not _is_real(value):
            raise TypeError(f"reward_weights[{name!r}] must be a real number in [0, {MAX_WEIGHT:g}], got {_got(value)}")
        if not 0 <= value <= MAX_WEIGHT:
            raise ValueError(f"reward_weights[{name!r}] must be a finite number in [0, {MAX_WEIGHT:g}], got {value!r}")
    for name in ("tracking_scale", "formation_scale"):
        check_real(name, getattr(cfg, name), 0.0, 1e7, lo_open=True, unit="m")
    check_real("divergence_bound", cfg.divergence_bound, 0.0, math.inf, lo_open=True, unit="m (inf = never)")
    check_real("safety_radius", cfg.safety_radius, 0.0, 1e6, unit="m")
    check_bool("terminate_on_collision", cfg.terminate_on_collision)
    _check_reward_fn(cfg.reward_fn)
    _check_slots_clear_of_collisions(cfg)
    if cfg.init_pos_noise >= cfg.divergence_bound:
        raise ValueError(f"init_pos_noise = {cfg.init_pos_noise} m must be < divergence_bound = "
                         f"{cfg.divergence_bound} m, or episodes could start already diverged")


def _check_slots_clear_of_collisions(cfg: EnvConfig) -> None:
    """With terminate_on_collision, two formation slots closer than safety_radius make keeping the formation a
    collision (the episode would end as soon as the vehicles reach their slots)."""
    if not cfg.terminate_on_collision or cfg.n_agents < 2 or cfg.safety_radius == 0:
        return
    xy = formation_offsets(cfg.formation, cfg.n_agents, cfg.formation_spacing)[:, :2]
    gap = _closest_pair(xy)
    if gap < cfg.safety_radius:
        raise ValueError(
            f"safety_radius = {cfg.safety_radius:g} m is larger than the distance between the two closest slots of the "
            f"formation (formation, formation_spacing): {gap:.4g} m; with terminate_on_collision=True a kept "
            f"formation would count as a collision; lower safety_radius below {gap:.4g} m, spread the formation or "
            "set terminate_on_collision=False"
        )


def _closest_pair(xy: np.ndarray) -> float:
    """Smallest distance (m) between two rows of the (N, 2) positions xy."""
    d2 = ((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    return float(np.sqrt(d2.min()))


def _check_reward_fn(fn: object) -> None:
    what = "None or a callable taking one positional argument: reward_fn(terms: dict[str, ndarray]) -> (B, N) array"
    if fn is None:
        return
    if not callable(fn):
        raise TypeError(f"reward_fn must be {what}, got {_got(fn)}")
    try:
        signature = inspect.signature(fn)
    except (TypeError, ValueError):  # some builtins have no signature: nothing to check
        return
    try:
        signature.bind(None)
    except TypeError as exc:
        raise ValueError(f"reward_fn must be {what}; its signature {signature} cannot take it ({exc})") from None


def _check_render(cfg: EnvConfig) -> None:
    if cfg.render_mode is not None:
        check_name("render_mode", cfg.render_mode, RENDER_MODES, "or None")
    check_name("render_camera", cfg.render_camera, RENDER_CAMERAS)
    check_bool("privileged_info", cfg.privileged_info)
    check_int("render_size", cfg.render_size, 64, 4096)
    check_int("render_fps", cfg.render_fps, 1, 240)


# ------------------------------------------------------------------------------------------------ costs
def _round_sig(x: float, up: bool) -> float:
    """x rounded to 3 significant digits, up or down (so the suggested value really passes)."""
    if x == 0 or not math.isfinite(x):
        return x
    scale = 10.0 ** (math.floor(math.log10(abs(x))) - 2)
    return (math.ceil if up else math.floor)(x / scale) * scale


def consensus_substep_count(cfg: EnvConfig) -> float:
    """RK4 sub-steps of the consensus law per control step; inf when it overflows. ``consensus_substeps``:

    * ``"n_agents"`` (default, as up to 0.5.1): ``core.consensus.consensus_substeps`` with the largest possible
      degree, n_agents, whatever the graph: a sparse fleet is integrated as finely as the complete graph;
    * ``"degree"``: with the fleet's largest deg_i = sum_j a_ij + a_i0 (Eq. 16), the same stability margin for
      the graph at hand: a ring of 256 vehicles (deg 3) takes 3 sub-steps at the defaults, not 205;
    * an int: that many, at least the ``"degree"`` count (fewer would be unstable).
    """
    return _count_or_inf(lambda: substep_count(cfg.consensus_substeps, comm_graph_matrix(cfg),
                                               leader_access_vector(cfg), float(cfg.dt), float(cfg.consensus_gamma),
                                               float(cfg.consensus_beta), float(cfg.consensus_eps)))


def _degree_bound(cfg: EnvConfig, rule: str) -> int:
    return degree_bound(rule, comm_graph_matrix(cfg), leader_access_vector(cfg))


def _substeps_at(n: int, dt: float, gamma: float, beta: float, eps: float) -> float:
    return _count_or_inf(lambda: consensus_substeps(n, float(dt), float(gamma), float(beta), float(eps)))


def _count_or_inf(count: Callable[[], int]) -> float:
    """``count()`` (a sub-step count) as a float; inf when its arithmetic overflows or leaves the reals."""
    try:
        return float(count())
    except (OverflowError, ValueError, ZeroDivisionError):
        return math.inf


def _boundary(ok: Callable[[float], bool], good: float, bad: float) -> float:
    """Bisect (geometrically when both ends are > 0) between a passing and a failing value."""
    for _ in range(200):
        mid = math.sqrt(good * bad) if good > 0 and bad > 0 else 0.5 * (good + bad)
        if mid in (good, bad):
            break
        good, bad = (mid, bad) if ok(mid) else (good, mid)
    return good


def _check_consensus_substeps(cfg: EnvConfig) -> None:
    """``consensus_substeps``: a rule's name or a count at least the stable one (after the graph's checks)."""
    rule = cfg.consensus_substeps
    if not _is_int(rule):
        check_name("consensus_substeps", rule, SUBSTEP_RULES, f"or an int from 1 to {MAX_CONSENSUS_SUBSTEPS}")
        return
    check_int("consensus_substeps", rule, 1, MAX_CONSENSUS_SUBSTEPS)
    degree = _degree_bound(cfg, "degree")
    stable = _substeps_at(degree, cfg.dt, cfg.consensus_gamma, cfg.consensus_beta, cfg.consensus_eps)
    if rule < stable:
        raise ValueError(
            f"consensus_substeps = {rule} is below the {stable:.0f} RK4 sub-steps that keep the consensus law stable "
            f"for this fleet's largest degree {degree} (sum_j a_ij + a_i0) at dt = {cfg.dt:g} s; "
            f"use at least {stable:.0f}, or \"degree\" for exactly that count")


def _check_consensus_cost(cfg: EnvConfig) -> None:
    """Bound the consensus sub-steps per control step (a tiny consensus_eps asked for up to 10^299)."""
    _check_consensus_substeps(cfg)
    n_sub = consensus_substep_count(cfg)
    if n_sub <= MAX_CONSENSUS_SUBSTEPS:
        return
    dt, g, b, e = cfg.dt, cfg.consensus_gamma, cfg.consensus_beta, cfg.consensus_eps
    n = _degree_bound(cfg, cfg.consensus_substeps)

    def fits(**kw: float) -> bool:
        args = {"n": n, "dt": dt, "gamma": g, "beta": b, "eps": e, **kw}
        return _substeps_at(**args) <= MAX_CONSENSUS_SUBSTEPS

    # (field, keyword, value that surely fits, current value, round up?, unit, verb)
    levers = (
        ("consensus_eps", "eps", 1e4, e, True, "", "raise"),
        ("consensus_beta", "beta", 0.0, b, False, "", "lower"),
        ("consensus_gamma", "gamma", 0.0, g, False, "", "lower"),
        ("dt", "dt", 1e-9, dt, False, " s", "lower"),
    )
    fixes = []
    for field_name, key, safe, now, up, unit, verb in levers:
        if now != safe and fits(**{key: safe}):
            edge = _round_sig(_boundary(lambda x, key=key: fits(**{key: x}), safe, now), up)
            fixes.append(f"{verb} {field_name} to {'at least' if up else 'at most'} {edge:.3g}{unit}")
    count = "an overflowing number of" if math.isinf(n_sub) else f"{n_sub:.3g}"
    raise ValueError(
        f"the consensus law would need {count} RK4 sub-steps per control step (limit {MAX_CONSENSUS_SUBSTEPS}): its "
        f"stiffness (consensus_gamma + consensus_beta / consensus_eps) x degree = ({g:g} + {b:g} / {e:g}) x {n} "
        f"1/s times dt = {dt:g} s is too large; " + ("; or ".join(fixes) if fixes else "reduce n_agents")
    )


def message_buffer_depth(cfg: EnvConfig) -> float:
    """Ring-buffer slots per (receiver, sender) pair of the acoustic channel (``core.channel.buffer_depth``):
    ceil(((comm_range or 5000 m) / sound_speed + modem_latency) / comm_period) + 1; 1 with perfect comms."""
    if cfg.comms == "perfect":
        return 1.0
    return buffer_depth(cfg.comm_range, cfg.sound_speed, cfg.modem_latency, cfg.comm_period)


def channel_buffer_bytes(cfg: EnvConfig, n_copies: int = 1) -> float:
    """Bytes of the channel's in-flight message buffers for ``n_copies`` env copies."""
    n = cfg.n_agents
    return (CHANNEL_BYTES_PER_MESSAGE * n + CHANNEL_BYTES_PER_ARRIVAL * n**2) * message_buffer_depth(cfg) * n_copies


def _check_channel_buffer(cfg: EnvConfig) -> None:
    size = channel_buffer_bytes(cfg)
    if size <= MAX_CHANNEL_BUFFER_BYTES:
        return
    depth = message_buffer_depth(cfg)
    reach = "comm_range" if math.isfinite(cfg.comm_range) else f"{BUFFER_RANGE_WHEN_UNLIMITED:g} m (comm_range=inf)"
    raise ValueError(
        f"the acoustic channel would need {size / 2**20:.4g} MiB of message buffers per env copy (limit "
        f"{MAX_CHANNEL_BUFFER_BYTES / 2**20:g} MiB): {depth:.4g} slots x ({CHANNEL_BYTES_PER_MESSAGE} B x n_agents "
        f"= {cfg.n_agents} senders + {CHANNEL_BYTES_PER_ARRIVAL} B x n_agents^2 = {cfg.n_agents**2} pairs), where "
        f"slots = ceil(({reach} / sound_speed + modem_latency) / comm_period) + 1 "
        f"with comm_range = {cfg.comm_range:g} m, sound_speed = {cfg.sound_speed:g} m/s, modem_latency = "
        f"{cfg.modem_latency:g} s, comm_period = {cfg.comm_period:g} s; lower n_agents, comm_range or modem_latency, "
        "or raise comm_period or sound_speed"
    )


# ------------------------------------------------------------------------------------------------ plant step
def speed_envelope(cfg: EnvConfig) -> dict[str, float]:
    """Largest relative (through-water) velocities the plant can see: surge U, sway V (m/s), yaw rate R (rad/s).

    * over ground: the initial surge |init_speed| + init_speed_noise (or max |u| of init_nu) and the
      leader's leader_speed; the current adds V_c = current_speed (+ 3 current_sigma for Gauss-Markov) to
      both the relative surge and sway;
    * what the actuators can reach: the terminal speeds sqrt(tau / -X_uu), sqrt(tau / -Y_vv),
      sqrt(tau / -N_rr) at the largest force magnitude of tau_max / tau_min (actuator_limits=True), or
      the documented caps :data:`UNLIMITED_SPEED_CAP` (actuator_limits=False).
    """
    v = cfg.vehicle
    vc = 0.0
    if cfg.current != "none":
        vc = cfg.current_speed + (3.0 * cfg.current_sigma if cfg.current == "gauss_markov" else 0.0)
    if cfg.actuator_limits:
        peak = np.maximum(np.abs(np.asarray(cfg.tau_max, float)), np.abs(np.asarray(cfg.tau_min, float)))
        damping = -np.array([v.Xuu, v.Yvv, v.Nrr])
        terminal = np.sqrt(peak / damping)
    else:
        terminal = np.asarray(UNLIMITED_SPEED_CAP)
    nu0 = np.abs(np.asarray(cfg.init_nu, float)).max(axis=0) if cfg.init_nu is not None else np.zeros(3)
    ground_u = max(abs(cfg.init_speed) + cfg.init_speed_noise, cfg.leader_speed, nu0[0])
    return {
        "U": float(max(terminal[0], ground_u + vc)),
        "V": float(max(terminal[1], nu0[1] + vc)),
        "R": float(max(terminal[2], nu0[2])),
        "V_c": vc,
    }


def plant_fastest_mode(cfg: EnvConfig) -> float:
    """Largest |lambda| (1/s) of the linearised 3-DOF kinetics over the speed envelope and payload range.

    Derivation. The kinetics are ``M~ nu_r' = F(nu_r) + tau`` with ``F`` the Table-6 force sum
    (``VehicleParams.force_coefficients``: X = X_uu u|u| + (X_vr + m + dm) v r, Y = Y_vv v|v| + Y_uv u v
    + (Y_ur - m - dm) u r, N = N_vv v|v| + N_rr r|r| + N_uv u v + N_ur u r, the dm terms being the payload's
    rigid-body Coriolis force) and ``M~ = diag(m11 + dm, m22 + dm, m33 + dm r_p^2)``; the current adds
    ``-r S nu_c``, i.e. entries of size V_c in the r column. Linearised about a velocity (u, v, r), the
    Jacobian is ``J = M~^-1 C dphi/dnu`` with the feature derivatives of [u|u|, v|v|, r|r|, v r, u v, u r].
    Its entries grow linearly with |u|, |v|, |r| (for the Table-6 vehicle in straight motion at speed U the
    sway-yaw pair has eigenvalues -0.572 U and +0.112 U, the surge mode -0.030 U), so the fastest mode sits
    at the edge of the envelope of :func:`speed_envelope`. We evaluate J on the grid u in {-U, U},
    v in {-V, 0, V}, r in {-R, 0, R}, current terms +-V_c, and dm at the lightest, zero and heaviest payload
    of :func:`payload_mass_range`, and take the largest eigenvalue modulus. (The coupling through the
    heading, d nu_r / d psi of size V_c, is second order and neglected.)
    """
    v = cfg.vehicle
    env = speed_envelope(cfg)
    lo, hi = payload_mass_range(cfg)
    coef = v.force_coefficients()  # (6 features, 3 forces)
    rp2 = v.payload_gyration_radius**2
    grid = np.array(np.meshgrid([-env["U"], env["U"]], [-env["V"], 0.0, env["V"]], [-env["R"], 0.0, env["R"]],
                                [-env["V_c"], env["V_c"]], [lo, 0.0, hi], indexing="ij")).reshape(5, -1)
    u, sv, r, vc, dm = grid
    dphi = np.zeros((u.size, 6, 3))  # d feature / d (u, v, r)
    dphi[:, 0, 0] = 2 * np.abs(u)
    dphi[:, 1, 1] = 2 * np.abs(sv)
    dphi[:, 2, 2] = 2 * np.abs(r)
    dphi[:, 3, 1], dphi[:, 3, 2] = r, sv
    dphi[:, 4, 0], dphi[:, 4, 1] = sv, u
    dphi[:, 5, 0], dphi[:, 5, 2] = r, u
    c = np.broadcast_to(coef.T, (u.size, 3, 6)).copy()
    c[:, 0, 3] += dm
    c[:, 1, 5] -= dm
    minv = 1.0 / np.stack([v.m11 + dm, v.m22 + dm, v.m33 + dm * rp2], axis=-1)
    jac = minv[:, :, None] * (c @ dphi)
    jac[:, 0, 2] += vc
    jac[:, 1, 2] -= vc
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def max_stable_plant_step(cfg: EnvConfig) -> float:
    """Largest plant RK4 step h = dt / substeps (s): PLANT_MARGIN x RK4_DISC_RADIUS / |lambda|_max, at most
    MAX_PLANT_STEP.

    RK4's region of absolute stability |1 + z + z^2/2 + z^3/6 + z^4/24| <= 1 reaches -2.785 on the real axis
    and +-2.828 i on the imaginary one, but between them (around 122 deg) only 2.61: the left half-disc of
    radius RK4_DISC_RADIUS = 2.6 is inside it, which covers the complex eigenvalues of the sway-yaw pair.
    """
    lam = plant_fastest_mode(cfg)
    return min(MAX_PLANT_STEP, PLANT_MARGIN * RK4_DISC_RADIUS / lam) if lam > 0 else MAX_PLANT_STEP


def _check_plant_step(cfg: EnvConfig) -> None:
    h_max = max_stable_plant_step(cfg)
    h = cfg.dt / cfg.substeps
    if h <= h_max * (1 + 1e-12):
        return
    need = math.ceil(cfg.dt / h_max - 1e-9)
    env = speed_envelope(cfg)
    if h_max >= MAX_PLANT_STEP:
        reason = f"the plant's RK4 step is capped at {MAX_PLANT_STEP} s"
    else:
        reason = (
            f"the fastest linearised mode of the vehicle is |lambda| = {plant_fastest_mode(cfg):.4g} 1/s at relative "
            f"speeds up to surge {env['U']:.4g} m/s, sway {env['V']:.4g} m/s, yaw {env['R']:.4g} rad/s (from "
            "init_speed + init_speed_noise, init_nu, leader_speed, current_speed + 3 current_sigma and the terminal "
            "speeds sqrt(|tau_max|, |tau_min| / -vehicle.Xuu, Yvv, Nrr) with actuator_limits, or UNLIMITED_SPEED_CAP "
            "without), payload mass range from payload_events / payload_random_mass, and RK4 needs |lambda| h <= "
            f"{PLANT_MARGIN} x {RK4_DISC_RADIUS}, i.e. h <= {h_max:.4g} s"
        )
    fix = (f"raise substeps to at least {need}" if need <= MAX_SUBSTEPS
           else f"lower dt to at most {_round_sig(h_max * MAX_SUBSTEPS, False):.3g} s with substeps = {MAX_SUBSTEPS}")
    raise ValueError(
        f"dt / substeps = {cfg.dt:g} / {cfg.substeps} = {h:.4g} s is too long for a stable plant integrator: "
        f"{reason}; {fix}, or lower those speeds, currents or forces"
    )


# ---------------------------------------------------------------------------------------------------
# Scenario presets (spec §5.4) and the factory

_PAPER_COMMON: dict[str, Any] = {
    "n_agents": 3,
    "dt": 0.1,
    "substeps": 1,
    "max_cycles": 18000,  # 1800 s (paper Table 7 horizon)
    "path_scale": 100.0,
    "path_wavelength": 625.0,
    "leader_speed": 1.0,
    "formation": "paper",
    "consensus_gamma": 1.0,
    "consensus_beta": 1.5,
    "consensus_eps": 0.5,
    "leader_access": "all",
    "theta_init": "steady",
    "comms": "perfect",
    "comm_range_rule": "theta",
    "consensus_range": 50.0,
    "comm_graph": "complete",
    "actuator_limits": False,
    "current": "none",
    "init_nu": ((1.0, 0.0, 0.0),) * 3,
    "terminate_on_collision": False,
    "divergence_bound": 1.0e5,
}

SCENARIOS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper_circle": {
        **_PAPER_COMMON,
        "path": "circle",
        "init_eta": ((50.0, -50.0, 0.0), (0.0, 0.0, 0.0), (20.0, -50.0, 0.0)),
        "payload_events": ((450.0, 0, 20.0), (450.0, 1, 30.0), (450.0, 2, 50.0)),
    },
    "paper_sinusoid": {
        **_PAPER_COMMON,
        "path": "sinusoid",
        "init_eta": ((0.0, 200.0, 0.0), (0.0, 0.0, 0.0), (0.0, 100.0, math.pi / 4)),
        "payload_events": ((1200.0, 0, 50.0), (1200.0, 1, 30.0), (1200.0, 2, 20.0)),
    },
    "paper_sinusoid_sin": {
        **_PAPER_COMMON,
        "path": "sinusoid_sin",
        "init_eta": ((0.0, 200.0, 0.0), (0.0, 0.0, 0.0), (0.0, 100.0, math.pi / 4)),
        "payload_events": ((1200.0, 0, 50.0), (1200.0, 1, 30.0), (1200.0, 2, 20.0)),
    },
}

_FIELD_NAMES = tuple(f.name for f in dataclasses.fields(EnvConfig))


def _freeze(value: Any) -> Any:
    """Lists and arrays become (nested) tuples so the frozen config is hashable and picklable."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _check_keywords(kwargs: Mapping[str, Any]) -> None:
    unknown = sorted(set(kwargs) - set(_FIELD_NAMES))
    if not unknown:
        return
    hints = []
    for name in unknown:
        close = close_matches(name, _FIELD_NAMES, n=3)
        if close:
            hints.append(f"{name!r}: did you mean {' or '.join(repr(c) for c in close)}?")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise TypeError(f"unknown keyword argument(s) {unknown}{hint}; allowed: {', '.join(_FIELD_NAMES)}")


def _preset(scenario: object) -> dict[str, Any]:
    allowed = tuple(SCENARIOS)
    if not isinstance(scenario, str):
        raise TypeError(f"scenario must be one of {allowed} (a str), got {_got(scenario)}")
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {allowed}, got {scenario!r}{_suggest(scenario, allowed)}")
    return SCENARIOS[scenario]


def _merge_weights(weights: object) -> object:
    """Given weights (a mapping or (name, weight) pairs) on top of the defaults; anything else is left for
    the validator to reject. A name given twice is an error."""
    if isinstance(weights, Mapping):
        pairs = list(weights.items())
    elif _is_seq(weights) and all(_is_seq(p) and len(p) == 2 for p in weights):
        pairs = [tuple(p) for p in weights]
    else:
        return weights
    names = [name for name, _ in pairs]
    twice = sorted({str(n) for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"reward_weights names {twice} more than once; give each of {REWARD_TERMS} at most once")
    return tuple({**DEFAULT_REWARD_WEIGHTS, **dict(pairs)}.items())


def make_config(base: EnvConfig | None = None, **kwargs: Any) -> EnvConfig:
    """Build an :class:`EnvConfig`: scenario preset, then explicit keywords (which win).

    ``base`` (the envs' ``config`` keyword): start from this config instead of the defaults; a scenario
    preset is then applied only if ``scenario`` is given. ``reward_weights`` (a mapping or (name, weight)
    pairs) changes the named weights and keeps the defaults for the others. Raises ``TypeError`` /
    ``ValueError`` naming the field and its allowed values; nothing is changed by a rejected call.
    """
    if base is not None and not isinstance(base, EnvConfig):
        raise TypeError(
            f"config (make_config's base) must be an auv_formation_env.config.EnvConfig, e.g. from "
            f"make_config(...) or env.config, or None, got {_got(base)}"
        )
    _check_keywords(kwargs)
    values: dict[str, Any] = {} if base is None else {n: getattr(base, n) for n in _FIELD_NAMES}
    scenario = kwargs.get("scenario", values.get("scenario", "default"))
    if "scenario" in kwargs or base is None:
        values.update(_preset(scenario))
    values.update(kwargs)
    if "reward_weights" in kwargs:
        values["reward_weights"] = _merge_weights(kwargs["reward_weights"])
    for name in ("payload_events", "init_eta", "init_nu", "tau_max", "tau_min", "comm_graph", "formation",
                 "leader_access"):
        if name in values:
            values[name] = _freeze(values[name])
    values["scenario"] = scenario
    return EnvConfig(**values)
