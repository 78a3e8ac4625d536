"""The communication graph and the leader access of a fleet (paper §3.3: a_ij and a_i0 of Eq. 16).

Model code of the core, read from a configuration's ``n_agents``, ``comm_graph`` and ``leader_access``; the
configuration validates those fields (``config._check_comm_graph``) before any of this runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..config import EnvConfig

__all__ = ["comm_graph_matrix", "leader_access_vector"]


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
