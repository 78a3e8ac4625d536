"""Tests of auv_formation_env.core.paths (spec §3.1, §4, invariants I7 and I12)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_formation_env.core.formation import formation_offsets
from auv_formation_env.core.paths import (
    PATH_NAMES,
    Circle,
    Lemniscate,
    ParametricPath,
    Path,
    Sinusoid,
    StraightLine,
    heading_terms,
    leader_rate,
    make_path,
    reference,
    wrap_angle,
)

K = 2.0 * math.pi / 625.0  # rad per theta unit
A = 100.0  # m
PAPER_OFFSETS = np.array([[0.0, 100.0, 0.0], [0.0, 0.0, 0.0], [0.0, 150.0, 0.0]])


# ---------------------------------------------------------------------------------------------
# a user circle, module-level so that the ParametricPath is picklable
# ---------------------------------------------------------------------------------------------
def _user_p(th: np.ndarray) -> np.ndarray:
    return np.stack([A * np.sin(K * th), A * np.cos(K * th)], axis=-1)


def _user_dp(th: np.ndarray) -> np.ndarray:
    return np.stack([A * K * np.cos(K * th), -A * K * np.sin(K * th)], axis=-1)


def _user_d2p(th: np.ndarray) -> np.ndarray:
    return np.stack([-A * K**2 * np.sin(K * th), -A * K**2 * np.cos(K * th)], axis=-1)


def _user_d3p(th: np.ndarray) -> np.ndarray:
    return np.stack([-A * K**3 * np.cos(K * th), A * K**3 * np.sin(K * th)], axis=-1)


def user_circle() -> ParametricPath:
    return ParametricPath(_user_p, _user_dp, _user_d2p, _user_d3p, name="user_circle")


ALL_PATHS = [
    Circle(),
    Sinusoid(),
    Sinusoid(phase="sin"),
    StraightLine(heading=0.7, origin=(3.0, -4.0)),
    Lemniscate(),
    Circle(radius=30.0, wavelength=200.0),
    Sinusoid(amplitude=40.0, wavelength=300.0, phase="sin"),
    user_circle(),
]
PATH_IDS = [f"{type(p).__name__}-{i}" for i, p in enumerate(ALL_PATHS)]

THETA = np.linspace(-700.0, 1900.0, 2601).reshape(51, 51)  # (B, N)-shaped grid, several periods


def central_difference(fun, x: np.ndarray, h: float) -> np.ndarray:
    """Five-point central difference (truncation error O(h^4))."""
    return (-fun(x + 2 * h) + 8 * fun(x + h) - 8 * fun(x - h) + fun(x - 2 * h)) / (12.0 * h)


# ---------------------------------------------------------------------------------------------
# path derivatives
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_derivatives_match_finite_differences(path: Path) -> None:
    h = 1e-2
    p, dp, d2p, d3p = path.derivatives(THETA)
    for j, (lower, upper) in enumerate([(p, dp), (dp, d2p), (d2p, d3p)]):
        fd = central_difference(lambda t, j=j: path.derivatives(t)[j], THETA, h)
        scale = max(1.0, float(np.abs(lower).max()))
        np.testing.assert_allclose(fd, upper, rtol=0, atol=2e-12 * scale, err_msg=f"derivative {j + 1}")


@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_derivative_shapes_and_dtype(path: Path) -> None:
    for theta in (0.3, np.float64(2.0), [1.0, 2.0], np.zeros((4, 3)), np.zeros((2, 3, 5), dtype=np.float32)):
        shape = np.shape(theta)
        out = path.derivatives(theta)
        assert len(out) == 4
        for a in out:
            assert a.shape == shape + (2,)
            assert a.dtype == np.float64
        z = path.complex_derivatives(np.asarray(theta, dtype=np.float64))
        assert z.shape == (4,) + shape
        np.testing.assert_array_equal(z.real, np.stack([a[..., 0] for a in out]))


def test_circle_geometry_i7() -> None:
    c = Circle()
    p, dp, d2p, d3p = c.derivatives(THETA)
    np.testing.assert_allclose(np.linalg.norm(dp, axis=-1), 1.005310, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(p, axis=-1), 100.0, rtol=1e-12)
    psi, kappa, _ = heading_terms(dp, d2p, d3p)
    curvature = np.abs(kappa) / np.linalg.norm(dp, axis=-1)  # 1/m
    np.testing.assert_allclose(curvature, 0.01, rtol=1e-12)
    np.testing.assert_allclose(np.cos(psi), np.cos(-K * THETA), atol=1e-12)
    np.testing.assert_allclose(np.sin(psi), np.sin(-K * THETA), atol=1e-12)
    # starts at (0, 100) heading +x, running clockwise in a math plot
    p0, dp0, *_ = c.derivatives(0.0)
    np.testing.assert_allclose(p0, [0.0, 100.0], atol=1e-12)
    assert dp0[0] > 0 and abs(dp0[1]) < 1e-15
    theta0_dot, theta0_ddot = leader_rate(c, 0.0, 1.0)
    assert theta0_dot == pytest.approx(0.994718, rel=1e-6)
    assert theta0_ddot == pytest.approx(0.0, abs=1e-15)
    assert 625.0 / theta0_dot == pytest.approx(628.32, abs=5e-3)  # lap time (s)


@pytest.mark.parametrize("phase", ["cos", "sin"])
def test_sinusoid_geometry_i7(phase: str) -> None:
    s = Sinusoid(phase=phase)
    theta = np.linspace(0.0, 1250.0, 200001)
    p, dp, d2p, d3p = s.derivatives(theta)
    speed = np.linalg.norm(dp, axis=-1)
    assert speed.min() == pytest.approx(1.0, abs=1e-12)
    assert speed.max() == pytest.approx(1.41797, abs=5e-6)
    psi, kappa, _ = heading_terms(dp, d2p, d3p)
    assert np.degrees(np.abs(psi).max()) == pytest.approx(45.15, abs=5e-3)
    curvature = np.abs(kappa) / speed  # |p' x p''| / |p'|^3  (1/m)
    assert 1.0 / curvature.max() == pytest.approx(98.95, abs=5e-3)  # minimum radius of curvature (m)
    np.testing.assert_array_equal(p[:, 0], theta)
    theta0_dot, _ = leader_rate(s, theta, 1.0)
    assert theta0_dot.min() == pytest.approx(0.70523, abs=5e-6)
    assert theta0_dot.max() == pytest.approx(1.0, abs=1e-12)


def test_sinusoid_start_points() -> None:
    p_cos, dp_cos, *_ = Sinusoid().derivatives(0.0)
    p_sin, dp_sin, d2p_sin, d3p_sin = Sinusoid(phase="sin").derivatives(0.0)
    np.testing.assert_allclose(p_cos, [0.0, 100.0])  # printed cos path starts at (0, 100), heading 0
    assert math.atan2(dp_cos[1], dp_cos[0]) == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(p_sin, [0.0, 0.0])  # sin path starts at the origin, heading 45.15 deg
    psi0, _, _ = heading_terms(dp_sin, d2p_sin, d3p_sin)
    assert math.degrees(float(psi0)) == pytest.approx(45.15, abs=5e-3)


def test_straight_line_and_lemniscate() -> None:
    line = StraightLine(heading=2.5, origin=(10.0, 20.0))
    p, dp, d2p, d3p = line.derivatives(np.array([0.0, 4.0]))
    np.testing.assert_allclose(p[1], [10.0 + 4 * math.cos(2.5), 20.0 + 4 * math.sin(2.5)], rtol=1e-14)
    np.testing.assert_array_equal(d2p, 0.0)
    np.testing.assert_array_equal(d3p, 0.0)
    psi, kappa, kappa_prime = heading_terms(dp, d2p, d3p)
    np.testing.assert_allclose(psi, 2.5, rtol=1e-15)
    np.testing.assert_array_equal(kappa, 0.0)
    np.testing.assert_array_equal(kappa_prime, 0.0)
    lem = Lemniscate()
    p, dp, *_ = lem.derivatives(THETA)
    np.testing.assert_allclose(p[..., 1], 0.5 * A * np.sin(2 * K * THETA), atol=1e-11)
    assert np.linalg.norm(dp, axis=-1).min() > 0.5  # regular everywhere
    np.testing.assert_allclose(lem.derivatives(625.0)[0], lem.derivatives(0.0)[0], atol=1e-11)


# ---------------------------------------------------------------------------------------------
# heading
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_heading_derivatives_match_unwrapped_finite_differences(path: Path) -> None:
    h = 1e-2

    def psi(t: np.ndarray) -> np.ndarray:
        return heading_terms(*path.derivatives(t)[1:])[0]

    psi0, kappa, kappa_prime = heading_terms(*path.derivatives(THETA)[1:])
    # unwrapped heading increments psi(theta + j h) - psi(theta), j = -2..2 (5-point stencils)
    d = {j: wrap_angle(psi(THETA + j * h) - psi0) for j in (-2, -1, 1, 2)}
    fd_kappa = (-d[2] + 8 * d[1] - 8 * d[-1] + d[-2]) / (12 * h)
    np.testing.assert_allclose(fd_kappa, kappa, rtol=0, atol=1e-10)
    fd_kappa_prime = (-d[2] + 16 * d[1] + 16 * d[-1] - d[-2]) / (12 * h**2)
    np.testing.assert_allclose(fd_kappa_prime, kappa_prime, rtol=0, atol=1e-9)
    # kappa' is also the derivative of kappa
    kappa_of = lambda t: heading_terms(*path.derivatives(t)[1:])[1]  # noqa: E731
    np.testing.assert_allclose(central_difference(kappa_of, THETA, h), kappa_prime, rtol=0, atol=1e-12)


def test_heading_is_wrapped_atan2() -> None:
    c = Circle()
    theta = np.linspace(0.0, 5 * 625.0, 10001)  # five laps: -k theta reaches -10 pi
    psi, _, _ = heading_terms(*c.derivatives(theta)[1:])
    assert np.all(psi > -math.pi) and np.all(psi <= math.pi)
    # all four quadrants (atan2, not arctan(y'/x'))
    assert psi.min() < -3.0 and psi.max() > 3.0
    dp = np.array([[-1.0, -0.0], [-1.0, 0.0], [0.0, -2.0], [-1.0, -1.0], [1.0, 0.0]])
    psi, _, _ = heading_terms(dp, np.zeros_like(dp), np.zeros_like(dp))
    np.testing.assert_allclose(psi, [math.pi, math.pi, -math.pi / 2, -3 * math.pi / 4, 0.0], rtol=1e-15)


def test_heading_terms_spec_formulas() -> None:
    rng = np.random.default_rng(1)
    dp, d2p, d3p = rng.normal(size=(3, 50, 2))
    psi, kappa, kappa_prime = heading_terms(dp, d2p, d3p)
    xp, yp = dp.T
    xpp, ypp = d2p.T
    x3, y3 = d3p.T
    n2 = xp**2 + yp**2
    cross = xp * ypp - yp * xpp
    np.testing.assert_allclose(psi, np.arctan2(yp, xp), rtol=1e-15)
    np.testing.assert_allclose(kappa, cross / n2, rtol=1e-12)
    expected = ((xp * y3 - yp * x3) * n2 - 2 * cross * (xp * xpp + yp * ypp)) / n2**2
    np.testing.assert_allclose(kappa_prime, expected, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        heading_terms(dp, d2p[:10], d3p)


# ---------------------------------------------------------------------------------------------
# wrap_angle
# ---------------------------------------------------------------------------------------------
def test_wrap_angle_edges() -> None:
    np.testing.assert_array_equal(
        wrap_angle(np.array([-math.pi, math.pi, 0.0, 3 * math.pi])), math.pi * np.array([1, 1, 0, 1])
    )
    inside = np.random.default_rng(0).uniform(-math.pi, math.pi, 1000)
    np.testing.assert_array_equal(wrap_angle(inside), inside)  # bit-for-bit unchanged
    assert wrap_angle(2 * math.pi + 0.5) == pytest.approx(0.5, abs=1e-15)
    assert wrap_angle(-0.5 - 4 * math.pi) == pytest.approx(-0.5, abs=1e-14)
    a = np.array([7.0, -7.0])
    out = wrap_angle(a)
    assert out is not a and a[0] == 7.0  # input untouched
    assert wrap_angle([1.0, 2.0]).dtype == np.float64


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_angle_property(a: float) -> None:
    w = float(wrap_angle(np.array(a)))
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-11)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-11)
    assert float(wrap_angle(np.array(w))) == w  # idempotent


# ---------------------------------------------------------------------------------------------
# leader
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
@pytest.mark.parametrize("U0", [1.0, 4.0, 0.37])
def test_leader_speed_is_exact(path: Path, U0: float) -> None:
    theta0 = THETA[:7]
    theta0_dot, theta0_ddot = leader_rate(path, theta0, U0)
    assert theta0_dot.shape == theta0.shape and theta0_ddot.shape == theta0.shape
    speed = np.linalg.norm(path.derivatives(theta0)[1], axis=-1) * theta0_dot
    np.testing.assert_allclose(speed, U0, rtol=0, atol=1e-12)
    # theta0_ddot = d(theta0_dot)/dt = d(theta0_dot)/dtheta * theta0_dot
    rate = lambda t: leader_rate(path, t, U0)[0]  # noqa: E731
    fd = central_difference(rate, theta0, 1e-2) * theta0_dot
    np.testing.assert_allclose(fd, theta0_ddot, rtol=0, atol=1e-11 * U0**2)


def test_leader_rate_sinusoid_is_nonconstant() -> None:
    td, tdd = leader_rate(Sinusoid(), np.array([0.0, 100.0, 156.25]), 1.0)
    assert td[0] == pytest.approx(1.0) and td[2] == pytest.approx(1 / 1.41797, rel=1e-5)
    assert tdd[1] != 0.0


# ---------------------------------------------------------------------------------------------
# reference (chain rule + designation vectors)
# ---------------------------------------------------------------------------------------------
def _theta_trajectory(t: float, base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta(t) = base + v t + a t^2 / 2 + c sin(w t) with exact first and second derivatives."""
    v = np.array([0.9, 1.1, 1.3])
    acc, c, w = 0.02, 0.4, 0.7
    theta = base + v * t + 0.5 * acc * t * t + c * math.sin(w * t)
    theta_dot = v + acc * t + c * w * math.cos(w * t) + 0 * base
    theta_ddot = acc - c * w * w * math.sin(w * t) + 0 * base
    return theta, theta_dot, theta_ddot


def _reference_at(path: Path, t: float, base: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, ...]:
    return reference(path, *_theta_trajectory(t, base), offsets)


OFFSETS_WITH_HEADING = np.array([[10.0, 100.0, 0.3], [-25.0, 0.0, -2.9], [5.0, -150.0, math.pi]])


@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_reference_time_derivatives_match_finite_differences(path: Path) -> None:
    base = np.array([[0.0, -3.0, 7.0], [160.0, 300.0, 470.0], [900.0, 1200.0, -400.0]])  # (B=3, N=3)
    dt = 1e-4
    for t in (0.0, 3.7, 41.0):
        eta, eta_dot, eta_ddot = _reference_at(path, t, base, OFFSETS_WITH_HEADING)
        e_plus, ed_plus, _ = _reference_at(path, t + dt, base, OFFSETS_WITH_HEADING)
        e_minus, ed_minus, _ = _reference_at(path, t - dt, base, OFFSETS_WITH_HEADING)
        fd = (e_plus - e_minus) / (2 * dt)
        fd[..., 2] = wrap_angle(e_plus[..., 2] - e_minus[..., 2]) / (2 * dt)  # unwrap the heading
        np.testing.assert_allclose(fd, eta_dot, rtol=0, atol=2e-8)
        np.testing.assert_allclose((ed_plus - ed_minus) / (2 * dt), eta_ddot, rtol=0, atol=3e-9)
        assert np.all(eta[..., 2] > -math.pi) and np.all(eta[..., 2] <= math.pi)


@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_reference_matches_spec_formulas(path: Path) -> None:
    rng = np.random.default_rng(7)
    theta = rng.uniform(-500, 1500, (6, 3))
    td = rng.uniform(0.2, 2.0, (6, 3))
    tdd = rng.uniform(-0.5, 0.5, (6, 3))
    eta, eta_dot, eta_ddot = reference(path, theta, td, tdd, OFFSETS_WITH_HEADING)
    assert eta.shape == eta_dot.shape == eta_ddot.shape == (6, 3, 3)
    assert eta.dtype == eta_dot.dtype == eta_ddot.dtype == np.float64
    p, dp, d2p, d3p = path.derivatives(theta)
    psi, kappa, kappa_prime = heading_terms(dp, d2p, d3p)
    c, s = np.cos(psi), np.sin(psi)
    lx, ly, lpsi = OFFSETS_WITH_HEADING.T
    f = np.stack([c * lx - s * ly, s * lx + c * ly], axis=-1)  # R(psi_d) l
    rsl = np.stack([-f[..., 1], f[..., 0]], axis=-1)  # R(psi_d) S l
    psi_dot = kappa * td
    psi_ddot = kappa_prime * td**2 + kappa * tdd
    np.testing.assert_allclose(eta[..., :2], p + f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(eta[..., 2], wrap_angle(psi + lpsi), rtol=0, atol=1e-13)
    np.testing.assert_allclose(eta_dot[..., :2], dp * td[..., None] + psi_dot[..., None] * rsl, atol=1e-12)
    np.testing.assert_allclose(eta_dot[..., 2], psi_dot, atol=1e-15)
    expected = d2p * td[..., None] ** 2 + dp * tdd[..., None] + psi_ddot[..., None] * rsl - psi_dot[..., None] ** 2 * f
    np.testing.assert_allclose(eta_ddot[..., :2], expected, atol=1e-12)
    np.testing.assert_allclose(eta_ddot[..., 2], psi_ddot, atol=1e-15)


def test_reference_without_offsets_is_the_path_point() -> None:
    path = Sinusoid(phase="sin")
    theta = np.array([[0.0, 10.0, 20.0]])
    td, tdd = np.full((1, 3), 0.9), np.full((1, 3), 0.01)
    eta, eta_dot, eta_ddot = reference(path, theta, td, tdd, np.zeros((3, 3)))
    p, dp, d2p, d3p = path.derivatives(theta)
    psi, _, _ = heading_terms(dp, d2p, d3p)
    np.testing.assert_array_equal(eta[..., :2], p)
    np.testing.assert_array_equal(eta[..., 2], psi)  # exact: no wrap needed
    np.testing.assert_allclose(eta_dot[..., :2], dp * 0.9, rtol=1e-15)
    np.testing.assert_allclose(eta_ddot[..., :2], d2p * 0.81 + dp * 0.01, rtol=1e-14)


def test_paper_offsets_on_the_circle_i12() -> None:
    """l_y = 100 / 0 / 150 m puts the slots on radii 200 / 100 / 250 m, speeds 2.0 / 1.0 / 2.5 m/s."""
    c = Circle()
    offsets = formation_offsets("paper", 3, 10.0)
    np.testing.assert_array_equal(offsets, PAPER_OFFSETS)
    theta = np.linspace(0.0, 625.0, 301)[:, None] + np.zeros((1, 3))  # (B, 3)
    theta_dot, theta_ddot = leader_rate(c, theta, 1.0)
    eta, eta_dot, eta_ddot = reference(c, theta, theta_dot, theta_ddot, offsets)
    np.testing.assert_allclose(np.linalg.norm(eta[..., :2], axis=-1), [[200.0, 100.0, 250.0]] * 301, rtol=1e-12)
    speeds = np.linalg.norm(eta_dot[..., :2], axis=-1)
    np.testing.assert_allclose(speeds, [[2.0, 1.0, 2.5]] * 301, rtol=1e-12)
    centripetal = np.linalg.norm(eta_ddot[..., :2], axis=-1)  # v^2 / r
    np.testing.assert_allclose(centripetal, [[4.0 / 200, 1.0 / 100, 6.25 / 250]] * 301, rtol=1e-10)
    np.testing.assert_allclose(eta_dot[..., 2], -K * theta_dot, rtol=1e-12)


def test_reference_b1_n3_and_broadcasting() -> None:
    c = Circle()
    theta = np.array([[1.0, 2.0, 3.0]])
    full = reference(c, theta, np.full((1, 3), 0.99), np.zeros((1, 3)), PAPER_OFFSETS)
    scalar = reference(c, theta, 0.99, 0.0, PAPER_OFFSETS)
    for a, b in zip(full, scalar, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.shape == (1, 3, 3)
    one_d = reference(c, theta[0], 0.99, 0.0, PAPER_OFFSETS.tolist())
    for a, b in zip(full, one_d, strict=True):
        np.testing.assert_array_equal(a[0], b)


def test_reference_input_errors() -> None:
    c = Circle()
    with pytest.raises(ValueError, match=r"offsets must have shape \(N, 3\) = \(3, 3\)"):
        reference(c, np.zeros((2, 3)), 1.0, 0.0, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="offsets"):
        reference(c, np.zeros((2, 4)), 1.0, 0.0, PAPER_OFFSETS)
    with pytest.raises(ValueError, match="theta must have shape"):
        reference(c, 0.0, 1.0, 0.0, PAPER_OFFSETS)


# ---------------------------------------------------------------------------------------------
# ParametricPath, user subclasses, make_path, validation, pickling
# ---------------------------------------------------------------------------------------------
def test_parametric_user_circle_reproduces_circle() -> None:
    user, builtin = user_circle(), Circle()
    for a, b in zip(user.derivatives(THETA), builtin.derivatives(THETA), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    theta = THETA[:4, :3]
    ref_user = reference(user, theta, 0.99, 0.01, PAPER_OFFSETS)
    ref_builtin = reference(builtin, theta, 0.99, 0.01, PAPER_OFFSETS)
    for a, b in zip(ref_user, ref_builtin, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)
    np.testing.assert_allclose(leader_rate(user, theta, 1.0), leader_rate(builtin, theta, 1.0), atol=1e-15)
    assert user.name == "user_circle"


def test_parametric_path_validation() -> None:
    with pytest.raises(TypeError, match="'d2p' must be callable"):
        ParametricPath(_user_p, _user_dp, 3.0, _user_d3p)  # type: ignore[arg-type]
    bad = ParametricPath(_user_p, lambda th: np.zeros(np.shape(th) + (3,)), _user_d2p, _user_d3p, name="bad")
    with pytest.raises(ValueError, match=r"'bad': dp\(theta\) returned shape \(5, 3\), expected .*\(5, 2\)"):
        bad.derivatives(np.zeros(5))
    with pytest.raises(ValueError, match="dp"):
        reference(bad, np.zeros((1, 3)), 1.0, 0.0, PAPER_OFFSETS)


def test_user_subclass_with_derivatives_only() -> None:
    class Doubled(Path):
        name = "doubled"

        def derivatives(self, theta):
            return tuple(2.0 * a for a in Circle().derivatives(theta))

    d = Doubled()
    theta = np.array([[0.0, 50.0, 100.0]])
    eta, eta_dot, _ = reference(d, theta, 1.0, 0.0, np.zeros((3, 3)))
    np.testing.assert_allclose(eta[..., :2], 2.0 * Circle().derivatives(theta)[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d.derivatives(1.0)[1]) * leader_rate(d, 1.0, 1.0)[0], 1.0)

    class Empty(Path):
        pass

    with pytest.raises(NotImplementedError, match="Empty"):
        Empty().derivatives(0.0)


def test_make_path() -> None:
    assert PATH_NAMES == ("circle", "sinusoid", "sinusoid_sin", "line", "lemniscate")
    for name in PATH_NAMES:
        path = make_path(name)
        assert isinstance(path, Path)
        assert path.name == name
    assert make_path("sinusoid_sin") == Sinusoid(phase="sin")
    assert make_path("sinusoid") == Sinusoid(phase="cos")
    assert make_path("circle", radius=50.0, wavelength=100.0) == Circle(50.0, 100.0)
    assert make_path("LINE", heading=1.0).heading == 1.0
    custom = user_circle()
    assert make_path(custom) is custom
    with pytest.raises(ValueError, match="allowed names: circle, sinusoid, sinusoid_sin, line, lemniscate"):
        make_path("ellipse")
    with pytest.raises(ValueError, match="allowed names"):
        make_path(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="phase 'sin'"):
        make_path("sinusoid_sin", phase="cos")
    with pytest.raises(ValueError, match="cannot be applied"):
        make_path(custom, radius=3.0)
    with pytest.raises(TypeError):
        make_path("circle", amplitude=3.0)


@pytest.mark.parametrize(
    "factory, field_name",
    [
        (lambda v: Circle(radius=v), "radius"),
        (lambda v: Circle(wavelength=v), "wavelength"),
        (lambda v: Sinusoid(amplitude=v), "amplitude"),
        (lambda v: Sinusoid(wavelength=v), "wavelength"),
        (lambda v: Lemniscate(scale=v), "scale"),
        (lambda v: Lemniscate(wavelength=v), "wavelength"),
    ],
)
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "100", True])
def test_numeric_validation(factory, field_name: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"{field_name} must be a finite real number > 0"):
        factory(value)


def test_other_validation() -> None:
    with pytest.raises(ValueError, match=r"phase must be one of \('cos', 'sin'\), got 'tan'"):
        Sinusoid(phase="tan")
    with pytest.raises(ValueError, match="heading must be a finite real number"):
        StraightLine(heading=math.nan)
    with pytest.raises(ValueError, match="origin must be a pair"):
        StraightLine(origin=(1.0, 2.0, 3.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="origin must be a pair"):
        StraightLine(origin=(1.0, math.inf))
    assert StraightLine(origin=np.array([1, 2])).origin == (1.0, 2.0)
    assert Circle(radius=np.float64(50)).radius == 50.0


@pytest.mark.parametrize("path", ALL_PATHS, ids=PATH_IDS)
def test_paths_pickle(path: Path) -> None:
    clone = pickle.loads(pickle.dumps(path))
    assert clone.name == path.name
    for a, b in zip(clone.derivatives(THETA[:2]), path.derivatives(THETA[:2]), strict=True):
        np.testing.assert_array_equal(a, b)
