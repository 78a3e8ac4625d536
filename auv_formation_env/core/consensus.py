"""Distributed consensus on path parameters and the virtual leader (spec §3, paper Eqs. 16-19, 79).

Each follower i integrates its own path parameter theta_i with the variable-structure law of Eq. 16,
smoothed by the spec's boundary layer (§3.4)::

    xi_i       = sum_j a_ij (theta_i - theta_j) + a_i0 (theta_i - theta_0)
    theta_i'   = -gamma xi_i - beta_c tanh(xi_i / eps)
    theta_i''  = -(gamma + beta_c / eps sech^2(xi_i / eps)) xi_i'

Followers never see each other's true theta_j: they use the last acoustic message from j, advanced at the
nominal path rate, theta_hat_j(t) = theta_j(t_s) + U_0/|p'(theta_j(t_s))| (t - t_s), which any vehicle can
compute onboard (the path and U_0 are known to all). Over one control step the neighbour sum is therefore
linear in time, and so is the leader term when theta_0 is interpolated along its chord; the per-vehicle ODE
becomes ``theta_i' = F(deg_i theta_i - (P_i + Q_i tau))``. With perfect communication (a message from
everyone every step, no delay) this is the spec's coupled law up to an O(dt) hold error of the neighbours'
deviation from the nominal rate, and it is exact on the spec's steady solution on the circle (all rates
equal to the leader's). Extrapolating with the sender's own consensus rate instead was tried and
rejected: the rate carries the law's fast mode (time constant 1/(4 deg) s) and feeding it across vehicles
diverged at dt = 0.5 s.

The law is stiff: its Jacobian is as large as -(gamma + beta_c/eps) deg_i, i.e. -4 N for the paper's
gains and a complete graph, so explicit RK4 (the spec's integrator, §3.4) needs
(gamma + beta_c/eps) deg_max h < 2.785. :func:`consensus_substeps` picks the number of RK4 sub-steps per
control step that keeps this product inside the stability interval with a 10 % margin, for any dt and N.
An exponential Rosenbrock-Euler step (one evaluation per control step) was tried and rejected: it
linearises tanh at the step start, and from a large disagreement the saturated slope overshoots the
boundary layer into a +-beta_c/gamma limit cycle (N = 10, dt = 1 s never converged; RK4 does).
"""

from __future__ import annotations

import math

import numpy as np

from .paths import Circle, Path, StraightLine, leader_rate

CONSTANT_SPEED_PATHS = (Circle, StraightLine)

__all__ = [
    "CONSTANT_SPEED_PATHS",
    "RK4_STABILITY_LIMIT",
    "consensus_accel",
    "consensus_rate",
    "consensus_substeps",
    "integrate_consensus",
    "integrate_leader",
    "leader_speed_rate",
    "steady_lag",
    "target_rate",
]

RK4_STABILITY_LIMIT = 2.785  # |lambda h| on the negative real axis
_STABILITY_MARGIN = 0.9


def consensus_rate(xi: np.ndarray, gamma: float, beta_c: float, eps: float) -> np.ndarray:
    """theta_dot = -gamma xi - beta_c tanh(xi / eps) (Eq. 16 with the boundary layer, spec §3.4)."""
    return -gamma * xi - beta_c * np.tanh(xi * (1.0 / eps))


def consensus_accel(xi: np.ndarray, xi_dot: np.ndarray, gamma: float, beta_c: float, eps: float) -> np.ndarray:
    """theta_ddot = -(gamma + beta_c g'(xi)) xi_dot with g = tanh(./eps) (spec §3.3)."""
    sech2 = 1.0 - np.tanh(xi * (1.0 / eps)) ** 2
    return -(gamma + (beta_c / eps) * sech2) * xi_dot


def consensus_substeps(max_degree: int, dt: float, gamma: float, beta_c: float, eps: float) -> int:
    """Number of RK4 sub-steps per control step that keeps the consensus integrator stable."""
    stiffness = (gamma + beta_c / eps) * max(max_degree, 1)
    return max(1, math.ceil(stiffness * dt / (_STABILITY_MARGIN * RK4_STABILITY_LIMIT)))


def integrate_consensus(
    theta: np.ndarray,
    deg: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    dt: float,
    n_sub: int,
    gamma: float,
    beta_c: float,
    eps: float,
) -> np.ndarray:
    """RK4 over one control step of theta_i' = F(deg_i theta_i - (p_i + q_i tau)), tau in [0, dt].

    All arrays are ``(B, N)``: ``deg`` = sum_j a_ij + a_i0, ``p`` = the neighbour-and-leader sum at the
    step start, ``q`` its rate. Returns theta at the end of the step.
    """
    h = dt / n_sub
    th = theta
    for k in range(n_sub):
        t0 = k * h
        k1 = target_rate(th, deg, p, q, t0, gamma, beta_c, eps)
        k2 = target_rate(th + (0.5 * h) * k1, deg, p, q, t0 + 0.5 * h, gamma, beta_c, eps)
        k3 = target_rate(th + (0.5 * h) * k2, deg, p, q, t0 + 0.5 * h, gamma, beta_c, eps)
        k4 = target_rate(th + h * k3, deg, p, q, t0 + h, gamma, beta_c, eps)
        th = th + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return th


def target_rate(
    theta: np.ndarray,
    deg: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    tau: float,
    gamma: float,
    beta_c: float,
    eps: float,
) -> np.ndarray:
    """theta_i' = F(deg_i theta_i - (p_i + q_i tau)) at time tau into the step (Eq. 16, boundary layer)."""
    xi = deg * theta - (p + q * tau)
    return -gamma * xi - beta_c * np.tanh(xi * (1.0 / eps))


def leader_speed_rate(path: Path, theta0: np.ndarray, speed: float) -> np.ndarray:
    """theta_0' = U_0 / |p'(theta_0)| (Eq. 79 with the spec's U_0, §3.1)."""
    return leader_rate(path, theta0, speed)[0]


def integrate_leader(path: Path, theta0: np.ndarray, speed: float, dt: float) -> np.ndarray:
    """RK4 step of the virtual leader's path parameter (Eq. 79); the leader moves at exactly U_0 m/s.

    On paths with a constant |p'| (circle, straight line) theta_0' is constant and the step is exact.
    """
    if isinstance(path, CONSTANT_SPEED_PATHS):
        return theta0 + dt * leader_speed_rate(path, theta0, speed)
    k1 = leader_speed_rate(path, theta0, speed)
    k2 = leader_speed_rate(path, theta0 + 0.5 * dt * k1, speed)
    k3 = leader_speed_rate(path, theta0 + 0.5 * dt * k2, speed)
    k4 = leader_speed_rate(path, theta0 + dt * k3, speed)
    return theta0 + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def steady_lag(rate: np.ndarray | float, gamma: float, beta_c: float, eps: float) -> np.ndarray:
    """xi* solving gamma xi + beta_c tanh(xi/eps) = rate (Newton; the left side is strictly increasing).

    In steady state every theta moves at the leader's rate, so -gamma xi_i - beta_c tanh(xi_i/eps) =
    rate gives xi_i = -xi*, and the followers trail the leader by xi* (L + A_0)^-1 1
    (spec §3.4: xi* = 0.2655 on the circle at U_0 = 1).
    """
    target = np.asarray(rate, dtype=float)
    xi = target / (gamma + beta_c / eps)
    for _ in range(60):
        t = np.tanh(xi / eps)
        f = gamma * xi + beta_c * t - target
        fp = gamma + (beta_c / eps) * (1.0 - t * t)
        step = f / fp
        xi = xi - step
        if np.all(np.abs(step) < 1e-15 * (1.0 + np.abs(xi))):
            break
    return xi
