"""Physics invariants of the modelling spec §7 (I0-I7, I12), on the core and through the env.

Oracles are computed independently of the package (literal Table-6 force sums, closed-form solutions,
finite-difference linearisations), never by calling the code under test twice.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.config import make_config
from auv_formation_env.core.paths import heading_terms, leader_rate, make_path
from auv_formation_env.core.sim import FormationSim, build_path
from auv_formation_env.core.vehicle import (
    DynamicsCoefficients,
    VehicleParams,
    coriolis_matrix,
    damping_matrix,
    kinetic_energy,
    mass_diagonal,
    rk4_step,
    state_derivative,
)

P = VehicleParams()
XUU = 35.4  # |X_uu| (kg/m)
M11 = 2234.5 + 141.9


def _fleet(eta, nu) -> np.ndarray:
    """(6, 1, N) component-first state from (N, 3) poses and (N, 3) body velocities."""
    return np.concatenate([np.asarray(eta, float).T, np.asarray(nu, float).T])[:, None, :]


def _coefs(dm=0.0, n=1) -> DynamicsCoefficients:
    return DynamicsCoefficients(P, np.full((1, n), float(dm)))


def _integrate(x0, tau, n_steps, dt, dm=0.0, current=None) -> np.ndarray:
    """RK4 trajectory (n_steps + 1, 6, 1, N); ``tau`` is (3, 1, N) held, or a callable of the step index."""
    k = _coefs(dm, x0.shape[2])
    traj = np.empty((n_steps + 1,) + x0.shape)
    traj[0] = x = x0
    for i in range(n_steps):
        x = rk4_step(x, tau(i) if callable(tau) else tau, k, current, dt)
        traj[i + 1] = x
    return traj


def _tau(*rows) -> np.ndarray:
    return np.asarray(rows, float).T[:, None, :]


def _table6_force_sum(nu: np.ndarray, dm: float = 0.0) -> np.ndarray:
    """The spec §1.2 force sum written out from the literal Table-6 numbers (no package code)."""
    u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
    m = 2234.5
    x = -35.4 * u * abs(u) + (1715.4 + m) * v * r + dm * v * r
    y = -667.5 * v * abs(v) - 346.76 * u * v + (103.4 - m) * u * r - dm * u * r
    n = 433.8 * v * abs(v) - 310.0 * r * abs(r) - 686.08 * u * v - 1427.0 * u * r
    return np.stack([x, y, n], axis=-1)


def _random_nu(rng, n, u_low=-3.0) -> np.ndarray:
    return np.stack([rng.uniform(u_low, 3.0, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-1.0, 1.0, n)], axis=-1)


# ---------------------------------------------------------------------------------------------- I0-I2
def test_I0_derived_constants():
    assert P.m11 == pytest.approx(2376.4, abs=1e-9)
    assert P.m22 == pytest.approx(3949.9, abs=1e-9)
    assert P.Iz_value == pytest.approx(2481.16, abs=5e-3)
    assert P.m33 == pytest.approx(3830.16, abs=5e-3)
    assert P.Yur_lift == pytest.approx(245.30, abs=1e-9)
    assert P.Nuv_lift == pytest.approx(887.42, abs=1e-9)
    assert P.Xvr_lift == pytest.approx(0.0, abs=1e-9)
    assert VehicleParams(Iz=3308.0).m33 == pytest.approx(3308.0 + 1349.0)


@pytest.mark.parametrize("dm", [0.0, 50.0, -30.0])
def test_I1_coriolis_skew_and_matrix_form_equals_table6_sum(dm):
    rng = np.random.default_rng(0)
    nu = _random_nu(rng, 500)
    c = coriolis_matrix(P, nu, dm)
    assert np.array_equal(c, -np.swapaxes(c, -1, -2))
    xs = rng.normal(size=(500, 3)) * 10
    assert np.max(np.abs(np.einsum("bi,bij,bj->b", xs, c, xs))) < 1e-9
    d = damping_matrix(P, nu)
    mdiag = mass_diagonal(P, dm)
    tau = rng.normal(size=(500, 3)) * 200
    nu_dot_matrix = (tau - np.einsum("bij,bj->bi", c + d, nu)) / mdiag
    nu_dot_table6 = (tau + _table6_force_sum(nu, dm)) / mdiag
    assert np.allclose(nu_dot_matrix, nu_dot_table6, rtol=0, atol=1e-13)
    # state_derivative (component-first, one batch of 500 agents) uses exactly this model
    psi = rng.uniform(-math.pi, math.pi, 500)
    eta = np.stack([rng.normal(size=500), rng.normal(size=500), psi], axis=-1)
    out = state_derivative(_fleet(eta, nu), tau.T[:, None, :], _coefs(dm, 500), None)
    assert np.allclose(out[3:6, 0].T, nu_dot_table6, rtol=0, atol=1e-13)
    rot_nu = np.stack([np.cos(psi) * nu[:, 0] - np.sin(psi) * nu[:, 1],
                       np.sin(psi) * nu[:, 0] + np.cos(psi) * nu[:, 1], nu[:, 2]], axis=-1)
    assert np.allclose(out[0:3, 0].T, rot_nu, rtol=0, atol=1e-14)


def test_I2_dissipation_for_forward_speed():
    rng = np.random.default_rng(1)
    nu = _random_nu(rng, 1000, u_low=0.0)
    power = np.einsum("bi,bij,bj->b", nu, damping_matrix(P, nu), nu)
    assert power.min() >= 0.0


def test_current_carries_a_vehicle_at_rest_in_the_water():
    vc = np.array([0.3, -0.2])
    psi = np.array([0.0, 1.0, -2.5])
    nu_c = np.stack([np.cos(psi) * vc[0] + np.sin(psi) * vc[1], -np.sin(psi) * vc[0] + np.cos(psi) * vc[1],
                     np.zeros(3)], axis=-1)
    eta0 = np.stack([np.zeros(3), np.zeros(3), psi], axis=-1)
    traj = _integrate(_fleet(eta0, nu_c), _tau((0, 0, 0), (0, 0, 0), (0, 0, 0)), 100, 0.5,
                      current=vc.reshape(2, 1, 1))
    end = traj[-1, :, 0]
    assert np.allclose(end[0], 50.0 * vc[0], atol=1e-9) and np.allclose(end[1], 50.0 * vc[1], atol=1e-9)
    assert np.allclose(end[3:6].T, nu_c, atol=1e-12) and np.allclose(end[2], psi, atol=1e-12)


# ---------------------------------------------------------------------------------------------- I3 / I3b
def _surge_oracle(t: np.ndarray, thrust: float = 100.0, dm: float = 0.0) -> np.ndarray:
    """u(t) = U tanh(t / tau_u), U = sqrt(T / |X_uu|), tau_u = (m11 + dm) / (|X_uu| U) (spec I3)."""
    speed = math.sqrt(thrust / XUU)
    return speed * np.tanh(t / ((M11 + dm) / (XUU * speed)))


@pytest.mark.parametrize("dm", [0.0, 50.0])
def test_I3_constant_thrust_from_rest_core(dm):
    dt = 0.1
    traj = _integrate(_fleet([[0, 0, 0]], [[0, 0, 0]]), _tau((100.0, 0, 0)), 6000, dt, dm=dm)
    t = np.arange(6001) * dt
    u = traj[:, 3, 0, 0]
    oracle = _surge_oracle(t, dm=dm)
    assert np.allclose(u[1:], oracle[1:], rtol=1e-6, atol=0)
    assert u[-1] == pytest.approx(1.68073, abs=5e-6)
    for row in (1, 2, 4, 5):  # y, psi, v, r stay exactly zero
        assert np.all(traj[:, row] == 0.0)
    if dm == 0.0:
        assert u[600] == pytest.approx(1.52198, abs=5e-6)


def _t95(u: np.ndarray, dt: float) -> float:
    target = 0.95 * math.sqrt(100.0 / XUU)
    i = int(np.argmax(u >= target))
    return dt * (i - 1 + (target - u[i - 1]) / (u[i] - u[i - 1]))


def test_I3b_payload_slows_the_transient_only():
    runs = {dm: _integrate(_fleet([[0, 0, 0]], [[0, 0, 0]]), _tau((100.0, 0, 0)), 1500, 0.1, dm=dm)[:, 3, 0, 0]
            for dm in (0.0, 50.0)}
    ratio = _t95(runs[50.0], 0.1) / _t95(runs[0.0], 0.1)
    assert ratio == pytest.approx(1.0212, abs=5e-4)
    assert ratio == pytest.approx((M11 + 50.0) / M11, rel=1e-5)
    assert _t95(runs[0.0], 0.1) == pytest.approx(73.2, abs=0.05)
    assert _t95(runs[50.0], 0.1) == pytest.approx(74.75, abs=0.06)


@pytest.mark.parametrize(("dt", "substeps", "payload"), [(0.1, 1, 0.0), (0.5, 1, 0.0), (1.0, 4, 0.0), (0.5, 1, 50.0)])
def test_I3_constant_thrust_through_env(dt, substeps, payload):
    events = ((0.0, 0, payload),) if payload else ()
    env = auv_formation_v0.parallel_env(privileged_info=True,
        n_agents=1, path="line", dt=dt, substeps=substeps, comms="perfect", init_eta=((0.0, 0.0, 0.0),),
        init_nu=((0.0, 0.0, 0.0),), payload_events=events, max_cycles=int(60 / dt),
    )
    env.reset(seed=0)
    action = {"auv_0": np.array([0.4, 0.0, 0.0])}  # 0.4 * tau_max X = 100 N
    us, ts = [], []
    while env.agents:
        _, _, term, _, infos = env.step(action)
        info = infos["auv_0"]
        assert not term["auv_0"]
        assert np.array_equal(info["tau"], [100.0, 0.0, 0.0])
        assert info["nu"][1] == 0.0 and info["nu"][2] == 0.0
        assert info["eta"][1] == 0.0 and info["eta"][2] == 0.0
        assert info["truth_payload_mass"] == payload
        us.append(info["nu"][0])
        ts.append(info["t"])
    assert ts[-1] == pytest.approx(60.0)
    assert np.allclose(us, _surge_oracle(np.array(ts), dm=payload), rtol=1e-6, atol=0)
    if payload == 0.0:
        assert us[-1] == pytest.approx(1.52198, abs=5e-6)


# ---------------------------------------------------------------------------------------------- I4
def test_I4_coasting_energy():
    dt = 0.1
    traj = _integrate(_fleet([[0, 0, 0]], [[2.0, 0.3, 0.05]]), _tau((0, 0, 0)), 6000, dt)
    nu = traj[:, 3:6, 0, 0]
    energy = kinetic_energy(P, nu)
    assert energy[0] == pytest.approx(4935.33, abs=5e-3)
    assert energy[1000] == pytest.approx(20.35, abs=5e-3)
    assert energy[6000] == pytest.approx(0.39, abs=5e-3)
    assert np.max(np.diff(energy)) <= 1e-9
    assert nu[:, 0].min() < 0.0  # the Munk moment briefly reverses surge: T still never increases
    # dT/dt = nu^T M nu_dot = -nu^T D(nu) nu, exactly, at every state of the run
    nu_dot = state_derivative(traj[::50, :, 0, 0].T[:, None, :], np.zeros((3, 1, 121)), _coefs(0.0, 121), None)
    nu_dot = nu_dot[3:6, 0].T
    sample = nu[::50]
    power = np.einsum("bi,bij,bj->b", sample, damping_matrix(P, sample), sample)
    assert np.allclose(np.sum(mass_diagonal(P) * sample * nu_dot, axis=1), -power, rtol=1e-10, atol=1e-12)


def test_I4_energy_rate_by_finite_differences():
    dt = 0.01
    traj = _integrate(_fleet([[0, 0, 0]], [[2.0, 0.3, 0.05]]), _tau((0, 0, 0)), 1000, dt)
    nu = traj[:, 3:6, 0, 0]
    energy = kinetic_energy(P, nu)
    rate_fd = (energy[2:] - energy[:-2]) / (2 * dt)
    inner = nu[1:-1]
    power = np.einsum("bi,bij,bj->b", inner, damping_matrix(P, inner), inner)
    assert np.allclose(rate_fd, -power, rtol=3e-6)  # central-difference truncation is 2.5e-6 at t = 0


# ---------------------------------------------------------------------------------------------- I5 / I5b
def _rotate(eta, nu, tau, alpha=0.7):
    """Rotate poses by alpha about the origin; body-frame quantities are unchanged."""
    c, s = math.cos(alpha), math.sin(alpha)
    eta = np.array(eta, float)
    out = eta.copy()
    out[..., 0] = c * eta[..., 0] - s * eta[..., 1]
    out[..., 1] = s * eta[..., 0] + c * eta[..., 1]
    out[..., 2] = eta[..., 2] + alpha
    return out, np.array(nu, float), np.array(tau, float)


def _mirror(eta, nu, tau):
    """Port/starboard mirror: (y, psi, v, r, Y, N) -> -."""
    flip = np.array([1.0, -1.0, -1.0])
    return np.array(eta, float) * flip, np.array(nu, float) * flip, np.array(tau, float) * flip


TRANSFORMS = pytest.mark.parametrize("transform", [_rotate, _mirror], ids=["rotate_0.7rad", "mirror"])
ETA0 = np.array([[50.0, -50.0, 0.3], [0.0, 0.0, -1.0], [20.0, -70.0, 2.0]])
NU0 = np.array([[1.0, 0.1, 0.02], [0.5, -0.2, 0.0], [1.5, 0.0, -0.05]])


def _wrapped_close(a, b, atol):
    return np.allclose(np.angle(np.exp(1j * (a - b))), 0.0, atol=atol)


@TRANSFORMS
def test_I5_plant_symmetries_core(transform):
    rng = np.random.default_rng(2)
    taus = rng.uniform(-1, 1, (400, 3, 3)) * np.array([250.0, 250.0, 500.0])  # (step, agent, axis)
    base = _integrate(_fleet(ETA0, NU0), lambda i: taus[i].T[:, None, :], 400, 0.1)
    eta1, nu1, _ = transform(ETA0, NU0, taus[0])
    moved = _integrate(_fleet(eta1, nu1), lambda i: transform(ETA0, NU0, taus[i])[2].T[:, None, :], 400, 0.1)
    for k in (1, 100, 400):
        eta_b, nu_b = base[k, 0:3, 0].T, base[k, 3:6, 0].T
        eta_exp, nu_exp, _ = transform(eta_b, nu_b, taus[0])
        eta_m, nu_m = moved[k, 0:3, 0].T, moved[k, 3:6, 0].T
        assert np.allclose(eta_m[:, :2], eta_exp[:, :2], rtol=0, atol=1e-9)
        assert _wrapped_close(eta_m[:, 2], eta_exp[:, 2], 1e-11)
        assert np.allclose(nu_m, nu_exp, rtol=0, atol=1e-11)


@TRANSFORMS
def test_I5_plant_symmetries_through_env(transform):
    kw = {"comms": "perfect", "divergence_bound": 1e5, "terminate_on_collision": False, "max_cycles": 100}
    eta1, nu1, _ = transform(ETA0, NU0, np.zeros(3))
    env_a = auv_formation_v0.parallel_env(init_eta=tuple(map(tuple, ETA0)), init_nu=tuple(map(tuple, NU0)), **kw)
    env_b = auv_formation_v0.parallel_env(init_eta=tuple(map(tuple, eta1)), init_nu=tuple(map(tuple, nu1)), **kw)
    env_a.reset(seed=0)
    env_b.reset(seed=0)
    rng = np.random.default_rng(3)
    while env_a.agents:
        acts = {a: rng.uniform(-1, 1, 3) for a in env_a.agents}
        _, _, _, _, info_a = env_a.step(acts)
        _, _, _, _, info_b = env_b.step({a: transform(ETA0, NU0, act)[2] for a, act in acts.items()})
        for a in env_a.possible_agents:
            eta_exp, nu_exp, _ = transform(info_a[a]["eta"], info_a[a]["nu"], np.zeros(3))
            assert np.allclose(info_b[a]["eta"][:2], eta_exp[:2], rtol=0, atol=1e-9)
            assert _wrapped_close(info_b[a]["eta"][2], eta_exp[2], 1e-11)
            assert np.allclose(info_b[a]["nu"], nu_exp, rtol=0, atol=1e-11)
    assert info_a["auv_0"]["t"] == pytest.approx(50.0)


# ---------------------------------------------------------------------------------------------- I6
def _sway_yaw_jacobian(speed: float, h: float = 1e-7) -> np.ndarray:
    """d[v_dot, r_dot]/d[v, r] of state_derivative at the straight-line equilibrium u = speed."""
    thrust = XUU * speed * speed
    jac = np.empty((2, 2))
    for col, row in enumerate((4, 5)):
        x_plus = _fleet([[0, 0, 0]], [[speed, 0, 0]])
        x_minus = x_plus.copy()
        x_plus[row] += h
        x_minus[row] -= h
        tau = _tau((thrust, 0, 0))
        d = state_derivative(x_plus, tau, _coefs(), None) - state_derivative(x_minus, tau, _coefs(), None)
        jac[:, col] = d[4:6, 0, 0] / (2 * h)
    return jac


@pytest.mark.parametrize("speed", [0.5, 1.0, 1.68073])
def test_I6_sway_yaw_eigenvalues(speed):
    eig = np.sort(np.linalg.eigvals(_sway_yaw_jacobian(speed)).real)
    assert eig[1] / speed == pytest.approx(0.1118, abs=5e-5)
    assert eig[0] / speed == pytest.approx(-0.5721, abs=5e-5)
    expected = speed * np.array([[-346.76 / 3949.9, (103.4 - 2234.5) / 3949.9],
                                 [-686.08 / P.m33, -1427.0 / P.m33]])
    assert np.allclose(_sway_yaw_jacobian(speed), expected, rtol=1e-6)


def test_I6_straight_run_departs_into_mirrored_steady_turns():
    speed = math.sqrt(100.0 / XUU)
    runs = {}
    for sign in (1.0, -1.0):
        runs[sign] = _integrate(_fleet([[0, 0, 0]], [[speed, 0, sign * 1e-6]]), _tau((100.0, 0, 0)), 4000, 0.1)
    r = runs[1.0][:, 5, 0, 0]
    growth = (np.log(abs(r[600])) - np.log(abs(r[200]))) / 40.0
    assert growth == pytest.approx(0.1118 * speed, rel=0.03)
    assert abs(r[-1]) > 0.01  # a real turn, not a drift
    assert abs(r[-1] - r[-501]) < 1e-3 * abs(r[-1])  # steady
    flip = np.array([1, -1, -1, 1, -1, -1])[None, :]
    assert np.allclose(runs[-1.0][:, :, 0, 0], runs[1.0][:, :, 0, 0] * flip, rtol=0, atol=1e-9)


def test_exact_straight_line_stays_straight():
    speed = math.sqrt(100.0 / XUU)
    traj = _integrate(_fleet([[0, 0, 0]], [[speed, 0, 0]]), _tau((100.0, 0, 0)), 3000, 0.1)
    assert np.all(traj[:, [1, 2, 4, 5]] == 0.0)
    assert np.allclose(traj[:, 3], speed, rtol=1e-12)


# ---------------------------------------------------------------------------------------------- I7 paths and leader
def test_I7_circle_leader_rate():
    rate, _ = leader_rate(make_path("circle", radius=100.0, wavelength=625.0), np.array([0.0, 123.0]), 1.0)
    assert np.allclose(rate, 0.99472, atol=5e-6)
    assert 625.0 / rate[0] == pytest.approx(628.32, abs=5e-3)  # lap time at U_0 = 1


@pytest.mark.parametrize("path", ["circle", "sinusoid", "sinusoid_sin", "line", "lemniscate"])
@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_I7_leader_moves_at_exactly_U0(path, speed):
    env = auv_formation_v0.parallel_env(path=path, leader_speed=speed, comms="perfect", max_cycles=400,
                                        privileged_info=True,
                                        divergence_bound=1e6, terminate_on_collision=False)
    env.reset(seed=0)
    geometry = build_path(env.config)
    theta0 = []
    for _ in range(200):
        _, _, _, _, infos = env.step({a: np.zeros(3) for a in env.agents})
        theta0.append(infos["auv_0"]["truth_theta_leader"])
    theta0 = np.array(theta0)
    times = 0.5 * np.arange(1, 201)
    # arc length s(theta_0(t)), measured as the length of a fine polyline through the path's points p(theta)
    # (positions only: independent of the package's p' and of its leader-rate formula), must equal U_0 t
    grid = np.linspace(0.0, theta0[-1], 200_001)
    points = geometry.derivatives(grid)[0]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    assert np.allclose(np.interp(theta0, grid, arc), speed * times, rtol=1e-6)


@pytest.mark.parametrize("name", ["sinusoid", "sinusoid_sin"])
def test_I7_sinusoid_geometry(name):
    path = make_path(name, amplitude=100.0, wavelength=625.0)
    theta = np.linspace(0.0, 625.0, 100_001)
    _, d1, d2, d3 = path.derivatives(theta)
    norm = np.hypot(d1[:, 0], d1[:, 1])
    assert norm.min() == pytest.approx(1.0, abs=1e-9)
    assert norm.max() == pytest.approx(1.41797, abs=5e-6)
    psi, kappa, _ = heading_terms(d1, d2, d3)
    assert np.degrees(np.abs(psi).max()) == pytest.approx(45.15, abs=5e-3)
    assert 1.0 / (np.abs(kappa) / norm).max() == pytest.approx(98.95, abs=5e-3)  # min radius of curvature (m)
    rate, _ = leader_rate(path, theta, 1.0)
    assert rate.min() == pytest.approx(0.70523, abs=5e-6) and rate.max() == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------- I12
def test_I12_paper_formation_radii_and_speeds_on_circle():
    env = auv_formation_v0.parallel_env(scenario="paper_circle", max_cycles=50)
    env.reset(seed=0)
    for _ in range(50):
        _, _, _, _, infos = env.step({a: np.zeros(3) for a in env.agents})
        radii = [np.hypot(*infos[a]["eta_d"][:2]) for a in env.possible_agents]
        speeds = [np.hypot(*infos[a]["eta_d_dot"][:2]) for a in env.possible_agents]
        assert np.allclose(radii, [200.0, 100.0, 250.0], rtol=1e-9)
        assert np.allclose(speeds, [2.0, 1.0, 2.5], rtol=1e-6)


# ---------------------------------------------------------------------------------------------- integrator stability
@pytest.mark.parametrize("n_agents", [3, 10, 64])
@pytest.mark.parametrize("dt", [0.5, 1.0])
def test_long_run_stays_bounded_at_the_configured_step(dt, n_agents):
    """Default settings, random actions, 600 s on the core: consensus and plant bounded and finite."""
    sim = FormationSim(make_config(n_agents=n_agents, dt=dt), 1)
    sim.reset(seeds=np.array([7]))
    rng = np.random.default_rng(7)
    n_steps = int(600 / dt)
    for k in range(n_steps):
        out = sim.step(rng.uniform(-1.0, 1.0, (1, n_agents, 3)))
        lag = out["truth_theta0"][:, None] - out["theta"]
        assert np.all(np.isfinite(sim.x)) and np.all(np.isfinite(out["theta_dot"])), f"non-finite at step {k}"
        assert np.all(np.abs(lag) < 5.0), f"consensus lag {lag.max()} at step {k}"
        assert np.all(np.abs(out["theta_dot"]) < 3.0)
        assert np.all(np.abs(out["nu"]) < [3.0, 2.0, 1.5])
