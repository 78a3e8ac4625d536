"""Frozen configuration of ``auv_formation_v0`` and the scenario presets (pure Python, no PettingZoo).

Every keyword of ``auv_formation_v0.env()/parallel_env()/raw_env()`` and of the batched
``vector.AUVFormationVectorEnv`` is a field of :class:`EnvConfig`. :func:`make_config` applies a scenario
preset first and the explicit keywords on top; an unknown keyword raises ``TypeError`` listing the
allowed ones, and a value of the wrong type or out of range raises ``TypeError``/``ValueError`` naming
the field and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .core.paths import PATH_NAMES, Path
from .core.vehicle import VehicleParams

__all__ = [
    "ACTION_MODES",
    "REWARD_TERMS",
    "SCENARIOS",
    "EnvConfig",
    "make_config",
]

ACTION_MODES = ("force", "thrust_yaw")
REWARD_TERMS = ("tracking", "heading", "formation", "effort", "rate", "collision")
DEFAULT_REWARD_WEIGHTS = {
    "tracking": 1.0,
    "heading": 0.2,
    "formation": 0.5,
    "effort": 0.05,
    "rate": 0.05,
    "collision": 5.0,
}
UNLIMITED_TAU = 1.0e6  # N (N m): action scale when actuator_limits=False ("effectively unlimited")
# Largest plant RK4 step (s). The fastest open-loop mode of the Table-6 vehicle is the yaw damping,
# |N_ur| u / m33 = 1.1 1/s at 3 m/s; RK4 is stable for |lambda h| < 2.78, so 1 s keeps a 2.5x margin.
MAX_PLANT_STEP = 1.0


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
    n_neighbors: int = 3  # K nearest neighbours observed (min(K, N - 1) slots)
    # reward and termination ----------------------------------------------------------------------
    reward_weights: tuple = tuple(DEFAULT_REWARD_WEIGHTS.items())
    tracking_scale: float = 10.0  # m: tracking cost e / (e + scale)
    formation_scale: float = 10.0  # m
    reward_fn: Callable | None = None
    safety_radius: float = 3.0  # m, centre distance counted as a collision
    terminate_on_collision: bool = True
    divergence_bound: float = 500.0  # m, position error that ends the episode
    # rendering -------------------------------------------------------------------------------------
    render_mode: str | None = None
    render_size: int = 512  # px
    render_fps: int = 10

    def __post_init__(self) -> None:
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
        return min(self.n_neighbors, self.n_agents - 1)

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


def _num(cfg: EnvConfig, name: str, lo: float, hi: float, *, lo_open: bool = False, integer: bool = False):
    value = getattr(cfg, name)
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds):
        want = "an integer" if integer else "a real number"
        raise TypeError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
    bad = (value <= lo if lo_open else value < lo) or value > hi or (not integer and math.isnan(value))
    if bad:
        left = "(" if lo_open else "["
        raise ValueError(f"{name} must be in {left}{lo}, {hi}], got {value!r}")


def _choice(cfg: EnvConfig, name: str, allowed: tuple) -> None:
    value = getattr(cfg, name)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _vector3(cfg: EnvConfig, name: str, sign: int) -> None:
    value = getattr(cfg, name)
    arr = np.asarray(value, dtype=float) if _is_seq(value) else None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers (X N, Y N, N N m), got {value!r}")
    if np.any(arr * sign <= 0):
        side = "> 0" if sign > 0 else "< 0"
        raise ValueError(f"{name} entries must all be {side}, got {value!r}")


def _is_seq(value: object) -> bool:
    return isinstance(value, (tuple, list, np.ndarray))


def _fleet_array(cfg: EnvConfig, name: str, cols: int) -> None:
    value = getattr(cfg, name)
    if value is None:
        return
    arr = np.asarray(value, dtype=float) if _is_seq(value) else None
    if arr is None or arr.shape != (cfg.n_agents, cols) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite array of shape ({cfg.n_agents}, {cols}), got {value!r}")


def _validate(cfg: EnvConfig) -> None:
    _num(cfg, "n_agents", 1, 256, integer=True)
    _num(cfg, "dt", 0.0, 10.0, lo_open=True)
    _num(cfg, "substeps", 1, 1000, integer=True)
    _num(cfg, "max_cycles", 1, 10**9, integer=True)
    if cfg.dt / cfg.substeps > MAX_PLANT_STEP:
        raise ValueError(
            f"dt / substeps must be <= {MAX_PLANT_STEP} s for a stable plant integrator, got "
            f"{cfg.dt} / {cfg.substeps}; raise substeps to at least {math.ceil(cfg.dt / MAX_PLANT_STEP)}"
        )
    if not isinstance(cfg.scenario, str):
        raise TypeError(f"scenario must be a str, got {type(cfg.scenario).__name__}")
    if not isinstance(cfg.path, Path) and cfg.path not in PATH_NAMES:
        raise ValueError(f"path must be one of {PATH_NAMES} or a core.paths.Path, got {cfg.path!r}")
    for name in ("path_scale", "path_wavelength", "leader_speed", "formation_spacing"):
        _num(cfg, name, 0.0, 1e7, lo_open=True)
    _num(cfg, "line_heading", -1e3, 1e3)
    for name in ("consensus_gamma", "consensus_beta"):
        _num(cfg, name, 0.0, 1e4)
    _num(cfg, "consensus_eps", 0.0, 1e4, lo_open=True)
    _num(cfg, "consensus_range", 0.0, math.inf, lo_open=True)
    _choice(cfg, "theta_init", ("steady", "zero"))
    if isinstance(cfg.leader_access, str):
        _choice(cfg, "leader_access", ("all", "first"))
    elif len(cfg.leader_access) != cfg.n_agents:
        raise ValueError(f"leader_access must be 'all', 'first' or {cfg.n_agents} booleans")
    _choice(cfg, "comms", ("acoustic", "perfect"))
    _num(cfg, "comm_period", 0.0, 1e4, lo_open=True)
    _num(cfg, "comm_range", 0.0, math.inf, lo_open=True)
    _choice(cfg, "comm_range_rule", ("distance", "theta"))
    _num(cfg, "sound_speed", 0.0, 1e5, lo_open=True)
    _num(cfg, "modem_latency", 0.0, 1e3)
    _num(cfg, "packet_loss", 0.0, 0.999999)
    _choice(cfg, "packet_loss_model", ("constant", "distance"))
    _num(cfg, "message_timeout", 0.0, math.inf, lo_open=True)
    if isinstance(cfg.comm_graph, str):
        _choice(cfg, "comm_graph", ("complete", "ring", "chain"))
    else:
        g = np.asarray(cfg.comm_graph)
        if g.shape != (cfg.n_agents, cfg.n_agents) or not np.all(np.isin(g, (0, 1))):
            raise ValueError(f"comm_graph matrix must be {cfg.n_agents} x {cfg.n_agents} with 0/1 entries")
    if not isinstance(cfg.vehicle, VehicleParams):
        raise TypeError(f"vehicle must be a VehicleParams, got {type(cfg.vehicle).__name__}")
    _vector3(cfg, "tau_max", +1)
    _vector3(cfg, "tau_min", -1)
    _choice(cfg, "action_mode", ACTION_MODES)
    _choice(cfg, "current", ("none", "constant", "gauss_markov"))
    _num(cfg, "current_speed", 0.0, 10.0)
    if cfg.current_direction is not None:
        _num(cfg, "current_direction", -1e3, 1e3)
    _num(cfg, "current_sigma", 0.0, 10.0)
    _num(cfg, "current_tau", 0.0, 1e9, lo_open=True)
    _validate_payload(cfg)
    _fleet_array(cfg, "init_eta", 3)
    _fleet_array(cfg, "init_nu", 3)
    for name in ("init_pos_noise", "init_heading_noise", "init_speed_noise"):
        _num(cfg, name, 0.0, 1e6)
    _num(cfg, "init_speed", -10.0, 10.0)
    _num(cfg, "n_neighbors", 0, 256, integer=True)
    _validate_weights(cfg)
    for name in ("tracking_scale", "formation_scale", "divergence_bound"):
        _num(cfg, name, 0.0, math.inf, lo_open=True)
    _num(cfg, "safety_radius", 0.0, 1e6)
    if cfg.reward_fn is not None and not callable(cfg.reward_fn):
        raise TypeError("reward_fn must be callable(terms: dict[str, ndarray]) -> ndarray, or None")
    if cfg.render_mode not in (None, "human", "rgb_array"):
        raise ValueError(f"render_mode must be None, 'human' or 'rgb_array', got {cfg.render_mode!r}")
    _num(cfg, "render_size", 64, 4096, integer=True)
    _num(cfg, "render_fps", 1, 240, integer=True)


def _validate_payload(cfg: EnvConfig) -> None:
    _num(cfg, "payload_random_mass", 0.0, 1e4)
    if not _is_seq(cfg.payload_events):
        raise TypeError("payload_events must be a sequence of (time_s, agent_index, delta_mass_kg)")
    for ev in cfg.payload_events:
        ok = _is_seq(ev) and len(ev) == 3
        if ok:
            t, agent, mass = ev
            ok = (
                isinstance(agent, (int, np.integer))
                and 0 <= agent < cfg.n_agents
                and math.isfinite(float(t))
                and float(t) >= 0
                and math.isfinite(float(mass))
            )
        if not ok:
            raise ValueError(
                f"payload_events entries must be (time >= 0 s, agent in [0, {cfg.n_agents - 1}], "
                f"finite delta mass kg), got {ev!r}"
            )


def _validate_weights(cfg: EnvConfig) -> None:
    try:
        w = dict(cfg.reward_weights)
    except (TypeError, ValueError) as exc:
        raise TypeError("reward_weights must be a mapping of term name to weight") from exc
    unknown = set(w) - set(REWARD_TERMS)
    if unknown:
        raise ValueError(f"reward_weights has unknown terms {sorted(unknown)}; allowed: {REWARD_TERMS}")
    for name, value in w.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
            raise ValueError(f"reward_weights[{name!r}] must be a finite number >= 0, got {value!r}")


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


def make_config(base: EnvConfig | None = None, **kwargs: Any) -> EnvConfig:
    """Build an :class:`EnvConfig`: scenario preset, then explicit keywords (which win)."""
    unknown = sorted(set(kwargs) - set(_FIELD_NAMES))
    if unknown:
        raise TypeError(f"unknown keyword argument(s) {unknown}; allowed: {', '.join(_FIELD_NAMES)}")
    values: dict[str, Any] = {} if base is None else {n: getattr(base, n) for n in _FIELD_NAMES}
    scenario = kwargs.get("scenario", values.get("scenario", "default"))
    if "scenario" in kwargs or base is None:
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {tuple(SCENARIOS)}, got {scenario!r}")
        values.update(SCENARIOS[scenario])
    values.update(kwargs)
    if isinstance(values.get("reward_weights"), Mapping):
        merged = dict(DEFAULT_REWARD_WEIGHTS)
        merged.update(values["reward_weights"])
        values["reward_weights"] = tuple(merged.items())
    for name in ("payload_events", "init_eta", "init_nu", "tau_max", "tau_min", "comm_graph", "formation",
                 "leader_access"):
        if name in values:
            values[name] = _freeze(values[name])
    values["scenario"] = scenario
    return EnvConfig(**values)
