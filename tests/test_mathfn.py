"""The core's own tanh and sin/cos (core.mathfn): accurate to a few ulp, right at the edges, and the same
bits from the vectorised loop, the scalar compiled call and plain Python."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from auv_formation_env.core import mathfn

TANH_ULP, SINCOS_ULP = 3.0, 2.0  # the bounds in core.mathfn's docstring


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


@pytest.mark.parametrize("name", ["tanh", "sincos"])
def test_vector_scalar_and_plain_python_give_the_same_bits(name):
    """The chunked step relies on it: a vehicle's numbers must not depend on its place in a SIMD loop, and
    NUMBA_DISABLE_JIT=1 must run the same arithmetic."""
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.standard_normal(2_001) * 3.0, [0.0, -0.0, 19.9, 1e-9]])
    fn = getattr(mathfn, name)
    looped = _tanh(x) if name == "tanh" else np.stack(_sincos(x), axis=-1)
    scalar = np.array([fn(v) for v in x])
    plain = np.array([fn.py_func(float(v)) for v in x])
    np.testing.assert_array_equal(scalar, looped)
    np.testing.assert_array_equal(plain, looped)
