"""The benchmark's compiled plant floor: the plant's RK4 alone, over the same copies and threads as a step.

A whole step of the simulator does much more than integrate the vehicles (actions, the leader, the
consensus, the acoustic channel, the observations, rewards and infos), but the plant is the part no
implementation of this model can skip: the 3-DOF kinetics with added mass, Coriolis and nonlinear damping
(paper Eq. 1) and the kinematics (Eq. 2), integrated by RK4 (spec §5.5). :func:`plant_floor_loop` times
exactly the functions the step calls for it (``core.physics.advance_plant``: ``core.vehicle.plant_rk4`` of
``core.vehicle.plant_rhs``), on a copy of a simulator's state, cut into the same chunks of copies
(``core.chunks``), one parallel loop over the chunks per control period, on the same numba threads. It
leaves out only the layout changes around it (``to_components``/``from_components``) and everything else a
step does, so ``whole step / plant floor`` is how far the step is from the hardware's pace for this model.

This is benchmark code only: the simulator never calls it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from auv_formation_env.core.chunks import n_chunks
from auv_formation_env.core.jit import njit_kernel, njit_parallel, prange
from auv_formation_env.core.physics import advance_plant

__all__ = ["PlantChunks", "plant_chunks", "plant_floor_loop", "plant_steps"]


class PlantChunks(NamedTuple):
    """A simulator's plant state cut into chunks of copies, component by component (``plant_rhs``'s layout).

    Row c holds chunk c's ``vehicles[c]`` vehicles: x (6 V), tau (3 V), minv (3 V), dm (V), current (2 V);
    ``rk`` (C, 5, 6 V) is each chunk's RK4 scratch (``advance_plant``).
    """

    x: np.ndarray
    tau: np.ndarray
    minv: np.ndarray
    dm: np.ndarray
    current: np.ndarray
    vehicles: np.ndarray  # (C,) int64
    rk: np.ndarray
    hc: np.ndarray  # (9,) Table-6 force coefficients
    has_current: bool
    h: float  # dt / substeps (s)
    substeps: int


@njit_parallel
def _plant_periods(x, tau, minv, dm, current, vehicles, rk, hc, has_current: bool, h: float, substeps: int,
                   n_steps: int) -> None:
    """``n_steps`` control periods of the plant of every chunk: per period one parallel loop over the chunks,
    each ``advance_plant`` (``substeps`` RK4 steps of length h with tau and the current held), as a step does."""
    for _ in range(n_steps):
        for c in prange(x.shape[0]):
            v = vehicles[c]
            advance_plant(x[c, :6 * v], tau[c, :3 * v], minv[c, :3 * v], dm[c, :v], hc, current[c, :2 * v],
                          has_current, h, substeps, rk[c])


@njit_kernel
def plant_steps(x, tau, minv, dm, current, vehicles, rk, hc, has_current: bool, h: float, substeps: int,
                n_steps: int) -> None:
    """Python's entry to :func:`_plant_periods`: a parallel loop has no entry point from Python of its own
    (``core.jit.njit_parallel``), so a kernel calls it, as ``core.sim.step_kernel`` calls the step's loop."""
    _plant_periods(x, tau, minv, dm, current, vehicles, rk, hc, has_current, h, substeps, n_steps)


def _components(rows: np.ndarray, width: int, lo: int, hi: int) -> np.ndarray:
    """Copies lo..hi-1 of ``rows`` (B, N width), vehicle by vehicle, as one (width V,) vector component by
    component (``core.physics.to_components`` in NumPy)."""
    return rows[lo:hi].reshape(-1, width).T.ravel()


def plant_chunks(sim: Any) -> PlantChunks:
    """The plant state of ``sim`` (a ``core.sim.FormationSim``, reset or stepped) as :class:`PlantChunks`, in the
    simulator's own chunks of copies (``sim.params.chunk_shift``)."""
    p, s = sim.params, sim.state
    size = 1 << int(p.chunk_shift)
    n_b, n = s.theta.shape
    count = n_chunks(n_b, size)
    width = min(size, n_b) * n
    arrays = {name: np.zeros((count, k * width)) for name, k in (("x", 6), ("tau", 3), ("minv", 3), ("dm", 1),
                                                                   ("current", 2))}
    vehicles = np.zeros(count, dtype=np.int64)
    current = sim.true_current()
    for c in range(count):
        lo, hi = c * size, min((c + 1) * size, n_b)
        v = (hi - lo) * n
        vehicles[c] = v
        arrays["x"][c, :6 * v] = _components(s.x, 6, lo, hi)
        arrays["tau"][c, :3 * v] = _components(s.tau.reshape(n_b, 3 * n), 3, lo, hi)
        arrays["minv"][c, :3 * v] = _components(s.minv.reshape(n_b, 3 * n), 3, lo, hi)
        arrays["dm"][c, :v] = s.dm[lo:hi].ravel()
        arrays["current"][c, :2 * v] = np.repeat(current[lo:hi], n, axis=0).T.ravel()
    return PlantChunks(**arrays, vehicles=vehicles, rk=np.zeros((count, 5, 6 * width)), hc=np.asarray(p.hc),
                       has_current=bool(p.has_current), h=float(p.h_plant), substeps=int(p.substeps))


def plant_floor_loop(sim: Any, pin: Callable[[], None]) -> Callable[[int], None]:
    """``run(n)``: n control periods of the plant alone on a copy of ``sim``'s plant state; ``pin()`` sets the
    threads first (the caller's, the same as for the step it is compared with)."""
    k = plant_chunks(sim)

    def run(n: int) -> None:
        pin()
        plant_steps(k.x, k.tau, k.minv, k.dm, k.current, k.vehicles, k.rk, k.hc, k.has_current, k.h, k.substeps,
                    n)

    return run
