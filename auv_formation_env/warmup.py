"""Compile (or load from numba's cache) every kernel of the core once: ``python -m auv_formation_env.warmup``.

The first construction of an env in a fresh install compiles the core (about half a minute for a single env on
two cores, about two minutes for the batched kernels of a vector env); later processes load the cached
machine code in about a second. ``make test`` runs this first, so that the test
processes (and the leaderboard's worker processes they start) find the cache filled instead of each
compiling for itself.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["warm_up"]


def warm_up() -> float:
    """Build and step every kind of simulator the package uses (a single env's serial kernels, the batched
    pool kernels from ``PARALLEL_MIN_BATCH`` copies on, the Python task path); returns the wall time (s).
    It lives above ``core`` because it needs a config (``core`` imports nothing above it); the vector env
    adds nothing compiled to the simulator's kernels, so it is not built here."""
    start = time.perf_counter()
    from .config import make_config
    from .core import paths, rng, vehicle
    from .core.sim import PARALLEL_MIN_BATCH, FormationSim, fill_kernel

    cfg = make_config(path="sinusoid", current="gauss_markov", payload_random_mass=10.0, max_cycles=4)
    for batch in (1, PARALLEL_MIN_BATCH):
        sim = FormationSim(cfg, batch)
        sim.reset(seeds=np.arange(batch, dtype=np.uint64), eta=None)
        sim.step(np.zeros((batch, cfg.n_agents, cfg.action_dim)))
    fill_kernel(np.zeros((2, 10)), np.zeros(10))  # a sparse graph's message tables in a batched copy=True env
    user = FormationSim(cfg, 1, task=_DefaultTask())
    user.reset(seeds=np.zeros(1, dtype=np.uint64))
    user.step(np.zeros((1, cfg.n_agents, cfg.action_dim)))
    for path in (paths.Circle(), paths.Sinusoid(), paths.StraightLine(), paths.Lemniscate()):
        paths.reference(path, np.zeros((1, 3)), 1.0, 0.0, np.zeros((3, 3)))
        paths.leader_rate(path, np.zeros(1), 1.0)
    paths.heading_terms(np.ones((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
    paths.wrap_angle(np.zeros(3))
    rng.uniform(rng.episode_keys(np.zeros(1, dtype=np.uint64), np.zeros(1)), 0, 1, (2,))
    rng.normal(np.zeros(1, dtype=np.uint64), 0, 1, (2,))
    k = vehicle.DynamicsCoefficients(cfg.vehicle, np.zeros((1, 3)))
    x = np.zeros((6, 1, 3))
    vehicle.rk4_step(x, np.zeros((3, 1, 3)), k, None, 0.1)
    vehicle.state_derivative(x, np.zeros((3, 1, 3)), k, np.zeros((2, 1, 1)))
    return time.perf_counter() - start


class _DefaultTask:
    """A user task that keeps the compiled defaults (exercises the Python task path)."""

    compiled = False

    def evaluate(self, sim) -> None:
        sim.default_task()


if __name__ == "__main__":
    print(f"auv_formation_env core compiled or loaded in {warm_up():.1f} s")
