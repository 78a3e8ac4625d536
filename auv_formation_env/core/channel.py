"""Acoustic communication channel between the vehicles: compiled per-copy kernels.

Each vehicle broadcasts a message at its own period, staggered by ``j * period / N`` (TDMA-like). A message
carries the sender's path parameter and rate, pose and velocity, its send time, and the cosine and sine of its
heading (fields ``MSG_FIELDS``; the receiver could compute the last two itself: they are sent so that the
sender's one evaluation, vectorised over a chunk of copies, serves every receiver's observation).
For every receiver the channel decides, seeded and per copy:

* whether the pair may talk at all (``graph`` mask, and ``distance < comm_range`` under the distance
  rule; the paper's ``|theta_i - theta_j| < R`` rule is applied by the consensus instead);
* whether the packet is lost (constant probability, or growing with distance as
  ``p0 + (1 - p0) (d / comm_range)^2``);
* when it arrives: ``t_send + d / sound_speed + modem_latency`` (propagation delay of sound in water).

Messages in flight wait in a small ring buffer of D slots per sender: a broadcast is stored once, in its
sender's next slot, with one arrival time per receiver (inf: not coming, or delivered). On delivery the
receiver keeps the newest message from each sender. Consumers see only the table of last received
messages and its age. "Perfect" communication is the same machinery with every vehicle sending every
step, no delay and no loss. D (``buffer_depth``) covers the longest delay in range, so a slot's message
has reached every receiver before the slot is used again; with an unlimited range a receiver farther than
the ``UNLIMITED_RANGE_FOR_BUFFER`` the ring is sized for loses a message still in flight when its slot is
reused (until 0.2.1, with a ring per (receiver, sender) pair, such a message was lost only by the
receivers that heard the new one).

Layout of one copy: ``table`` (N receiver, N sender, F), ``pending`` (N sender, D, F) and ``arrival``
(N receiver, N sender, D) s, ``next_send`` (N,) s, ``count`` (N,) messages sent; F = len(MSG_FIELDS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import rng
from .jit import njit

__all__ = ["MSG_FIELDS", "N_FIELDS", "T_SEND", "UNLIMITED_RANGE_FOR_BUFFER", "ChannelParams", "broadcast",
           "buffer_depth", "centre_distance", "deliver", "due_senders", "reset"]

MSG_FIELDS = ("theta", "theta_dot", "x", "y", "psi", "u", "v", "r", "cos_psi", "sin_psi", "t_send")  # t_send last
T_SEND = MSG_FIELDS.index("t_send")
N_FIELDS = len(MSG_FIELDS)
_LOSS_STREAM = rng.STREAMS["packet_loss"]
_DUE_SLACK = 1e-9  # s: a broadcast due within this of t fires (float accumulation of t)
_ARRIVAL_SLACK = 1e-12  # s
UNLIMITED_RANGE_FOR_BUFFER = 5000.0  # m: the reach the ring buffer is sized for when comm_range is inf


def buffer_depth(comm_range: float, sound_speed: float, latency: float, period: float) -> float:
    """Ring-buffer slots per (receiver, sender) pair, enough for the longest delay at this broadcast period:
    ceil(((comm_range or UNLIMITED_RANGE_FOR_BUFFER) / sound_speed + latency) / period) + 1; inf when the
    inputs give no finite count (the configuration's validation reports that)."""
    reach = comm_range if math.isfinite(comm_range) else UNLIMITED_RANGE_FOR_BUFFER
    with np.errstate(all="ignore"):
        slots = (np.float64(reach) / sound_speed + latency) / period
    return math.ceil(slots) + 1.0 if math.isfinite(slots) else math.inf


@dataclass(frozen=True)
class ChannelParams:
    """Resolved channel settings (see ``EnvConfig`` for the user-facing fields and their ranges)."""

    period: float  # s between two broadcasts of one vehicle
    comm_range: float  # m (inf = unlimited)
    distance_rule: bool  # True: gate by distance; False: the paper's theta rule (consensus side)
    sound_speed: float  # m/s
    latency: float  # s, modem processing latency added to the propagation delay
    loss_prob: float  # packet loss probability p0 in [0, 1)
    loss_grows_with_distance: bool
    graph: np.ndarray  # (N, N) bool, who may hear whom; diagonal False
    stagger: bool  # TDMA offsets j * period / N

    @property
    def depth(self) -> int:
        """Ring-buffer slots per pair (:func:`buffer_depth`)."""
        return int(buffer_depth(self.comm_range, self.sound_speed, self.latency, self.period))

    def offsets(self, n: int) -> np.ndarray:
        """(N,) s: broadcast phase of each vehicle within the period."""
        return np.arange(n) * (self.period / n) if self.stagger else np.zeros(n)


@njit
def reset(table, pending, arrival, next_send, count, t: float, offsets) -> None:
    """Empty one copy's channel and restart its broadcast schedule at time t (s)."""
    table[:] = 0.0
    table[:, :, T_SEND] = -np.inf
    pending[:] = 0.0
    arrival[:] = np.inf
    count[:] = 0
    for j in range(next_send.shape[0]):
        next_send[j] = t + offsets[j]


@njit
def due_senders(next_send, t: float, period: float, fire) -> bool:
    """Mark in ``fire`` (N,) the vehicles whose broadcast time has come at t and schedule their next one."""
    any_fire = False
    for j in range(next_send.shape[0]):
        fire[j] = next_send[j] <= t + _DUE_SLACK
        if fire[j]:
            any_fire = True
            periods = math.floor((t + _DUE_SLACK - next_send[j]) / period) + 1.0
            next_send[j] = next_send[j] + periods * period
    return any_fire


@njit
def centre_distance(x, i: int, j: int) -> float:
    """|p_i - p_j| (m) of vehicles i and j of the fleet state x (6 N,); the same float for (j, i)."""
    dx = x[6 * i] - x[6 * j]
    dy = x[6 * i + 1] - x[6 * j + 1]
    return math.sqrt(dx * dx + dy * dy)


@njit
def broadcast(
    fire, msg, x, t: float, key, step, graph, tell_lo, tell_hi, comm_range: float, distance_rule: bool,
    sound_speed: float, latency: float, loss_prob: float, loss_grows: bool, count, pending, arrival,
) -> None:
    """Send ``msg`` (N, F - 1) (the fields of ``MSG_FIELDS`` before t_send) from every vehicle in ``fire`` (N,)
    at time t to every receiver allowed.

    ``x`` (6 N,): the fleet state (a pair's centre distance d, m, from positions x[6 i], x[6 i + 1], as 0.5.1's
    distance matrix held it); ``graph`` (N, N) bool (receiver, sender): who may hear whom, sender j's receivers
    all within ``range(tell_lo[j], tell_hi[j])`` (``graph.adjacency_spans`` of the transposed graph: only that
    span is visited); the scalars as in :class:`ChannelParams`. The
    loss draw of pair (receiver i, sender j) at step k is ``uniform_at(key, k, packet_loss + 64 (j + 1), i)``:
    it does not depend on the batch or on the other pairs.
    """
    n, depth = fire.shape[0], arrival.shape[2]
    draw_loss = loss_prob > 0.0 or loss_grows
    for j in range(n):
        if not fire[j]:
            continue
        slot = count[j] % depth
        count[j] += 1
        for f in range(T_SEND):
            pending[j, slot, f] = msg[j, f]
        pending[j, slot, T_SEND] = t
        for i in range(tell_lo[j], tell_hi[j]):
            arrival[i, j, slot] = np.inf  # a message of this slot still in flight (module docstring) is lost
            d = centre_distance(x, i, j)
            ok = graph[i, j]
            if distance_rule and math.isfinite(comm_range):
                ok = ok and d < comm_range
            if draw_loss:
                loss = loss_prob
                if loss_grows and math.isfinite(comm_range):
                    loss = loss_prob + (1.0 - loss_prob) * min(d / comm_range, 1.0) ** 2
                u = rng.uniform_at(key, step, _LOSS_STREAM + 64 * (j + 1), i)
                ok = ok and u >= loss
            if ok:
                arrival[i, j, slot] = t + d / sound_speed + latency


@njit
def deliver(t: float, arrival, pending, table, heard, hear_lo, hear_hi) -> None:
    """Hand over every message that has arrived by t; ``heard`` (N,) counts the messages each receiver got.
    Receiver i's senders in the graph lie within ``range(hear_lo[i], hear_hi[i])`` (``graph.adjacency_spans``:
    no pair outside it ever has an arrival).

    For each (receiver, sender) the newest message wins; an older one arriving late (a shorter path can
    overtake it) never replaces a newer one already held.
    """
    n, depth = arrival.shape[0], arrival.shape[2]
    due = t + _ARRIVAL_SLACK
    for i in range(n):
        got = 0
        for j in range(hear_lo[i], hear_hi[i]):
            best, best_sent = -1, -np.inf  # best_sent is read only once best >= 0
            for s in range(depth):
                if arrival[i, j, s] <= due:
                    got += 1
                    arrival[i, j, s] = np.inf
                    sent = pending[j, s, T_SEND]
                    if sent > table[i, j, T_SEND] and (best < 0 or sent >= best_sent):
                        best, best_sent = s, sent
            if best >= 0:
                for f in range(table.shape[2]):
                    table[i, j, f] = pending[j, best, f]
        heard[i] = got
