"""Consensus on path parameters (spec §3, I8) and the acoustic channel (delay, loss, what is heard)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.config import make_config
from auv_formation_env.core import channel as chk
from auv_formation_env.core import rng as core_rng
from auv_formation_env.core.channel import MSG_FIELDS, ChannelParams
from auv_formation_env.core.graph import adjacency_spans
from auv_formation_env.core.sim import FormationSim

CIRCLE_RATE = 1.0 / (100.0 * 2.0 * math.pi / 625.0)  # theta_0_dot = U_0 / |p'| = 0.994718 (U_0 = 1)


def _xi_star(rate: float, gamma: float = 1.0, beta: float = 1.5, eps: float = 0.5) -> float:
    """Bisection for gamma xi + beta tanh(xi / eps) = rate (spec §3.4), independent of the package."""
    lo, hi = 0.0, rate / gamma + 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gamma * mid + beta * math.tanh(mid / eps) < rate else (lo, mid)
    return 0.5 * (lo + hi)


XI_STAR = _xi_star(CIRCLE_RATE)


def _zeros(env):
    return {a: np.zeros(env.action_space(a).shape) for a in env.agents}


def _consensus_trace(env, n_steps, seed=0):
    """(theta (T, N), theta_dot (T, N), theta_leader (T,), n_heard (T, N)) under zero actions."""
    env = auv_formation_v0.parallel_env(config=env.config.replace(privileged_info=True))
    _, infos = env.reset(seed=seed)
    rows = []
    for k in range(n_steps + 1):
        if k:
            _, _, _, _, infos = env.step(_zeros(env))
        rows.append([(infos[a]["theta"], infos[a]["theta_dot"], infos[a]["truth_theta_leader"],
                      infos[a]["n_heard"]) for a in env.possible_agents])
    arr = np.array(rows, dtype=float)  # (T, N, 4)
    return arr[..., 0], arr[..., 1], arr[:, 0, 2], arr[..., 3]


def _expected_lags(graph: np.ndarray, access: np.ndarray) -> np.ndarray:
    """xi* (L + A_0)^-1 1 (spec §3.4)."""
    lap = np.diag(graph.sum(1)) - graph + np.diag(access.astype(float))
    return XI_STAR * np.linalg.solve(lap, np.ones(len(access)))


def _chain(n):
    g = np.zeros((n, n))
    i = np.arange(n - 1)
    g[i, i + 1] = g[i + 1, i] = 1
    return g


def _ring(n):
    g = _chain(n)
    g[0, n - 1] = g[n - 1, 0] = 1
    return g


# ---------------------------------------------------------------------------------------------- I8 steady lag
def test_xi_star_value():
    assert XI_STAR == pytest.approx(0.2655, abs=5e-5)
    assert CIRCLE_RATE == pytest.approx(0.99472, abs=5e-6)
    assert _xi_star(1.0) == pytest.approx(0.2671, abs=5e-5)  # cos-sinusoid: theta_0_dot(0) = 1


# (id, keywords, graph, leader access)
GRAPH_CASES = [
    ("paper_circle", {"scenario": "paper_circle"}, np.ones((3, 3)) - np.eye(3), np.ones(3, bool)),
    ("complete_dt0.5", {"comms": "perfect"}, np.ones((3, 3)) - np.eye(3), np.ones(3, bool)),
    ("chain3", {"comms": "perfect", "comm_graph": "chain", "leader_access": "first"}, _chain(3), np.eye(3)[0] > 0),
    ("chain5", {"comms": "perfect", "comm_graph": "chain", "leader_access": "first", "n_agents": 5}, _chain(5),
     np.eye(5)[0] > 0),
    ("ring4_leader_at_1", {"comms": "perfect", "comm_graph": "ring", "leader_access": (False, True, False, False),
                           "n_agents": 4}, _ring(4), np.array([False, True, False, False])),
]


def _graph_env(kw):
    return auv_formation_v0.parallel_env(max_cycles=5000, terminate_on_collision=False, divergence_bound=1e5, **kw)


@pytest.mark.parametrize(
    ("kw", "graph", "access"),
    [c[1:4] for c in GRAPH_CASES],
    ids=[c[0] for c in GRAPH_CASES],
)
def test_I8_lags_settle_to_xi_star_times_inverse_laplacian(kw, graph, access):
    env = _graph_env(kw)
    n_steps = int(round(200.0 / env.config.dt))
    theta, theta_dot, theta0, _ = _consensus_trace(env, n_steps)
    lags = _expected_lags(graph, access)
    assert np.allclose(theta0[-10:, None] - theta[-10:], lags[None, :], rtol=0, atol=1e-4)
    assert np.allclose(theta_dot[-10:], CIRCLE_RATE, rtol=0, atol=1e-4)


@pytest.mark.parametrize(
    ("kw", "graph", "access"),
    [c[1:4] for c in GRAPH_CASES],
    ids=[c[0] for c in GRAPH_CASES],
)
def test_I8_steady_initialisation_stays_steady(kw, graph, access):
    theta, theta_dot, theta0, _ = _consensus_trace(_graph_env(kw), 100)
    lags = _expected_lags(graph, access)
    assert np.allclose(theta0[:, None] - theta, lags[None, :], rtol=0, atol=1e-9)
    assert np.allclose(theta_dot, CIRCLE_RATE, rtol=0, atol=1e-9)


def test_I8_chain_lags_match_the_spec_numbers():
    assert np.allclose(_expected_lags(_chain(3), np.eye(3)[0] > 0), [0.797, 1.328, 1.593], atol=5e-4)
    assert np.allclose(_expected_lags(_chain(3), np.eye(3)[0] > 0) / XI_STAR, [3.0, 5.0, 6.0])


# ---------------------------------------------------------------------------------------------- convergence from zero
ZERO_INIT_CASES = [
    pytest.param({"scenario": "paper_circle", "theta_init": "zero"}, 60.0, id="paper_dt0.1_perfect"),
    pytest.param({"theta_init": "zero"}, 120.0, id="acoustic_dt0.5_n3"),
    pytest.param({"theta_init": "zero", "n_agents": 10}, 120.0, id="acoustic_dt0.5_n10"),
    pytest.param({"theta_init": "zero", "dt": 1.0}, 120.0, id="acoustic_dt1_n3"),
    pytest.param({"theta_init": "zero", "dt": 1.0, "n_agents": 10}, 120.0, id="acoustic_dt1_n10"),
    pytest.param({"theta_init": "zero", "comms": "perfect"}, 120.0, id="perfect_dt0.5_n3"),
]


@pytest.mark.parametrize(("kw", "horizon"), ZERO_INIT_CASES)
def test_consensus_converges_from_zero(kw, horizon):
    cfg = make_config(**kw)
    sim = FormationSim(cfg, 1)
    sim.reset(seeds=np.array([0]))
    n_steps = int(round(horizon / cfg.dt))
    lag0 = None
    for k in range(n_steps):
        out = sim.step(np.zeros((1, cfg.n_agents, cfg.action_dim)))
        if k == 0:
            lag0 = out["truth_theta0"][0] - out["theta"][0]
    lag = out["truth_theta0"][0] - out["theta"][0]
    graph = np.ones((cfg.n_agents, cfg.n_agents)) - np.eye(cfg.n_agents)
    assert np.all(np.abs(lag0 - XI_STAR) > 1e-3)  # there was a transient to converge from
    assert np.allclose(lag, _expected_lags(graph, np.ones(cfg.n_agents, bool)), atol=1e-3)
    assert np.allclose(out["theta_dot"], CIRCLE_RATE, atol=1e-3)


# ---------------------------------------------------------------------------------------------- out of range
def test_follower_out_of_comm_range_stays_frozen():
    env = auv_formation_v0.parallel_env(comm_range=1.0, packet_loss=0.0, leader_access=(False, True, True),
                                        max_cycles=100)
    theta, theta_dot, theta0, n_heard = _consensus_trace(env, 60)
    assert np.all(theta[:, 0] == theta[0, 0]) and np.all(theta_dot[:, 0] == 0.0)
    assert np.all(n_heard == 0)
    assert np.allclose(theta0[-1] - theta[-1, 1:], XI_STAR, atol=1e-6)  # the others follow the leader


def test_theta_rule_out_of_range_everyone_frozen():
    env = auv_formation_v0.parallel_env(comm_range_rule="theta", consensus_range=0.2, comms="acoustic",
                                        packet_loss=0.0, max_cycles=100)
    theta, theta_dot, theta0, _ = _consensus_trace(env, 60)
    assert XI_STAR > 0.2  # steady initialisation puts every follower out of the leader's range
    assert np.all(theta == theta[0]) and np.all(theta_dot == 0.0)
    assert theta0[-1] == pytest.approx(60 * 0.5 * CIRCLE_RATE, rel=1e-9)


def test_theta_rule_in_range_is_the_plain_law():
    kw = {"comms": "perfect", "max_cycles": 100}
    a = _consensus_trace(auv_formation_v0.parallel_env(comm_range_rule="theta", consensus_range=50.0, **kw), 50)
    b = _consensus_trace(auv_formation_v0.parallel_env(**kw), 50)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


# ---------------------------------------------------------------------------------------------- channel (core)
class _Channel:
    """B copies of the compiled channel (core.channel kernels) with batch-level calls for these tests."""

    def __init__(self, params: ChannelParams, b: int, n: int) -> None:
        self.p = params
        graph = np.ascontiguousarray(params.graph & ~np.eye(n, dtype=bool))
        self.graph = graph
        self.hear, self.tell = adjacency_spans(graph), adjacency_spans(graph.T)
        self.prm = (float(params.comm_range), bool(params.distance_rule), float(params.sound_speed),
                    float(params.latency), float(params.loss_prob), bool(params.loss_grows_with_distance))
        d, f = params.depth, len(MSG_FIELDS)
        self.tab = np.zeros((b, n, n, f))
        self.pending = np.zeros((b, n, d, f))
        self.arrival = np.full((b, n, n, d), np.inf)
        self.next_send = np.zeros((b, n))
        self.count = np.zeros((b, n), dtype=np.int64)
        for k in range(b):
            chk.reset(self.tab[k], self.pending[k], self.arrival[k], self.next_send[k], self.count[k], 0.0,
                      params.offsets(n))

    @property
    def table(self) -> np.ndarray:
        """(F, B, receiver, sender) last received messages."""
        return self.tab.transpose(3, 0, 1, 2)

    def due_senders(self, t: np.ndarray) -> np.ndarray:
        fire = np.zeros(self.next_send.shape, dtype=bool)
        for k in range(fire.shape[0]):
            chk.due_senders(self.next_send[k], float(t[k]), self.p.period, fire[k])
        return fire

    def broadcast(self, fire: np.ndarray, msg: np.ndarray, t: np.ndarray, keys: np.ndarray, step: np.ndarray) -> None:
        """msg (F - 1, B, N) component-first, as the 0.1.0 channel took it."""
        for k in range(fire.shape[0]):
            m = np.ascontiguousarray(msg[:, k].T)
            x = np.zeros(6 * m.shape[0])
            x[0::6], x[1::6] = m[:, 2], m[:, 3]
            chk.broadcast(fire[k], m, x, float(t[k]), np.uint64(keys[k]), np.int64(step[k]), self.graph, *self.tell,
                          *self.prm, self.count[k], self.pending[k], self.arrival[k])

    def deliver(self, t: np.ndarray) -> np.ndarray:
        heard = np.zeros(self.next_send.shape, dtype=np.int64)
        for k in range(heard.shape[0]):
            chk.deliver(float(t[k]), self.arrival[k], self.pending[k], self.tab[k], heard[k], *self.hear)
        return heard

    def age(self, t: np.ndarray) -> np.ndarray:
        return t[:, None, None] - self.tab[..., MSG_FIELDS.index("t_send")]


def _channel(n=2, b=1, **kw):
    params = {
        "period": 1.0, "comm_range": 3000.0, "distance_rule": True, "sound_speed": 1500.0, "latency": 0.1,
        "loss_prob": 0.0, "loss_grows_with_distance": False, "graph": np.ones((n, n), bool), "stagger": False,
    }
    params.update(kw)
    return _Channel(ChannelParams(**params), b, n)


def _messages(xs, ys, b=1):
    """(F - 1, B, N) message rows (MSG_FIELDS before t_send), zero but theta = 10 + index for identification
    and x, y."""
    n = len(xs)
    msg = np.zeros((len(MSG_FIELDS) - 1, b, n))
    msg[0] = 10.0 + np.arange(n)
    msg[2], msg[3] = xs, ys
    return msg


@pytest.mark.parametrize("distance", [30.0, 750.0, 1499.0, 2999.0])
@pytest.mark.parametrize("latency", [0.0, 0.1, 0.7])
def test_acoustic_delay_is_distance_over_sound_speed_plus_latency(distance, latency):
    ch = _channel(latency=latency)
    t0 = np.array([0.0])
    keys = core_rng.episode_keys(np.array([1], np.uint64), np.array([0]))
    fire = ch.due_senders(t0)
    assert fire.all()
    ch.broadcast(fire, _messages([0.0, distance], [0.0, 0.0]), t0, keys, np.array([0]))
    arrival = distance / 1500.0 + latency
    assert ch.deliver(np.array([arrival - 1e-6])).sum() == 0  # never before d / c + latency
    assert np.all(ch.age(np.array([arrival - 1e-6])) == np.inf)
    heard = ch.deliver(np.array([arrival + 1e-9]))
    assert heard.tolist() == [[1, 1]]
    table = ch.table[:, 0]
    assert table[MSG_FIELDS.index("t_send"), 0, 1] == 0.0 and table[0, 0, 1] == 11.0 and table[0, 1, 0] == 10.0
    assert table[MSG_FIELDS.index("x"), 0, 1] == distance
    assert ch.deliver(np.array([arrival + 5.0])).sum() == 0  # delivered once


def test_out_of_range_pair_never_hears():
    ch = _channel(comm_range=100.0)
    keys = core_rng.episode_keys(np.array([1], np.uint64), np.array([0]))
    for k in range(5):
        t = np.array([float(k)])
        ch.broadcast(ch.due_senders(t), _messages([0.0, 150.0], [0.0, 0.0]), t, keys, np.array([k]))
        assert ch.deliver(t + 0.5).sum() == 0


def test_a_broadcast_is_stored_once_per_sender_and_reaches_each_receiver_at_its_own_delay():
    ch = _channel(n=3)
    keys = core_rng.episode_keys(np.array([1], np.uint64), np.array([0]))
    t0 = np.array([0.0])
    ch.broadcast(ch.due_senders(t0), _messages([0.0, 300.0, 1500.0], [0.0, 0.0, 0.0]), t0, keys, np.array([0]))
    assert ch.pending.shape == (1, 3, ch.p.depth, len(MSG_FIELDS))  # (copy, sender, slot, field): no copy per receiver
    # receiver 0 hears sender 1 (300 m) after 0.3 s, sender 2 (1500 m) after 1.1 s
    assert ch.deliver(np.array([0.31])).tolist() == [[1, 1, 0]]  # receivers 0 and 1 (300 m apart) hear each other
    assert ch.deliver(np.array([1.11])).tolist() == [[1, 1, 2]]  # 1200 m and 1500 m: after 0.9 s and 1.1 s
    assert ch.table[0, 0, 0].tolist() == [0.0, 11.0, 12.0] and ch.table[0, 0, 2].tolist() == [10.0, 11.0, 0.0]


def test_a_message_still_in_flight_when_its_slot_is_reused_is_lost():
    """Only past the range the ring is sized for (module docstring of core.channel): a ring of one slot, a
    receiver 2900 m away (2.03 s) and a broadcast every second. The first message never arrives; the second,
    sent while the first was in flight, does."""
    ch = _channel(n=2, graph=np.ones((2, 2), bool))
    ch.arrival = np.full((1, 2, 2, 1), np.inf)
    ch.pending = np.zeros((1, 2, 1, len(MSG_FIELDS)))
    keys = core_rng.episode_keys(np.array([1], np.uint64), np.array([0]))
    far = _messages([0.0, 2900.0], [0.0, 0.0])
    ch.broadcast(np.array([[False, True]]), far, np.array([0.0]), keys, np.array([0]))
    assert ch.deliver(np.array([1.0])).sum() == 0
    far[0] = [20.0, 21.0]  # the second message's theta
    ch.broadcast(np.array([[False, True]]), far, np.array([1.0]), keys, np.array([1]))
    assert ch.deliver(np.array([2.2])).sum() == 0  # the first message's arrival time has passed: it was dropped
    assert ch.deliver(np.array([3.2])).tolist() == [[1, 0]]
    assert ch.table[0, 0, 0, 1] == 21.0 and ch.table[MSG_FIELDS.index("t_send"), 0, 0, 1] == 1.0


def test_the_channel_buffer_estimate_is_the_simulator_arrays():
    from auv_formation_env.config import channel_buffer_bytes

    for kw in ({}, {"n_agents": 10, "comm_period": 0.5, "comm_range": 4000.0}, {"comms": "perfect", "n_agents": 5}):
        cfg = make_config(**kw)
        sim = FormationSim(cfg, 4)
        assert sim.state.pending.nbytes + sim.state.arrival.nbytes == channel_buffer_bytes(cfg, 4)


def _loss_fraction(distance: float, **kw) -> tuple[float, int]:
    b, n, steps = 200, 5, 20
    ch = _channel(n=n, b=b, **kw)
    keys = core_rng.episode_keys(np.arange(b, dtype=np.uint64), np.zeros(b, np.int64))
    angle = 2 * np.pi * np.arange(n) / n
    radius = distance / (2 * math.sin(math.pi / n))  # neighbours exactly `distance` apart, others farther
    heard, sent = 0, 0
    for k in range(steps):
        t = np.full(b, float(k))
        fire = ch.due_senders(t)
        ch.broadcast(fire, _messages(radius * np.cos(angle), radius * np.sin(angle), b), t, keys, np.full(b, k))
        heard += int(ch.deliver(t + 0.9).sum())
        sent += int(fire.sum()) * (n - 1)
    return 1.0 - heard / sent, sent


@pytest.mark.parametrize("p", [0.1, 0.3, 0.7])
def test_constant_packet_loss_rate(p):
    loss, trials = _loss_fraction(50.0, loss_prob=p)
    assert abs(loss - p) < 5.0 * math.sqrt(p * (1 - p) / trials)


def test_distance_packet_loss_model():
    # n = 2 keeps every pair at the same distance d = R / 2: p = p0 + (1 - p0) (1/2)^2
    b, steps, p0 = 2000, 10, 0.2
    ch = _channel(n=2, b=b, loss_prob=p0, loss_grows_with_distance=True, comm_range=1000.0)
    keys = core_rng.episode_keys(np.arange(b, dtype=np.uint64), np.zeros(b, np.int64))
    heard = 0
    for k in range(steps):
        t = np.full(b, float(k))
        ch.broadcast(ch.due_senders(t), _messages([0.0, 500.0], [0.0, 0.0], b), t, keys, np.full(b, k))
        heard += int(ch.deliver(t + 0.9).sum())
    trials = b * steps * 2
    p = p0 + (1 - p0) * 0.25
    assert abs((1 - heard / trials) - p) < 5.0 * math.sqrt(p * (1 - p) / trials)


def test_packet_loss_is_independent_per_receiver_and_step():
    b, n = 1, 3
    ch = _channel(n=n, b=b, loss_prob=0.5)
    keys = core_rng.episode_keys(np.array([3], np.uint64), np.array([0]))
    patterns = []
    for k in range(30):
        t = np.array([float(k)])
        ch.broadcast(ch.due_senders(t), _messages([0, 10, 20], [0, 0, 0]), t, keys, np.array([k]))
        ch.deliver(t + 0.9)
        patterns.append(ch.table[MSG_FIELDS.index("t_send"), 0] == k)
    patterns = np.array(patterns)  # (step, receiver, sender)
    off = ~np.eye(n, dtype=bool)
    assert 0.2 < patterns[:, off].mean() < 0.8
    assert not np.all(patterns[:, 0, 1] == patterns[:, 2, 1])  # receivers of one broadcast differ


# ---------------------------------------------------------------------------------------------- channel (env)
def test_env_first_reception_time_matches_the_acoustic_delay():
    """Stationary vehicles 50 m apart, slow sound: age at first reception = d / c + latency (to one dt)."""
    eta = ((0.0, 100.0, 0.0), (-50.0, 100.0, 0.0))
    env = auv_formation_v0.parallel_env(
        n_agents=2, dt=0.1, init_eta=eta, init_nu=((0, 0, 0), (0, 0, 0)), sound_speed=10.0, modem_latency=0.3,
        packet_loss=0.0, comm_stagger=False, max_cycles=200, divergence_bound=1e4,
    )
    env.reset(seed=0)
    delay = 50.0 / 10.0 + 0.3
    first = None
    for _ in range(100):
        _, _, _, _, infos = env.step(_zeros(env))
        msg = infos["auv_0"]["messages"][1]
        if msg[0] == 1.0:
            assert msg[1] >= delay - 1e-9  # never earlier than physics allows
            if first is None:
                first = infos["auv_0"]["t"]
                assert msg[1] < delay + 0.1 + 1e-9
    assert first == pytest.approx(delay, abs=0.1 + 1e-9)


def test_messages_never_arrive_before_they_could():
    """Moving fleet, lossy: every held message is at least (distance at send time) / c + latency old."""
    c, latency = 300.0, 0.2
    env = auv_formation_v0.parallel_env(n_agents=4, sound_speed=c, modem_latency=latency, packet_loss=0.3,
                                        dt=0.5, max_cycles=200, terminate_on_collision=False)
    _, infos = env.reset(seed=5)
    history = {}
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(80):
        t = infos["auv_0"]["t"]
        history[round(t, 6)] = np.stack([infos[a]["eta"][:2] for a in env.possible_agents])
        for i, a in enumerate(env.possible_agents):
            for j, row in enumerate(infos[a]["messages"]):
                if row[0] != 1.0:
                    continue
                t_send = round(t - row[1], 6)
                assert t_send in history, "a message carries a send time that is no broadcast time"
                sender_xy = history[t_send][j]
                assert np.allclose(row[4:6], sender_xy, atol=1e-9)  # the message is the sender's state then
                d = np.hypot(*(sender_xy - history[t_send][i]))
                assert row[1] >= d / c + latency - 1e-9
                checked += 1
        _, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})
    assert checked > 100


def test_n_heard_counts_the_new_messages():
    eta = ((0.0, 100.0, 0.0), (-30.0, 85.0, 0.0), (-30.0, 115.0, 0.0))
    env = auv_formation_v0.parallel_env(init_eta=eta, init_nu=((0, 0, 0),) * 3, packet_loss=0.3, dt=0.5,
                                        max_cycles=200, divergence_bound=1e4)
    _, infos = env.reset(seed=2)
    prev = {a: infos[a]["t"] - infos[a]["messages"][:, 1] for a in env.possible_agents}
    total = 0
    for _ in range(60):
        _, _, _, _, infos = env.step(_zeros(env))
        for a in env.possible_agents:
            sent = infos[a]["t"] - infos[a]["messages"][:, 1]
            new = int(np.sum(sent != prev[a]))
            assert infos[a]["n_heard"] == new
            prev[a] = sent
            total += new
    expected = 60 * 0.5 / 1.0 * 3 * 2 * 0.7  # broadcasts x receivers x (1 - p)
    assert abs(total - expected) < 5 * math.sqrt(expected)


@pytest.mark.parametrize(("graph", "adjacency"), [("complete", np.ones((3, 3)) - np.eye(3)), ("chain", _chain(3))])
def test_perfect_comms_hear_every_neighbour_every_step(graph, adjacency):
    """Each step every graph neighbour's current message arrives (age 0, its theta now); nobody else's."""
    env = auv_formation_v0.parallel_env(comms="perfect", comm_graph=graph, max_cycles=50)
    env.reset(seed=0)
    for _ in range(10):
        _, _, _, _, infos = env.step(_small_random_actions(env))
        assert [infos[a]["n_heard"] for a in env.possible_agents] == adjacency.sum(1).tolist()
        theta_now = np.array([infos[a]["theta"] for a in env.possible_agents])
        for i, a in enumerate(env.possible_agents):
            msgs = infos[a]["messages"]
            assert np.array_equal(msgs[:, 0], adjacency[i]), "valid exactly for the graph neighbours"
            assert np.all(msgs[adjacency[i] == 1, 1] == 0.0), "perfect comms: no delay"
            assert np.all(np.isinf(msgs[adjacency[i] == 0, 1])), "a non-neighbour's message was held"
            assert np.array_equal(msgs[adjacency[i] == 1, 2], theta_now[adjacency[i] == 1])


def _small_random_actions(env):
    """Small seeded actions, so the fleet moves and the messages change from step to step."""
    rng = np.random.default_rng(len(env.agents))
    return {a: rng.uniform(-0.3, 0.3, env.action_space(a).shape) for a in env.agents}


def test_perfect_comms_have_no_delay():
    env = auv_formation_v0.parallel_env(comms="perfect", max_cycles=50)
    obs, infos = env.reset(seed=0)
    for _ in range(3):
        for a in env.possible_agents:
            msgs = infos[a]["messages"]
            assert msgs[:, 0].sum() == 2  # everyone else is heard, already at reset
            assert np.all(msgs[msgs[:, 0] == 1.0, 1] == 0.0)  # no delay
            assert np.all(obs[a][18 + 7::8][:2] == 1.0)  # every other vehicle's slot valid
            assert not np.any(obs[a][18 + 16:])  # K = 3 slots, N - 1 = 2 vehicles: the third stays zero
            theta_others = [infos[b]["theta"] for b in env.possible_agents]
            held = msgs[msgs[:, 0] == 1.0, 2]
            assert set(np.round(held, 12)) <= set(np.round(theta_others, 12))
        obs, _, _, _, infos = env.step(_zeros(env))


# ---------------------------------------------------------------------------------------------- only received info
def test_near_total_loss_leaves_followers_deaf():
    env = auv_formation_v0.parallel_env(packet_loss=0.999999, leader_access="first", max_cycles=100)
    obs, infos = env.reset(seed=0)
    theta_start = np.array([infos[a]["theta"] for a in env.possible_agents])
    for _ in range(40):
        obs, _, _, _, infos = env.step(_zeros(env))
        for a in env.possible_agents:
            assert infos[a]["n_heard"] == 0
            assert np.all(obs[a][18:] == 0.0)  # every neighbour slot: valid flag 0 and zero features
            assert infos[a]["messages"][:, 0].sum() == 0
    theta = np.array([infos[a]["theta"] for a in env.possible_agents])
    assert np.array_equal(theta[1:], theta_start[1:])  # no leader access, nothing heard: frozen
    assert theta[0] > theta_start[0] + 15.0  # the follower with leader access moves on


def test_neighbour_observation_is_built_from_the_stale_message():
    eta = ((0.0, 100.0, 0.0), (-20.0, 100.0, 0.0))
    env = auv_formation_v0.parallel_env(n_agents=2, init_eta=eta, sound_speed=20.0, packet_loss=0.0, dt=0.5,
                                        max_cycles=100, divergence_bound=1e4)
    env.reset(seed=0)
    compared = 0
    for _ in range(40):
        obs, _, _, _, infos = env.step({"auv_0": np.array([0.3, 0.0, 0.1]), "auv_1": np.array([0.5, 0.0, -0.2])})
        msg = infos["auv_0"]["messages"][1]
        nb = obs["auv_0"][18:26]
        assert nb[7] == msg[0]
        if msg[0] != 1.0:
            assert np.all(nb == 0.0)
            continue
        x, y, psi = infos["auv_0"]["eta"]
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = msg[4] - x, msg[5] - y
        assert nb[0:2] == pytest.approx([(c * dx + s * dy) / 100.0, (-s * dx + c * dy) / 100.0], abs=1e-6)
        assert nb[2:4] == pytest.approx([math.sin(msg[6] - psi), math.cos(msg[6] - psi)], abs=1e-6)
        assert nb[6] == pytest.approx(min(msg[1], 100.0) / 10.0, abs=1e-6)
        true = infos["auv_1"]["eta"][:2] - infos["auv_0"]["eta"][:2]
        true_body = [(c * true[0] + s * true[1]) / 100.0, (-s * true[0] + c * true[1]) / 100.0]
        assert abs(nb[0] - true_body[0]) + abs(nb[1] - true_body[1]) > 1e-3  # not the privileged truth
        compared += 1
    assert compared > 10


# ---------------------------------------------------------------------------------------------- feed-forward
@pytest.mark.parametrize(("scenario", "rel_tol"), [("paper_sinusoid_sin", 0.02)])
def test_theta_ddot_feedforward_matches_the_motion(scenario, rel_tol):
    """The reported theta_ddot (the controllers' feed-forward) is the second derivative of the motion.

    With perfect comms the neighbours' rates are those of the same exchange (the spec's coupled law);
    using the nominal path rate for them instead was 25 % off on the sinusoid, and the rate from before
    the exchange 7-14 % off; what remains (about 1 %) is the O(dt) hold of the neighbours within a step.
    """
    cfg = make_config(scenario=scenario, formation="none", payload_events=())
    sim = FormationSim(cfg, 1)
    sim.reset(seeds=np.array([0]))
    theta_dot, theta_ddot = [], []
    for _ in range(1600):
        out = sim.step(np.zeros((1, 3, 3)))
        theta_dot.append(out["theta_dot"][0, 0])
        theta_ddot.append(out["theta_ddot"][0, 0])
    td, tdd = np.array(theta_dot), np.array(theta_ddot)
    fd = (td[2:] - td[:-2]) / (2 * cfg.dt)
    window = slice(1000, 1590)
    scale = max(np.abs(fd[window]).max(), 1e-12)
    assert np.abs(tdd[1:-1][window] - fd[window]).max() <= rel_tol * scale + 1e-10


@pytest.mark.parametrize(
    ("kw", "graph", "access"),
    [({}, np.ones((3, 3)) - np.eye(3), np.ones(3)),
     ({"comm_graph": "chain", "leader_access": "first"}, _chain(3), np.eye(3)[0])],
    ids=["complete", "chain"],
)
def test_theta_ddot_is_the_derivative_of_eq16_during_the_transient(kw, graph, access):
    """theta_ddot_i = -(gamma + beta_c/eps sech^2(xi_i/eps)) xi_dot_i, xi_dot_i = sum_j a_ij (theta_dot_i -
    theta_dot_j) + a_i0 (theta_dot_i - theta_0_dot) (spec §3.3), from the reported rates, through a
    transient from theta_init="zero" on the circle (on the steady circle every term is 0 and proves nothing).
    """
    env = auv_formation_v0.parallel_env(scenario="paper_circle", theta_init="zero", formation="none",
                                        payload_events=(), max_cycles=100, **kw)
    env.reset(seed=0)
    largest = 0.0
    for _ in range(60):
        _, _, _, _, infos = env.step(_zeros(env))
        rate = np.array([infos[a]["theta_dot"] for a in env.possible_agents])
        xi = np.array([infos[a]["consensus_error"] for a in env.possible_agents])
        xi_dot = graph.sum(1) * rate - graph @ rate + access * (rate - CIRCLE_RATE)
        expected = -(1.0 + 1.5 / 0.5 * (1.0 - np.tanh(xi / 0.5) ** 2)) * xi_dot
        got = np.array([infos[a]["theta_ddot"] for a in env.possible_agents])
        assert np.allclose(got, expected, rtol=1e-9, atol=1e-12)
        largest = max(largest, float(np.abs(expected).max()))
    assert largest > 1.0, "there must be a transient for the check to mean anything"


def test_a_message_carries_the_cosine_and_sine_of_the_heading_it_carries():
    """Each held message's cos_psi, sin_psi are those of its own psi (sent with it, since 0.2.3), not of the
    sender's current heading: delayed, lossy channel, vehicles turning."""
    from auv_formation_env.core.mathfn import sincos

    sim = FormationSim(make_config(n_agents=5, packet_loss=0.3, sound_speed=50.0, init_pos_noise=30.0), 4)
    sim.reset(seeds=np.arange(4, dtype=np.uint64))
    rng = np.random.default_rng(3)
    f_psi, f_cos, f_sin, f_t = (MSG_FIELDS.index(k) for k in ("psi", "cos_psi", "sin_psi", "t_send"))
    stale = checked = 0
    for _ in range(30):
        sim.step(rng.uniform(-1.0, 1.0, (4, 5, 3)))
        table = sim.state.table
        held = np.isfinite(table[..., f_t])
        checked += int(held.sum())
        for psi, c, s in zip(table[held][:, f_psi], table[held][:, f_cos], table[held][:, f_sin], strict=True):
            assert (s, c) == sincos(psi)
        now = sim.state.x.reshape(4, 1, 5, 6)[..., 2]  # (copy, 1, sender) current heading
        stale += int((held & (table[..., f_psi] != now)).sum())
    assert checked > 1000
    assert stale > 0.5 * checked  # the messages' headings really are older than the senders' current ones
