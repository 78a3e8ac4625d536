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

The compiled right-hand sides (:func:`consensus_rhs`, :func:`leader_rhs`) are stepped by the core's one RK4
(``core.rk4``); ``core.physics`` assembles deg, p and q from the channel each step. The followers' ODEs are
independent given deg, p and q, so the batched step integrates a whole chunk of copies' followers in one
:func:`consensus_rhs` loop, which vectorises with the core's own ``tanh`` (``core.mathfn``).
"""

from __future__ import annotations

import math

import numpy as np

from .graph import max_degree
from .jit import njit
from .mathfn import tanh
from .paths import nominal_rate
from .rk4 import make_rk4

__all__ = [
    "RK4_STABILITY_LIMIT",
    "consensus_rhs",
    "consensus_rk4",
    "consensus_substeps",
    "degree_bound",
    "substep_count",
    "law",
    "law_of",
    "law_slope",
    "leader_rhs",
    "leader_rk4",
    "steady_lag",
    "tanh",
]

RK4_STABILITY_LIMIT = 2.785  # |lambda h| on the negative real axis
_STABILITY_MARGIN = 0.9


@njit
def law(xi: float, gamma: float, beta_c: float, eps: float) -> float:
    """theta_dot = -gamma xi - beta_c tanh(xi / eps) (Eq. 16 with the boundary layer, spec §3.4)."""
    return law_of(xi, tanh(xi * (1.0 / eps)), gamma, beta_c)


@njit
def law_of(xi: float, g: float, gamma: float, beta_c: float) -> float:
    """:func:`law` from xi and g = tanh(xi / eps), when g is needed again (:func:`law_slope`)."""
    return -gamma * xi - beta_c * g


@njit
def law_slope(g: float, gamma: float, beta_c: float, eps: float) -> float:
    """d theta_dot / d xi = -(gamma + beta_c g'(xi)) from g = tanh(xi / eps) (spec §3.3)."""
    return -(gamma + (beta_c / eps) * (1.0 - g * g))


@njit
def consensus_rhs(theta: np.ndarray, tau: float, args: tuple, out: np.ndarray) -> None:
    """theta_i' = F(deg_i theta_i - (p_i + q_i tau)) at time tau into the step, for every follower i.

    ``args`` = (deg, p, q (N,) each, gamma, beta_c, eps): deg = sum_j a_ij + a_i0, p = the neighbour-and-
    leader sum at the step start, q its rate (see the module docstring).
    """
    deg, p, q, gamma, beta_c, eps = args
    for i in range(deg.shape[0]):
        out[i] = law(deg[i] * theta[i] - (p[i] + q[i] * tau), gamma, beta_c, eps)


@njit
def leader_rhs(theta0: np.ndarray, t: float, args: tuple, out: np.ndarray) -> None:
    """theta_0' = U_0 / |p'(theta_0)| (Eq. 79 with the spec's U_0, §3.1); ``args`` = (kind, prm, U_0, d8)."""
    kind, prm, speed, d = args
    out[0] = nominal_rate(kind, prm, speed, theta0[0], d)


consensus_rk4 = make_rk4(consensus_rhs)
leader_rk4 = make_rk4(leader_rhs)


def consensus_substeps(max_degree: int, dt: float, gamma: float, beta_c: float, eps: float) -> int:
    """Number of RK4 sub-steps per control step that keeps the consensus integrator stable."""
    stiffness = (gamma + beta_c / eps) * max(max_degree, 1)
    return max(1, math.ceil(stiffness * dt / (_STABILITY_MARGIN * RK4_STABILITY_LIMIT)))


SUBSTEP_RULES = ("n_agents", "degree")  # EnvConfig.consensus_substeps by name (or an int count)


def degree_bound(rule: str, graph: np.ndarray, access: np.ndarray) -> int:
    """The degree the sub-step count is sized for: N (``"n_agents"``: any graph on N vehicles, the complete
    graph's count, as up to 0.5.1) or the fleet's largest deg_i = sum_j a_ij + a_i0 (``"degree"``: the same
    stability margin for the graph at hand, so a sparse fleet integrates deg_max / N as many sub-steps)."""
    return int(graph.shape[0]) if rule == "n_agents" else max_degree(graph, access)


def substep_count(rule: str | int, graph: np.ndarray, access: np.ndarray, dt: float, gamma: float, beta_c: float,
                  eps: float) -> int:
    """The RK4 sub-steps per control step that ``EnvConfig.consensus_substeps`` = ``rule`` asks for: a count as
    given, or :func:`consensus_substeps` at the rule's :func:`degree_bound` over the graph a_ij ``graph`` and
    the leader access a_i0 ``access``."""
    if not isinstance(rule, str):
        return int(rule)
    return consensus_substeps(degree_bound(rule, graph, access), dt, gamma, beta_c, eps)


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
