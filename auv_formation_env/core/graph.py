"""The communication graph and the leader access of a fleet (paper §3.3: a_ij and a_i0 of Eq. 16).

Model code of the core, read from a configuration's ``n_agents``, ``comm_graph`` and ``leader_access``; the
configuration validates those fields (``config._check_comm_graph``) before any of this runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..config import EnvConfig

__all__ = ["adjacency_spans", "comm_graph_matrix", "leader_access_vector", "max_degree"]


def comm_graph_matrix(cfg: EnvConfig) -> np.ndarray:
    """(N, N) bool a_ij: row i hears column j (named graphs are undirected), diagonal False."""
    n = cfg.n_agents
    if not isinstance(cfg.comm_graph, str):
        g = np.asarray(cfg.comm_graph).astype(bool)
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


def adjacency_spans(graph: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (N,) int64: row i of the (N, N) bool ``graph`` has its True columns within ``range(lo[i], hi[i])``,
    the narrowest such range (0, 0 for an empty row). Of a_ij (receiver, sender): where each receiver's senders
    lie; of its transpose: each sender's receivers.

    The core's pairwise loops run over these spans: a pair outside the graph never receives, so a span leaves
    out only pairs that add nothing, and the loops inside are 0.5.1's full-row loops with narrower bounds (the
    same bits, and a plain range: with a list of each receiver's senders instead, the consensus sums of the
    complete graph timed alone at N = 64 took 1.6x as long a pair). A ring's span is 3 vehicles but for its two
    rows that wrap around, a chain's 3, the complete graph's all N (``docs/performance.md``, 0.6.0)."""
    g = np.asarray(graph, dtype=bool)
    has = g.any(axis=1)
    lo = np.where(has, np.argmax(g, axis=1), 0)
    hi = np.where(has, g.shape[1] - np.argmax(g[:, ::-1], axis=1), 0)
    return lo.astype(np.int64), hi.astype(np.int64)


def max_degree(graph: np.ndarray, access: np.ndarray) -> int:
    """The largest deg_i = sum_j a_ij + a_i0 of a fleet (Eq. 16): the consensus law's stiffness is
    (gamma + beta_c / eps) deg_i at most (``core.consensus``)."""
    deg = np.asarray(graph, dtype=bool).sum(axis=1) + np.asarray(access, dtype=bool)
    return int(deg.max()) if deg.size else 0
