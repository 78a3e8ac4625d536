"""Acoustic communication channel between the vehicles, batched over ``(batch, agents)``.

Each vehicle broadcasts a message at its own period, staggered by ``j * period / N`` (TDMA-like). A message
carries the sender's path parameter and rate, pose and velocity and its send time (rows ``MSG_FIELDS``).
For every receiver the channel decides, seeded and per copy:

* whether the pair may talk at all (``graph`` mask, and ``distance < comm_range`` under the distance
  rule; the paper's ``|theta_i - theta_j| < R`` rule is applied by the consensus instead);
* whether the packet is lost (constant probability, or growing with distance as
  ``p0 + (1 - p0) (d / comm_range)^2``);
* when it arrives: ``t_send + d / sound_speed + modem_latency`` (propagation delay of sound in water).

Messages in flight wait in a small ring buffer per (receiver, sender) pair; on delivery the receiver
keeps the newest message from each sender. Consumers see only the table of last received messages and
its age. "Perfect" communication is the same machinery with every vehicle sending every step, no delay
and no loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import rng
from .arrays import pairwise_sq_dist

__all__ = ["MSG_FIELDS", "AcousticChannel", "ChannelParams"]

MSG_FIELDS = ("theta", "theta_dot", "x", "y", "psi", "u", "v", "r", "t_send")
T_SEND = MSG_FIELDS.index("t_send")
N_FIELDS = len(MSG_FIELDS)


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
    max_range_for_buffer: float = 5000.0  # m used to size the buffer when comm_range is inf

    @property
    def depth(self) -> int:
        """Ring-buffer slots per pair: enough for the longest propagation delay at this period."""
        reach = self.comm_range if np.isfinite(self.comm_range) else self.max_range_for_buffer
        max_delay = reach / self.sound_speed + self.latency
        return int(np.ceil(max_delay / self.period)) + 1


class AcousticChannel:
    """Stateful channel for B copies of an N-vehicle fleet (component-first message arrays)."""

    def __init__(self, params: ChannelParams, n_batch: int, n_agents: int) -> None:
        self.p = params
        self.B, self.N, self.D = n_batch, n_agents, params.depth
        b, n, d = self.B, self.N, self.D
        self.table = np.zeros((N_FIELDS, b, n, n))  # last received message, [field, copy, receiver, sender]
        self.table[T_SEND] = -np.inf
        self.pending = np.zeros((N_FIELDS, b, n, n, d))
        self.arrival = np.full((b, n, n, d), np.inf)
        self.next_send = np.zeros((b, n))
        self.count = np.zeros((b, n), dtype=np.int64)
        self._graph = params.graph.astype(bool) & ~np.eye(n, dtype=bool)
        self._offsets = (np.arange(n) * (params.period / n)) if params.stagger else np.zeros(n)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, mask: np.ndarray, t: np.ndarray) -> None:
        """Empty the channel of the copies in ``mask`` (B,) and restart their schedules at ``t``."""
        self.table[:, mask] = 0.0
        self.table[T_SEND, mask] = -np.inf
        self.pending[:, mask] = 0.0
        self.arrival[mask] = np.inf
        self.count[mask] = 0
        self.next_send[mask] = t[mask, None] + self._offsets

    # ------------------------------------------------------------------ per step
    def due_senders(self, t: np.ndarray) -> np.ndarray:
        """(B, N) bool: vehicles whose broadcast time has come at copy times ``t`` (B,)."""
        fire = self.next_send <= t[:, None] + 1e-9
        if fire.any():
            periods = np.floor((t[:, None] + 1e-9 - self.next_send) / self.p.period) + 1.0
            self.next_send = np.where(fire, self.next_send + periods * self.p.period, self.next_send)
        return fire

    def broadcast(
        self,
        fire: np.ndarray,
        msg: np.ndarray,
        t: np.ndarray,
        keys: np.ndarray,
        step: np.ndarray,
        dist: np.ndarray | None = None,
    ) -> None:
        """Send ``msg`` (N_FIELDS - 1, B, N) from every vehicle in ``fire`` (B, N) at copy times ``t``.

        ``dist`` (B, N, N): the vehicles' centre distances if the caller has them (else computed from msg).

        Only the firing (copy, sender) pairs are touched; the loss draw of pair (i, j) in copy b at step k
        is keyed by (b's episode key, k, sender j, receiver i), so it does not depend on the batch.
        """
        bf, jf = np.nonzero(fire)
        if bf.size == 0:
            return
        p, n, d = self.p, self.N, self.D
        if dist is None:
            dist = np.sqrt(pairwise_sq_dist(msg[2], msg[3]))
        dist = dist[bf, :, jf]  # (nf, receiver), m
        ok = self._graph[:, jf].T.copy()
        if p.distance_rule and np.isfinite(p.comm_range):
            ok &= dist < p.comm_range
        if p.loss_prob > 0.0 or p.loss_grows_with_distance:
            loss: np.ndarray | float = p.loss_prob
            if p.loss_grows_with_distance and np.isfinite(p.comm_range):
                loss = p.loss_prob + (1.0 - p.loss_prob) * np.minimum(dist / p.comm_range, 1.0) ** 2
            stream = rng.STREAMS["packet_loss"] + 64 * (jf + 1)
            ok &= rng.uniform(keys[bf], step[bf], stream, (n,)) >= loss
        slot = self.count[bf, jf] % d
        self.count[bf, jf] += 1
        rows, recv = np.nonzero(ok)
        if rows.size == 0:
            return
        flat = ((bf[rows] * n + recv) * n + jf[rows]) * d + slot[rows]
        self.arrival.reshape(-1)[flat] = t[bf[rows]] + dist[rows, recv] / p.sound_speed + p.latency
        payload = self.pending.reshape(N_FIELDS, -1)
        payload[:T_SEND, flat] = msg[:, bf[rows], jf[rows]]
        payload[T_SEND, flat] = t[bf[rows]]

    def deliver(self, t: np.ndarray) -> np.ndarray:
        """Hand over every message that has arrived by ``t`` (B,); returns messages heard (B, N).

        For each (receiver, sender) the newest message wins; an older one arriving late (a shorter path
        can overtake it) never replaces a newer one already held.
        """
        heard = np.zeros((self.B, self.N), dtype=np.int64)
        due = np.flatnonzero(self.arrival <= t[:, None, None, None] + 1e-12)
        if due.size == 0:
            return heard
        payload = self.pending.reshape(N_FIELDS, -1)
        pair = due // self.D  # flat (copy, receiver, sender)
        sent = payload[T_SEND, due]
        order = np.argsort(sent, kind="stable")  # write oldest first, so the newest ends up in the table
        due, pair, sent = due[order], pair[order], sent[order]
        table = self.table.reshape(N_FIELDS, -1)
        newer = sent > table[T_SEND, pair]
        table[:, pair[newer]] = payload[:, due[newer]]
        self.arrival.reshape(-1)[due] = np.inf
        np.add.at(heard.reshape(-1), pair // self.N, 1)
        return heard

    # ------------------------------------------------------------------ views
    def valid(self, t: np.ndarray, timeout: float) -> np.ndarray:
        """(B, N, N) bool: a message from j is held by i and is at most ``timeout`` s old."""
        return (t[:, None, None] - self.table[T_SEND]) <= timeout

    def messages(self, t: np.ndarray, timeout: float) -> np.ndarray:
        """(B, N receiver, N sender, 10): valid flag, age (s; inf if none), then theta ... r of the last
        message held from each sender (the ``infos["messages"]`` layout)."""
        age = self.age(t)
        valid = age <= timeout
        out = np.empty(age.shape + (2 + T_SEND,))
        out[..., 0] = valid
        out[..., 1] = np.where(valid, age, np.inf)
        out[..., 2:] = self.table[:T_SEND].transpose(1, 2, 3, 0)
        return out

    def age(self, t: np.ndarray) -> np.ndarray:
        """(B, N, N) age (s) of the last message from each sender (inf if none)."""
        return t[:, None, None] - self.table[T_SEND]
