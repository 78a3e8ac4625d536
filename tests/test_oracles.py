"""Physics oracles through the public API only (issue 10, "tests that can fail").

Every expected value here is computed independently of the package: closed-form solutions, the literal
Table-6 numbers of the paper, a few lines of NumPy for the acoustic schedule, and SciPy's own ODE solver
for the consensus law (paper Eq. 16 with the spec's tanh boundary layer). The env is driven only through
``auv_formation_v0.parallel_env`` and ``AUVFormationVectorEnv`` (built by :func:`parallel_env` and
:func:`vector_env`), fixed initial states, actions and the documented ``infos``; privileged ground truth
is read in one place, :func:`privileged`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pytest
from pettingzoo import ParallelEnv
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from auv_formation_env import VehicleParams, auv_formation_v0
from auv_formation_env.vector import AUVFormationVectorEnv

# Paper Table 6 (Infante class) and the spec's I_z choice m (L/4)^2 (spec §1.4); nothing from the package.
MASS = 2234.5  # kg
LENGTH = 4.215  # m
X_UDOT = -141.9  # kg
N_RDOT = -1349.0  # kg m^2/rad
X_UU = -35.4  # kg/m
N_RR = -310.0  # kg m^2/rad^2
M11 = MASS - X_UDOT
M33 = MASS * (LENGTH / 4.0) ** 2 - N_RDOT
TAU_MAX = (250.0, 250.0, 500.0)  # documented default actuator envelope (N, N, N m)


# Keywords every env here is built with to see privileged truth: empty today (it is in the default infos);
# when truth moves behind an opt-in keyword, that keyword goes here and :func:`privileged` reads it.
PRIVILEGED_OPT_IN: dict = {"privileged_info": True}


def parallel_env(**kwargs) -> ParallelEnv:
    return auv_formation_v0.parallel_env(**PRIVILEGED_OPT_IN, **kwargs)


def vector_env(num_envs: int, **kwargs) -> AUVFormationVectorEnv:
    return AUVFormationVectorEnv(num_envs=num_envs, **PRIVILEGED_OPT_IN, **kwargs)


def privileged(infos: Mapping, key: str) -> np.ndarray:
    """The one accessor of privileged ground truth (``current`` (2,) / (B, 2), ``theta_leader``).

    The envs are built with ``PRIVILEGED_OPT_IN`` (``privileged_info=True``), which adds the flat
    ``truth_<key>`` fields: ``infos["truth_current"]`` (vector env) or ``infos[agent]["truth_current"]``.
    """
    name = f"truth_{key}"
    if name in infos:
        return np.asarray(infos[name], dtype=float)
    return np.asarray(next(iter(infos.values()))[name], dtype=float)


def to_body(vec: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R(psi)^T applied to earth-frame horizontal vectors ``vec`` (..., 2)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]], axis=-1)


def zeros_for(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(env.action_space(a).shape) for a in env.possible_agents}


def record(env, actions: dict[str, np.ndarray], n_steps: int, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Reset, then step ``n_steps`` times under fixed ``actions``; stacks ``infos`` keys to (T + 1, N, ...).

    Also returns ``t`` (T + 1,), ``messages`` (T + 1, N, N, 10) and the privileged ``current`` (T + 1, 2)
    and ``theta_leader`` (T + 1,).
    """
    rows: dict[str, list] = {k: [] for k in (*keys, "t", "messages", "current", "theta_leader")}
    _, infos = env.reset(seed=0)
    for step in range(n_steps + 1):
        if step:
            _, _, term, trunc, infos = env.step(actions)
            assert not any(term.values()) and not any(trunc.values()), f"episode ended at step {step}"
        for k in keys:
            rows[k].append([np.copy(infos[a][k]) for a in env.possible_agents])
        rows["t"].append(infos[env.possible_agents[0]]["t"])
        rows["messages"].append([np.copy(infos[a]["messages"]) for a in env.possible_agents])
        rows["current"].append(privileged(infos, "current"))
        rows["theta_leader"].append(privileged(infos, "theta_leader"))
    return {k: np.asarray(v, dtype=float) for k, v in rows.items()}


# ================================================================== 1. Galilean invariance
CURRENT_SPEED = 0.3  # m/s
CURRENT_DIRECTION = 1.1  # rad
PSI0 = 0.3
NU_R0 = np.array([1.0, 0.0, 0.0])  # initial velocity relative to the water (m/s, m/s, rad/s)
TURNING_ACTION = np.array([0.4, 0.0, 0.05])  # 100 N surge, 25 N m yaw: a steady turn


def turning_run(with_current: bool, substeps: int, n_steps: int = 200) -> dict[str, np.ndarray]:
    """One vehicle turning under constant tau, in still water or in the uniform constant current."""
    vc = CURRENT_SPEED * np.array([math.cos(CURRENT_DIRECTION), math.sin(CURRENT_DIRECTION)])
    nu0 = NU_R0.copy()
    kw: dict = {}
    if with_current:
        nu0[:2] += to_body(vc, np.asarray(PSI0))  # same water-relative start: nu = nu_r + R^T v_c
        kw = {"current": "constant", "current_speed": CURRENT_SPEED, "current_direction": CURRENT_DIRECTION}
    env = parallel_env(
        n_agents=1, dt=0.5, substeps=substeps, max_cycles=n_steps + 1, path="line", comms="perfect",
        divergence_bound=1e9, init_eta=((0.0, 0.0, PSI0),), init_nu=(tuple(nu0),), **kw,
    )
    return record(env, {"auv_0": TURNING_ACTION}, n_steps, ("eta", "nu"))


def galilean_residual(substeps: int) -> tuple[float, float, float, dict, dict]:
    """Relative position residual, heading and nu_r residuals of (current run) - (still water + v_c t)."""
    still, drift = turning_run(False, substeps), turning_run(True, substeps)
    vc = CURRENT_SPEED * np.array([math.cos(CURRENT_DIRECTION), math.sin(CURRENT_DIRECTION)])
    expected_pos = still["eta"][:, 0, :2] + vc * still["t"][:, None]
    pos_res = np.abs(drift["eta"][:, 0, :2] - expected_pos).max() / np.abs(drift["eta"][:, 0, :2]).max()
    psi = drift["eta"][:, 0, 2]
    nu_r = drift["nu"][:, 0].copy()
    nu_r[:, :2] -= to_body(vc, psi)
    psi_res = np.abs(psi - still["eta"][:, 0, 2]).max()
    nu_res = np.abs(nu_r - still["nu"][:, 0]).max()
    return pos_res, psi_res, nu_res, still, drift


def test_galilean_invariance_turning_vehicle_in_uniform_current() -> None:
    pos_res, psi_res, nu_res, still, drift = galilean_residual(substeps=8)
    vc = CURRENT_SPEED * np.array([math.cos(CURRENT_DIRECTION), math.sin(CURRENT_DIRECTION)])
    assert np.allclose(drift["current"], vc, rtol=0, atol=1e-15), "the constant current is not the configured one"
    assert np.ptp(still["eta"][:, 0, 2]) > 5.0, "the vehicle must actually turn (psi sweeps > 5 rad)"
    assert CURRENT_SPEED * still["t"][-1] > 25.0, "the drift must be large against the tolerance"
    assert pos_res < 1e-9, f"positions differ from still water + v_c t by {pos_res:.2e} (relative)"
    assert psi_res < 1e-9, f"headings differ by {psi_res:.2e} rad"
    assert nu_res < 1e-9, f"relative velocities nu - R^T v_c differ by {nu_res:.2e}"


def test_galilean_residual_is_rk4_truncation_error() -> None:
    """Halving the plant step shrinks the residual ~16x: it is RK4 error, not a modelling difference."""
    coarse = galilean_residual(substeps=1)[0]
    fine = galilean_residual(substeps=2)[0]
    assert fine < coarse / 8.0, f"residual {coarse:.2e} -> {fine:.2e} does not converge at 4th order"


# ================================================================== 2. Gauss-Markov current
GM = {"sigma": 0.05, "tau": 4.0, "dt": 0.5, "speed": 0.2, "direction": 0.5}
GM_COPIES = 20_000
GM_STEPS = 48
SE_LIMIT = 5.0  # standard errors; with a fixed seed the test is deterministic, 5 SE keeps any seed passing


@pytest.fixture(scope="module")
def gm_currents() -> np.ndarray:
    """(T + 1, B, 2) current of B independent copies, through the vector env, fixed seeds."""
    venv = vector_env(
        GM_COPIES, n_agents=1, dt=GM["dt"], max_cycles=GM_STEPS + 10, path="line", comms="perfect",
        current="gauss_markov", current_speed=GM["speed"], current_direction=GM["direction"],
        current_sigma=GM["sigma"], current_tau=GM["tau"], divergence_bound=1e9,
        init_eta=((0.0, 0.0, 0.0),), init_nu=((0.0, 0.0, 0.0),),
    )
    _, infos = venv.reset(seed=12345)
    out = [privileged(infos, "current")]
    actions = np.zeros((GM_COPIES, 1, 3))
    for _ in range(GM_STEPS):
        _, _, term, trunc, infos = venv.step(actions)
        assert not (term.any() or trunc.any())
        out.append(privileged(infos, "current"))
    return np.asarray(out)


def gm_fluctuation(currents: np.ndarray) -> np.ndarray:
    mean = GM["speed"] * np.array([math.cos(GM["direction"]), math.sin(GM["direction"])])
    return currents - mean


def assert_within_se(estimate: float, expected: float, se: float, what: str) -> None:
    assert abs(estimate - expected) <= SE_LIMIT * se, (
        f"{what}: {estimate:.5f} vs {expected:.5f} (|z| = {abs(estimate - expected) / se:.1f} > {SE_LIMIT})"
    )


@pytest.mark.parametrize("step", [0, 12, 48])
def test_gauss_markov_mean_is_configured_current(gm_currents: np.ndarray, step: int) -> None:
    w = gm_fluctuation(gm_currents[step])
    for axis in (0, 1):
        assert_within_se(w[:, axis].mean(), 0.0, GM["sigma"] / math.sqrt(GM_COPIES), f"mean axis {axis} t{step}")


@pytest.mark.parametrize("step", [0, 6, 24, 48])
def test_gauss_markov_stationary_variance(gm_currents: np.ndarray, step: int) -> None:
    """Var = sigma^2 per axis at every time; estimator SE = sigma^2 sqrt(2 / n) for n normal samples."""
    w = gm_fluctuation(gm_currents[step]).ravel()  # both axes: independent, same law
    var = GM["sigma"] ** 2
    assert_within_se(float(np.mean(w * w)), var, var * math.sqrt(2.0 / w.size), f"variance at step {step}")


@pytest.mark.parametrize(("start", "lag"), [(0, 1), (0, 2), (0, 8), (0, 16), (0, 32), (16, 4), (16, 32)])
def test_gauss_markov_autocorrelation(gm_currents: np.ndarray, start: int, lag: int) -> None:
    """E[w_t w_{t+k}] = sigma^2 exp(-k dt / tau); SE of the product mean = sigma^2 sqrt((1 + rho^2) / n)."""
    w = gm_fluctuation(gm_currents)
    prod = (w[start] * w[start + lag]).ravel()
    rho = math.exp(-lag * GM["dt"] / GM["tau"])
    var = GM["sigma"] ** 2
    se = var * math.sqrt((1.0 + rho * rho) / prod.size)
    assert_within_se(float(prod.mean()), var * rho, se, f"autocovariance t{start} lag {lag}")


def test_gauss_markov_axes_independent(gm_currents: np.ndarray) -> None:
    w = gm_fluctuation(gm_currents)
    for step in (0, 24):
        prod = w[step, :, 0] * w[step, :, 1]
        var = GM["sigma"] ** 2
        assert_within_se(float(prod.mean()), 0.0, var / math.sqrt(prod.size), f"x-y covariance at step {step}")


# ================================================================== 3. broadcast stagger schedule
STAGGER_POSES = np.array([[0.0, 0.0, 0.0], [23.0, 4.0, 0.0], [61.0, -7.0, 0.0], [97.0, 15.0, 0.0]])
STAGGER = {"period": 2.0, "sound_speed": 100.0, "latency": 0.01}  # slow sound: delays span several steps


def expected_reception(t: np.ndarray, pos: np.ndarray, stagger: bool):
    """Own schedule: j sends at the first control time >= j period / N + k period (offset 0 without the
    stagger); the message from j reaches i at t_send + |p_i - p_j| / c + latency and is handed over at the
    first control time after that.

    Returns the number heard per receiver (T, N) and the age of the newest held message (T, N, N) (inf:
    none yet), at the control times ``t`` (T,).
    """
    n, period = len(pos), STAGGER["period"]
    dist = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1)
    heard = np.zeros((len(t), n), dtype=int)
    newest = np.full((len(t), n, n), -np.inf)
    for j in range(n):
        for k in range(int(t[-1] // period) + 1):
            idx = np.flatnonzero(t >= (j * period / n if stagger else 0.0) + k * period - 1e-9)
            if idx.size == 0:
                continue
            t_send = t[idx[0]]
            for i in set(range(n)) - {j}:
                arrival = t_send + dist[i, j] / STAGGER["sound_speed"] + STAGGER["latency"]
                assert np.abs(t - arrival).min() > 1e-6, "test geometry puts an arrival on a step boundary"
                got = np.flatnonzero(t >= arrival)
                if got.size:
                    heard[got[0], i] += 1
                    newest[got[0]:, i, j] = np.maximum(newest[got[0]:, i, j], t_send)
    return heard, t[:, None, None] - newest


# dt = 0.25 divides period / N; dt = 0.3 does not, so sends fall on the next control time
@pytest.mark.parametrize(("dt", "stagger"), [(0.25, True), (0.3, True), (0.25, False)])
def test_broadcast_schedule_who_hears_whom_when(dt: float, stagger: bool) -> None:
    n_steps = int(round(9.0 / dt))
    env = parallel_env(
        n_agents=4, dt=dt, comm_period=STAGGER["period"], comm_stagger=stagger, packet_loss=0.0,
        sound_speed=STAGGER["sound_speed"], modem_latency=STAGGER["latency"], comm_range=1000.0,
        init_eta=tuple(map(tuple, STAGGER_POSES)), init_nu=((0.0, 0.0, 0.0),) * 4, path="line",
        max_cycles=n_steps + 1, divergence_bound=1e9, safety_radius=0.0,
    )
    rec = record(env, zeros_for(env), n_steps, ("n_heard", "eta"))
    assert np.array_equal(rec["eta"], np.broadcast_to(STAGGER_POSES, rec["eta"].shape)), "vehicles must stay put"
    heard, age = expected_reception(rec["t"], STAGGER_POSES, stagger)
    other, _ = expected_reception(rec["t"], STAGGER_POSES, not stagger)
    assert not np.array_equal(heard, other), "oracle sanity: the stagger must change who is heard when"
    got = rec["n_heard"].astype(int)
    bad = np.argwhere(got != heard)
    assert bad.size == 0, (
        f"n_heard differs first at t = {rec['t'][bad[0][0]]:.2f} s: {got[bad[0][0]]} vs expected {heard[bad[0][0]]}"
    )
    msgs = rec["messages"]
    assert np.array_equal(msgs[..., 0] == 1.0, np.isfinite(age)), "valid flags differ from the schedule"
    assert np.allclose(msgs[..., 1], age, rtol=0, atol=1e-9), "message ages differ from the schedule"
    held = np.isfinite(age)
    sender_xy = np.broadcast_to(STAGGER_POSES[None, None, :, :2], msgs[..., 4:6].shape)
    assert np.array_equal(msgs[..., 4:6][held], sender_xy[held]), "messages carry another vehicle's position"


# ================================================================== 4. payload inertia
PAYLOAD_DM = 300.0  # kg
PAYLOAD_RP = 0.8  # m: payload yaw inertia dm r_p^2 = 192 kg m^2
PAYLOAD_T = 3.0  # s
SURGE_X = 100.0  # N (action 0.4 of the 250 N envelope)
YAW_N = 100.0  # N m (action 0.2 of the 500 N m envelope)


def quadratic_drag_response(t: np.ndarray, force: float, drag: float, masses: tuple[float, float], t_event: float):
    """m w' = force - drag w|w| from rest, m = masses[0] before ``t_event`` and masses[1] after.

    Closed form: w = W tanh(phase), W = sqrt(force / drag), phase' = sqrt(force drag) / m; the
    displacement is the integral W (m / sqrt(force drag)) d ln cosh(phase), summed over the two segments.
    """
    rate = math.sqrt(force * drag)
    w_max = math.sqrt(force / drag)
    ph_event = rate * t_event / masses[0]
    phase = np.where(t < t_event, rate * t / masses[0], ph_event + rate * (t - t_event) / masses[1])
    before = np.minimum(phase, ph_event)
    disp = w_max * masses[0] / rate * np.log(np.cosh(before))
    disp += w_max * masses[1] / rate * (np.log(np.cosh(phase)) - np.log(np.cosh(before)))
    return w_max * np.tanh(phase), disp


def test_payload_inertia_surge_and_yaw_response() -> None:
    """After (t, agent, dm): surge mass m11 + dm and yaw inertia m33 + dm r_p^2, from Table 6 alone."""
    assert (round(M11, 1), round(M33, 2)) == (2376.4, 3830.16)  # spec I0, from the literal Table-6 numbers
    poses = ((0.0, 0.0, 0.0), (0.0, 40.0, 0.0), (0.0, 80.0, 0.0), (0.0, 120.0, 0.0))
    env = parallel_env(
        n_agents=4, dt=0.25, max_cycles=400, path="line", comms="perfect", divergence_bound=1e9,
        vehicle=VehicleParams(payload_gyration_radius=PAYLOAD_RP), init_eta=poses,
        init_nu=((0.0, 0.0, 0.0),) * 4, payload_events=((PAYLOAD_T, 0, PAYLOAD_DM), (PAYLOAD_T, 1, PAYLOAD_DM)),
    )
    surge, yaw = np.array([SURGE_X / TAU_MAX[0], 0, 0]), np.array([0, 0, YAW_N / TAU_MAX[2]])
    rec = record(env, {"auv_0": surge, "auv_1": yaw, "auv_2": surge, "auv_3": yaw}, 160, ("eta", "nu", "tau"))
    assert np.allclose(rec["tau"][1:], [[SURGE_X, 0, 0], [0, 0, YAW_N]] * 2, rtol=0, atol=1e-12)
    t = rec["t"]
    cases = {  # agent: (velocity index, pose index, force, drag, mass after the event)
        0: (0, 0, SURGE_X, -X_UU, M11 + PAYLOAD_DM),
        1: (2, 2, YAW_N, -N_RR, M33 + PAYLOAD_DM * PAYLOAD_RP**2),
        2: (0, 0, SURGE_X, -X_UU, M11),
        3: (2, 2, YAW_N, -N_RR, M33),
    }
    for agent, (iv, ip, force, drag, mass_after) in cases.items():
        mass_before = M11 if iv == 0 else M33
        speed, disp = quadratic_drag_response(t, force, drag, (mass_before, mass_after), PAYLOAD_T)
        nominal, _ = quadratic_drag_response(t, force, drag, (mass_before, mass_before), PAYLOAD_T)
        if mass_after != mass_before:
            assert np.abs(speed - nominal).max() > 2e-3 * speed.max(), "oracle sanity: the payload must matter"
        assert np.allclose(rec["nu"][:, agent, iv], speed, rtol=1e-7, atol=1e-10), f"auv_{agent} velocity"
        assert np.allclose(rec["eta"][:, agent, ip] - poses[agent][ip], disp, rtol=1e-7, atol=1e-9), \
            f"auv_{agent} displacement"
        others = [k for k in range(3) if k != iv]
        assert np.all(rec["nu"][:, agent, others] == 0.0), f"auv_{agent}: a pure {('surge', 'yaw')[iv // 2]} " \
                                                           "run must not couple into the other axes"


# ================================================================== 5. consensus from theta_init="zero"
CONS = {"gamma": 1.0, "beta": 1.5, "eps": 0.5, "radius": 100.0, "wavelength": 625.0, "speed": 1.0}
CONS_DT = 0.1
LEADER_RATE = CONS["speed"] / (CONS["radius"] * 2.0 * math.pi / CONS["wavelength"])  # U_0 / |p'| (Eq. 79)
CONS_SECONDS = 60.0  # the slowest mode of the ring/chain decays below 1e-8 by then


def access_vector(leader_access: str, n: int) -> np.ndarray:
    """a_i0: every follower, or only the first, hears the virtual leader."""
    return np.ones(n) if leader_access == "all" else (np.arange(n) == 0).astype(float)


def graph_matrix(kind: str, n: int) -> np.ndarray:
    """Own adjacency of an undirected chain 1-2-...-n or ring, followers only."""
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = 1.0
    if kind == "ring" and n > 2:
        a[0, n - 1] = a[n - 1, 0] = 1.0
    return a


def eq16_solution(adj: np.ndarray, access: np.ndarray, t: np.ndarray) -> np.ndarray:
    """theta_i(t) (T, N) of Eq. 16 with tanh(xi/eps), from theta = 0, solved by SciPy (rtol 1e-11)."""
    lap = np.diag(adj.sum(1)) - adj + np.diag(access)

    def rhs(time: float, theta: np.ndarray) -> np.ndarray:
        xi = lap @ theta - access * LEADER_RATE * time
        return -CONS["gamma"] * xi - CONS["beta"] * np.tanh(xi / CONS["eps"])

    sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(len(adj)), t_eval=t, method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success
    return sol.y.T


def consensus_run(
    graph: str, n: int, leader_access: str, dt: float, seconds: float = CONS_SECONDS, **comms: object
) -> dict[str, np.ndarray]:
    """The fleet's path parameters on the circle from theta_init="zero"; perfect comms unless ``comms``."""
    steps = int(round(seconds / dt))
    comms = comms or {"comms": "perfect"}
    env = parallel_env(
        n_agents=n, dt=dt, max_cycles=steps + 1, path="circle", path_scale=CONS["radius"],
        path_wavelength=CONS["wavelength"], leader_speed=CONS["speed"], comm_graph=graph,
        leader_access=leader_access, theta_init="zero", consensus_gamma=CONS["gamma"],
        consensus_beta=CONS["beta"], consensus_eps=CONS["eps"], formation="none", terminate_on_collision=False,
        divergence_bound=1e9, init_eta=tuple((0.0, 10.0 * i, 0.0) for i in range(n)),
        init_nu=((0.0, 0.0, 0.0),) * n, **comms,
    )
    return record(env, zeros_for(env), steps, ("theta", "theta_dot", "consensus_error"))


CASES = [("chain", 3, "first"), ("ring", 5, "first"), ("ring", 4, "all")]


@pytest.mark.parametrize(("graph", "n", "leader_access"), CASES)
def test_consensus_converges_from_zero(graph: str, n: int, leader_access: str) -> None:
    rec = consensus_run(graph, n, leader_access, CONS_DT)
    t = rec["t"]
    xi_star = brentq(lambda x: CONS["gamma"] * x + CONS["beta"] * math.tanh(x / CONS["eps"]) - LEADER_RATE, 0, 5)
    assert round(xi_star, 4) == 0.2655  # spec §3.4 value
    adj, access = graph_matrix(graph, n), access_vector(leader_access, n)
    lags = xi_star * np.linalg.solve(np.diag(adj.sum(1)) - adj + np.diag(access), np.ones(n))
    if graph == "chain":
        assert np.allclose(lags / xi_star, [3.0, 5.0, 6.0])  # spec I8: lags grow along the chain 0-1-2-3

    assert np.allclose(rec["theta_leader"], LEADER_RATE * t, rtol=1e-12, atol=1e-12), "leader not at U_0/|p'|"
    assert np.all(rec["theta"][0] == 0.0), "theta_init='zero' must start every follower at theta = 0"
    assert np.allclose(rec["consensus_error"][-1], -xi_star, rtol=0, atol=1e-7), "xi_i -> -xi*"
    assert np.allclose(rec["theta_dot"][-1], LEADER_RATE, rtol=0, atol=1e-7), "rates -> the leader's"
    assert np.allclose(rec["theta"][-1] - rec["theta_leader"][-1], -lags, rtol=0, atol=1e-7), "steady lags"
    ode = eq16_solution(adj, access, t)
    assert np.isclose(np.ptp(rec["theta"][-1]), np.ptp(ode[-1]), rtol=0, atol=1e-7), "final theta spread"
    assert np.allclose(rec["theta"][-1], ode[-1], rtol=0, atol=1e-7), "final thetas differ from Eq. 16"


@pytest.mark.parametrize(("graph", "n", "leader_access"), CASES)
def test_consensus_transient_converges_to_eq16_as_dt_shrinks(graph: str, n: int, leader_access: str) -> None:
    """Neighbours are extrapolated between messages, so the transient departs from Eq. 16 by O(dt) (today
    ~1.4 dt to 2.7 dt theta units): halving dt must at least nearly halve the largest departure, i.e. the
    discrete law converges to Eq. 16 (an exact scheme passes through the 1e-8 floor)."""
    adj, access = graph_matrix(graph, n), access_vector(leader_access, n)
    gaps = []
    for dt in (CONS_DT, CONS_DT / 2):
        rec = consensus_run(graph, n, leader_access, dt)
        gaps.append(np.abs(rec["theta"] - eq16_solution(adj, access, rec["t"])).max())
    assert gaps[1] <= max(0.6 * gaps[0], 1e-8), f"departure from Eq. 16 {gaps[0]:.3g} -> {gaps[1]:.3g}: not O(dt)"
    assert gaps[0] < 3.0 * CONS_DT, f"departure {gaps[0]:.3g} is larger than the O(dt) hold error allows"


@pytest.mark.parametrize(("graph", "n", "leader_access"), [CASES[0], CASES[2]])
def test_consensus_steady_state_survives_acoustic_delay(graph: str, n: int, leader_access: str) -> None:
    """Lossless acoustic channel (staggered 1 s broadcasts, ~0.1 s delay): the neighbours' messages are
    stale, but on the circle the steady state of Eq. 16 is the same, so the fleet must reach it."""
    rec = consensus_run(graph, n, leader_access, CONS_DT, seconds=150.0, comms="acoustic", packet_loss=0.0)
    assert rec["messages"][-1, :, :, 1][np.isfinite(rec["messages"][-1, :, :, 1])].max() > 0.5, "stale messages"
    adj, access = graph_matrix(graph, n), access_vector(leader_access, n)
    ode = eq16_solution(adj, access, rec["t"])
    assert np.allclose(rec["theta"][-1], ode[-1], rtol=0, atol=1e-5), "steady thetas differ from Eq. 16"
    assert np.allclose(rec["theta_dot"][-1], LEADER_RATE, rtol=0, atol=1e-5), "rates -> the leader's"
