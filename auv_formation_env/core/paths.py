"""Reference paths, desired heading and the formation reference (spec §3.1, §4).

Every path is parametrised by theta (roughly arc length in metres) and returns its position p(theta)
and the first three theta-derivatives, each shaped ``theta.shape + (2,)`` as (x, y) in metres (and
m per theta unit, m per theta unit^2, ...). The derived quantities follow the spec:

* heading (paper Eq. 23/80, corrected to atan2): psi_d = atan2(y', x'), with its theta-derivatives
  kappa = dpsi_d/dtheta and kappa' = d2psi_d/dtheta2 (spec §4.3);
* chain rule in time (spec §4.4): p_dot = p' theta_dot, p_ddot = p'' theta_dot^2 + p' theta_ddot;
* designation vectors (paper Eqs. 20-22, spec §4.5): eta_d = eta_0(theta) + R(psi_d) l;
* virtual leader rate (paper Eq. 79, spec §3.1): theta0_dot = U0 / |p'(theta0)|.

Implementation note: internally a planar vector (x, y) is also the complex number x + i y (the same
memory, viewed either way). A rotation by psi_d is a multiplication by exp(i psi_d) = p'/|p'|, the
pair (p'.p'', p' x p'') is conj(p') p'', and one ufunc call handles both components. This cuts the
number of NumPy calls per control step, which dominates the cost for small batches (B=1, N=3).
Public functions take and return real float64 arrays; ``Path.complex_derivatives`` exposes the
complex form.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Real
from typing import ClassVar

import numpy as np

__all__ = [
    "PATH_NAMES",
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


# ----------------------------------------------------------------------------------------------
# angles
# ----------------------------------------------------------------------------------------------
def _wrap_inplace(a: np.ndarray) -> np.ndarray:
    """Wrap the float64 array ``a`` in place to (-pi, pi] (rad) and return it.

    a - 2 pi ceil((a - pi) / 2 pi) leaves values already in (-pi, pi] bit-for-bit unchanged and maps
    -pi to pi. Rounding can leave a result a few ulps of |a| above pi; clamping it to pi changes the
    angle by that same few ulps, so the range is guaranteed.
    """
    turns = np.subtract(a, PI, out=np.empty_like(a))
    np.divide(turns, TWO_PI, out=turns)
    np.ceil(turns, out=turns)
    turns *= TWO_PI
    a -= turns
    return np.minimum(a, PI, out=a)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to the interval (-pi, pi]; returns a new float64 array of a's shape."""
    return _wrap_inplace(np.array(a, dtype=np.float64, copy=True))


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
# complex <-> real views
# ----------------------------------------------------------------------------------------------
def _pairs(z: np.ndarray) -> np.ndarray:
    """View a C-contiguous complex128 array as float64 with a trailing (x, y) axis of length 2."""
    return z.view(np.float64).reshape(z.shape + (2,))


def _split_real(z: np.ndarray) -> DerivativeTuple:
    """(4,) + S complex -> (p, dp, d2p, d3p), each a contiguous real view shaped S + (2,)."""
    r = _pairs(np.ascontiguousarray(z, dtype=np.complex128))
    return r[0], r[1], r[2], r[3]


def _pack_complex(*parts: np.ndarray) -> np.ndarray:
    """Stack real (..., 2) arrays of equal shape into one complex array (len(parts),) + shape[:-1]."""
    shape = parts[0].shape
    if shape[-1:] != (2,) or any(q.shape != shape for q in parts):
        got = ", ".join(str(q.shape) for q in parts)
        raise ValueError(f"expected arrays of one common shape (..., 2) as (x, y), got shapes {got}")
    z = np.empty((len(parts),) + shape[:-1], dtype=np.complex128)
    r = _pairs(z)
    for i, q in enumerate(parts):
        r[i] = q
    return z


def _column(*values: float) -> np.ndarray:
    """Coefficients as a (len, 1) column, to broadcast against a flat theta array."""
    return np.array(values, dtype=np.float64).reshape(-1, 1)


# ----------------------------------------------------------------------------------------------
# paths
# ----------------------------------------------------------------------------------------------
class Path:
    """Base class of a planar reference path p(theta) = (x, y) in metres.

    Subclasses implement either ``complex_derivatives`` (preferred, fast) or ``derivatives``. A path
    must be regular (p' != 0) for the heading to be defined.
    """

    name: str = "path"

    def derivatives(self, theta: np.ndarray) -> DerivativeTuple:
        """Return (p, p', p'', p''') at ``theta``, each shaped theta.shape + (2,) = (x, y)."""
        return _split_real(self.complex_derivatives(theta))

    def complex_derivatives(self, theta: np.ndarray) -> np.ndarray:
        """Return a complex128 array shaped (4,) + theta.shape: [p, p', p'', p'''] as x + i y."""
        if type(self).derivatives is Path.derivatives:
            raise NotImplementedError(f"{type(self).__name__} must implement derivatives() or complex_derivatives()")
        return _pack_complex(*self.derivatives(theta))

    def position(self, theta: np.ndarray) -> np.ndarray:
        """Return p(theta), shaped theta.shape + (2,) (m)."""
        return self.derivatives(theta)[0]


class _FlatPath(Path):
    """Built-in paths: evaluate on theta flattened to 1-D, so coefficient columns broadcast."""

    def _flat(self, t: np.ndarray) -> np.ndarray:
        """Return [p, p', p'', p'''] at the 1-D float64 array t as a (4, t.size) complex array."""
        raise NotImplementedError

    def complex_derivatives(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=np.float64)
        return self._flat(theta.reshape(-1)).reshape((4,) + theta.shape)


@dataclass(frozen=True)
class Circle(_FlatPath):
    """Circle of the paper, Eqs. 81-82 (spec §4.1): p = [A sin k theta, A cos k theta].

    k = 2 pi / wavelength (rad per theta unit). Starts at (0, A) with psi_d = 0 and runs with
    psi_d = -k theta; |p'| = A k (1.005310 for the defaults), curvature 1/A (1/m).
    In complex form p = i A exp(-i k theta), so every derivative is a constant times exp(-i k theta).
    """

    radius: float = 100.0  # A (m)
    wavelength: float = 625.0  # theta units per lap
    name: ClassVar[str] = "circle"
    _coef: np.ndarray = field(init=False, repr=False, compare=False)
    _mik: complex = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = _positive_float("radius", self.radius)
        k = TWO_PI / _positive_float("wavelength", self.wavelength)
        _set(self, "radius", a)
        _set(self, "wavelength", float(self.wavelength))
        coef = [1j * a, a * k, -1j * a * k**2, -a * k**3]  # p, p', p'', p''' over exp(-i k theta)
        _set(self, "_coef", np.array(coef, dtype=np.complex128).reshape(4, 1))
        _set(self, "_mik", -1j * k)

    def _flat(self, t: np.ndarray) -> np.ndarray:
        e = np.multiply(t, self._mik)
        return np.multiply(self._coef, np.exp(e, out=e))  # sin and cos of k theta computed once


@dataclass(frozen=True)
class Sinusoid(_FlatPath):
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
    _even: np.ndarray = field(init=False, repr=False, compare=False)
    _odd: np.ndarray = field(init=False, repr=False, compare=False)
    _k: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = _positive_float("amplitude", self.amplitude)
        k = TWO_PI / _positive_float("wavelength", self.wavelength)
        if self.phase not in self.PHASES:
            raise ValueError(f"phase must be one of {self.PHASES}, got {self.phase!r}")
        sign = -1.0 if self.phase == "cos" else 1.0
        _set(self, "amplitude", a)
        _set(self, "wavelength", float(self.wavelength))
        _set(self, "_k", k)
        # y, y'' are multiples of the phase function g0, y', y''' of the other one g1.
        _set(self, "_even", _column(a, -a * k**2))
        _set(self, "_odd", _column(sign * a * k, -sign * a * k**3))

    @property
    def name(self) -> str:  # type: ignore[override]
        return "sinusoid" if self.phase == "cos" else "sinusoid_sin"

    def _flat(self, t: np.ndarray) -> np.ndarray:
        kt = t * self._k
        c = np.cos(kt)
        s = np.sin(kt, out=kt)
        g0, g1 = (c, s) if self.phase == "cos" else (s, c)
        z = np.empty((4, t.size), dtype=np.complex128)
        x, y = z.real, z.imag
        x[0] = t
        x[1] = 1.0
        x[2:] = 0.0
        np.multiply(self._even, g0, out=y[0::2])
        np.multiply(self._odd, g1, out=y[1::2])
        return z


@dataclass(frozen=True)
class StraightLine(_FlatPath):
    """Straight line p = origin + theta [cos heading, sin heading] (m); p'' = p''' = 0."""

    heading: float = 0.0  # rad, from +x towards +y
    origin: tuple[float, float] = (0.0, 0.0)  # m
    name: ClassVar[str] = "line"
    _u: complex = field(init=False, repr=False, compare=False)
    _o: complex = field(init=False, repr=False, compare=False)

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
        _set(self, "_u", complex(math.cos(h), math.sin(h)))
        _set(self, "_o", complex(ox, oy))

    def _flat(self, t: np.ndarray) -> np.ndarray:
        z = np.zeros((4, t.size), dtype=np.complex128)
        np.multiply(t, self._u, out=z[0])
        z[0] += self._o
        z[1] = self._u
        return z


@dataclass(frozen=True)
class Lemniscate(_FlatPath):
    """Lemniscate of Gerono (figure eight): p = [A sin k theta, (A/2) sin 2 k theta] (m).

    Regular everywhere: x' = A k cos k theta and y' = A k cos 2k theta never vanish together.
    """

    scale: float = 100.0  # A (m)
    wavelength: float = 625.0  # theta units per figure eight
    name: ClassVar[str] = "lemniscate"
    _cx: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)
    _cy: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)
    _ik: complex = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = _positive_float("scale", self.scale)
        k = TWO_PI / _positive_float("wavelength", self.wavelength)
        _set(self, "scale", a)
        _set(self, "wavelength", float(self.wavelength))
        _set(self, "_ik", 1j * k)
        # x: (p, p'') over sin k theta, (p', p''') over cos k theta; y: the same at 2 k theta.
        _set(self, "_cx", (_column(a, -a * k**2), _column(a * k, -a * k**3)))
        _set(self, "_cy", (_column(0.5 * a, -2.0 * a * k**2), _column(a * k, -4.0 * a * k**3)))

    def _flat(self, t: np.ndarray) -> np.ndarray:
        e1 = np.multiply(t, self._ik)
        np.exp(e1, out=e1)  # cos k theta + i sin k theta
        e2 = e1 * e1  # cos 2k theta + i sin 2k theta
        z = np.empty((4, t.size), dtype=np.complex128)
        x, y = z.real, z.imag
        np.multiply(self._cx[0], e1.imag, out=x[0::2])
        np.multiply(self._cx[1], e1.real, out=x[1::2])
        np.multiply(self._cy[0], e2.imag, out=y[0::2])
        np.multiply(self._cy[1], e2.real, out=y[1::2])
        return z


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
# heading, reference, leader
# ----------------------------------------------------------------------------------------------
def _heading_from_complex(
    zd: np.ndarray, psi_out: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Heading terms from zd = [p', p'', p'''] (complex, (3,) + S); spec §4.3, paper Eq. 23/80.

    With q_j = conj(p') p^(j) = (p'.p^(j)) + i (p' x p^(j)) and w_j = q_j / |p'|^2:
    kappa = Im w_2 = (x'y'' - y'x'')/|p'|^2 and
    kappa' = Im(w_3 - w_2^2) = (x'y''' - y'x''')/|p'|^2 - 2 (x'y'' - y'x'')(x'x'' + y'y'')/|p'|^4.
    psi_d = atan2(y', x') mapped from [-pi, pi] to (-pi, pi], written into psi_out if given; S must
    not be () (out= needs arrays). Returns (psi_d (rad), kappa (rad per theta), kappa' (rad per
    theta^2), 1/|p'|^2); kappa and kappa' are views into one scratch array. In-place operations keep
    the number of large temporaries small: for big batches each one costs page faults.
    """
    d1 = zd[0]
    q = np.conjugate(d1) * zd
    inv_n2 = np.reciprocal(q[0].real)
    q[1:] *= inv_n2  # [w_2, w_3]; a real multiplier is much cheaper than a complex division
    kappa = q[1].imag
    kappa_prime = np.subtract(q[2], np.square(q[1]), out=q[0]).imag
    psi_d = np.arctan2(d1.imag, d1.real, out=psi_out)
    np.copyto(psi_d, PI, where=psi_d == -PI)  # x' < 0 with y' = -0 or tiny rounds to -pi
    return psi_d, kappa, kappa_prime, inv_n2


def heading_terms(dp: np.ndarray, d2p: np.ndarray, d3p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired heading and its theta-derivatives (spec §4.3; paper Eq. 23/80 corrected to atan2).

    dp, d2p, d3p: p', p'', p''' shaped (..., 2). Returns (psi_d, kappa, kappa_prime), each shaped
    (...): psi_d = atan2(y', x') in (-pi, pi] (rad), kappa = dpsi_d/dtheta (rad per theta unit),
    kappa_prime = d2psi_d/dtheta2 (rad per theta unit^2). kappa and kappa_prime come from the
    formulas, never from differencing the wrapped angle.
    """
    zd = _pack_complex(*(np.asarray(a, dtype=np.float64) for a in (dp, d2p, d3p)))
    shape = zd.shape[1:]
    psi_d, kappa, kappa_prime, _ = _heading_from_complex(zd.reshape(3, -1))  # 1-D: out= needs arrays
    return psi_d.reshape(shape), kappa.reshape(shape), kappa_prime.reshape(shape)


def _offsets_array(offsets: np.ndarray, n_agents: int) -> np.ndarray:
    off = np.ascontiguousarray(offsets, dtype=np.float64)
    if off.shape != (n_agents, 3):
        raise ValueError(
            f"offsets must have shape (N, 3) = ({n_agents}, 3) as [l_x, l_y, l_psi] per agent, got {off.shape}"
        )
    return off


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
    shaped (N, 3) = [l_x (m), l_y (m), l_psi (rad)] in the path frame (x along the tangent).

    With f = R(psi_d) l, S the 90 deg rotation and S S l = -[l_x, l_y]:
        eta_d      = [p + f,                                                 wrap(psi_d + l_psi)]
        eta_d_dot  = [p' th_dot + psi_d_dot R S l,                           psi_d_dot]
        eta_d_ddot = [p'' th_dot^2 + p' th_ddot + psi_d_ddot R S l - psi_d_dot^2 f,  psi_d_ddot]
    with psi_d_dot = kappa th_dot and psi_d_ddot = kappa' th_dot^2 + kappa th_ddot.
    The rotation uses the path tangent angle psi_d(theta_i), not the vehicle heading.

    Returns (eta_d, eta_d_dot, eta_d_ddot), each float64 shaped theta.shape + (3,) = (x, y, psi) in
    (m, m, rad), (m/s, m/s, rad/s) and (m/s^2, m/s^2, rad/s^2).
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim < 1:
        raise ValueError("theta must have shape (..., N) with one entry per agent")
    off = _offsets_array(offsets, theta.shape[-1])
    td = np.asarray(theta_dot, dtype=np.float64)
    tdd = np.asarray(theta_ddot, dtype=np.float64)

    z = path.complex_derivatives(theta)  # (4, ..., N): p, dp, d2p, d3p
    out = np.empty((3,) + theta.shape + (3,))
    xy = out[..., :2].view(np.complex128)[..., 0]  # (x, y) columns of the three outputs, as x + i y
    ang = out[..., 2]  # heading columns: psi, psi_dot, psi_ddot

    psi_d, kappa, kappa_prime, inv_n2 = _heading_from_complex(z[1:], psi_out=ang[0])
    if np.count_nonzero(off[:, 2]):  # psi_d alone is already in (-pi, pi]
        psi_d += off[:, 2]
        _wrap_inplace(psi_d)
    psi_dot = np.multiply(kappa, td, out=ang[1])
    td2 = td * td
    psi_ddot = np.multiply(kappa_prime, td2, out=ang[2])
    psi_ddot += kappa * tdd

    # Complex arithmetic on (..., N) arrays: NumPy runs these as one fast 1-D loop, which a real
    # (..., N, 2) layout with broadcast multipliers would not allow.
    f = np.multiply(z[1], np.sqrt(inv_n2, out=inv_n2))  # exp(i psi_d)
    f *= off[:, :2].view(np.complex128)[:, 0]  # f = R(psi_d) l (m)
    jf = f * 1j  # R(psi_d) S l (m per rad)
    tmp = np.empty_like(f)

    np.add(z[0], f, out=xy[0])
    np.multiply(z[1], td, out=xy[1])
    xy[1] += np.multiply(jf, psi_dot, out=tmp)
    np.multiply(z[2], td2, out=xy[2])
    xy[2] += np.multiply(z[1], tdd, out=tmp)
    xy[2] += np.multiply(jf, psi_ddot, out=tmp)
    xy[2] -= np.multiply(f, np.square(psi_dot), out=tmp)
    return out[0], out[1], out[2]


def leader_rate(path: Path, theta0: np.ndarray, U0: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Virtual-leader path rate (paper Eq. 79 with U_0 for the printed "4", spec §3.1).

    theta0_dot = U0 / |p'(theta0)| (1/s), so the leader moves at exactly U0 (m/s), and
    theta0_ddot = -U0 (p'.p'') / |p'|^3 * theta0_dot (1/s^2). theta0 may have any shape.
    """
    z = path.complex_derivatives(np.asarray(theta0, dtype=np.float64))
    q = np.conjugate(z[1]) * z[1:3]  # [|p'|^2, p'.p'' + i p' x p'']
    n2 = q[0].real
    theta0_dot = np.divide(U0, np.sqrt(n2))
    theta0_ddot = -(theta0_dot * theta0_dot) * (q[1].real / n2)
    return theta0_dot, theta0_ddot
