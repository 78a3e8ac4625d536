"""Designation vectors l_i of a formation (paper Eqs. 20-22, spec §4.5).

Each agent i tracks the formation reference point on the path plus its designation vector
l_i = [l_x, l_y, l_psi], given in the path frame: x forward along the path tangent, y to starboard
(so R(psi_d) l maps it to the earth frame; see ``paths.reference``). l_psi = 0 for every named shape.

Named shapes (``FORMATION_SHAPES``); "spacing" is ``formation_spacing`` in metres:

* ``"paper"``: the paper's l_1 = [0, 100, 0], l_2 = 0, l_3 = [0, 150, 0] (spacing ignored). Extension
  to N != 3 (not in the paper): the first N lateral offsets of 100, 0, 150, then the multiples of
  50 m not used yet: 50, 200, 250, 300, ... (all to starboard, i.e. outside the paper's circle).
* ``"none"``: all zeros, every agent on the path point (the paper's SMC runs).
* ``"line_abreast"``: l_y = spacing (k - (N-1)/2), agent 0 furthest to port.
* ``"column"``: l_x = -spacing (k - (N-1)/2), agent 0 in front.
* ``"wedge"``: a V with agent 0 at the apex and agents 2r-1 / 2r in row r at l_x = -spacing r,
  l_y = -/+ spacing r (port / starboard); neighbouring slots are sqrt(2) spacing apart.
* ``"diamond"``: the N points nearest the centre of a square lattice (side = spacing) rotated by
  45 deg and centred on a lattice cell, so N = 4 gives front, port, starboard, back. Ties in distance
  are broken front-to-back, then port before starboard.
* ``"circle"``: N points evenly on a circle, agent 0 in front, then clockwise seen from above
  (towards starboard). The radius spacing / (2 sin(pi/N)) makes neighbouring slots exactly
  ``spacing`` apart (for large N it tends to spacing N / (2 pi)); N = 1 is the origin.

Every shape except "paper" and "none" has its centroid on the path point. An explicit array-like of
shape (N, 2) = [l_x, l_y] or (N, 3) = [l_x, l_y, l_psi] is used as given.
"""

from __future__ import annotations

import math
import operator

import numpy as np
import numpy.typing as npt

__all__ = ["FORMATION_SHAPES", "formation_offsets"]

FORMATION_SHAPES: tuple[str, ...] = (
    "paper",
    "none",
    "line_abreast",
    "column",
    "wedge",
    "diamond",
    "circle",
)

PAPER_LATERAL_M: tuple[float, ...] = (100.0, 0.0, 150.0)  # l_y of AUV 1, 2, 3 (m)
PAPER_EXTENSION_STEP_M = 50.0


def _check_n_agents(n_agents: object) -> int:
    if isinstance(n_agents, bool):
        raise TypeError(f"n_agents must be an int >= 1, got {n_agents!r}")
    try:
        n = operator.index(n_agents)
    except TypeError:
        raise TypeError(f"n_agents must be an int >= 1, got {n_agents!r}") from None
    if n < 1:
        raise ValueError(f"n_agents must be an int >= 1, got {n}")
    return n


def _check_spacing(spacing: object) -> float:
    ok = not isinstance(spacing, bool) and isinstance(spacing, (int, float, np.integer, np.floating))
    if not ok or not math.isfinite(float(spacing)) or float(spacing) <= 0.0:
        raise ValueError(f"formation_spacing must be a finite number > 0 (m), got {spacing!r}")
    return float(spacing)


def _with_heading(xy: np.ndarray) -> np.ndarray:
    """(N, 2) -> (N, 3) float64 with l_psi = 0."""
    out = np.zeros((xy.shape[0], 3))
    out[:, :2] = xy
    return out


def _centred(xy: np.ndarray) -> np.ndarray:
    return xy - xy.mean(axis=0)


def _paper_lateral(n: int) -> np.ndarray:
    """100, 0, 150, then the multiples of 50 m not used yet (50, 200, 250, ...), first n of them."""
    step = PAPER_EXTENSION_STEP_M
    extra_needed = max(n - len(PAPER_LATERAL_M), 0)
    top = int(max(PAPER_LATERAL_M) / step) + extra_needed + 1
    multiples = [step * m for m in range(top + 1) if step * m not in PAPER_LATERAL_M]
    return np.array((list(PAPER_LATERAL_M) + multiples)[:n])


def _paper(n: int) -> np.ndarray:
    xy = np.zeros((n, 2))
    xy[:, 1] = _paper_lateral(n)
    return xy


def _centred_index(n: int) -> np.ndarray:
    return np.arange(n) - 0.5 * (n - 1)


def _line_abreast(n: int, spacing: float) -> np.ndarray:
    xy = np.zeros((n, 2))
    xy[:, 1] = spacing * _centred_index(n)
    return xy


def _column(n: int, spacing: float) -> np.ndarray:
    xy = np.zeros((n, 2))
    xy[:, 0] = -spacing * _centred_index(n)
    return xy


def _wedge(n: int, spacing: float) -> np.ndarray:
    k = np.arange(n)
    row = (k + 1) // 2  # 0 (apex), 1, 1, 2, 2, ...
    side = np.where(k % 2 == 1, -1.0, 1.0)  # odd k to port (-y), even k to starboard (+y)
    xy = np.stack([-spacing * row, side * spacing * row], axis=1)
    return _centred(xy)


def _diamond(n: int, spacing: float) -> np.ndarray:
    # Rotated, cell-centred square lattice: points (m, q) * spacing / sqrt(2) with m + q odd.
    half = math.isqrt(2 * n) + 2  # the square [-half, half]^2 holds more than n points of radius <= half
    m, q = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij")
    m, q = m.ravel(), q.ravel()
    odd = (m + q) % 2 == 1
    m, q = m[odd], q[odd]
    # nearest first; ties: front (large m) first, then port (q < 0) before starboard
    order = np.lexsort((q, -m, m * m + q * q))[:n]
    xy = np.stack([m[order], q[order]], axis=1) * (spacing / math.sqrt(2.0))
    return _centred(xy)


def _circle(n: int, spacing: float) -> np.ndarray:
    if n == 1:
        return np.zeros((1, 2))
    radius = spacing / (2.0 * math.sin(math.pi / n))  # chord between neighbours = spacing (m)
    phi = (2.0 * math.pi / n) * np.arange(n)  # 0 = front, increasing towards starboard
    return radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def _explicit(formation: object, n: int) -> np.ndarray:
    try:
        arr = np.array(formation, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"formation must be one of {FORMATION_SHAPES} or an array of shape (N, 2) or (N, 3); "
            f"could not convert {formation!r} to a float array ({exc})"
        ) from None
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] not in (2, 3):
        raise ValueError(
            f"formation array must have shape (n_agents, 2) or (n_agents, 3) = ({n}, 2|3) as "
            f"[l_x, l_y(, l_psi)], got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("formation array must contain only finite values")
    return arr if arr.shape[1] == 3 else _with_heading(arr)


def formation_offsets(shape: str | npt.ArrayLike, n_agents: int, spacing: float) -> np.ndarray:
    """Designation vectors l_i (paper Eqs. 20-22) for ``n_agents`` agents, float64 shaped (N, 3).

    shape: a name in ``FORMATION_SHAPES`` (see the module docstring) or an explicit (N, 2) / (N, 3)
    array-like of path-frame offsets [l_x, l_y(, l_psi)] (m, m, rad). spacing: neighbour distance of
    the named shapes (m), ignored by "paper", "none" and explicit arrays but always validated.
    Deterministic; l_psi = 0 for named shapes.
    """
    n = _check_n_agents(n_agents)
    d = _check_spacing(spacing)
    if not isinstance(shape, str):
        return _explicit(shape, n)
    key = shape.strip().lower()
    if key == "paper":
        xy = _paper(n)
    elif key == "none":
        xy = np.zeros((n, 2))
    elif key == "line_abreast":
        xy = _line_abreast(n, d)
    elif key == "column":
        xy = _column(n, d)
    elif key == "wedge":
        xy = _wedge(n, d)
    elif key == "diamond":
        xy = _diamond(n, d)
    elif key == "circle":
        xy = _circle(n, d)
    else:
        raise ValueError(f"unknown formation {shape!r}; allowed names: {', '.join(FORMATION_SHAPES)}")
    return _with_heading(xy)
