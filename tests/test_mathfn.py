"""The core's own tanh, sin/cos and atan2 (core.mathfn): accurate to a few ulp, right at the edges, and the same
bits from the vectorised loop, the scalar compiled call and plain Python."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from auv_formation_env.core import mathfn

TANH_ULP, SINCOS_ULP, ATAN2_ULP = 3.0, 2.0, 1.5  # the bounds in core.mathfn's docstring


def _ulps(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(got - ref) / np.spacing(np.abs(ref))


@numba.njit
def _tanh_loop(x, out):
    for i in range(x.shape[0]):
        out[i] = mathfn.tanh(x[i])


@numba.njit
def _sincos_loop(x, s, c):
    for i in range(x.shape[0]):
        s[i], c[i] = mathfn.sincos(x[i])


@numba.njit
def _atan2_loop(y, x, out):
    for i in range(x.shape[0]):
        out[i] = mathfn.atan2(y[i], x[i])


def _atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    _atan2_loop(y, x, out)
    return out


def _tanh(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    _tanh_loop(x, out)
    return out


def _sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_loop(x, s, c)
    return s, c


def _tanh_samples() -> np.ndarray:
    rng = np.random.default_rng(1)
    mag = 10.0 ** rng.uniform(-12, np.log10(25.0), 400_000)
    grid = np.linspace(0.0, 3.0, 30_001)  # across the reduction's breakpoints k ln2 / 2
    x = np.concatenate([mag, grid, [mathfn._TANH_ONE, np.nextafter(mathfn._TANH_ONE, 0.0)]])
    return np.concatenate([x, -x])


def _angle_samples() -> np.ndarray:
    rng = np.random.default_rng(2)
    quarter = np.pi / 2 * np.arange(-4000, 4001)  # near the quadrant boundaries
    return np.concatenate([rng.uniform(-10.0, 10.0, 200_000), rng.uniform(-1e4, 1e4, 200_000),
                           rng.uniform(-mathfn.MAX_ANGLE, mathfn.MAX_ANGLE, 100_000), quarter,
                           quarter + 1e-9, quarter - 3e-7, 10.0 ** rng.uniform(-12, 0, 20_000)])


def _atan2_samples() -> tuple[np.ndarray, np.ndarray]:
    """(y, x): every quadrant at radii 1e-5 .. 1e5, normal pairs, magnitudes 1e-300 .. 1e300 of either sign, and
    ratios |y / x| on each side of the reduction's breakpoints 7/16, 11/16, 19/16, 39/16 and of 2^60."""
    rng = np.random.default_rng(4)
    n = 400_000
    angle, radius = rng.uniform(-np.pi, np.pi, n), 10.0 ** rng.uniform(-5, 5, n)
    wild = 10.0 ** rng.uniform(-300, 300, (2, n)) * rng.choice([-1.0, 1.0], (2, n))
    breaks = np.array([7 / 16, 11 / 16, 19 / 16, 39 / 16, 2.0**60])
    ratio = (breaks[:, None] * (1.0 + np.linspace(-1e-6, 1e-6, 2001))).ravel()
    x_b = rng.choice([-1.0, 1.0], ratio.size) * 10.0 ** rng.uniform(-3, 3, ratio.size)
    y = np.concatenate([radius * np.sin(angle), rng.standard_normal(n), wild[0], ratio * x_b, -ratio * x_b])
    x = np.concatenate([radius * np.cos(angle), rng.standard_normal(n), wild[1], x_b, x_b])
    return y, x


@pytest.mark.skipif(np.finfo(np.longdouble).nmant < 63, reason="needs x87 80-bit long double as the reference")
def test_atan2_within_its_ulp_bound():
    y, x = _atan2_samples()
    got = _atan2(y, x)
    ref = np.arctan2(y.astype(np.longdouble), x.astype(np.longdouble))
    nonzero = ref != 0.0
    ulps = np.abs(got[nonzero].astype(np.longdouble) - ref[nonzero]) / np.spacing(np.abs(ref[nonzero].astype(float)))
    assert ulps.max() <= ATAN2_ULP
    np.testing.assert_array_equal(got[~nonzero], np.arctan2(y[~nonzero], x[~nonzero]))
    assert np.all(np.abs(got) <= np.pi)


def test_atan2_edge_values_are_the_c_librarys():
    """Signed zeros, infinities, NaN, the axes and the diagonals: the same floats (and signs) as C99's atan2."""
    edge, finite = [0.0, -0.0, np.inf, -np.inf, np.nan], [1.0, -1.0, 2.5, -1e-310, 5e-324, 1e300, -1e300]
    pairs = [(a, b) for a in edge for b in edge + finite] + [(b, a) for a in edge for b in finite]
    pairs += [(a, b) for a in finite for b in finite if abs(a) == abs(b)]  # the diagonals
    y, x = (np.array(v) for v in zip(*pairs, strict=True))
    got, want = _atan2(y, x), np.arctan2(y, x)
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))


def test_tanh_within_its_ulp_bound():
    x = _tanh_samples()
    got, ref = _tanh(x), np.tanh(x)
    assert _ulps(got, ref).max() <= TANH_ULP
    assert np.abs(got - ref).max() <= 2.3e-16
    assert np.all(np.abs(got) <= 1.0)


def test_sincos_within_its_ulp_bound():
    x = _angle_samples()
    s, c = _sincos(x)
    for got, ref in ((s, np.sin(x)), (c, np.cos(x))):
        nonzero = ref != 0.0
        assert _ulps(got[nonzero], ref[nonzero]).max() <= SINCOS_ULP
        assert np.abs(got - ref).max() <= 2.3e-16
    assert np.abs(s * s + c * c - 1.0).max() <= 4.5e-16


def test_edge_values():
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -1e-310, 1e-300, 30.0, -1e300])
    t = _tanh(special)
    np.testing.assert_array_equal(t[:4], [0.0, -0.0, 1.0, -1.0])
    assert np.signbit(t[1]) and not np.signbit(t[0])
    assert np.isnan(t[4])
    np.testing.assert_array_equal(t[5:], [5e-324, -1e-310, 1e-300, 1.0, -1.0])
    s, c = _sincos(special)
    np.testing.assert_array_equal(s[:2], [0.0, -0.0])
    assert np.signbit(s[1])
    np.testing.assert_array_equal(c[:2], [1.0, 1.0])
    assert np.all(np.isnan(s[2:5])) and np.all(np.isnan(c[2:5]))  # sin, cos of +-inf and NaN
    np.testing.assert_array_equal(s[5:8], special[5:8])  # sin x = x below 2^-26
    np.testing.assert_array_equal(c[5:8], 1.0)


@pytest.mark.parametrize("name", ["tanh", "sincos", "atan2"])
def test_vector_scalar_and_plain_python_give_the_same_bits(name):
    """The chunked step relies on it: a vehicle's numbers must not depend on its place in a SIMD loop, and
    NUMBA_DISABLE_JIT=1 must run the same arithmetic."""
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.standard_normal(2_001) * 3.0, [0.0, -0.0, 19.9, 1e-9]])
    fn = getattr(mathfn, name)
    if name == "atan2":  # y against x reversed, zeros and infinities among them
        y = np.concatenate([x[::-1], [np.inf, -0.0, 0.0, -np.inf]])
        x = np.concatenate([x, [0.0, -1.0, -0.0, np.inf]])
        looped = _atan2(y, x)
        scalar = np.array([fn(a, b) for a, b in zip(y, x, strict=True)])
        plain = np.array([fn.py_func(float(a), float(b)) for a, b in zip(y, x, strict=True)])
        np.testing.assert_array_equal(scalar, looped)
        np.testing.assert_array_equal(plain, looped)
        assert np.array_equal(np.signbit(plain), np.signbit(looped))
        return
    looped = _tanh(x) if name == "tanh" else np.stack(_sincos(x), axis=-1)
    scalar = np.array([fn(v) for v in x])
    plain = np.array([fn.py_func(float(v)) for v in x])
    np.testing.assert_array_equal(scalar, looped)
    np.testing.assert_array_equal(plain, looped)
