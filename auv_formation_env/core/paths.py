"""Reference paths, desired heading and the formation reference (spec §3.1, §4).

Every path is parametrised by theta (roughly arc length in metres) and returns its position p(theta)
and the first three theta-derivatives, each shaped ``theta.shape + (2,)`` as (x, y) in metres (and
m per theta unit, m per theta unit^2, ...). The derived quantities follow the spec:

* heading (paper Eq. 23/80, corrected to atan2): psi_d = atan2(y', x'), with its theta-derivatives
  kappa = dpsi_d/dtheta and kappa' = d2psi_d/dtheta2 (spec §4.3);
* chain rule in time (spec §4.4): p_dot = p' theta_dot, p_ddot = p'' theta_dot^2 + p' theta_ddot;
* designation vectors (paper Eqs. 20-22, spec §4.5): eta_d = eta_0(theta) + R(psi_d) l;
* virtual leader rate (paper Eq. 79, spec §3.1): theta0_dot = U0 / |p'(theta0)|.

The arithmetic lives in compiled scalar kernels (``path_derivs``, ``heading_from_derivs``,
``reference_from_derivs``, ``leader_rate_from_derivs``) that the simulator's step calls directly; the
array functions below (``reference``, ``heading_terms``, ``leader_rate``, ``Path.derivatives``) loop the
same kernels over NumPy arrays. The built-in paths are identified in the kernels by ``(kind, prm)``
(:meth:`BuiltinPath.kernel_code`); a user path (``ParametricPath`` or a ``Path`` subclass) supplies its
derivatives from Python and shares the heading and reference kernels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Real
from typing import ClassVar

import numpy as np

from .jit import njit, njit_inline
from .mathfn import atan2, sincos

__all__ = [
    "PATH_NAMES",
    "BuiltinPath",
    "Circle",
    "Lemniscate",
    "ParametricPath",
    "Path",
    "Sinusoid",
    "StraightLine",
    "heading_terms",
    "leader_rate",
    "make_path",
    "reference",
    "wrap_angle",
]

PI = math.pi
TWO_PI = 2.0 * math.pi

PATH_NAMES: tuple[str, ...] = ("circle", "sinusoid", "sinusoid_sin", "line", "lemniscate")

DerivativeTuple = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

# kernel codes of the built-in paths (BuiltinPath.kernel_code)
KIND_CIRCLE, KIND_SINUSOID_COS, KIND_SINUSOID_SIN, KIND_LINE, KIND_LEMNISCATE = range(5)
N_PRM = 4  # parameters per path in the kernels

# ----------------------------------------------------------------------------------------------
# angles
# ----------------------------------------------------------------------------------------------
@njit
def wrap(a: float) -> float:
    """Angle (rad) wrapped to (-pi, pi].

    a - 2 pi ceil((a - pi) / 2 pi) leaves values already in (-pi, pi] bit-for-bit unchanged and maps
    -pi to pi. Rounding can leave a result a few ulps of |a| above pi; clamping it to pi changes the
    angle by that same few ulps, so the range is guaranteed.
    """
    w = a - TWO_PI * math.ceil((a - PI) / TWO_PI)
    return min(w, PI)


@njit
def _wrap_array(a: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.shape[0]):
        out[i] = wrap(a[i])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to the interval (-pi, pi]; returns a new float64 array of a's shape."""
    arr = np.array(a, dtype=np.float64, copy=True)
    flat = np.ascontiguousarray(arr.reshape(-1))
    out = np.empty_like(flat)
    _wrap_array(flat, out)
    return out.reshape(arr.shape)


# ----------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------
def _finite_float(field_name: str, value: object, allowed: str = "a finite real number") -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ValueError(f"{field_name} must be {allowed}, got {value!r}")
    return float(value)


def _positive_float(field_name: str, value: object) -> float:
    allowed = "a finite real number > 0"
    x = _finite_float(field_name, value, allowed)
    if x <= 0.0:
        raise ValueError(f"{field_name} must be {allowed}, got {value!r}")
    return x


def _set(obj: object, name: str, value: object) -> None:
    """Assign an attribute of a frozen dataclass during __post_init__."""
    object.__setattr__(obj, name, value)


# ----------------------------------------------------------------------------------------------
# compiled kernels: built-in path derivatives, heading, reference, leader rate
# ----------------------------------------------------------------------------------------------
@njit
def path_derivs(kind: int, prm: np.ndarray, theta: float, d: np.ndarray) -> None:
    """Write [x, y, x', y', x'', y'', x''', y'''] of the built-in path ``(kind, prm)`` at theta into d (8,).

    circle (prm A, k):       p = [A sin k theta, A cos k theta]                   (paper Eqs. 81-82)
    sinusoid (prm A, k):     p = [theta, A cos k theta] or [theta, A sin k theta]  (paper Eqs. 83-84)
    line (prm cos h, sin h, x0, y0): p = origin + theta [cos h, sin h]
    lemniscate (prm A, k):   p = [A sin k theta, (A/2) sin 2 k theta]

    The one sine and cosine it needs are those of :func:`path_angle`; :func:`path_trig` computes them for
    many thetas in one loop that vectorises, and :func:`derivs_from_trig` the rest.
    """
    s, c = sincos(path_angle(kind, prm, theta))
    derivs_from_trig(kind, prm, theta, s, c, d)


@njit
def path_angle(kind: int, prm: np.ndarray, theta: float) -> float:
    """k theta (rad), the angle whose sine and cosine the built-in path's derivatives at theta use (0 on a line)."""
    k = 0.0 if kind == KIND_LINE else prm[1]
    return k * theta


@njit
def path_trig(kind: int, prm: np.ndarray, theta: np.ndarray, sin_out: np.ndarray, cos_out: np.ndarray) -> None:
    """sin_out, cos_out (V,) = the sine and cosine of :func:`path_angle` at each theta (V,) (one copy's
    followers, or a chunk's): the loop vectorises (``core.mathfn``)."""
    for v in range(theta.shape[0]):
        s, c = sincos(path_angle(kind, prm, theta[v]))
        sin_out[v] = s
        cos_out[v] = c


@njit
def derivs_from_trig(kind: int, prm: np.ndarray, theta: float, s: float, c: float, d: np.ndarray) -> None:
    """:func:`path_derivs` at theta into d (8,) from (s, c), the sine and cosine of :func:`path_angle`."""
    if kind == KIND_CIRCLE:
        a, k = prm[0], prm[1]
        ak, ak2, ak3 = a * k, a * k * k, a * k * k * k
        d[0], d[1] = a * s, a * c
        d[2], d[3] = ak * c, -(ak * s)
        d[4], d[5] = -(ak2 * s), -(ak2 * c)
        d[6], d[7] = -(ak3 * c), ak3 * s
    elif kind == KIND_SINUSOID_COS or kind == KIND_SINUSOID_SIN:
        a, k = prm[0], prm[1]
        if kind == KIND_SINUSOID_COS:
            g0, g1, sign = c, s, -1.0
        else:
            g0, g1, sign = s, c, 1.0
        d[0], d[2], d[4], d[6] = theta, 1.0, 0.0, 0.0
        d[1] = a * g0
        d[3] = sign * a * k * g1
        d[5] = -a * k * k * g0
        d[7] = -sign * a * k * k * k * g1
    elif kind == KIND_LINE:
        ux, uy = prm[0], prm[1]
        d[0], d[1] = theta * ux + prm[2], theta * uy + prm[3]
        d[2], d[3] = ux, uy
        d[4] = 0.0
        d[5] = 0.0
        d[6] = 0.0
        d[7] = 0.0
    else:  # KIND_LEMNISCATE: (s, c) of k theta
        a, k = prm[0], prm[1]
        c2, s2 = c * c - s * s, c * s + s * c  # cos 2k theta, sin 2k theta
        d[0], d[2], d[4], d[6] = a * s, a * k * c, -a * k * k * s, -a * k * k * k * c
        d[1], d[3], d[5], d[7] = 0.5 * a * s2, a * k * c2, -2.0 * a * k * k * s2, -4.0 * a * k * k * k * c2


@njit
def heading_from_derivs(d: np.ndarray) -> tuple[float, float, float, float]:
    """(psi_d, kappa, kappa', 1/|p'|^2) from d = [x, y, x', y', x'', y'', x''', y'''] (spec §4.3): the path
    heading (:func:`path_heading`) and :func:`curvature_from_derivs`."""
    kappa, kappa_prime, inv_n2 = curvature_from_derivs(d)
    return path_heading(d[2], d[3]), kappa, kappa_prime, inv_n2


@njit_inline
def path_heading(x1: float, y1: float) -> float:
    """psi_d = atan2(y', x') mapped from [-pi, pi] to (-pi, pi] (paper Eq. 23/80 corrected to atan2), from the
    path tangent (x', y'). The core's own ``mathfn.atan2`` (fdlibm's, within 1.5 ulp; until 0.6.3 the C
    library's, correctly rounded): a loop of it over a chunk's agents vectorises (``task.path_headings``), inlined
    (``core.jit.njit_inline``)."""
    psi = atan2(y1, x1)
    if psi == -PI:  # x' < 0 with y' = -0 or tiny rounds to -pi
        psi = PI
    return psi


@njit
def curvature_from_derivs(d: np.ndarray) -> tuple[float, float, float]:
    """(kappa, kappa', 1/|p'|^2) from d = [x, y, x', y', x'', y'', x''', y'''] (spec §4.3).

    With q_j = conj(p') p^(j) = (p'.p^(j)) + i (p' x p^(j)) and w_j = q_j / |p'|^2:
    kappa = Im w_2 = (x' y'' - y' x'') / |p'|^2 and kappa' = Im(w_3 - w_2^2)
    = (x' y''' - y' x''') / |p'|^2 - 2 (x' y'' - y' x'') (x' x'' + y' y'') / |p'|^4.
    """
    x1, y1 = d[2], d[3]
    inv_n2 = 1.0 / (x1 * x1 + y1 * y1)
    w2r = (x1 * d[4] + y1 * d[5]) * inv_n2
    w2i = (x1 * d[5] - y1 * d[4]) * inv_n2
    w3i = (x1 * d[7] - y1 * d[6]) * inv_n2
    return w2i, w3i - 2.0 * w2r * w2i, inv_n2


@njit
def reference_from_derivs(
    d: np.ndarray, td: float, tdd: float, lx: float, ly: float, lpsi: float, out: np.ndarray
) -> None:
    """Desired pose and its time derivatives of one agent (spec §4.4-4.5, paper Eqs. 20-22) into out (9,), from
    the path derivatives d at theta_i (as ``path_derivs``): :func:`reference_from_heading` with their heading."""
    reference_from_heading(d, path_heading(d[2], d[3]), td, tdd, lx, ly, lpsi, out)


@njit
def reference_from_heading(
    d: np.ndarray, psi_d: float, td: float, tdd: float, lx: float, ly: float, lpsi: float, out: np.ndarray
) -> None:
    """Desired pose and its time derivatives of one agent (spec §4.4-4.5, paper Eqs. 20-22).

    d: path derivatives at theta_i (as ``path_derivs``); psi_d: their :func:`path_heading` (rad); td =
    theta_dot (1/s), tdd = theta_ddot (1/s^2); (lx, ly, lpsi): designation vector (m, m, rad) in the path
    frame. With f = R(psi_d) l, S the 90 deg rotation and S S l = -[l_x, l_y], writes out (9,) = eta_d,
    eta_d_dot, eta_d_ddot (x, y, psi each)::

        eta_d      = [p + f,                                                 wrap(psi_d + l_psi)]
        eta_d_dot  = [p' th_dot + psi_d_dot R S l,                           psi_d_dot]
        eta_d_ddot = [p'' th_dot^2 + p' th_ddot + psi_d_ddot R S l - psi_d_dot^2 f,  psi_d_ddot]

    with psi_d_dot = kappa th_dot and psi_d_ddot = kappa' th_dot^2 + kappa th_ddot. The rotation uses the
    path tangent angle psi_d(theta_i), not the vehicle heading.
    """
    kappa, kappa_prime, inv_n2 = curvature_from_derivs(d)
    psi = psi_d
    if lpsi != 0.0:
        psi = wrap(psi + lpsi)
    psi_dot = kappa * td
    td2 = td * td
    psi_ddot = kappa_prime * td2 + kappa * tdd
    inv_n = math.sqrt(inv_n2)
    ex, ey = d[2] * inv_n, d[3] * inv_n  # exp(i psi_d)
    fx, fy = ex * lx - ey * ly, ex * ly + ey * lx  # f = R(psi_d) l (m)
    jfx, jfy = -fy, fx  # R(psi_d) S l (m per rad)
    pd2 = psi_dot * psi_dot
    out[0], out[1], out[2] = d[0] + fx, d[1] + fy, psi
    out[3] = d[2] * td + jfx * psi_dot
    out[4] = d[3] * td + jfy * psi_dot
    out[5] = psi_dot
    out[6] = d[4] * td2 + d[2] * tdd + jfx * psi_ddot - fx * pd2
    out[7] = d[5] * td2 + d[3] * tdd + jfy * psi_ddot - fy * pd2
    out[8] = psi_ddot


@njit
def leader_rate_from_derivs(d: np.ndarray, speed: float) -> tuple[float, float]:
    """(theta0_dot, theta0_ddot) = (U0/|p'|, -U0 (p'.p'')/|p'|^3 theta0_dot) (paper Eq. 79, spec §3.1)."""
    n2 = d[2] * d[2] + d[3] * d[3]
    rate = speed / math.sqrt(n2)
    return rate, -(rate * rate) * ((d[2] * d[4] + d[3] * d[5]) / n2)


@njit
def nominal_rate(kind: int, prm: np.ndarray, speed: float, theta: float, d: np.ndarray) -> float:
    """theta_dot = U0 / |p'(theta)| of the built-in path at theta (1/s); d (8,) is scratch."""
    path_derivs(kind, prm, theta, d)
    return speed / math.sqrt(d[2] * d[2] + d[3] * d[3])


@njit
def _derivs_batch(kind: int, prm: np.ndarray, theta: np.ndarray, out: np.ndarray) -> None:
    for i in range(theta.shape[0]):
        path_derivs(kind, prm, theta[i], out[i])


@njit
def _heading_batch(d: np.ndarray, out: np.ndarray) -> None:
    for i in range(d.shape[0]):
        psi, kappa, kappa_prime, _ = heading_from_derivs(d[i])
        out[i, 0] = psi
        out[i, 1] = kappa
        out[i, 2] = kappa_prime


@njit
def _reference_batch(
    d: np.ndarray, td: np.ndarray, tdd: np.ndarray, off: np.ndarray, agent: np.ndarray, out: np.ndarray
) -> None:
    for i in range(d.shape[0]):
        j = agent[i]
        reference_from_derivs(d[i], td[i], tdd[i], off[j, 0], off[j, 1], off[j, 2], out[i])


@njit
def _leader_batch(d: np.ndarray, speed: np.ndarray, out: np.ndarray) -> None:
    for i in range(d.shape[0]):
        rate, accel = leader_rate_from_derivs(d[i], speed[i])
        out[i, 0] = rate
        out[i, 1] = accel


# ----------------------------------------------------------------------------------------------
# paths
# ----------------------------------------------------------------------------------------------
class Path:
    """Base class of a planar reference path p(theta) = (x, y) in metres.

    Subclasses implement ``derivatives`` (or ``complex_derivatives``). A path must be regular (p' != 0)
    for the heading to be defined.
    """

    name: str = "path"

    def derivatives(self, theta: np.ndarray) -> DerivativeTuple:
        """Return (p, p', p'', p''') at ``theta``, each shaped theta.shape + (2,) = (x, y)."""
        if type(self).complex_derivatives is Path.complex_derivatives:
            raise NotImplementedError(f"{type(self).__name__} must implement derivatives() or complex_derivatives()")
        z = np.asarray(self.complex_derivatives(np.asarray(theta, dtype=np.float64)), dtype=np.complex128)
        return tuple(np.stack([z[j].real, z[j].imag], axis=-1) for j in range(4))  # type: ignore[return-value]

    def complex_derivatives(self, theta: np.ndarray) -> np.ndarray:
        """Return a complex128 array shaped (4,) + theta.shape: [p, p', p'', p'''] as x + i y."""
        if type(self).derivatives is Path.derivatives:
            raise NotImplementedError(f"{type(self).__name__} must implement derivatives() or complex_derivatives()")
        parts = self.derivatives(theta)
        return np.stack([a[..., 0] + 1j * a[..., 1] for a in parts])

    def position(self, theta: np.ndarray) -> np.ndarray:
        """Return p(theta), shaped theta.shape + (2,) (m)."""
        return self.derivatives(theta)[0]

    def flat_derivatives(self, theta: np.ndarray) -> np.ndarray:
        """(theta.size, 8) float64 rows [x, y, x', y', x'', y'', x''', y'''] at the flattened theta."""
        theta = np.asarray(theta, dtype=np.float64)
        parts = self.derivatives(theta)
        expected = theta.shape + (2,)
        if any(np.shape(a) != expected for a in parts):
            got = ", ".join(str(np.shape(a)) for a in parts)
            raise ValueError(f"{self.name}: derivatives(theta) must return 4 arrays of shape {expected}, got {got}")
        return np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1, 2) for a in parts], axis=1)


class BuiltinPath(Path):
    """A path the compiled core evaluates itself, identified by :meth:`kernel_code`."""

    constant_speed: ClassVar[bool] = False  # |p'| constant: theta_0' = U0 / |p'| is a constant

    def kernel_code(self) -> tuple[int, np.ndarray]:
        """(kind, prm (N_PRM,) float64) for ``path_derivs``."""
        raise NotImplementedError

    def flat_derivatives(self, theta: np.ndarray) -> np.ndarray:
        flat = np.ascontiguousarray(np.asarray(theta, dtype=np.float64).reshape(-1))
        out = np.empty((flat.shape[0], 8))
        kind, prm = self.kernel_code()
        _derivs_batch(kind, prm, flat, out)
        return out

    def derivatives(self, theta: np.ndarray) -> DerivativeTuple:
        shape = np.shape(theta)
        d = self.flat_derivatives(theta)
        return tuple(np.ascontiguousarray(d[:, 2 * j : 2 * j + 2]).reshape(shape + (2,)) for j in range(4))  # type: ignore[return-value]


def _prm(*values: float) -> np.ndarray:
    out = np.zeros(N_PRM)
    out[: len(values)] = values
    return out


@dataclass(frozen=True)
class Circle(BuiltinPath):
    """Circle of the paper, Eqs. 81-82 (spec §4.1): p = [A sin k theta, A cos k theta].

    k = 2 pi / wavelength (rad per theta unit). Starts at (0, A) with psi_d = 0 and runs with
    psi_d = -k theta; |p'| = A k (1.005310 for the defaults), curvature 1/A (1/m).
    """

    radius: float = 100.0  # A (m)
    wavelength: float = 625.0  # theta units per lap
    name: ClassVar[str] = "circle"
    constant_speed: ClassVar[bool] = True

    def __post_init__(self) -> None:
        _set(self, "radius", _positive_float("radius", self.radius))
        _set(self, "wavelength", _positive_float("wavelength", self.wavelength))

    def kernel_code(self) -> tuple[int, np.ndarray]:
        return KIND_CIRCLE, _prm(self.radius, TWO_PI / self.wavelength)


@dataclass(frozen=True)
class Sinusoid(BuiltinPath):
    """Sinusoid of the paper, Eqs. 83-84 (spec §4.2).

    phase="cos" (as printed, default): p = [theta, A cos k theta];
    phase="sin" (what the paper probably simulated): p = [theta, A sin k theta].
    |p'| in [1, sqrt(1 + (A k)^2)] = [1, 1.41797], max |psi_d| = atan(A k) = 45.15 deg and minimum
    radius of curvature 1/(A k^2) = 98.95 m for the defaults.
    """

    amplitude: float = 100.0  # A (m)
    wavelength: float = 625.0  # theta units per period
    phase: str = "cos"
    PHASES: ClassVar[tuple[str, ...]] = ("cos", "sin")

    def __post_init__(self) -> None:
        _set(self, "amplitude", _positive_float("amplitude", self.amplitude))
        _set(self, "wavelength", _positive_float("wavelength", self.wavelength))
        if self.phase not in self.PHASES:
            raise ValueError(f"phase must be one of {self.PHASES}, got {self.phase!r}")

    @property
    def name(self) -> str:  # type: ignore[override]
        return "sinusoid" if self.phase == "cos" else "sinusoid_sin"

    def kernel_code(self) -> tuple[int, np.ndarray]:
        kind = KIND_SINUSOID_COS if self.phase == "cos" else KIND_SINUSOID_SIN
        return kind, _prm(self.amplitude, TWO_PI / self.wavelength)


@dataclass(frozen=True)
class StraightLine(BuiltinPath):
    """Straight line p = origin + theta [cos heading, sin heading] (m); p'' = p''' = 0."""

    heading: float = 0.0  # rad, from +x towards +y
    origin: tuple[float, float] = (0.0, 0.0)  # m
    name: ClassVar[str] = "line"
    constant_speed: ClassVar[bool] = True

    def __post_init__(self) -> None:
        h = _finite_float("heading", self.heading)
        origin = tuple(self.origin) if isinstance(self.origin, (tuple, list, np.ndarray)) else ()
        allowed = "a pair of finite real numbers (x, y)"
        if len(origin) != 2:
            raise ValueError(f"origin must be {allowed}, got {self.origin!r}")
        ox = _finite_float("origin", origin[0], allowed)
        oy = _finite_float("origin", origin[1], allowed)
        _set(self, "heading", h)
        _set(self, "origin", (ox, oy))

    def kernel_code(self) -> tuple[int, np.ndarray]:
        return KIND_LINE, _prm(math.cos(self.heading), math.sin(self.heading), *self.origin)


@dataclass(frozen=True)
class Lemniscate(BuiltinPath):
    """Lemniscate of Gerono (figure eight): p = [A sin k theta, (A/2) sin 2 k theta] (m).

    Regular everywhere: x' = A k cos k theta and y' = A k cos 2k theta never vanish together.
    """

    scale: float = 100.0  # A (m)
    wavelength: float = 625.0  # theta units per figure eight
    name: ClassVar[str] = "lemniscate"

    def __post_init__(self) -> None:
        _set(self, "scale", _positive_float("scale", self.scale))
        _set(self, "wavelength", _positive_float("wavelength", self.wavelength))

    def kernel_code(self) -> tuple[int, np.ndarray]:
        return KIND_LEMNISCATE, _prm(self.scale, TWO_PI / self.wavelength)


@dataclass(frozen=True)
class ParametricPath(Path):
    """A user path from four callables theta -> theta.shape + (2,) arrays: p, p', p'', p'''.

    The callables should be module-level functions if the path must be pickled. Output shapes are
    checked on every call (a few tuple comparisons), so a wrong callable fails on first use.
    """

    p: Callable[[np.ndarray], np.ndarray]
    dp: Callable[[np.ndarray], np.ndarray]
    d2p: Callable[[np.ndarray], np.ndarray]
    d3p: Callable[[np.ndarray], np.ndarray]
    name: str = "custom"

    def __post_init__(self) -> None:
        for arg in ("p", "dp", "d2p", "d3p"):
            value = getattr(self, arg)
            if not callable(value):
                raise TypeError(f"ParametricPath argument {arg!r} must be callable, got {value!r}")
        if not isinstance(self.name, str):
            raise TypeError(f"ParametricPath argument 'name' must be a str, got {self.name!r}")

    def _evaluate(self, arg: str, theta: np.ndarray) -> np.ndarray:
        out = np.asarray(getattr(self, arg)(theta), dtype=np.float64)
        expected = theta.shape + (2,)
        if out.shape != expected:
            raise ValueError(
                f"ParametricPath {self.name!r}: {arg}(theta) returned shape {out.shape}, expected "
                f"theta.shape + (2,) = {expected} as (x, y)"
            )
        return out

    def derivatives(self, theta: np.ndarray) -> DerivativeTuple:
        theta = np.asarray(theta, dtype=np.float64)
        ev = self._evaluate
        return ev("p", theta), ev("dp", theta), ev("d2p", theta), ev("d3p", theta)


def _sinusoid_sin(**kwargs: object) -> Sinusoid:
    if kwargs.setdefault("phase", "sin") != "sin":
        raise ValueError(f"path 'sinusoid_sin' has phase 'sin', got phase={kwargs['phase']!r}")
    return Sinusoid(**kwargs)  # type: ignore[arg-type]


_PATH_FACTORIES: dict[str, Callable[..., Path]] = {
    "circle": Circle,
    "sinusoid": Sinusoid,
    "sinusoid_sin": _sinusoid_sin,
    "line": StraightLine,
    "lemniscate": Lemniscate,
}


def make_path(name: str | Path, **kwargs: object) -> Path:
    """Build a path by name (one of ``PATH_NAMES``); a ``Path`` instance is returned unchanged.

    ``kwargs`` go to the path class, e.g. ``make_path("circle", radius=50.0)``.
    """
    if isinstance(name, Path):
        if kwargs:
            raise ValueError(f"path parameters {sorted(kwargs)} cannot be applied to a Path instance")
        return name
    key = name.strip().lower() if isinstance(name, str) else None
    if key not in _PATH_FACTORIES:
        raise ValueError(f"unknown path {name!r}; allowed names: {', '.join(PATH_NAMES)} (or a Path instance)")
    return _PATH_FACTORIES[key](**kwargs)


# ----------------------------------------------------------------------------------------------
# array functions: heading, reference, leader
# ----------------------------------------------------------------------------------------------
def heading_terms(dp: np.ndarray, d2p: np.ndarray, d3p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired heading and its theta-derivatives (spec §4.3; paper Eq. 23/80 corrected to atan2).

    dp, d2p, d3p: p', p'', p''' shaped (..., 2). Returns (psi_d, kappa, kappa_prime), each shaped
    (...): psi_d = atan2(y', x') in (-pi, pi] (rad), kappa = dpsi_d/dtheta (rad per theta unit),
    kappa_prime = d2psi_d/dtheta2 (rad per theta unit^2). kappa and kappa_prime come from the
    formulas, never from differencing the wrapped angle.
    """
    parts = [np.asarray(a, dtype=np.float64) for a in (dp, d2p, d3p)]
    shape = parts[0].shape
    if shape[-1:] != (2,) or any(q.shape != shape for q in parts):
        got = ", ".join(str(q.shape) for q in parts)
        raise ValueError(f"expected arrays of one common shape (..., 2) as (x, y), got shapes {got}")
    d = np.zeros((int(np.prod(shape[:-1], dtype=np.int64)), 8))
    for j, q in enumerate(parts, start=1):
        d[:, 2 * j : 2 * j + 2] = q.reshape(-1, 2)
    out = np.empty((d.shape[0], 3))
    _heading_batch(d, out)
    return tuple(out[:, j].reshape(shape[:-1]) for j in range(3))  # type: ignore[return-value]


def _offsets_array(offsets: np.ndarray, n_agents: int) -> np.ndarray:
    off = np.ascontiguousarray(offsets, dtype=np.float64)
    if off.shape != (n_agents, 3):
        raise ValueError(
            f"offsets must have shape (N, 3) = ({n_agents}, 3) as [l_x, l_y, l_psi] per agent, got {off.shape}"
        )
    return off


def _flat_like(value: np.ndarray | float, shape: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=np.float64), shape).reshape(-1))


def reference(
    path: Path,
    theta: np.ndarray,
    theta_dot: np.ndarray,
    theta_ddot: np.ndarray,
    offsets: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired pose and its time derivatives for every agent (spec §4.4-4.5, paper Eqs. 20-22).

    theta (theta units), theta_dot (1/s), theta_ddot (1/s^2): shaped (..., N), e.g. (B, N); theta_dot
    and theta_ddot may be anything that broadcasts to theta's shape. offsets: designation vectors l_i
    shaped (N, 3) = [l_x (m), l_y (m), l_psi (rad)] in the path frame (x along the tangent). See
    :func:`reference_from_derivs` for the formulas.

    Returns (eta_d, eta_d_dot, eta_d_ddot), each float64 shaped theta.shape + (3,) = (x, y, psi) in
    (m, m, rad), (m/s, m/s, rad/s) and (m/s^2, m/s^2, rad/s^2).
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim < 1:
        raise ValueError("theta must have shape (..., N) with one entry per agent")
    off = _offsets_array(offsets, theta.shape[-1])
    d = path.flat_derivatives(theta)
    agent = np.ascontiguousarray(np.broadcast_to(np.arange(theta.shape[-1]), theta.shape).reshape(-1))
    out = np.empty((d.shape[0], 9))
    _reference_batch(d, _flat_like(theta_dot, theta.shape), _flat_like(theta_ddot, theta.shape), off, agent, out)
    out = out.reshape(theta.shape + (3, 3))
    return out[..., 0, :], out[..., 1, :], out[..., 2, :]


def leader_rate(path: Path, theta0: np.ndarray, U0: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Virtual-leader path rate (paper Eq. 79 with U_0 for the printed "4", spec §3.1).

    theta0_dot = U0 / |p'(theta0)| (1/s), so the leader moves at exactly U0 (m/s), and
    theta0_ddot = -U0 (p'.p'') / |p'|^3 * theta0_dot (1/s^2). theta0 may have any shape.
    """
    theta0 = np.asarray(theta0, dtype=np.float64)
    shape = np.broadcast_shapes(theta0.shape, np.shape(U0))
    d = path.flat_derivatives(np.broadcast_to(theta0, shape))
    out = np.empty((d.shape[0], 2))
    _leader_batch(d, _flat_like(U0, shape), out)
    return out[:, 0].reshape(shape), out[:, 1].reshape(shape)
