"""The physics step of one copy: actuators, payload, current, leader, consensus, plant and channel.

Per control step of length dt (spec §5.5, with the acoustic channel added), for copy b::

    1. map the normalised action to tau (saturation), apply due payload events          (spec §1.6, §2)
    2. leader: RK4 of theta_0 (Eq. 79); followers: RK4 sub-steps of the consensus law (Eq. 16) on the
       neighbour estimates received so far                                               (core.consensus)
    3. plant: ``substeps`` RK4 steps of the 3-DOF model with tau and the current held     (core.vehicle)
    4. t += dt; the Gauss-Markov current moves                                           (core.current)
    5. due vehicles broadcast; messages that have arrived are delivered                  (core.channel)
    6. the consensus state of what each vehicle has heard: xi_i, theta_dot_i, theta_ddot_i

Steps 5-6 (:func:`sense_copy`) also run at reset. The task layer (``core.task``) then turns the result
into reference, observation, reward, termination and info. Every function takes the namedtuples of
``core.state`` (``P`` parameters, ``S`` state, ``W`` scratch) and the copy index ``b``, and works in place.
"""

from __future__ import annotations

import math

import numpy as np

from . import channel
from .consensus import consensus_rk4, law, law_accel, leader_rk4
from .current import advance_fluctuation
from .jit import njit
from .paths import nominal_rate
from .vehicle import inverse_mass, plant_rk4

__all__ = ["physics_copy", "sense_copy"]

_EVENT_SLACK = 1e-9  # s: a payload event due within this of t is applied


@njit
def apply_action(P, S, b: int, action) -> None:
    """Clip the normalised action (N, A) to [-1, 1], lay it out as (X, Y, N) and scale it to tau (N, N m).

    ``a_j >= 0`` is scaled by ``tau_pos[j]``, ``a_j < 0`` by ``tau_neg[j]`` (actuator envelope, spec §1.6);
    in ``thrust_yaw`` mode (A = 2) the sway force is zero.
    """
    act, prev, tau = S.action[b], S.prev_action[b], S.tau[b]
    for i in range(act.shape[0]):
        for k in range(3):
            prev[i, k] = act[i, k]
        if P.action_dim == 3:
            for k in range(3):
                act[i, k] = min(max(action[i, k], -1.0), 1.0)
        else:
            act[i, 0] = min(max(action[i, 0], -1.0), 1.0)
            act[i, 1] = 0.0
            act[i, 2] = min(max(action[i, 1], -1.0), 1.0)
        for k in range(3):
            a = act[i, k]
            tau[i, k] = a * (P.tau_pos[k] if a >= 0.0 else P.tau_neg[k])


@njit
def apply_payload_events(P, S, b: int) -> None:
    """Add the payload of every event due at t to its vehicle and rebuild M~^-1 (spec §2, Eqs. 48-49)."""
    ev_time = S.ev_time[b]
    changed = False
    for e in range(ev_time.shape[0]):
        if ev_time[e] <= S.t[b] + _EVENT_SLACK:
            S.dm[b, S.ev_agent[b, e]] += S.ev_mass[b, e]
            ev_time[e] = np.inf
            changed = True
    if changed:
        inverse_mass(P.m_diag, P.rp2, S.dm[b], S.minv[b])


@njit
def advance_leader(P, S, W, b: int) -> float:
    """theta_0 after one control step (Eq. 79): exact on constant-speed paths, else one RK4 step."""
    if P.const_rate == P.const_rate:  # not NaN: theta_0' is a constant
        return S.theta0[b] + P.dt * P.const_rate
    th0 = W.leader[b]
    th0[0] = S.theta0[b]
    leader_rk4(th0, 0.0, P.dt, (P.path_kind, P.path_prm, P.speed, W.d8[b]), W.rk[b])
    return th0[0]


@njit
def advance_consensus(P, S, W, b: int, theta0_new: float) -> None:
    """RK4 sub-steps of Eq. 16 over one control step on what was heard at its start (core.consensus).

    The neighbour sum is linear in time over the step (received theta_j advanced at their nominal rates)
    and so is the leader term, theta_0 interpolated along its chord: p + q tau, tau in [0, dt].
    Also stores the rate each vehicle will broadcast: its own at the end of the step.
    """
    cons, theta = S.cons[b], S.theta[b]
    n = theta.shape[0]
    deg, p, q = W.deg[b], W.p[b], W.q[b]
    leader_slope = (theta0_new - S.theta0[b]) / P.dt
    for i in range(n):
        a0 = cons[i, 0]
        deg[i] = cons[i, 3]
        p[i] = cons[i, 1] + a0 * S.theta0[b]
        q[i] = cons[i, 2] + a0 * leader_slope
    h = P.dt / P.n_sub_consensus
    args = (deg, p, q, P.gamma, P.beta, P.eps)
    for k in range(P.n_sub_consensus):
        consensus_rk4(theta, k * h, h, args, W.rk[b])
    for i in range(n):
        S.sender_rate[b, i] = law(deg[i] * theta[i] - (p[i] + q[i] * P.dt), P.gamma, P.beta, P.eps)


@njit
def physics_copy(P, S, W, b: int, action) -> None:
    """Steps 1-6 of the module docstring for copy b under the normalised action (N, A)."""
    apply_action(P, S, b, action)
    apply_payload_events(P, S, b)
    current = W.current[b]
    for c in range(2):
        current[c] = S.cur_mean[b, c] + S.cur_w[b, c]
    theta0_new = advance_leader(P, S, W, b)
    advance_consensus(P, S, W, b, theta0_new)
    S.theta0[b] = theta0_new
    x = S.x[b]
    args = (S.tau[b], S.minv[b], S.dm[b], P.hc, current, P.has_current)
    for _ in range(P.substeps):
        plant_rk4(x, 0.0, P.h_plant, args, W.rk[b])
    S.t[b] += P.dt
    S.step[b] += 1
    if P.gauss_markov:
        advance_fluctuation(S.keys[b], S.step[b], P.gm_a, P.gm_b, S.cur_w[b])
    sense_copy(P, S, W, b)


# ---------------------------------------------------------------------------------------------- sensing
@njit
def true_distances(x, dist) -> None:
    """dist (N, N) = centre distances (m) of the fleet state x (6 N,)."""
    n = dist.shape[0]
    for i in range(n):
        for j in range(n):
            dx = x[6 * i] - x[6 * j]
            dy = x[6 * i + 1] - x[6 * j + 1]
            dist[i, j] = math.sqrt(dx * dx + dy * dy)


@njit
def exchange_messages(P, S, W, b: int) -> None:
    """Broadcast from the vehicles that are due and deliver what has arrived (core.channel)."""
    t = S.t[b]
    x, fire, msg, dist = S.x[b], W.fire[b], W.msg[b], W.dist[b]
    true_distances(x, dist)
    if channel.due_senders(S.next_send[b], t, P.ch_period, fire):
        n = fire.shape[0]
        for j in range(n):
            msg[j, 0] = S.theta[b, j]
            msg[j, 1] = S.sender_rate[b, j]
            for k in range(6):
                msg[j, 2 + k] = x[6 * j + k]
        channel.broadcast(fire, msg, dist, t, S.keys[b], S.step[b], P.graph, P.ch_range, P.ch_distance_rule,
                          P.ch_sound_speed, P.ch_latency, P.ch_loss, P.ch_loss_grows, S.count[b], S.pending[b],
                          S.arrival[b])
    channel.deliver(t, S.arrival[b], S.pending[b], S.table[b], S.n_heard[b])


@njit
def neighbour_rate(const_rate: float, kind: int, prm, speed: float, theta: float, d8) -> float:
    """U_0 / |p'(theta)| (1/s): the leader's law evaluated anywhere on the path (Eq. 79); ``const_rate``
    (not NaN) on constant-speed paths. Scalars only: it runs in the consensus' inner loop."""
    if const_rate == const_rate:
        return const_rate
    return nominal_rate(kind, prm, speed, theta, d8)


@njit
def consensus_state(P, S, W, b: int) -> None:
    """Neighbour sums from received messages, xi_i and theta_dot_i (spec §3.3, Eq. 16).

    Neighbour estimate: the received theta_j advanced at the nominal path rate U_0/|p'(theta_j)|, which
    every vehicle can compute onboard (extrapolating with the sender's own fast consensus rate instead
    feeds the rate back across vehicles and is unstable at acoustic update periods). Stores
    cons (N, 4) = [a0, s0, s1, deg] for the next step's integrator and S.valid, S.age, S.xi, S.theta_dot.
    """
    t, theta0 = S.t[b], S.theta0[b]
    table, valid, age = S.table[b], S.valid[b], S.age[b]
    theta, cons = S.theta[b], S.cons[b]
    path_prm, d8, access = P.path_prm, W.d8[b], P.access
    n = theta.shape[0]
    for i in range(n):
        th = theta[i]
        a0 = access[i]
        if P.theta_rule and not abs(th - theta0) < P.consensus_range:
            a0 = 0.0
        s0 = s1 = w_sum = 0.0
        for j in range(n):
            age[i, j] = t - table[i, j, channel.T_SEND]
            ok = age[i, j] <= P.timeout
            rate_hat = neighbour_rate(P.const_rate, P.path_kind, path_prm, P.speed, table[i, j, 0], d8)
            theta_hat = table[i, j, 0] + rate_hat * (age[i, j] if ok else 0.0)
            if P.theta_rule:
                ok = ok and abs(th - theta_hat) < P.consensus_range
            valid[i, j] = ok
            w = 1.0 if ok else 0.0
            s0 += w * theta_hat
            s1 += w * rate_hat
            w_sum += w
        deg = w_sum + a0
        cons[i, 0], cons[i, 1], cons[i, 2], cons[i, 3] = a0, s0, s1, deg
        S.xi[b, i] = deg * th - s0 - a0 * theta0
        S.theta_dot[b, i] = law(S.xi[b, i], P.gamma, P.beta, P.eps)


@njit
def feedforward(P, S, W, b: int) -> None:
    """theta_ddot_i = -(gamma + beta_c g'(xi)) xi_dot with the neighbours' rates from their messages.

    A message delivered in the step it was sent (zero delay, e.g. perfect comms) carries the sender's
    rate after this same exchange, as in the spec's coupled law; a delayed one carries the rate the
    sender had when it sent it. (The nominal path rate instead misses the neighbours' lag dynamics:
    theta_ddot was 25 % off on the sinusoid with it.)
    """
    t = S.t[b]
    table, valid, cons = S.table[b], S.valid[b], S.cons[b]
    n = valid.shape[0]
    theta0_dot = neighbour_rate(P.const_rate, P.path_kind, P.path_prm, P.speed, S.theta0[b], W.d8[b])
    S.theta0_dot[b] = theta0_dot
    for i in range(n):
        rates_heard = 0.0
        for j in range(n):
            if valid[i, j] and table[i, j, channel.T_SEND] == t:
                table[i, j, 1] = S.theta_dot[b, j]
            w = 1.0 if valid[i, j] else 0.0
            rates_heard += w * (table[i, j, 1] if valid[i, j] else 0.0)
        xi_dot = cons[i, 3] * S.theta_dot[b, i] - rates_heard - cons[i, 0] * theta0_dot
        S.theta_ddot[b, i] = law_accel(S.xi[b, i], xi_dot, P.gamma, P.beta, P.eps)


@njit
def sense_copy(P, S, W, b: int) -> None:
    """Steps 5-6: the acoustic exchange, then the consensus state and its feed-forward."""
    exchange_messages(P, S, W, b)
    consensus_state(P, S, W, b)
    feedforward(P, S, W, b)
