"""The physics step: actuators, payload, current, leader, consensus, plant and channel.

Per control step of length dt (spec §5.5, with the acoustic channel added), for copy b::

    1. map the normalised action to tau (saturation), apply due payload events          (spec §1.6, §2)
    2. leader: RK4 of theta_0 (Eq. 79); followers: RK4 sub-steps of the consensus law (Eq. 16) on the
       neighbour estimates received so far                                               (core.consensus)
    3. plant: ``substeps`` RK4 steps of the 3-DOF model with tau and the current held     (core.vehicle);
       a copy whose new state is not finite or leaves PLANT_BOUND keeps its old one       (plant_guard)
    4. t += dt; the Gauss-Markov current moves                                           (core.current)
    5. due vehicles broadcast (with cos, sin of their heading); arrived messages are delivered (core.channel)
    6. the consensus state of what each vehicle has heard: xi_i, theta_dot_i, theta_ddot_i

The step runs in three parts so that the two integrations, the costliest work, run over many vehicles at
once: :func:`physics_actions` (step 1) over the chunk's agents at once, :func:`physics_head` (step 2 up to
the followers' ODE) per copy, :func:`physics_chunk` (the
followers' consensus and the plant, steps 2-3) once for a chunk of consecutive copies, as one loop over all
their vehicles, and :func:`physics_tail` (steps 4-6) per copy but for the consensus law, which is again one
loop over the chunk's vehicles (:func:`sense_chunk`). The vehicles of a chunk are independent
within these integrations (each follower's ODE has its own deg, p, q; each vehicle its own tau, mass and
current), so every copy gets exactly the numbers it would get alone, and a chunk of one copy is the single
env. Over a chunk the loops vectorise and, more importantly, the independent vehicles fill the pipeline that
one copy's three dependent RK4 chains left idle (the consensus alone evaluates tanh 36 times per copy and
step at N = 3). Measured in one sitting on one thread at B = 1024, the simulator step took 2.7-2.9 us per
copy with per-copy integration and the C library's tanh/sin/cos (0.2.0), 1.65-1.8 us chunked with
``core.mathfn`` (0.2.1); in another sitting 1.40-1.44 us for 0.2.1 against 1.29-1.30 us with the plant's
loop vectorised over the chunk's vehicles (0.2.2: :func:`physics_chunk`).

Steps 5-6 (:func:`sense_chunk`) also run at reset. The task layer (``core.task``) then turns the result
into reference, observation, reward, termination and info. The per-copy functions (and the wrapper
``consensus_state``) take the namedtuples of ``core.state`` (``P`` parameters, ``S`` state, ``W`` scratch)
and the copy index ``b`` (a chunk: its copies lo..hi-1); the units they call take arrays and scalars
explicitly (a namedtuple argument is passed by value, field by field) and work in place.
"""

from __future__ import annotations

import math

import numpy as np

from . import channel
from .chunks import chunk_of, chunk_rows
from .consensus import consensus_rk4, law, law_of, law_slope, leader_rk4, tanh
from .current import advance_fluctuation
from .jit import njit, njit_unit
from .mathfn import sincos_array
from .paths import nominal_rate
from .vehicle import inverse_mass, plant_rk4

__all__ = ["PLANT_BOUND", "finite_actions", "physics_actions", "physics_chunk", "physics_head", "physics_tail",
           "plant_guard", "sense_chunk"]

_EVENT_SLACK = 1e-9  # s: a payload event due within this of t is applied
PLANT_BOUND = 1e9  # |every component of eta, nu| (m, rad, m/s, rad/s) a plant step may reach (plant_guard)
_MSG_COS, _MSG_SIN = channel.MSG_FIELDS.index("cos_psi"), channel.MSG_FIELDS.index("sin_psi")  # msg columns


@njit
def finite_actions(action) -> bool:
    """True if every entry of the actions ``action`` (B, N, A), C-contiguous, is finite: the step's refusal of a
    NaN or inf before it changes anything. ``|v| < inf`` is False for a NaN and for an infinity alone; the
    count of the others is an integer sum, which vectorises (and raises no floating-point warning when the
    code runs as plain Python)."""
    flat = action.reshape(-1)
    bad = 0
    for k in range(flat.shape[0]):
        bad += not abs(flat[k]) < math.inf
    return bad == 0


@njit
def apply_action(action, act, prev, tau, tau_pos, tau_neg, action_dim: int) -> None:
    """Clip the normalised actions of V agents to [-1, 1], lay them out as (X, Y, N) and scale them to tau
    (N, N m): ``action`` (A V,), ``act``, ``prev``, ``tau`` (3 V,) the applied action, the previous one and the
    force, as flat rows (one copy's, or a chunk's: ``chunks.chunk_rows``; :func:`physics_actions`).

    ``a_j >= 0`` is scaled by ``tau_pos[j]``, ``a_j < 0`` by ``tau_neg[j]`` (actuator envelope, spec §1.6);
    in ``thrust_yaw`` mode (A = 2) the sway force is zero. The copy and the clip run over the 3 V entries at
    once where A = 3, loops that vectorise.
    """
    for e in range(act.shape[0]):
        prev[e] = act[e]
    if action_dim == 3:
        for e in range(act.shape[0]):
            act[e] = min(max(action[e], -1.0), 1.0)
    else:
        for v in range(act.shape[0] // 3):
            act[3 * v] = min(max(action[2 * v], -1.0), 1.0)
            act[3 * v + 1] = 0.0
            act[3 * v + 2] = min(max(action[2 * v + 1], -1.0), 1.0)
    for v in range(act.shape[0] // 3):
        for k in range(3):
            a = act[3 * v + k]
            tau[3 * v + k] = a * (tau_pos[k] if a >= 0.0 else tau_neg[k])


@njit
def apply_payload_events(t: float, ev_time, ev_agent, ev_mass, dm, minv, m_diag, rp2: float) -> None:
    """Add the payload of every event due at t to its vehicle and rebuild M~^-1 (spec §2, Eqs. 48-49)."""
    changed = False
    for e in range(ev_time.shape[0]):
        if ev_time[e] <= t + _EVENT_SLACK:
            dm[ev_agent[e]] += ev_mass[e]
            ev_time[e] = np.inf
            changed = True
    if changed:
        inverse_mass(m_diag, rp2, dm, minv)


@njit
def advance_leader(theta0: float, dt: float, const_rate: float, kind: int, prm, speed: float, d8, th0, rk) -> float:
    """theta_0 after one control step (Eq. 79): exact on constant-speed paths, else one RK4 step."""
    if const_rate == const_rate:  # not NaN: theta_0' is a constant
        return theta0 + dt * const_rate
    th0[0] = theta0
    leader_rk4(th0, 0.0, dt, (kind, prm, speed, d8), rk)
    return th0[0]


@njit
def consensus_terms_of_step(cons, theta0: float, theta0_new: float, dt: float, deg, p, q) -> None:
    """deg, p, q (N,) of the followers' ODE over one control step (core.consensus) from what was heard at
    its start, ``cons`` (N, 4) = [a0, s0, s1, deg]: the neighbour sum is linear in time over the step
    (received theta_j advanced at their nominal rates) and so is the leader term, theta_0 interpolated
    along its chord: p + q tau, tau in [0, dt]."""
    leader_slope = (theta0_new - theta0) / dt
    for i in range(deg.shape[0]):
        a0 = cons[i, 0]
        deg[i] = cons[i, 3]
        p[i] = cons[i, 1] + a0 * theta0
        q[i] = cons[i, 2] + a0 * leader_slope


@njit
def advance_consensus(theta, sender_rate, deg, p, q, dt: float, n_sub: int, gains: tuple, rk) -> None:
    """RK4 sub-steps of Eq. 16 over one control step for followers with the given deg, p, q (any number:
    one copy's, or a chunk of copies'), and the rate each will broadcast: its own at the end of the step.
    ``gains`` = (gamma, beta_c, eps); ``rk`` (5, >= len(theta)) scratch."""
    gamma, beta, eps = gains
    h = dt / n_sub
    args = (deg, p, q, gamma, beta, eps)
    for k in range(n_sub):
        consensus_rk4(theta, k * h, h, args, rk)
    for i in range(theta.shape[0]):
        sender_rate[i] = law(deg[i] * theta[i] - (p[i] + q[i] * dt), gamma, beta, eps)


@njit
def advance_plant(x, tau, minv, dm, hc, current, has_current: bool, h: float, substeps: int, rk) -> None:
    """``substeps`` RK4 steps of length h of the plant (core.vehicle) with tau and the current held, for
    the vehicles of x (one copy's, or a chunk of copies'); ``rk`` (5, >= len(x)) scratch."""
    args = (tau, minv, dm, hc, current, has_current)
    for _ in range(substeps):
        plant_rk4(x, 0.0, h, args, rk)


@njit_unit
def physics_actions(P, S, lo: int, hi: int, action) -> None:
    """Step 1 of copies lo..hi-1: their actions (B, N, A) applied and turned into tau (:func:`apply_action`),
    all the chunk's agents at once (until 0.6.3 per copy, in :func:`physics_head`)."""
    apply_action(chunk_rows(action, lo, hi), chunk_rows(S.action, lo, hi), chunk_rows(S.prev_action, lo, hi),
                 chunk_rows(S.tau, lo, hi), P.tau_pos, P.tau_neg, P.action_dim)


@njit_unit
def physics_head(P, S, W, b: int) -> None:
    """Step 2 of copy b up to the followers' integration (after :func:`physics_actions`): payload events, the
    leader's new theta_0, and the deg, p, q of the followers' ODE (into W)."""
    apply_payload_events(S.t[b], S.ev_time[b], S.ev_agent[b], S.ev_mass[b], S.dm[b], S.minv[b], P.m_diag, P.rp2)
    theta0, c = S.theta0[b], chunk_of(P, b)
    theta0_new = advance_leader(theta0, P.dt, P.const_rate, P.path_kind, P.path_prm, P.speed, W.d8[c], W.leader[c],
                                W.rk[c])
    consensus_terms_of_step(S.cons[b], theta0, theta0_new, P.dt, W.deg[b], W.p[b], W.q[b])
    S.theta0[b] = theta0_new


@njit
def to_components(rows, width: int, out) -> None:
    """out (width V,) component by component from rows (V width,) vehicle by vehicle:
    out[k V + i] = rows[width i + k]."""
    n = rows.shape[0] // width
    for k in range(width):
        for i in range(n):
            out[k * n + i] = rows[width * i + k]


@njit
def from_components(comps, width: int, out) -> None:
    """The inverse of :func:`to_components`: out (V width,) = rows of comps (width V,)."""
    n = comps.shape[0] // width
    for i in range(n):
        for k in range(width):
            out[width * i + k] = comps[k * n + i]


@njit
def current_components(cur_mean, cur_w, n: int, out) -> None:
    """out (2 V,) = the earth-frame current over the step (m/s) at each of the V = C n vehicles of C copies,
    component by component: every vehicle of copy c feels cur_mean[c] + cur_w[c] (C, 2)."""
    v = cur_mean.shape[0] * n
    for c in range(cur_mean.shape[0]):
        for i in range(c * n, (c + 1) * n):
            out[i] = cur_mean[c, 0] + cur_w[c, 0]
            out[v + i] = cur_mean[c, 1] + cur_w[c, 1]


@njit_unit
def physics_chunk(P, S, W, lo: int, hi: int, rk, plant) -> None:
    """Steps 2-3 for copies lo..hi-1 together (after :func:`physics_head` of each): the followers'
    consensus and the plant, each one loop over all the chunk's vehicles (``rk`` the chunk's RK4 scratch),
    then the sine and cosine of every new heading (``S.sin_psi``, ``S.cos_psi``), which the vehicles broadcast
    with their pose and their observations rotate by.

    The plant integrates the chunk's state component by component (``core.vehicle.plant_rhs``): ``plant``
    (>= 14 V,) is the chunk's scratch for that layout of the state, tau, 1 / diag(M~) and the current, V
    the chunk's vehicles."""
    n = S.theta.shape[1]  # the chunk's rows of the (B, N, ...) arrays as flat views (chunks.chunk_rows)
    advance_consensus(chunk_rows(S.theta, lo, hi), chunk_rows(S.sender_rate, lo, hi), chunk_rows(W.deg, lo, hi),
                      chunk_rows(W.p, lo, hi), chunk_rows(W.q, lo, hi), P.dt, P.n_sub_consensus,
                      (P.gamma, P.beta, P.eps), rk)
    v = (hi - lo) * n
    x, tau, minv, current = plant[:6 * v], plant[6 * v:9 * v], plant[9 * v:12 * v], plant[12 * v:14 * v]
    rows = chunk_rows(S.x, lo, hi)
    to_components(rows, 6, x)
    to_components(chunk_rows(S.tau, lo, hi), 3, tau)
    to_components(chunk_rows(S.minv, lo, hi), 3, minv)
    if P.has_current:  # else plant_rhs reads the scratch's zeros and ignores them
        current_components(S.cur_mean[lo:hi], S.cur_w[lo:hi], n, current)
    advance_plant(x, tau, minv, chunk_rows(S.dm, lo, hi), P.hc, current, P.has_current, P.h_plant, P.substeps, rk)
    if not plant_guard(x, n, W.blown[lo:hi]):
        undo_blown(rows, W.blown[lo:hi], n, x)
    from_components(x, 6, rows)
    sincos_array(x[2 * v:3 * v], chunk_rows(S.sin_psi, lo, hi), chunk_rows(S.cos_psi, lo, hi))


@njit
def plant_guard(x, n: int, blown) -> bool:
    """Whether every copy's new plant state (x (6 V,) by component, V = C n vehicles of C copies) is finite and
    within ``PLANT_BOUND``; ``blown`` (C,) marks the copies that are not.

    With unlimited actuators (one action unit is 1e6 N) and bang-bang actions the RK4 step of the plant can
    leave any physical range, overflow and turn to NaN within a step or two; everything computed from such a
    state (errors, observation, reward, infos) would be garbage, inf or NaN. Such a copy keeps its previous
    state (:func:`undo_blown`) and its episode ends (``nonfinite``, ``core.task.termination``). Every other
    copy's numbers are untouched. The bound keeps the downstream arithmetic far from overflow (squares of
    1e9) and headings where ``core.mathfn.sincos`` reduces exactly enough to stay in [-1, 1]."""
    v = x.shape[0] // 6
    all_ok = True
    for c in range(blown.shape[0]):
        ok = True
        for k in range(6):
            for i in range(c * n, (c + 1) * n):
                ok &= abs(x[k * v + i]) <= PLANT_BOUND  # False for NaN
        blown[c] = not ok
        all_ok &= ok
    return all_ok


@njit
def undo_blown(rows, blown, n: int, x) -> None:
    """Put the previous state ``rows`` (V 6,) back into x (6 V,) for the vehicles of the copies in ``blown``."""
    v = x.shape[0] // 6
    for c in range(blown.shape[0]):
        if blown[c]:
            for k in range(6):
                for i in range(c * n, (c + 1) * n):
                    x[k * v + i] = rows[6 * i + k]


@njit_unit
def physics_tail(P, S, W, lo: int, hi: int) -> None:
    """Steps 4-6 of copies lo..hi-1 (after :func:`physics_chunk`): per copy the clock and the Gauss-Markov
    current, then the sensing of the chunk (:func:`sense_chunk`)."""
    for b in range(lo, hi):
        S.t[b] += P.dt
        S.step[b] += 1
        if P.gauss_markov:
            advance_fluctuation(S.keys[b], S.step[b], P.gm_a, P.gm_b, S.cur_w[b])
    sense_chunk(P, S, W, lo, hi)


# ---------------------------------------------------------------------------------------------- sensing
@njit
def exchange_messages(t: float, key, step, x, cos_psi, sin_psi, theta, sender_rate, spans: tuple, link: tuple,
                      next_send, count, pending, arrival, table, n_heard, fire, msg) -> None:
    """Broadcast from the vehicles that are due and deliver what has arrived (core.channel).

    ``cos_psi``, ``sin_psi`` (N,): of each heading (:func:`physics_chunk`); ``spans`` = (graph, hear_lo,
    hear_hi, tell_lo, tell_hi), the graph and its spans (``core.state.Params``); ``link`` = (period, comm_range,
    distance_rule, sound_speed, latency, loss_prob, loss_grows), the channel's scalars of ``ChannelParams``;
    ``fire``, ``msg`` are scratch.
    """
    period, comm_range, distance_rule, sound_speed, latency, loss, loss_grows = link
    graph, hear_lo, hear_hi, tell_lo, tell_hi = spans
    if channel.due_senders(next_send, t, period, fire):
        load_messages(theta, sender_rate, x, cos_psi, sin_psi, msg)
        channel.broadcast(fire, msg, x, t, key, step, graph, tell_lo, tell_hi, comm_range, distance_rule, sound_speed,
                          latency, loss, loss_grows, count, pending, arrival)
    channel.deliver(t, arrival, pending, table, n_heard, hear_lo, hear_hi)


@njit
def load_messages(theta, sender_rate, x, cos_psi, sin_psi, msg) -> None:
    """msg (N, F - 1): what every vehicle would broadcast now (theta, its rate, pose and velocity, cos and sin
    of its heading: ``channel.MSG_FIELDS`` before t_send)."""
    for j in range(theta.shape[0]):
        msg[j, 0] = theta[j]
        msg[j, 1] = sender_rate[j]
        for k in range(6):
            msg[j, 2 + k] = x[6 * j + k]
        msg[j, _MSG_COS] = cos_psi[j]
        msg[j, _MSG_SIN] = sin_psi[j]


@njit
def neighbour_rate(const_rate: float, kind: int, prm, speed: float, theta: float, d8) -> float:
    """U_0 / |p'(theta)| (1/s): the leader's law evaluated anywhere on the path (Eq. 79); ``const_rate``
    (not NaN) on constant-speed paths. Scalars only: it runs in the consensus' inner loop."""
    if const_rate == const_rate:
        return const_rate
    return nominal_rate(kind, prm, speed, theta, d8)


@njit
def _same_bits(a: float, b: float) -> bool:
    """a and b are the same float64 (NaN never: a NaN theta is always evaluated anew)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@njit
def received_rate(const_rate: float, kind: int, prm, speed: float, theta: float, d8, memo, j: int) -> float:
    """:func:`neighbour_rate` at a theta received from sender j, memoised: ``memo`` (N, 2, M) holds the last M
    thetas evaluated for each sender (row 0, newest first) and their rates (row 1), returned again for a theta
    of the same bits (the rate is a function of theta alone). The receivers of a sender hold one of its few
    latest messages (a lost or delayed packet leaves an older one), so off constant-speed paths the rate is
    evaluated about once per message instead of once per (receiver, sender) pair."""
    if const_rate == const_rate:
        return const_rate
    seen = memo[j]
    slots = seen.shape[1]
    for m in range(slots):
        if _same_bits(theta, seen[0, m]):
            return seen[1, m]
    rate = nominal_rate(kind, prm, speed, theta, d8)
    for m in range(slots - 1, 0, -1):  # the oldest drops out
        seen[0, m], seen[1, m] = seen[0, m - 1], seen[1, m - 1]
    seen[0, 0], seen[1, 0] = theta, rate
    return rate


@njit
def consensus_terms(t: float, theta0: float, table, theta, access, hear: tuple, path: tuple, rule: tuple, valid,
                    age, cons, xi) -> None:
    """Neighbour sums from received messages and xi_i (spec §3.3, Eq. 16) of one copy (the law that turns xi_i
    into theta_dot_i: :func:`consensus_law`).

    Neighbour estimate: the received theta_j advanced at the nominal path rate U_0/|p'(theta_j)|, which
    every vehicle can compute onboard (extrapolating with the sender's own fast consensus rate instead
    feeds the rate back across vehicles and is unstable at acoustic update periods). Stores
    cons (N, 4) = [a0, s0, s1, deg] for the next step's integrator and valid, age and xi. ``hear`` =
    (hear_lo, hear_hi), the span of each receiver's senders in the graph (``core.state.Params``): only those
    pairs are visited (a pair outside the graph never receives: it adds 0 to the sums, and its valid stays
    False and its age inf, as ``core.state.make_state`` sets them and a span's pairs outside the graph are
    written again). ``path`` = (const_rate, kind, prm, U_0, d8 scratch, memo (N, 2, M) of
    :func:`received_rate`), ``rule`` = (theta_rule, consensus_range, timeout).
    """
    const_rate, kind, prm, speed, d8, memo = path
    theta_rule, consensus_range, timeout = rule
    hear_lo, hear_hi = hear
    n = theta.shape[0]
    for i in range(n):
        th = theta[i]
        a0 = access[i]
        if theta_rule and not abs(th - theta0) < consensus_range:
            a0 = 0.0
        s0 = s1 = w_sum = 0.0
        for j in range(hear_lo[i], hear_hi[i]):
            age_ij = t - table[i, j, channel.T_SEND]
            age[i, j] = age_ij
            ok = age_ij <= timeout
            rate_hat = received_rate(const_rate, kind, prm, speed, table[i, j, 0], d8, memo, j)
            theta_hat = table[i, j, 0] + rate_hat * (age_ij if ok else 0.0)
            if theta_rule:
                ok = ok and abs(th - theta_hat) < consensus_range
            valid[i, j] = ok
            w = 1.0 if ok else 0.0
            s0 += w * theta_hat
            s1 += w * rate_hat
            w_sum += w
        deg = w_sum + a0
        cons[i, 0], cons[i, 1], cons[i, 2], cons[i, 3] = a0, s0, s1, deg
        xi[i] = deg * th - s0 - a0 * theta0


@njit
def consensus_law(xi, gains: tuple, theta_dot, slope) -> None:
    """theta_dot = the law of Eq. 16 at xi, and its slope d theta_dot / d xi for the feed-forward (one tanh per
    vehicle for both), for any number of vehicles: one copy's, or a chunk of copies'. ``gains`` = (gamma,
    beta_c, eps)."""
    gamma, beta, eps = gains
    for v in range(xi.shape[0]):
        g = tanh(xi[v] * (1.0 / eps))
        theta_dot[v] = law_of(xi[v], g, gamma, beta)
        slope[v] = law_slope(g, gamma, beta, eps)


@njit_unit
def consensus_state(P, S, W, b: int) -> None:
    """The consensus state of copy b alone (spec §3.3, Eq. 16; at reset, before the first exchange):
    :func:`consensus_terms` into S.cons, S.valid, S.age, S.xi, then :func:`consensus_law` into S.theta_dot and
    W.slope (:func:`sense_chunk` runs the same two for a chunk)."""
    c = chunk_of(P, b)
    consensus_terms(S.t[b], S.theta0[b], S.table[b], S.theta[b], P.access, (P.spans[0, 0], P.spans[0, 1]),
                    (P.const_rate, P.path_kind, P.path_prm, P.speed, W.d8[c], W.rate_memo[c]),
                    (P.theta_rule, P.consensus_range, P.timeout), S.valid[b], S.age[b], S.cons[b], S.xi[b])
    consensus_law(S.xi[b], (P.gamma, P.beta, P.eps), S.theta_dot[b], W.slope[b])


@njit
def feedforward_terms(t: float, theta0_dot: float, table, valid, cons, theta_dot, slope, theta_ddot, hear_lo,
                      hear_hi) -> None:
    """theta_ddot_i = -(gamma + beta_c g'(xi)) xi_dot with the neighbours' rates from their messages.

    A message delivered in the step it was sent (zero delay, e.g. perfect comms) carries the sender's
    rate after this same exchange, as in the spec's coupled law; a delayed one carries the rate the
    sender had when it sent it. (The nominal path rate instead misses the neighbours' lag dynamics:
    theta_ddot was 25 % off on the sinusoid with it.) ``slope`` (N,): the law's d theta_dot / d xi
    (:func:`consensus_law`); ``hear_lo``, ``hear_hi``: the span of each receiver's senders in the graph (only they
    can be valid).
    """
    n = valid.shape[0]
    for i in range(n):
        rates_heard = 0.0
        for j in range(hear_lo[i], hear_hi[i]):
            if valid[i, j] and table[i, j, channel.T_SEND] == t:
                table[i, j, 1] = theta_dot[j]
            w = 1.0 if valid[i, j] else 0.0
            rates_heard += w * (table[i, j, 1] if valid[i, j] else 0.0)
        xi_dot = cons[i, 3] * theta_dot[i] - rates_heard - cons[i, 0] * theta0_dot
        theta_ddot[i] = slope[i] * xi_dot  # -(gamma + beta_c g'(xi)) xi_dot (spec §3.3)


@njit_unit
def sense_chunk(P, S, W, lo: int, hi: int) -> None:
    """Steps 5-6 of copies lo..hi-1 (also at reset, for one copy): per copy the acoustic exchange and the
    consensus sums, then the consensus law of all their vehicles in one loop (:func:`consensus_law`: its tanh
    vectorises there, where one copy's few dependent scalar chains left the pipeline waiting), then per copy
    the leader's rate and the feed-forward.

    The per-copy work calls the array units directly, the call of ``consensus_terms`` as in
    :func:`consensus_state`: a unit taking the ``core.state`` namedtuples is passed them by value, field by
    field, and calling ``consensus_state``'s sums as such a unit here made the single env's core 1.2-1.4x as
    slow (N = 3 and 10, one sitting)."""
    link = (P.ch_period, P.ch_range, P.ch_distance_rule, P.ch_sound_speed, P.ch_latency, P.ch_loss, P.ch_loss_grows)
    rule = (P.theta_rule, P.consensus_range, P.timeout)
    hear_lo, hear_hi = P.spans[0, 0], P.spans[0, 1]
    spans = (P.graph, hear_lo, hear_hi, P.spans[1, 0], P.spans[1, 1])
    for b in range(lo, hi):
        c = chunk_of(P, b)
        exchange_messages(S.t[b], S.keys[b], S.step[b], S.x[b], S.cos_psi[b], S.sin_psi[b], S.theta[b],
                          S.sender_rate[b], spans, link, S.next_send[b], S.count[b], S.pending[b], S.arrival[b],
                          S.table[b], S.n_heard[b], W.fire[c], W.msg[c])
        consensus_terms(S.t[b], S.theta0[b], S.table[b], S.theta[b], P.access, (hear_lo, hear_hi),
                        (P.const_rate, P.path_kind, P.path_prm, P.speed, W.d8[c], W.rate_memo[c]), rule,
                        S.valid[b], S.age[b], S.cons[b], S.xi[b])
    consensus_law(chunk_rows(S.xi, lo, hi), (P.gamma, P.beta, P.eps), chunk_rows(S.theta_dot, lo, hi),
                  chunk_rows(W.slope, lo, hi))
    for b in range(lo, hi):
        theta0_dot = neighbour_rate(P.const_rate, P.path_kind, P.path_prm, P.speed, S.theta0[b],
                                    W.d8[chunk_of(P, b)])
        S.theta0_dot[b] = theta0_dot  # the leader's rate U_0 / |p'(theta_0)|
        feedforward_terms(S.t[b], theta0_dot, S.table[b], S.valid[b], S.cons[b], S.theta_dot[b], W.slope[b],
                          S.theta_ddot[b], hear_lo, hear_hi)
