"""Common machinery of the classical (model-based) formation controllers.

A controller here is a *classical* baseline: a closed-form control law from the paper (Das, Subudhi &
Pati, "Adaptive sliding mode formation control of multiple underwater robots") as corrected by the
project's modelling spec (``shared/spec/formation-control-spec.md``, errata numbers in §8), not a
reinforcement-learning algorithm.

Every controller

* knows only the *public* configuration: the path, the control period ``dt``, the actuator scales
  (``EnvConfig.tau_scale()``), the action mode, the formation offsets, the graph / leader-access
  settings and the *nominal* vehicle model ``config.vehicle``. It never reads the payload schedule, the
  current or any ``infos[agent]["truth"]`` field (privileged, evaluation only);
* computes a body-frame generalised force tau = [X, Y, N] (N, N, N m) per AUV from the documented
  ``infos[agent]`` fields (``eta``, ``nu``, ``eta_d``, ``eta_d_dot``, ``eta_d_ddot``, ``theta``,
  ``theta_dot``, ``formation_offset``, ``messages``) and maps it to the normalised action with the
  inverse of the env's mapping (:meth:`BaseController.tau_to_action`);
* is vectorised over the N AUVs (any N, path, formation, comms).

Usage in a PettingZoo parallel loop::

    ctrl = make_controller("smc", env.config, preset="tuned")
    obs, infos = env.reset(seed=0); ctrl.reset(seed=0)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(ctrl(obs, infos))

or SB3-style: ``actions, state = ctrl.predict(obs_array, info=infos)``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from auv_formation_env.config import EnvConfig
from auv_formation_env.core.formation import formation_offsets
from auv_formation_env.core.paths import wrap_angle
from auv_formation_env.core.sim import build_path, comm_graph_matrix, leader_access_vector
from auv_formation_env.core.vehicle import coriolis_matrix, damping_matrix, mass_diagonal
from auv_formation_env.policy import FleetPolicy

__all__ = ["BaseController", "FleetState", "rotation", "sat", "smooth_sat"]

#: the documented ``infos[agent]`` fields a controller may read (``truth`` is deliberately absent)
PUBLIC_INFO_KEYS = ("eta", "nu", "eta_d", "eta_d_dot", "eta_d_ddot", "theta", "theta_dot", "theta_ddot")

# S = [[0,-1,0],[1,0,0],[0,0,0]] (spec §1.1): R^T R_dot = r S


def rotation(psi: np.ndarray) -> np.ndarray:
    """R(psi), shape psi.shape + (3, 3) (spec §1.1, paper Eq. 2/7)."""
    c, s = np.cos(psi), np.sin(psi)
    r = np.zeros(np.shape(psi) + (3, 3))
    r[..., 0, 0] = c
    r[..., 0, 1] = -s
    r[..., 1, 0] = s
    r[..., 1, 1] = c
    r[..., 2, 2] = 1.0
    return r


def sat(x: np.ndarray) -> np.ndarray:
    """sat(x) = x for |x| <= 1, sgn(x) otherwise (paper Eq. 57 corrected, spec §8 erratum 24)."""
    return np.clip(x, -1.0, 1.0)


def smooth_sat(x: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """limit * tanh(x / limit), linear (= x) where limit is inf."""
    limit = np.broadcast_to(np.asarray(limit, float), np.shape(x))
    out = np.array(x, dtype=float, copy=True)
    fin = np.isfinite(limit)
    if np.any(fin):
        out[..., fin] = limit[fin] * np.tanh(out[..., fin] / limit[fin])
    return out


class FleetState:
    """The public per-step quantities of the fleet, stacked into arrays (agent order auv_0 .. auv_{N-1}).

    eta, nu, eta_d, eta_d_dot, eta_d_ddot: (N, 3); theta, theta_dot, theta_ddot: (N,); messages:
    (N receiver, N sender, 10) or None; t: float. Only the documented, non-privileged info keys are read.
    """

    __slots__ = PUBLIC_INFO_KEYS + ("messages", "t", "R", "eta_err", "eta_err_dot")

    def __init__(self, infos: dict, agents: list[str]) -> None:
        rows = [infos[a] for a in agents]
        for key in PUBLIC_INFO_KEYS:
            setattr(self, key, np.array([np.asarray(r[key], dtype=float) for r in rows]))
        self.messages = np.array([r["messages"] for r in rows], dtype=float) if "messages" in rows[0] else None
        self.t = float(rows[0].get("t", 0.0))
        self._derive()

    @classmethod
    def from_arrays(cls, fields: dict[str, np.ndarray]) -> FleetState:
        """A state of M vehicles (M rows, possibly from several fleets) from arrays keyed like the infos
        (``eta``, ``nu``, ``eta_d``, ``eta_d_dot``, ``eta_d_ddot`` (M, 3); ``theta*`` (M,)); no messages,
        ``t`` = 0. For the controllers whose law is per vehicle (``BaseController.per_vehicle``)."""
        st = cls.__new__(cls)
        for key in PUBLIC_INFO_KEYS:
            setattr(st, key, np.asarray(fields[key], dtype=float))
        st.messages, st.t = None, 0.0
        st._derive()
        return st

    def _derive(self) -> None:
        self.R = rotation(self.eta[:, 2])
        # eta~ = eta - eta_d with the heading wrapped; eta~_dot = R nu - eta_d_dot (spec §5, "Common")
        err = self.eta - self.eta_d
        err[:, 2] = wrap_angle(err[:, 2])
        self.eta_err = err
        self.eta_err_dot = np.einsum("nij,nj->ni", self.R, self.nu) - self.eta_d_dot


class BaseController(FleetPolicy):
    """Base class: public config, gain presets, the tau -> action map and the PettingZoo / SB3 interfaces.

    Parameters
    ----------
    config: the env's public :class:`EnvConfig` (``env.config``). Only public fields are used.
    preset: gain preset name, ``"paper"`` (the printed gains, spec §0) or ``"tuned"``.
    **overrides: any gain / option of the preset (see the subclass' ``PRESETS``); an unknown name
        raises ``TypeError``. ``action_dtype`` (default ``np.float32``) sets the dtype of the actions.
    """

    name: ClassVar[str] = "base"
    #: True when the law of each vehicle reads only its own state and reference (no messages, no
    #: controller state): :meth:`act_rows` then evaluates it for many vehicles of many fleets at once
    per_vehicle: ClassVar[bool] = False
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "tuned": {}}
    #: a classical law reads the infos, not the observation, computes a physical tau and maps it with the
    #: target config's own tau_scale(): any action mode, observation size, actuator envelope and fleet size
    capabilities: ClassVar[dict[str, Any]] = {"action_modes": ("force", "thrust_yaw"), "min_neighbor_slots": 0,
                                              "actuator_envelopes": "any", "fleet_sizes": (1, None)}

    def __init__(self, config: EnvConfig, preset: str = "tuned", **overrides: Any) -> None:
        if not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig (env.config), got {type(config).__name__}")
        if preset not in self.PRESETS:
            raise ValueError(f"{type(self).__name__}: preset must be one of {tuple(self.PRESETS)}, got {preset!r}")
        self.action_dtype = np.dtype(overrides.pop("action_dtype", np.float32))
        params = dict(self.PRESETS[preset])
        unknown = sorted(set(overrides) - set(params))
        if unknown:
            raise TypeError(f"{type(self).__name__}: unknown option(s) {unknown}; allowed: {sorted(params)}")
        params.update(overrides)
        self.preset = preset
        self.params = params
        self.config = config
        self.n = config.n_agents
        self.dt = float(config.dt)
        self.agents = [f"auv_{i}" for i in range(self.n)]
        self.path = build_path(config)
        self.offsets = formation_offsets(config.formation, self.n, config.formation_spacing)
        self.graph = comm_graph_matrix(config).astype(bool)
        self.leader_access = leader_access_vector(config).astype(float)
        self.tau_pos, self.tau_neg = (np.asarray(a, float) for a in config.tau_scale())
        self.action_mode = config.action_mode
        self.vehicle = config.vehicle  # nominal model (Table 6); the payload is unknown
        self.M = mass_diagonal(self.vehicle)  # (3,) diag(m11, m22, m33)
        self.last_tau = np.zeros((self.n, 3))
        self.last_state: FleetState | None = None
        self._setup()
        self.reset()

    # ------------------------------------------------------------------ to override
    def _setup(self) -> None:
        """Subclass hook: derive arrays from ``self.params`` (called once)."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (controllers are deterministic; ``seed`` is accepted for API symmetry)."""
        self.last_tau = np.zeros((self.n, 3))
        self.last_state = None

    def compute_tau(self, st: FleetState) -> np.ndarray:
        """Body-frame force (N, 3) asked for at this step, before saturation."""
        raise NotImplementedError

    # ------------------------------------------------------------------ model helpers
    def model_terms(self, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal C(nu) and D(nu), (N, 3, 3) each (spec §1.3; paper Eqs. 1-5 with errata 1-3)."""
        return coriolis_matrix(self.vehicle, nu), damping_matrix(self.vehicle, nu)

    def tau_to_action(self, tau: np.ndarray) -> np.ndarray:
        """Inverse of the env's action map: a = tau / tau_max (tau >= 0), tau / (-tau_min) (tau < 0), clipped.

        ``thrust_yaw`` mode drops the sway force: the action is (X, N). Returns (N, A) float64.
        """
        tau = np.asarray(tau, dtype=float)
        a = np.where(tau >= 0.0, tau / self.tau_pos, tau / self.tau_neg)
        a = np.clip(a, -1.0, 1.0)
        if self.action_mode == "thrust_yaw":
            a = a[:, [0, 2]]
        return a

    # ------------------------------------------------------------------ interfaces
    def _agents_of(self, infos: dict) -> list[str]:
        missing = [a for a in self.agents if a not in infos]
        if missing:
            raise ValueError(f"{type(self).__name__}: infos lacks agent(s) {missing}")
        return self.agents

    def act(self, observation: np.ndarray | None, infos: dict | None, deterministic: bool = True) -> np.ndarray:
        """Actions (N, A) from the infos dict of a parallel env (the per-agent documented fields).

        ``observation`` is not used: the normalised observation does not carry eta, nu, eta_d exactly.
        """
        if infos is None or not isinstance(infos, dict) or not infos:
            raise ValueError(
                f"{type(self).__name__} is a classical controller: it needs the env's infos dict "
                "(eta, nu, eta_d, ... per agent); pass info=infos to predict()"
            )
        st = FleetState(infos, self._agents_of(infos))
        tau = np.asarray(self.compute_tau(st), dtype=float)
        self.last_tau = tau
        self.last_state = st
        return self.tau_to_action(tau).astype(self.action_dtype)

    def act_rows(self, fields: dict[str, np.ndarray]) -> np.ndarray:
        """Actions (M, A) for M vehicles of any fleets at once (:meth:`FleetState.from_arrays`); only for a
        ``per_vehicle`` law, whose action of a vehicle does not depend on the others or on the past."""
        if not self.per_vehicle:
            raise TypeError(f"{type(self).__name__} couples the vehicles or keeps state: call act() per fleet")
        tau = np.asarray(self.compute_tau(FleetState.from_arrays(fields)), dtype=float)
        return self.tau_to_action(tau).astype(self.action_dtype)  # as act() returns them

    def __call__(self, observations: dict | None, infos: dict | None = None) -> dict[str, np.ndarray]:
        """PettingZoo parallel API: ``{agent: action}`` (float32 by default); only ``infos`` is read."""
        a = self.act(None, infos)
        return {ag: a[i] for i, ag in enumerate(self.agents)}

    # ------------------------------------------------------------------ neighbours
    def neighbour_errors(self, st: FleetState, timeout: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tracking errors eta~_j of the neighbours from the received messages, and the adjacency a_ij(t).

        For receiver i and sender j with a valid message not older than ``timeout`` (default the env's
        ``message_timeout``), eta~_j = eta_j - eta_d,j(theta_j) with j's public designation vector l_j.
        The message (theta_j, theta_dot_j, x, y, psi, u, v, r) is dead-reckoned over its age
        (theta_j + age theta_dot_j, position + age R(psi) [u, v], psi + age r). eta_d,j needs only
        theta_j (``paths.reference`` with theta_dot = theta_ddot = 0: the pose part does not depend on
        them). Under the paper's ``comm_range_rule="theta"`` the link also needs |theta_i - theta_j| < R.
        Returns (err (N, N, 3), a (N, N) float with a_ii = 0).
        """
        from auv_formation_env.core.paths import reference

        n = self.n
        msg = st.messages
        if msg is None:
            return np.zeros((n, n, 3)), np.zeros((n, n))
        timeout = self.config.message_timeout if timeout is None else timeout
        valid = (msg[..., 0] > 0.5) & (msg[..., 1] <= timeout)
        valid &= ~np.eye(n, dtype=bool)
        age = np.where(valid, msg[..., 1], 0.0)
        theta_j = np.where(valid, msg[..., 2] + age * msg[..., 3], 0.0)
        psi = msg[..., 6]
        c, s = np.cos(psi), np.sin(psi)
        u, v, r = msg[..., 7], msg[..., 8], msg[..., 9]
        x = msg[..., 4] + age * (c * u - s * v)
        y = msg[..., 5] + age * (s * u + c * v)
        psi = psi + age * r
        if self.config.comm_range_rule == "theta":
            valid &= np.abs(st.theta[:, None] - theta_j) < self.config.consensus_range
        # reference() takes offsets per last axis: evaluate row-wise on the (N recv, N send) grid
        eta_dj, _, _ = reference(self.path, theta_j, 0.0, 0.0, self.offsets)
        err = np.stack([x - eta_dj[..., 0], y - eta_dj[..., 1], wrap_angle(psi - eta_dj[..., 2])], axis=-1)
        err = np.where(valid[..., None], err, 0.0)
        return err, valid.astype(float)

    # ------------------------------------------------------------------ misc
    def __repr__(self) -> str:
        return f"{type(self).__name__}(preset={self.preset!r}, n_agents={self.n})"
