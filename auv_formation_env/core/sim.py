"""The batched formation simulator: one code path for a single env (B = 1) and B vectorised copies.

Per control step of length dt (spec §5.5, with the acoustic channel added)::

    1. clip the normalised action, map it to tau (saturation), apply due payload events
    2. leader: RK4 of theta_0 (Eq. 79); followers: RK4 sub-steps of the consensus law (Eq. 16) on the
       neighbour estimates received so far (core.consensus)
    3. plant: ``substeps`` RK4 steps of the 3-DOF model with tau and the current held (core.vehicle)
    4. t += dt; the Gauss-Markov current moves
    5. due vehicles broadcast; messages that have arrived are delivered (core.comms)
    6. consensus state, reference (core.paths), observation, reward, termination

State arrays are component-first where the physics works on them (``x`` (6, B, N)); everything handed
out (``outputs``) is ``(B, N, ...)``.
"""

from __future__ import annotations

import numpy as np

from ..config import EnvConfig
from . import rng
from .arrays import max_last, min_last, pairwise_sq_dist, sum_last
from .comms import T_SEND, AcousticChannel, ChannelParams
from .consensus import (
    CONSTANT_SPEED_PATHS,
    consensus_accel,
    consensus_rate,
    consensus_substeps,
    integrate_consensus,
    integrate_leader,
    steady_lag,
    target_rate,
)
from .current import CurrentModel
from .formation import formation_offsets
from .observation import build_observation
from .paths import Path, leader_rate, make_path, reference, wrap_angle
from .reward import reward_costs, total_reward
from .vehicle import DynamicsCoefficients, rk4_step

__all__ = ["FormationSim", "build_path", "comm_graph_matrix"]

_MAX_INIT_TRIES = 64


def build_path(cfg: EnvConfig) -> Path:
    """The configured path object (spec §4)."""
    if isinstance(cfg.path, Path):
        return cfg.path
    kwargs = {
        "circle": {"radius": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "sinusoid": {"amplitude": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "sinusoid_sin": {"amplitude": cfg.path_scale, "wavelength": cfg.path_wavelength},
        "line": {"heading": cfg.line_heading},
        "lemniscate": {"scale": cfg.path_scale, "wavelength": cfg.path_wavelength},
    }[cfg.path]
    return make_path(cfg.path, **kwargs)


def comm_graph_matrix(cfg: EnvConfig) -> np.ndarray:
    """(N, N) bool adjacency a_ij of who may hear whom (undirected for the named graphs)."""
    n = cfg.n_agents
    if not isinstance(cfg.comm_graph, str):
        g = np.asarray(cfg.comm_graph, dtype=bool)
    elif cfg.comm_graph == "complete":
        g = np.ones((n, n), dtype=bool)
    else:
        g = np.zeros((n, n), dtype=bool)
        i = np.arange(n - 1)
        g[i, i + 1] = g[i + 1, i] = True
        if cfg.comm_graph == "ring" and n > 2:
            g[0, n - 1] = g[n - 1, 0] = True
    return g & ~np.eye(n, dtype=bool)


def leader_access_vector(cfg: EnvConfig) -> np.ndarray:
    """(N,) bool a_i0: which followers know the virtual leader's theta_0."""
    n = cfg.n_agents
    if cfg.leader_access == "all":
        return np.ones(n, dtype=bool)
    if cfg.leader_access == "first":
        return np.arange(n) == 0
    return np.asarray(cfg.leader_access, dtype=bool)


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


class FormationSim:
    """B copies of an N-AUV formation scenario, stepped in lock-step."""

    def __init__(self, cfg: EnvConfig, n_batch: int = 1) -> None:
        if not isinstance(n_batch, (int, np.integer)) or isinstance(n_batch, bool) or n_batch < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {n_batch!r}")
        self.cfg = cfg
        self.B, self.N = int(n_batch), cfg.n_agents
        self.A = cfg.action_dim
        self.path = build_path(cfg)
        self.offsets = formation_offsets(cfg.formation, self.N, cfg.formation_spacing)
        self.graph = comm_graph_matrix(cfg)
        self.access = leader_access_vector(cfg)
        self.access_f = self.access.astype(float)
        self._diag = np.arange(self.N)
        self.channel = AcousticChannel(channel_params(cfg, self.graph), self.B, self.N)
        self.n_sub_consensus = consensus_substeps(
            self.N, cfg.dt, cfg.consensus_gamma, cfg.consensus_beta, cfg.consensus_eps
        )
        self.current_model = CurrentModel(
            cfg.current, cfg.current_speed, cfg.current_direction, cfg.current_sigma, cfg.current_tau, cfg.dt
        )
        self.tau_pos, self.tau_neg = cfg.tau_scale()
        self.tau_pos_col = self.tau_pos[:, None, None]
        self.tau_neg_col = self.tau_neg[:, None, None]
        # theta_0' = U_0 / |p'| is a constant on the circle and the line: skip the path evaluations
        self.const_rate = (
            float(leader_rate(self.path, np.zeros(1), cfg.leader_speed)[0][0])
            if isinstance(self.path, CONSTANT_SPEED_PATHS)
            else None
        )
        self.weights = cfg.weights
        b, n = self.B, self.N
        self.x = np.zeros((6, b, n))
        self.theta = np.zeros((b, n))
        self.theta0 = np.zeros(b)
        self.sender_rate = np.zeros((b, n))  # consensus rate each vehicle would broadcast now (1/s)
        self.t = np.zeros(b)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.seeds = np.zeros(b, dtype=np.uint64)
        self.episode = np.full(b, -1, dtype=np.int64)
        self.keys = np.zeros(b, dtype=np.uint64)
        self.dm = np.zeros((b, n))
        self.coefs = DynamicsCoefficients(cfg.vehicle, self.dm)
        n_events = len(cfg.payload_events) + (n if cfg.payload_random_mass > 0 else 0)
        self.ev_time = np.full((b, n_events), np.inf)
        self.ev_agent = np.zeros((b, n_events), dtype=np.int64)
        self.ev_mass = np.zeros((b, n_events))
        self.current_mean = np.zeros((2, b, 1))
        self.current_w = np.zeros((2, b, 1))
        self.action = np.zeros((b, n, 3))
        self.prev_action = np.zeros((b, n, 3))
        self.tau = np.zeros((3, b, n))
        self.out: dict[str, np.ndarray] = {}
        self._cons: dict[str, np.ndarray] = {}

    # ================================================================== reset
    def reset(
        self,
        mask: np.ndarray | None = None,
        seeds: np.ndarray | None = None,
        eta: np.ndarray | None = None,
        nu: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Start new episodes in the copies of ``mask`` (default all).

        ``seeds`` (B,) int: reseed those copies (episode counter back to 0); None continues each copy's
        seed with the next episode (a never-seeded copy draws its seed from OS entropy). ``eta``/``nu``
        (N, 3): fixed initial poses / body velocities for these copies.
        """
        m = np.ones(self.B, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if seeds is not None:
            self.seeds[m] = np.asarray(seeds, dtype=np.uint64)[m]
            self.episode[m] = 0
        else:
            fresh = m & (self.episode < 0)
            if fresh.any():
                entropy = np.random.SeedSequence().generate_state(int(fresh.sum()), dtype=np.uint64)
                self.seeds[fresh] = entropy
            self.episode[m] += 1
        self.keys[m] = rng.episode_keys(self.seeds[m], self.episode[m])
        keys = self.keys[m]
        self.t[m] = 0.0
        self.step_count[m] = 0
        self.theta0[m] = 0.0
        self.theta[m] = self._initial_theta()
        self._init_payload(m, keys)
        if self.current_model.active:
            mean, w = self.current_model.initial(keys)
            self.current_mean[:, m] = mean
            self.current_w[:, m] = w
        self.x[:, m] = self._initial_state(m, keys, eta, nu)
        self.action[m] = 0.0
        self.prev_action[m] = 0.0
        self.tau[:, m] = 0.0
        self.channel.reset(m, self.t)
        self.sender_rate = np.where(m[:, None], self._consensus_state()["theta_dot"], self.sender_rate)
        self._observe()
        return self.out

    def _initial_theta(self) -> np.ndarray:
        """theta_i(0): the spec's steady initialisation theta_0 - xi* (L + A_0)^-1 1, or zero (§3.4)."""
        if self.cfg.theta_init == "zero":
            return np.zeros(self.N)
        c = self.cfg
        rate0 = leader_rate(self.path, np.zeros(1), c.leader_speed)[0][0]
        xi_star = float(steady_lag(rate0, c.consensus_gamma, c.consensus_beta, c.consensus_eps))
        lap = np.diag(self.graph.sum(1)) - self.graph.astype(float) + np.diag(self.access.astype(float))
        lag = np.linalg.lstsq(lap, np.ones(self.N), rcond=None)[0] * xi_star
        return -lag

    def _init_payload(self, m: np.ndarray, keys: np.ndarray) -> None:
        c = self.cfg
        self.dm[m] = 0.0
        k = len(c.payload_events)
        for e, (t_ev, agent, mass) in enumerate(c.payload_events):
            self.ev_time[m, e] = t_ev
            self.ev_agent[m, e] = agent
            self.ev_mass[m, e] = mass
        if c.payload_random_mass > 0:
            u = rng.uniform(keys, 0, rng.STREAMS["payload"], (2, self.N))
            self.ev_time[m, k:] = u[:, 0] * c.max_cycles * c.dt
            self.ev_agent[m, k:] = np.arange(self.N)
            self.ev_mass[m, k:] = (2.0 * u[:, 1] - 1.0) * c.payload_random_mass
        self.coefs = DynamicsCoefficients(c.vehicle, self.dm)

    def _initial_state(
        self, m: np.ndarray, keys: np.ndarray, eta: np.ndarray | None, nu: np.ndarray | None
    ) -> np.ndarray:
        """(6, Bm, N) initial states: fixed, or uniform around the slots with pairwise separation."""
        c = self.cfg
        bm = int(m.sum())
        eta_d, _, _ = reference(self.path, self.theta[m], 0.0, 0.0, self.offsets)
        x0 = np.zeros((6, bm, self.N))
        fixed_eta = eta if eta is not None else c.init_eta
        fixed_nu = nu if nu is not None else c.init_nu
        if fixed_eta is not None:
            x0[0:3] = np.asarray(fixed_eta, dtype=float).T[:, None, :]
        else:
            todo = np.ones(bm, dtype=bool)
            for attempt in range(_MAX_INIT_TRIES):
                draw = self._random_poses(keys[todo], attempt, eta_d[todo])
                x0[0:3, todo] = draw
                todo = self._too_close(x0[0:2]) if attempt < _MAX_INIT_TRIES - 1 else todo & False
                if not todo.any():
                    break
        if fixed_nu is not None:
            x0[3:6] = np.asarray(fixed_nu, dtype=float).T[:, None, :]
        else:
            u = rng.uniform(keys, 10_000, rng.STREAMS["init"], (self.N,))
            x0[3] = c.init_speed + c.init_speed_noise * (2.0 * u - 1.0)
        return x0

    def _random_poses(self, keys: np.ndarray, attempt: int, eta_d: np.ndarray) -> np.ndarray:
        c = self.cfg
        u = rng.uniform(keys, attempt, rng.STREAMS["init"], (3, self.N))
        radius = c.init_pos_noise * np.sqrt(u[:, 0])
        angle = 2.0 * np.pi * u[:, 1]
        pose = np.empty((3,) + radius.shape)
        pose[0] = eta_d[..., 0] + radius * np.cos(angle)
        pose[1] = eta_d[..., 1] + radius * np.sin(angle)
        pose[2] = wrap_angle(eta_d[..., 2] + c.init_heading_noise * (2.0 * u[:, 2] - 1.0))
        return pose

    def _too_close(self, pos: np.ndarray) -> np.ndarray:
        if self.N < 2 or self.cfg.safety_radius <= 0:
            return np.zeros(pos.shape[1], dtype=bool)
        d2 = pairwise_sq_dist(pos[0], pos[1])
        d2[:, self._diag, self._diag] = np.inf
        return np.any(d2 < (2.0 * self.cfg.safety_radius) ** 2, axis=(1, 2))

    # ================================================================== step
    def step(self, action: np.ndarray) -> dict[str, np.ndarray]:
        """Advance every copy by one control period under ``action`` (B, N, A), normalised to [-1, 1].

        Non-finite actions must be rejected by the caller; out-of-range actions are clipped here.
        """
        c = self.cfg
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        self.prev_action = self.action
        self.action = np.zeros((self.B, self.N, 3))
        if self.A == 3:
            self.action[...] = a
        else:
            self.action[..., 0] = a[..., 0]
            self.action[..., 2] = a[..., 1]
        ab = self.action.transpose(2, 0, 1)
        self.tau = ab * np.where(ab >= 0.0, self.tau_pos_col, self.tau_neg_col)
        self._apply_payload_events()
        current = self.current_mean + self.current_w if self.current_model.active else None

        theta0_new = integrate_leader(self.path, self.theta0, c.leader_speed, c.dt)
        cons = self._cons
        a0 = cons["a0"]
        p = cons["s0"] + a0 * self.theta0[:, None]
        q = cons["s1"] + a0 * ((theta0_new - self.theta0) / c.dt)[:, None]
        gains = (c.consensus_gamma, c.consensus_beta, c.consensus_eps)
        theta_new = integrate_consensus(self.theta, cons["deg"], p, q, c.dt, self.n_sub_consensus, *gains)
        # what each vehicle will broadcast: its rate at the end of the step, from what it has heard so far
        self.sender_rate = target_rate(theta_new, cons["deg"], p, q, c.dt, *gains)
        self.theta = theta_new
        self.theta0 = theta0_new

        h = c.dt / c.substeps
        x = self.x
        for _ in range(c.substeps):
            x = rk4_step(x, self.tau, self.coefs, current, h)
        self.x = x
        self.t = self.t + c.dt
        self.step_count += 1
        if self.current_model.active:
            self.current_w = self.current_model.advance(self.current_w, self.keys, self.step_count)
        self._observe()
        return self.out

    def _apply_payload_events(self) -> None:
        if self.ev_time.shape[1] == 0:
            return
        due = self.ev_time <= self.t[:, None] + 1e-9
        if not due.any():
            return
        bi, ei = np.nonzero(due)
        np.add.at(self.dm, (bi, self.ev_agent[bi, ei]), self.ev_mass[bi, ei])
        self.ev_time[bi, ei] = np.inf
        self.coefs = DynamicsCoefficients(self.cfg.vehicle, self.dm)

    # ================================================================== observe
    def _observe(self) -> None:
        c = self.cfg
        ch = self.channel
        fire = ch.due_senders(self.t)
        dist = self._true_distances()
        if fire.any():
            # a message carries the sender's instantaneous consensus rate, from what it has heard so far
            msg = np.concatenate([self.theta[None], self.sender_rate[None], self.x])
            ch.broadcast(fire, msg, self.t, self.keys, self.step_count, dist=dist)
        n_heard = ch.deliver(self.t)
        cons = self._consensus_state()
        cons["theta_ddot"] = self._feedforward(cons)
        self._cons = cons
        eta_d, eta_d_dot, eta_d_ddot = reference(
            self.path, self.theta, cons["theta_dot"], cons["theta_ddot"], self.offsets
        )
        x = self.x
        ex = x[0] - eta_d[..., 0]
        ey = x[1] - eta_d[..., 1]
        pos_error = np.sqrt(ex * ex + ey * ey)  # (np.hypot is ~9x slower here)
        heading_error = wrap_angle(x[2] - eta_d[..., 2])
        che = np.cos(heading_error)
        formation_error = _formation_error(ex, ey)
        min_dist = np.sqrt(min_last(self._dist2)) if self.N > 1 else np.full((self.B, 1), np.inf)
        collision = min_dist < c.safety_radius
        obs = build_observation(
            x, eta_d, eta_d_dot, eta_d_ddot, np.sin(heading_error), che, cons["xi"], cons["theta_dot"],
            self.action, ch.table, cons["valid"], cons["age"], c.n_neighbors_observed,
        )
        costs = reward_costs(
            pos_error, heading_error, formation_error, self.action, self.prev_action, collision,
            c.tracking_scale, c.formation_scale, cos_heading_error=che,
        )
        raw = {
            "pos_error": pos_error, "heading_error": heading_error, "formation_error": formation_error,
            "min_distance": min_dist, "action": self.action, "prev_action": self.prev_action,
        }
        reward, terms = total_reward(costs, self.weights, c.reward_fn, raw)
        finite = np.isfinite(sum_last(x.sum(axis=0)))  # a NaN or inf anywhere in a copy's state propagates
        diverged = max_last(pos_error) > c.divergence_bound
        collided = min_last(min_dist) < c.safety_radius
        terminated = ~finite | diverged | (collided & c.terminate_on_collision)
        self.out = {
            "obs": obs,
            "reward": reward,
            "terminated": terminated,
            "truncated": (self.step_count >= c.max_cycles) & ~terminated,
            "eta": x[0:3].transpose(1, 2, 0),
            "nu": x[3:6].transpose(1, 2, 0),
            "eta_d": eta_d,
            "eta_d_dot": eta_d_dot,
            "eta_d_ddot": eta_d_ddot,
            "theta": self.theta,
            "theta_dot": cons["theta_dot"],
            "theta_ddot": cons["theta_ddot"],
            "tau": self.tau.transpose(1, 2, 0),
            "action": self.action,
            "pos_error": pos_error,
            "heading_error": heading_error,
            "formation_error": formation_error,
            "consensus_error": cons["xi"],
            "n_heard": n_heard,
            "min_distance": min_dist,
            "collision": collision,
            "diverged": diverged,
            "nonfinite": ~finite,
            "t": self.t,
            "terms": terms,
            "truth_payload": self.dm,
            "truth_current": (self.current_mean + self.current_w)[:, :, 0].T
            if self.current_model.active
            else np.zeros((self.B, 2)),
            "truth_theta0": self.theta0,
        }

    def _true_distances(self) -> np.ndarray:
        """(B, N, N) centre distances (m); also keeps their squares with +inf on the diagonal."""
        d2 = pairwise_sq_dist(self.x[0], self.x[1])
        dist = np.sqrt(d2)
        d2[:, self._diag, self._diag] = np.inf
        self._dist2 = d2
        return dist

    def _nominal_rate(self, theta: np.ndarray) -> np.ndarray | float:
        """U_0 / |p'(theta)| (1/s): the leader's law evaluated anywhere on the path (Eq. 79)."""
        if self.const_rate is not None:
            return self.const_rate
        return leader_rate(self.path, theta, self.cfg.leader_speed)[0]

    def _consensus_state(self) -> dict[str, np.ndarray]:
        """Neighbour sums from received messages, xi_i and theta_dot_i (spec §3.3, Eq. 16)."""
        c = self.cfg
        ch = self.channel
        age = ch.age(self.t)
        valid = age <= c.message_timeout
        # Neighbour estimate: received theta_j advanced at the nominal path rate U_0/|p'(theta_j)|, which
        # every vehicle can compute onboard. Extrapolating with the sender's own (fast) consensus rate
        # instead feeds the rate back across vehicles and is unstable at acoustic update periods.
        rate_hat = self._nominal_rate(ch.table[0])
        theta_hat = ch.table[0] + rate_hat * np.where(valid, age, 0.0)
        th = self.theta
        a0 = self.access_f
        if c.comm_range_rule == "theta":
            valid = valid & (np.abs(th[..., None] - theta_hat) < c.consensus_range)
            a0 = a0 * (np.abs(th - self.theta0[:, None]) < c.consensus_range)
        w = valid.astype(float)
        s0 = sum_last(w * theta_hat)
        s1 = sum_last(w * rate_hat)  # rate of s0 along the extrapolation (for the integrator)
        deg = sum_last(w) + a0
        xi = deg * th - s0 - a0 * self.theta0[:, None]
        theta_dot = consensus_rate(xi, c.consensus_gamma, c.consensus_beta, c.consensus_eps)
        return {
            "valid": valid, "age": age, "w": w, "a0": a0, "s0": s0, "s1": s1, "deg": deg, "xi": xi,
            "theta_dot": theta_dot,
        }

    def _feedforward(self, cons: dict[str, np.ndarray]) -> np.ndarray:
        """theta_ddot_i = -(gamma + beta_c g'(xi)) xi_dot with the neighbours' rates from their messages.

        The nominal path rate misses the neighbours' lag dynamics (theta_ddot was 25 % off on the
        sinusoid with it). A message delivered in the step it was sent (zero delay, e.g. perfect comms)
        carries the sender's rate after this same exchange, as in the spec's coupled law; a delayed one
        carries the rate the sender had when it sent it.
        """
        c = self.cfg
        ch = self.channel
        same_step = cons["valid"] & (ch.table[T_SEND] == self.t[:, None, None])
        if same_step.any():
            ch.table[1] = np.where(same_step, cons["theta_dot"][:, None, :], ch.table[1])
        rates_heard = sum_last(cons["w"] * np.where(cons["valid"], ch.table[1], 0.0))
        theta0_dot = self._nominal_rate(self.theta0)
        a0 = cons["a0"]
        leader = a0 * (theta0_dot[:, None] if np.ndim(theta0_dot) else theta0_dot)
        xi_dot = cons["deg"] * cons["theta_dot"] - rates_heard - leader
        return consensus_accel(cons["xi"], xi_dot, c.consensus_gamma, c.consensus_beta, c.consensus_eps)


def _formation_error(ex: np.ndarray, ey: np.ndarray) -> np.ndarray:
    """mean_j |e_i - e_j| with e = p - p_d: how far the relative positions are from the slots (m)."""
    n = ex.shape[-1]
    if n < 2:
        return np.zeros_like(ex)
    return sum_last(np.sqrt(pairwise_sq_dist(ex, ey))) / (n - 1)
