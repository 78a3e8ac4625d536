"""The formation task of one copy: reference, errors, observation, reward and termination.

This is the task layer over the physics (``core.physics``), in the spirit of VMAS's ``BaseScenario`` and
MPE2's ``Scenario``: each unit below is a small compiled function of the physics state, and
:func:`task_copy` runs them in order; they are fused into the same step kernel as the physics. A user
changes the observation, reward, termination or infos without editing this module through the public
``auv_formation_env.Task`` (methods over a batched view of these values, run after them), or the reward
sum alone through ``reward_fn``.

Observation (per agent, normalised, float32, clipped to [-OBS_CLIP, OBS_CLIP]; ``K`` observed neighbours)::

    0:2    own position error p - p_d in the body frame / POS_SCALE                (m / 20)
    2:4    sin, cos of the wrapped heading error psi - psi_d                     (-)
    4:7    own body velocity [u, v, r] / VEL_SCALE                               (m/s / 2, m/s / 1, rad/s / 0.5)
    7:10   reference velocity [R^T p_d_dot, psi_d_dot] / VEL_SCALE               (feed-forward)
    10:13  reference acceleration [R^T p_d_ddot, psi_d_ddot] / ACC_SCALE         (m/s^2 / 0.2, rad/s^2 / 0.05)
    13     consensus error xi_i                                                  (theta units)
    14     path-parameter rate theta_dot_i                                       (1/s)
    15:18  last applied normalised action (X, Y, N); Y = 0 in ``thrust_yaw`` mode
    18+8k  neighbour slot k (k < K = n_neighbors, the same at every fleet size; nearest first by last
           known position, vehicles without a valid message after those with one): relative position in
           the body frame / NB_POS_SCALE (m / 100), sin and cos of the relative heading, relative
           velocity in the body frame / 2 (m/s), message age / 10 (s), valid flag. A slot without a
           valid message (or beyond the N - 1 other vehicles) is all zero, its valid flag included.

Everything comes from the vehicle's own navigation and from received acoustic messages; nothing
privileged (true payload, true current, other vehicles' true state).

Reward: a weighted sum of bounded, named costs per agent and step; each cost c_k lies in [0, 1] and
``r = -sum_k w_k c_k`` (``REWARD_TERMS`` order)::

    tracking   e / (e + tracking_scale)            e = |p - p_d| (m), own slot
    heading    (1 - cos(psi - psi_d)) / 2
    formation  f / (f + formation_scale)           f = mean_j |(p_i - p_j) - (p_d,i - p_d,j)| (m)
    effort     mean_j a_j^2                         normalised applied action
    rate       mean_j ((a_j - a_j,prev) / 2)^2
    collision  1 if the nearest vehicle is closer than safety_radius, else 0

Termination (the whole fleet): a non-finite plant (a plant step that would leave ``physics.PLANT_BOUND`` is
undone, so every output stays finite: ``nonfinite``), a position error above ``divergence_bound`` or, with
``terminate_on_collision``, a collision; truncation at ``max_cycles`` steps. ``core.info``'s ``end_reason``
says which.
"""

from __future__ import annotations

import math

import numpy as np

from .channel import MSG_FIELDS
from .chunks import chunk_of, chunk_rows
from .jit import njit, njit_unit
from .mathfn import sincos, sincos_array
from .paths import derivs_from_trig, path_heading, path_trig, reference_from_heading, wrap
from .physics import PLANT_BOUND

__all__ = [
    "OBS_CLIP",
    "OWN_DIM",
    "PER_NEIGHBOR",
    "MESSAGE_ROW_UNHEARD",
    "REWARD_TERMS",
    "message_template",
    "observation_dim",
    "reward_costs",
    "task_chunk",
    "task_copy",
]

POS_SCALE = 20.0
VEL_SCALE = (2.0, 1.0, 0.5)
ACC_SCALE = (0.2, 0.2, 0.05)
NB_POS_SCALE = 100.0
NB_VEL_SCALE = 2.0
AGE_SCALE = 10.0
AGE_CAP = 100.0  # s
OBS_CLIP = 10.0
OWN_DIM = 18
PER_NEIGHBOR = 8
REWARD_TERMS = ("tracking", "heading", "formation", "effort", "rate", "collision")
MESSAGE_ROW_UNHEARD = np.array([0.0, np.inf] + [0.0] * 8)  # infos["messages"] of a pair outside the graph
_INVALID_KEY = 1e200  # sort key of a neighbour slot without a valid message (after every valid one)
STRIPS_MIN_AGENTS = 32  # from this fleet size on, nearest_distances sorts a copy's vehicles into strips
_STRIP_SLACK = 1e-12  # relative to the fleet's extent: the margin of nearest_by_strips' stopping bound
_COS_PSI, _SIN_PSI = MSG_FIELDS.index("cos_psi"), MSG_FIELDS.index("sin_psi")  # a message's heading trig


def observation_dim(n_neighbors: int) -> int:
    return OWN_DIM + PER_NEIGHBOR * n_neighbors


@njit
def path_derivs_of(kind: int, prm, theta, path_sin, path_cos, d) -> None:
    """The path derivatives (``paths.derivs_from_trig``) at every theta (V,) of a chunk's agents into d (8 V,),
    agent v's at 8 v .. 8 v + 7, from ``path_sin``, ``path_cos`` (V,), the sine and cosine of each theta's
    ``paths.path_angle``."""
    for v in range(theta.shape[0]):
        derivs_from_trig(kind, prm, theta[v], path_sin[v], path_cos[v], d[8 * v:8 * v + 8])


@njit
def path_headings(d, psi) -> None:
    """psi (V,) = the path heading (``paths.path_heading``, an atan2) of every agent's derivatives in d (8 V,)
    (:func:`path_derivs_of`): one loop, which vectorises (glibc's scalar atan2 was 4-5 % of the batched step)."""
    for v in range(psi.shape[0]):
        psi[v] = path_heading(d[8 * v + 2], d[8 * v + 3])


@njit
def reference_terms(theta_dot, theta_ddot, offsets, d, psi, ref) -> None:
    """eta_d, eta_d_dot, eta_d_ddot of every agent of one copy (Eqs. 20-22) into ref (N, 9) from its agents' path
    derivatives d (8 N,) and headings psi (N,) (:func:`chunk_reference`)."""
    for i in range(theta_dot.shape[0]):
        reference_from_heading(d[8 * i:8 * i + 8], psi[i], theta_dot[i], theta_ddot[i], offsets[i, 0],
                               offsets[i, 1], offsets[i, 2], ref[i])


@njit
def errors(x, ref, n: int, safety_radius: float, scratch, pos_error, heading_error, formation_error, min_distance,
           collision) -> None:
    """Tracking, heading and formation errors, nearest-vehicle distance and collision flags of C copies of n
    agents at once.

    ``x`` (C 6 n,), ``ref`` (C n 9,) and the outputs (C n,) are the copies' rows as flat views (a single env:
    C = 1); ``scratch`` (>= 6 C n + 4 n + 1,), its tail seen as int64 by :func:`nearest_by_strips`. Both pairwise
    terms are all-pairs by their definitions (module docstring), n per agent whatever the graph. They run
    component first, agent i of copy c at ``i C + c`` of the scratch, so that their loops over the C copies
    vectorise (a copy's own loops over its 3 agents at N = 3 ran as scalar remainders); :func:`formation_errors`
    and :func:`nearest_distances` say how they keep 0.5.1's bits (the nearest distance of a large fleet from
    strips since 0.6.5).
    """
    v = pos_error.shape[0]
    copies = v // n
    ex, ey, px, py = scratch[0:v], scratch[v:2 * v], scratch[2 * v:3 * v], scratch[3 * v:4 * v]
    mean, nearest = scratch[4 * v:5 * v], scratch[5 * v:6 * v]
    cells = scratch[6 * v:6 * v + 4 * n + 1].view(np.int64)  # free floats as the strips' integers
    for c in range(copies):
        for i in range(n):
            r, t = c * n + i, i * copies + c
            dx, dy = x[6 * r] - ref[9 * r], x[6 * r + 1] - ref[9 * r + 1]
            ex[t], ey[t] = dx, dy
            pos_error[r] = math.sqrt(dx * dx + dy * dy)
            heading_error[r] = wrap(x[6 * r + 2] - ref[9 * r + 2])
            px[t], py[t] = x[6 * r], x[6 * r + 1]
    formation_errors(ex, ey, n, mean)
    nearest_distances(px, py, n, cells, nearest)
    for c in range(copies):
        for i in range(n):
            r, t = c * n + i, i * copies + c
            formation_error[r] = mean[t]
            min_distance[r] = nearest[t]
            collision[r] = nearest[t] < safety_radius


@njit
def formation_errors(ex, ey, n: int, formation_error) -> None:
    """formation_error_i = mean_j |e_i - e_j| (m) over the n - 1 others (e = p - p_d) of every agent of C copies,
    component first: ``ex``, ``ey`` and the result (n C,), agent i of copy c at ``i C + c``.

    Every agent's sum runs over j = 0 .. n - 1 in order (its own term 0.0 included), as until 0.5.1, so the
    bits are the same; the loops are interchanged: for each j the innermost loop adds |e_i - e_j| to many sums
    at once, an elementwise loop that vectorises (a correctly rounded square root is the same float in a SIMD
    lane), where one agent's sum over j was a chain of dependent additions. The innermost loop runs over the
    copies where there are at least n of them (a chunk of small fleets), else over a copy's agents (a copy
    alone: contiguous, as in 0.6.0).
    """
    copies = ex.shape[0] // n
    for t in range(ex.shape[0]):
        formation_error[t] = 0.0
    for j in range(n):
        if copies >= n:
            for i in range(n):
                _add_distances(ex, ey, i * copies, 1, j * copies, 1, copies, formation_error)
        elif copies == 1:  # the literal strides let the loop vectorise
            _add_distances(ex, ey, 0, 1, j, 0, n, formation_error)
        else:
            for c in range(copies):
                _add_distances(ex, ey, c, copies, j * copies + c, 0, n, formation_error)
    for t in range(ex.shape[0]):
        formation_error[t] = formation_error[t] / (n - 1) if n > 1 else 0.0


@njit
def _add_distances(ex, ey, first: int, step: int, at_j: int, step_j: int, count: int, sums) -> None:
    """sums[t] += |e[t] - e[u]| for t = first + k step, u = at_j + k step_j, k < count
    (:func:`formation_errors`)."""
    for k in range(count):
        t, u = first + k * step, at_j + k * step_j
        dx, dy = ex[t] - ex[u], ey[t] - ey[u]
        sums[t] += math.sqrt(dx * dx + dy * dy)


@njit
def _nearer(px, py, first: int, step: int, at_j: int, step_j: int, count: int, nearest) -> None:
    """nearest[t] (a running minimum of squared distances) after the point u, for t = first + k step,
    u = at_j + k step_j, k < count (:func:`nearest_distances`): NaN sticks, as in NumPy's min (either side NaN
    keeps or makes it NaN); an elementwise loop of compare-and-select that vectorises."""
    for k in range(count):
        t, u = first + k * step, at_j + k * step_j
        dx, dy = px[t] - px[u], py[t] - py[u]
        d2, m = dx * dx + dy * dy, nearest[t]
        nearest[t] = m if d2 >= m or m != m else d2


@njit
def nearest_distances(px, py, n: int, cells, nearest) -> None:
    """nearest_i = min over j != i of |p_i - p_j| (m; inf alone, NaN if any is NaN, as NumPy's min) of every
    agent of C copies from positions ``px``, ``py``, component first as in :func:`formation_errors` (and with
    its choice of innermost loop).

    The minimum is taken over squared distances: a correctly rounded square root is monotone, so the root of
    the least square is the least root, the same float as 0.5.1's minimum over a matrix of roots, for one root
    per agent instead of one per pair. Each agent meets the j != i in ascending order (0.6.0 updated with its
    own pair too and undid that update).

    A copy alone of at least ``STRIPS_MIN_AGENTS`` vehicles takes its minima from strips instead
    (:func:`nearest_by_strips`, ``cells`` its int64 scratch): the same floats, from the few vehicles near each
    one instead of all n (0.6.5).
    """
    copies = px.shape[0] // n
    for t in range(px.shape[0]):
        nearest[t] = np.inf
    if copies == 1 and n >= STRIPS_MIN_AGENTS and nearest_by_strips(px, py, n, cells, nearest):
        for t in range(n):
            nearest[t] = math.sqrt(nearest[t])
        return
    for j in range(n):
        if copies >= n:
            for i in range(n):
                if i != j:
                    _nearer(px, py, i * copies, 1, j * copies, 1, copies, nearest)
        elif copies == 1:  # as in formation_errors
            _nearer(px, py, 0, 1, j, 0, j, nearest)
            _nearer(px, py, j + 1, 1, j, 0, n - j - 1, nearest)
        else:
            for c in range(copies):
                at_j = j * copies + c
                _nearer(px, py, c, copies, at_j, 0, j, nearest)  # the agents before j, then those after it
                _nearer(px, py, at_j + copies, copies, at_j, 0, n - j - 1, nearest)
    for t in range(px.shape[0]):
        nearest[t] = math.sqrt(nearest[t])


@njit
def nearest_by_strips(px, py, n: int, cells, nearest) -> bool:
    """nearest[i] = min over j != i of the squared distance |p_i - p_j|^2 of the n vehicles at ``px``, ``py``
    (n,), the same floats as the all-pairs loop of :func:`nearest_distances`, from strips: O(n) per copy for a
    spread fleet instead of O(n^2). False, with ``nearest`` untouched, where it does not apply (a position that
    is NaN, infinite or beyond ``physics.PLANT_BOUND``, or every vehicle at one point): the caller then runs the
    all-pairs loop, which also gives NumPy's NaN semantics.

    The fleet's extent along its longer axis (x or y) is cut into n strips of width h (about one vehicle a
    strip for a fleet in a line or a formation, a few for a swarm), and the vehicles are sorted by strip (a
    counting sort into ``cells``, int64 (>= 4 n + 1,)). Each vehicle visits the strips r = 0, 1, ... away from
    its own on either side. A vehicle r + 1 strips away or farther is at least r h away along the axis, so the
    search stops once the least square found is at most (r h - slack)^2, the slack (``_STRIP_SLACK`` of the
    extent) covering the rounding of the strip indices. The minimum is then over a set that holds every vehicle
    as near as the nearest, and each square is computed as the all-pairs loop computes it ((px_i - px_j)^2 +
    (py_i - py_j)^2): a minimum of the same floats is the same float, whatever the order of the visits.
    """
    xmin = xmax = px[0]
    ymin = ymax = py[0]
    for i in range(n):
        a, b = px[i], py[i]
        if not (abs(a) <= PLANT_BOUND and abs(b) <= PLANT_BOUND):  # NaN, inf or out of the plant's bound
            return False
        xmin, xmax, ymin, ymax = min(xmin, a), max(xmax, a), min(ymin, b), max(ymax, b)
    along_x = xmax - xmin >= ymax - ymin
    axis, low = (px, xmin) if along_x else (py, ymin)
    extent = xmax - xmin if along_x else ymax - ymin
    if not extent > 0.0:
        return False
    per_strip, h, slack = n / extent, extent / n, _STRIP_SLACK * extent
    strip_of, first = cells[0:n], cells[n:2 * n + 1]
    fill, members = cells[2 * n + 1:3 * n + 1], cells[3 * n + 1:4 * n + 1]
    for k in range(n + 1):
        first[k] = 0
    for i in range(n):
        k = min(int((axis[i] - low) * per_strip), n - 1)
        strip_of[i] = k
        first[k + 1] += 1
    for k in range(n):
        first[k + 1] += first[k]
        fill[k] = first[k]
    for i in range(n):
        members[fill[strip_of[i]]] = i
        fill[strip_of[i]] += 1
    for i in range(n):
        k, best = strip_of[i], np.inf
        for r in range(n):
            if k - r < 0 and k + r >= n:
                break
            if k - r >= 0:
                best = _nearest_in_strip(px, py, i, members, first[k - r], first[k - r + 1], best)
            if r > 0 and k + r < n:
                best = _nearest_in_strip(px, py, i, members, first[k + r], first[k + r + 1], best)
            bound = r * h - slack
            if bound > 0.0 and best <= bound * bound:
                break
        nearest[i] = best
    return True


@njit
def _nearest_in_strip(px, py, i: int, members, lo: int, hi: int, best: float) -> float:
    """The least of ``best`` and the squared distances from vehicle i to the vehicles ``members[lo:hi]`` (one
    strip's) but i (:func:`nearest_by_strips`)."""
    for m in range(lo, hi):
        j = members[m]
        if j != i:
            dx, dy = px[i] - px[j], py[i] - py[j]
            d2 = dx * dx + dy * dy
            best = d2 if d2 < best else best
    return best


@njit
def _body(c: float, s: float, vx: float, vy: float) -> tuple[float, float]:
    """Earth-frame (vx, vy) to the body frame, R(psi)^T (vx, vy)."""
    return c * vx + s * vy, c * vy - s * vx


@njit
def own_features(x, i: int, ref, he_sin: float, he_cos: float, xi: float, theta_dot: float, act, c: float, s: float,
                 feat) -> None:
    """Indices 0:18 of agent i's observation (unclipped, float64) into feat; ``ref`` (9,) and ``act`` (3,) are
    agent i's reference and applied action, (he_sin, he_cos) of its heading error, (c, s) the cosine and sine of
    its heading."""
    ex, ey = _body(c, s, x[6 * i] - ref[0], x[6 * i + 1] - ref[1])
    feat[0], feat[1] = ex * (1.0 / POS_SCALE), ey * (1.0 / POS_SCALE)
    feat[2], feat[3] = he_sin, he_cos
    for k in range(3):
        feat[4 + k] = x[6 * i + 3 + k] / VEL_SCALE[k]
    vx, vy = _body(c, s, ref[3], ref[4])
    feat[7], feat[8], feat[9] = vx * (1.0 / VEL_SCALE[0]), vy * (1.0 / VEL_SCALE[1]), ref[5] * (1.0 / VEL_SCALE[2])
    ax, ay = _body(c, s, ref[6], ref[7])
    feat[10], feat[11], feat[12] = ax * (1.0 / ACC_SCALE[0]), ay * (1.0 / ACC_SCALE[0]), ref[8] * (1.0 / ACC_SCALE[2])
    feat[13] = xi
    feat[14] = theta_dot
    for k in range(3):
        feat[15 + k] = act[k]


@njit
def _before(a: float, b: float) -> bool:
    """Sort order of neighbour keys: ascending, NaN after everything (as NumPy's argsort)."""
    if a != a:
        return False
    return b != b or a < b


@njit
def neighbour_keys(x, table, valid, i: int, lo: int, hi: int, key) -> None:
    """key[j] = agent i's sort key of each sender j in ``range(lo, hi)``: the squared distance to its last known
    position if its message is valid, ``_INVALID_KEY`` if not, inf for i itself (so it sorts after every other
    finite key); the other entries of key (N,) are left as they are."""
    for j in range(lo, hi):
        if j == i:
            key[j] = np.inf
        elif valid[i, j]:
            dx, dy = table[i, j, 2] - x[6 * i], table[i, j, 3] - x[6 * i + 1]
            key[j] = dx * dx + dy * dy
        else:
            key[j] = _INVALID_KEY


@njit
def nearest_neighbours(x, table, valid, i: int, k: int, lo: int, hi: int, key, order) -> None:
    """The k senders of ``range(lo, hi)`` nearest to agent i by last known position, valid ones first (ties:
    lower index), into order (K,); ``key`` (N,) is scratch.

    Slot r holds the sender of rank r in the stable ascending order of :func:`neighbour_keys` (NaN after
    everything, as NumPy's ``argsort(kind="stable")``), -1 where that rank is agent i itself or beyond the
    senders. The env passes the span of agent i's senders in the graph (``core.state.Params.spans``), since
    no other vehicle is ever heard, so a sparse graph selects in O(span k); over all N vehicles (0, N) it is
    0.5.1's selection. The k lowest are selected in one pass, each sender inserted into
    the sorted slots held so far if it sorts before the last of them: O(N k) per agent, where the rank count
    of 0.4.0 (``tests/test_scaling.py`` keeps it as the reference) was O(N^2), O(N^3) per copy; 23x faster at
    N = 256, 1.2x at N = 3 (one thread, random keys).
    """
    neighbour_keys(x, table, valid, i, lo, hi, key)
    select_nearest(key, i, k, lo, hi, order)


@njit
def select_nearest(key, i: int, k: int, lo: int, hi: int, order) -> None:
    """The k senders of ``range(lo, hi)`` lowest in ``key`` into order (K,) (:func:`nearest_neighbours`, after
    :func:`neighbour_keys`)."""
    held = 0
    for j in range(lo, hi):
        kj = key[j]
        if held == k and not _before(kj, key[order[k - 1]]):
            continue  # sorts after all k held (an equal key after them too: its index is higher)
        slot = held if held < k else k - 1  # the last held is dropped when all k are held
        while slot > 0 and _before(kj, key[order[slot - 1]]):
            order[slot] = order[slot - 1]
            slot -= 1
        order[slot] = j
        held = min(held + 1, k)
    for slot in range(k):
        if slot >= held or order[slot] == i:
            order[slot] = -1  # no neighbour for this slot (itself, or K > the senders)


@njit
def neighbour_features(x, table, valid, age, i: int, c: float, s: float, order, feat) -> None:
    """Indices 18:18+8K of agent i's observation from its last received messages (invalid slots zero), the
    slots in ``order`` (K,) (:func:`nearest_neighbours`); (c, s) the cosine and sine of agent i's heading."""
    u, v = x[6 * i + 3], x[6 * i + 4]
    own_vx, own_vy = c * u - s * v, s * u + c * v
    for slot in range(order.shape[0]):
        j = order[slot]
        base = 18 + 8 * slot
        if j < 0 or not valid[i, j]:
            for f in range(PER_NEIGHBOR):
                feat[base + f] = 0.0
            continue
        m = table[i, j]
        bx, by = _body(c, s, m[2] - x[6 * i], m[3] - x[6 * i + 1])
        cj, sj = m[_COS_PSI], m[_SIN_PSI]  # of the heading m[4] the sender had
        feat[base], feat[base + 1] = bx * (1.0 / NB_POS_SCALE), by * (1.0 / NB_POS_SCALE)
        feat[base + 2] = sj * c - cj * s  # sin(psi_j - psi_i)
        feat[base + 3] = cj * c + sj * s  # cos(psi_j - psi_i)
        rvx, rvy = _body(c, s, cj * m[5] - sj * m[6] - own_vx, sj * m[5] + cj * m[6] - own_vy)
        feat[base + 4], feat[base + 5] = rvx * (1.0 / NB_VEL_SCALE), rvy * (1.0 / NB_VEL_SCALE)
        feat[base + 6] = min(age[i, j], AGE_CAP) * (1.0 / AGE_SCALE)
        feat[base + 7] = 1.0


@njit
def observation(x, cos_psi, sin_psi, ref, he_sin, he_cos, xi, theta_dot, act, table, valid, age, n_obs: int,
                hear_lo, hear_hi, key, order, feat, obs) -> None:
    """Every agent's observation (module docstring) of one copy into obs (N, D) float32; ``cos_psi``, ``sin_psi``
    (N,) of the headings (``physics.physics_chunk``), ``he_sin``, ``he_cos`` (N,) of the heading errors; agent i's
    neighbours are chosen from the span of its senders in the graph, ``range(hear_lo[i], hear_hi[i])`` (the slots
    of vehicles it cannot hear are all zero either way); ``key`` (N,), ``order`` (K,) and ``feat`` (D,) float64 are
    scratch.
    """
    n = obs.shape[0]
    for i in range(n):
        c, s = cos_psi[i], sin_psi[i]
        own_features(x, i, ref[i], he_sin[i], he_cos[i], xi[i], theta_dot[i], act[i], c, s, feat)
        if n_obs > 0:  # order has n_obs slots then
            neighbour_keys(x, table, valid, i, hear_lo[i], hear_hi[i], key)  # nearest_neighbours, in two calls
            select_nearest(key, i, n_obs, hear_lo[i], hear_hi[i], order)
            neighbour_features(x, table, valid, age, i, c, s, order, feat)
        for f in range(obs.shape[1]):
            v = feat[f]
            obs[i, f] = min(max(v, -OBS_CLIP), OBS_CLIP) if v == v else 0.0  # never NaN (plant_guard: never met)


@njit
def costs_of(e: float, cos_he: float, f: float, act, prev, collision: bool, tracking_scale: float,
             formation_scale: float, out) -> None:
    """The six named costs (module docstring) of one agent into out (6,), REWARD_TERMS order; ``cos_he`` the
    cosine of its heading error."""
    effort = rate = 0.0
    for k in range(3):
        effort += act[k] * act[k]
        da = act[k] - prev[k]
        rate += da * da
    out[0] = unit_cost(e / (e + tracking_scale))
    out[1] = unit_cost(0.5 * (1.0 - cos_he))
    out[2] = unit_cost(f / (f + formation_scale))
    out[3] = unit_cost(effort * (1.0 / 3.0))
    out[4] = unit_cost(rate * (0.25 / 3.0))
    out[5] = 1.0 if collision else 0.0


@njit
def unit_cost(c: float) -> float:
    """c clamped to [0, 1], NaN as the worst cost 1: every cost, hence the reward [-sum w, 0], stays in its
    documented range by construction (with the plant within ``physics.PLANT_BOUND`` the clamp changes
    nothing beyond rounding: an e of inf gives inf / inf)."""
    return min(max(c, 0.0), 1.0) if c == c else 1.0


@njit
def rewards(pos_error, he_cos, formation_error, act, prev, collision, weights, tracking_scale: float,
            formation_scale: float, costs, terms, reward) -> None:
    """The named costs of V agents (one copy's or a chunk's, as flat rows: ``chunks.chunk_rows``), their
    weighted terms -w c and the reward (V,): ``costs``, ``terms`` (6 V,), agent v's at 6 v .. 6 v + 5;
    ``act``, ``prev`` (3 V,); ``he_cos`` (V,) the cosines of the heading errors. A chunk's agents in one loop,
    whose iterations (two divisions each) overlap, where a copy's three were a short dependent run (0.6.3)."""
    for v in range(reward.shape[0]):
        c = costs[6 * v:6 * v + 6]
        costs_of(pos_error[v], he_cos[v], formation_error[v], act[3 * v:3 * v + 3], prev[3 * v:3 * v + 3],
                 collision[v], tracking_scale, formation_scale, c)
        total = 0.0
        for k in range(6):
            term = -weights[k] * c[k]
            terms[6 * v + k] = term
            total += term
        reward[v] = total


@njit
def _costs_batch(e, he, f, act, prev, collision, tracking_scale, formation_scale, out) -> None:
    for r in range(e.shape[0]):
        costs_of(e[r], sincos(he[r])[1], f[r], act[r], prev[r], collision[r], tracking_scale, formation_scale, out[r])


def reward_costs(
    pos_error: np.ndarray,
    heading_error: np.ndarray,
    formation_error: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    collision: np.ndarray,
    tracking_scale: float,
    formation_scale: float,
) -> dict[str, np.ndarray]:
    """The named costs of recorded quantities (any leading shape S; actions S + (3,)), each shaped S."""
    e = np.asarray(pos_error, dtype=float)
    shape = e.shape

    def flat(a: np.ndarray, dtype: type = float, tail: tuple = ()) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=dtype), shape + tail).reshape((-1,) + tail))

    out = np.empty((e.size, 6))
    _costs_batch(flat(e), flat(heading_error), flat(formation_error), flat(action, tail=(3,)),
                 flat(prev_action, tail=(3,)), flat(collision, bool), float(tracking_scale),
                 float(formation_scale), out)
    return {name: out[:, k].reshape(shape) for k, name in enumerate(REWARD_TERMS)}


@njit
def termination(x, pos_error, min_distance, step: int, divergence_bound: float, safety_radius: float,
                terminate_on_collision: bool, max_cycles: int, blown: bool) -> tuple[bool, bool, bool, bool]:
    """Fleet-wide (nonfinite, diverged, terminated, truncated) flags of one copy: a non-finite state or a plant
    step that left ``physics.PLANT_BOUND`` and was undone (``blown``), divergence, collision, and truncation at
    max_cycles."""
    total = 0.0
    for v in x:
        total += v
    diverged = collided = False
    nan_error = nan_distance = False  # a NaN makes the fleet max/min NaN, which compares False (NumPy)
    for i in range(pos_error.shape[0]):
        e, d = pos_error[i], min_distance[i]
        nan_error |= e != e
        nan_distance |= d != d
        diverged |= e > divergence_bound
        collided |= d < safety_radius
    nonfinite = blown or not math.isfinite(total)
    diverged = diverged and not nan_error
    collided = collided and not nan_distance
    terminated = nonfinite or diverged or (collided and terminate_on_collision)
    return nonfinite, diverged, terminated, step >= max_cycles and not terminated


@njit
def message_table(table, age, timeout: float, hear_lo, hear_hi, msg) -> None:
    """``infos["messages"]`` (N receiver, N sender, 10) of one copy: valid, age (s; inf if not valid),
    theta ... r. Only the span of receiver i's senders in the graph, ``range(hear_lo[i], hear_hi[i])``, is
    written: every other row is constant, ``MESSAGE_ROW_UNHEARD`` (never valid, a table row never received), as
    ``core.state.make_outputs`` and ``message_template`` lay it out."""
    n = age.shape[0]
    for i in range(n):
        for j in range(hear_lo[i], hear_hi[i]):
            ok = age[i, j] <= timeout
            msg[i, j, 0] = 1.0 if ok else 0.0
            msg[i, j, 1] = age[i, j] if ok else np.inf
            for f in range(8):
                msg[i, j, 2 + f] = table[i, j, f]


def message_template(shape: tuple[int, ...]) -> np.ndarray:
    """A (..., N, N, 10) message table of unheard pairs: each row ``MESSAGE_ROW_UNHEARD``."""
    out = np.empty(shape)
    out[...] = MESSAGE_ROW_UNHEARD
    return out


@njit_unit
def chunk_reference(P, S, O, W, lo: int, hi: int) -> None:
    """The reference of copies lo..hi-1 after their physics (and the sine and cosine of their path angles), a
    chunk at a time in the chunk's plant scratch (``W.plant``: free after the physics, 14 floats an agent): the
    path derivatives of all its agents, their headings in one loop (:func:`path_headings`), then each copy's
    reference (:func:`reference_terms`)."""
    n, size = S.theta.shape[1], 1 << P.chunk_shift
    for start in range(lo, hi, size):
        stop = min(start + size, hi)
        v, scratch = (stop - start) * n, W.plant[chunk_of(P, start)]
        d, psi = scratch[0:8 * v], scratch[8 * v:9 * v]
        path_derivs_of(P.path_kind, P.path_prm, chunk_rows(S.theta, start, stop), chunk_rows(W.path_sin, start, stop),
                       chunk_rows(W.path_cos, start, stop), d)
        path_headings(d, psi)
        for b in range(start, stop):
            at = (b - start) * n
            reference_terms(S.theta_dot[b], S.theta_ddot[b], P.offsets, d[8 * at:8 * (at + n)], psi[at:at + n],
                            O.ref[b])


@njit_unit
def chunk_errors(P, S, O, W, lo: int, hi: int) -> None:
    """The errors (:func:`errors`) of copies lo..hi-1 after their references, in the chunk's plant scratch
    (``W.plant``: free after the physics): a chunk of copies at a time where a chunk holds at least n copies (its
    loops then run over the copies), else copy by copy (over each copy's agents)."""
    n, size = S.theta.shape[1], 1 << P.chunk_shift
    if n > size:
        size = 1
    for start in range(lo, hi, size):
        stop = min(start + size, hi)
        errors(chunk_rows(S.x, start, stop), chunk_rows(O.ref, start, stop), n, P.safety_radius,
               W.plant[chunk_of(P, start)], chunk_rows(O.pos_error, start, stop),
               chunk_rows(O.heading_error, start, stop), chunk_rows(O.formation_error, start, stop),
               chunk_rows(O.min_distance, start, stop), chunk_rows(O.collision, start, stop))


@njit_unit
def task_tail(P, S, O, W, b: int, with_infos: bool) -> None:
    """Observation, termination and (``with_infos``) the infos' message table of copy b (after
    :func:`chunk_reference`, the heading errors' sin and cos in ``W.he_sin``, ``W.he_cos`` and the rewards of its
    chunk)."""
    x, pos_error, min_distance = S.x[b], O.pos_error[b], O.min_distance[b]
    table, age, act, c = S.table[b], S.age[b], S.action[b], chunk_of(P, b)
    hear_lo, hear_hi = P.spans[0, 0], P.spans[0, 1]  # receiver i's senders lie in range(hear_lo[i], hear_hi[i])
    observation(x, S.cos_psi[b], S.sin_psi[b], O.ref[b], W.he_sin[b], W.he_cos[b], S.xi[b], S.theta_dot[b], act,
                table, S.valid[b], age, P.n_obs, hear_lo, hear_hi, W.key[c], W.order[c], W.feat[c], O.obs[b])
    flags = termination(x, pos_error, min_distance, S.step[b], P.divergence_bound, P.safety_radius,
                        P.terminate_on_collision, P.max_cycles, W.blown[b])
    O.nonfinite[b], O.diverged[b], O.terminated[b], O.truncated[b] = flags
    if with_infos:
        message_table(table, age, P.timeout, hear_lo, hear_hi, O.messages[b])


@njit_unit
def task_chunk(P, S, O, W, lo: int, hi: int, with_infos: bool) -> None:
    """The task layer of copies lo..hi-1 after their physics: the sin and cos of every path angle of the chunk
    in one loop (which vectorises), the references of the chunk's agents with their path headings in one loop
    (:func:`chunk_reference`), the errors of the chunk's copies at once (component first: :func:`errors`), the
    sin and cos of every heading error of the chunk in one loop, the rewards of all its agents in one loop, then
    observation, termination and (``with_infos``) the message table of the infos per copy."""
    path_trig(P.path_kind, P.path_prm, chunk_rows(S.theta, lo, hi), chunk_rows(W.path_sin, lo, hi),
              chunk_rows(W.path_cos, lo, hi))  # the chunk's rows as flat views (chunks.chunk_rows)
    chunk_reference(P, S, O, W, lo, hi)
    chunk_errors(P, S, O, W, lo, hi)
    sincos_array(chunk_rows(O.heading_error, lo, hi), chunk_rows(W.he_sin, lo, hi), chunk_rows(W.he_cos, lo, hi))
    rewards(chunk_rows(O.pos_error, lo, hi), chunk_rows(W.he_cos, lo, hi), chunk_rows(O.formation_error, lo, hi),
            chunk_rows(S.action, lo, hi), chunk_rows(S.prev_action, lo, hi), chunk_rows(O.collision, lo, hi),
            P.weights, P.tracking_scale, P.formation_scale, chunk_rows(O.costs, lo, hi), chunk_rows(O.terms, lo, hi),
            chunk_rows(O.reward, lo, hi))
    for b in range(lo, hi):
        task_tail(P, S, O, W, b, with_infos)


@njit_unit
def task_copy(P, S, O, W, b: int) -> None:
    """The task layer of copy b alone (:func:`task_chunk`)."""
    task_chunk(P, S, O, W, b, b + 1, True)
