"""Pairwise work that scales (issue 24): the O(N K) neighbour selection of ``core.task.nearest_neighbours``
against the O(N^2) rank count it replaced (kept here as the reference) and NumPy's stable argsort, on random
keys with ties, NaN, invalid slots, infinite distances and K > N - 1, and on a real simulator's tables; the
nearest distance of a large fleet from strips (``core.task.nearest_by_strips``) against all pairs, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env.config import make_config
from auv_formation_env.core.sim import FormationSim
from auv_formation_env.core.task import (
    _INVALID_KEY,
    STRIPS_MIN_AGENTS,
    nearest_by_strips,
    nearest_distances,
    nearest_neighbours,
    neighbour_keys,
)


def _before(a: float, b: float) -> bool:
    """0.4.0's order of neighbour keys: ascending, NaN after everything."""
    if a != a:
        return False
    return b != b or a < b


def rank_count_reference(key: np.ndarray, i: int, k: int) -> list[int]:
    """0.4.0's ``nearest_neighbours`` after its keys: each sender's slot is its rank (how many sort before it)."""
    n = key.shape[0]
    order = [-1] * k
    for j in range(n):
        rank = sum(1 for m in range(n) if _before(key[m], key[j]) or (m < j and not _before(key[j], key[m])))
        if rank < k and j != i:
            order[rank] = j
    return order


def argsort_reference(key: np.ndarray, i: int, k: int) -> list[int]:
    """The same slots from NumPy's stable argsort (NaN last): rank r's sender, -1 for i itself or past N."""
    ranked = [int(j) for j in np.argsort(key, kind="stable")[:k]]
    return [-1 if j == i else j for j in ranked] + [-1] * (k - len(ranked))


def _random_case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """x, table, valid and i with many equal squared distances (an integer grid), NaN and infinite positions."""
    i = int(rng.integers(n))
    x = np.zeros(6 * n)
    x[6 * i:6 * i + 2] = rng.integers(-3, 4, 2)
    table = np.zeros((n, n, 11))
    pos = rng.integers(-3, 4, (n, 2)).astype(float)
    pos[rng.random(n) < 0.1] = np.nan
    pos[rng.random(n) < 0.1] = 1e200  # squared distance inf: ties with i's own key inf, broken by index
    table[i, :, 2:4] = pos
    valid = rng.random((n, n)) < rng.uniform(0.0, 1.0)
    return x, table, valid, i


@pytest.mark.parametrize("n_max", [4, 12, 40])
def test_selection_equals_the_rank_count_and_the_stable_argsort(n_max):
    rng = np.random.default_rng(n_max)
    for _ in range(300):
        n = int(rng.integers(1, n_max + 1))
        k = int(rng.integers(1, n + 4))  # K > N - 1 too
        x, table, valid, i = _random_case(rng, n)
        key = np.empty(n)
        order = np.full(k, 99, dtype=np.int64)
        nearest_neighbours(x, table, valid, i, k, 0, n, key, order)
        keys = np.empty(n)
        neighbour_keys(x, table, valid, i, 0, n, keys)
        got = order.tolist()
        assert got == rank_count_reference(keys, i, k), (n, k, i, keys)
        assert got == argsort_reference(keys, i, k), (n, k, i, keys)


def test_keys_mark_invalid_senders_and_the_agent_itself():
    rng = np.random.default_rng(1)
    x, table, valid, i = _random_case(rng, 9)
    valid[i, :] = False
    valid[i, (i + 1) % 9] = True
    key = np.empty(9)
    neighbour_keys(x, table, valid, i, 0, 9, key)
    assert key[i] == np.inf
    others = [j for j in range(9) if j not in (i, (i + 1) % 9)]
    assert np.all(key[others] == _INVALID_KEY)


def test_selection_on_a_real_fleet_equals_the_rank_count():
    """Every agent's slots on a 48-vehicle simulator's received tables (packet loss, delays, a short range)
    after 12 steps: the selection the kernel ran equals the reference on the same keys."""
    cfg = make_config(n_agents=48, n_neighbors=5, comm_range=60.0, packet_loss=0.3, max_cycles=10**6,
                      terminate_on_collision=False)
    sim = FormationSim(cfg, 2)
    sim.reset(seeds=np.array([4, 5]))
    rng = np.random.default_rng(0)
    for _ in range(12):
        sim.step(rng.uniform(-1, 1, (2, 48, cfg.action_dim)))
    s, k = sim.state, sim.n_obs
    key, order = np.empty(48), np.empty(k, dtype=np.int64)
    for b in range(2):
        for i in range(48):
            nearest_neighbours(s.x[b], s.table[b], s.valid[b], i, k, 0, 48, key, order)
            keys = np.empty(48)
            neighbour_keys(s.x[b], s.table[b], s.valid[b], i, 0, 48, keys)
            assert order.tolist() == rank_count_reference(keys, i, k)
            # the kernel's observation used these slots: a slot's valid flag is set iff it holds a valid sender
            flags = sim.out["default_obs"][b, i, 18 + 7::8]
            held = np.array([j >= 0 and s.valid[b, i, j] for j in order], dtype=np.float32)
            np.testing.assert_array_equal(flags, held)


def test_memoised_received_rate_has_the_bits_of_the_direct_one():
    """``physics.received_rate`` (memo per sender) against ``neighbour_rate`` on repeated thetas, both zeros,
    NaN and inf, in any order, on a path whose rate varies with theta and on a constant-speed one."""
    from auv_formation_env.core.physics import neighbour_rate, received_rate

    rng = np.random.default_rng(7)
    for path in ("sinusoid", "lemniscate", "circle"):
        prm = FormationSim(make_config(path=path), 1).params
        const, kind, speed = prm.const_rate, prm.path_kind, prm.speed
        assert np.isnan(const) == (path != "circle")
        n = 6
        memo = np.full((n, 2, 3), np.nan)
        d8 = np.zeros(8)
        pool = np.array([0.0, -0.0, np.nan, np.inf, 1e-300, -3.5, 2.0, 2.0 + 1e-15, 17.25])
        for theta, j in zip(rng.choice(pool, 400), rng.integers(0, n, 400), strict=True):
            got = received_rate(const, kind, prm.path_prm, speed, float(theta), d8, memo, int(j))
            want = neighbour_rate(const, kind, prm.path_prm, speed, float(theta), d8)
            assert np.array([got]).view(np.int64)[0] == np.array([want]).view(np.int64)[0] or (
                np.isnan(got) and np.isnan(want)), (path, theta, got, want)


def test_consensus_state_is_the_same_with_a_stale_memo():
    """The consensus terms of one copy with the rate memo left by other copies equal those from an empty memo,
    bit for bit (the memo is a cache of a pure function, shared by a chunk's copies)."""
    from auv_formation_env.core.physics import consensus_state

    cfg = make_config(n_agents=24, path="sinusoid", packet_loss=0.3, max_cycles=10**6, terminate_on_collision=False)
    sim = FormationSim(cfg, 3)
    sim.reset(seeds=np.array([1, 2, 3]))
    rng = np.random.default_rng(2)
    for _ in range(9):
        sim.step(rng.uniform(-1, 1, (3, 24, cfg.action_dim)))
    s, w = sim.state, sim.work
    kept = (s.cons.copy(), s.xi.copy(), s.theta_dot.copy(), s.valid.copy(), s.age.copy())
    for b in (2, 0, 1):
        w.rate_memo[...] = np.nan
        consensus_state(sim.params, s, w, b)
        fresh = [a[b].copy() for a in (s.cons, s.xi, s.theta_dot, s.valid, s.age)]
        consensus_state(sim.params, s, w, (b + 1) % 3)  # leaves the memo of another copy
        consensus_state(sim.params, s, w, b)
        for a, f, k in zip((s.cons, s.xi, s.theta_dot, s.valid, s.age), fresh, kept, strict=True):
            assert a[b].tobytes() == f.tobytes() == k[b].tobytes()


def test_degree_rule_sizes_the_consensus_substeps_for_the_graph():
    """``consensus_substeps="degree"``: a ring's 256 vehicles (deg 2 + a_i0) take the sub-steps of three, the
    default keeps the complete graph's count for any graph, a count below the stable one is refused by name."""
    from auv_formation_env.config import consensus_substep_count
    from auv_formation_env.core.consensus import consensus_substeps

    ring = make_config(n_agents=256, comm_graph="ring", consensus_substeps="degree")
    assert consensus_substep_count(ring) == consensus_substeps(3, 0.5, 1.0, 1.5, 0.5) == 3
    assert consensus_substep_count(make_config(n_agents=256, comm_graph="ring")) == 205
    assert FormationSim(ring, 1).params.n_sub_consensus == 3
    chain = make_config(comm_graph="chain", leader_access="first", consensus_substeps="degree")
    assert FormationSim(chain, 1).params.n_sub_consensus == consensus_substeps(2, 0.5, 1.0, 1.5, 0.5)
    assert make_config(n_agents=10, consensus_substeps=8).consensus_substeps == 8
    with pytest.raises(ValueError, match=r"consensus_substeps = 7 is below the 8 RK4 sub-steps.*at least 8"):
        make_config(n_agents=10, consensus_substeps=7)


def test_degree_rule_keeps_a_ring_converging_at_n_256():
    """A 256-vehicle ring on the degree rule (3 sub-steps, not 205) stays stable and its consensus agrees with
    the fine integration: every theta within 1e-3 of the 205-sub-step run's after 40 steps of zero action."""
    runs = []
    for rule in ("degree", "n_agents"):
        cfg = make_config(n_agents=256, comm_graph="ring", comms="perfect", consensus_substeps=rule,
                          theta_init="zero", max_cycles=10**6, terminate_on_collision=False)
        sim = FormationSim(cfg, 1)
        sim.reset(seeds=np.array([3]))
        for _ in range(40):
            sim.step(np.zeros((1, 256, cfg.action_dim)))
        runs.append(sim.state.theta.copy())
    assert np.all(np.isfinite(runs[0]))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-3)


@pytest.mark.parametrize(("n", "graph"), [(6, "ring"), (12, "chain"), (5, "complete")])
def test_unheard_message_rows_stay_laid_out_in_renewed_outputs(n, graph):
    """The compiled task writes only each receiver's span of ``infos["messages"]``: through the vector env (new
    output arrays every step, resets of some copies) the rows of pairs outside the graph are (0, inf, 0 ...)
    and the graph's rows equal a simulator's that never renews its arrays (the ring's few unwritten pairs laid
    out one by one, the chain's many by a fill, the complete graph's two diagonal ends)."""
    from auv_formation_env.core.task import MESSAGE_ROW_UNHEARD
    from auv_formation_env.vector import AUVFormationVectorEnv

    kw = {"n_agents": n, "comm_graph": graph, "max_cycles": 7, "terminate_on_collision": False}
    venv = AUVFormationVectorEnv(num_envs=3, **kw)
    sim = FormationSim(make_config(**kw), 3)
    venv.reset(seed=[0, 1, 2])
    sim.reset(seeds=np.array([0, 1, 2]))
    graph = sim.params.graph
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1, 1, (3, n, 3))
        venv.step(a)
        out = sim.step(a)
        if out["truncated"].any():
            sim.reset(out["truncated"])
        got = venv.sim.out["messages"]
        assert np.array_equal(got[:, ~graph], np.broadcast_to(MESSAGE_ROW_UNHEARD, got[:, ~graph].shape))
        assert np.array_equal(got[:, graph], out["messages"][:, graph])


@pytest.mark.parametrize("seed", range(6))
def test_adjacency_spans_are_the_narrowest_ranges_holding_each_rows_pairs(seed):
    """``graph.adjacency_spans``: row i's True columns all lie in ``range(lo[i], hi[i])``, whose ends are True
    (random matrices, the empty graph, the complete graph without its diagonal, a ring)."""
    from auv_formation_env.core.graph import adjacency_spans, comm_graph_matrix

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    ring = comm_graph_matrix(make_config(n_agents=max(n, 3), comm_graph="ring"))
    for g in (rng.random((n, n)) < rng.uniform(0, 1), np.zeros((n, n), bool), ~np.eye(n, dtype=bool), ring):
        lo, hi = adjacency_spans(g)
        for i in range(g.shape[0]):
            cols = np.nonzero(g[i])[0]
            if cols.size == 0:
                assert lo[i] == hi[i] == 0
            else:
                assert (lo[i], hi[i]) == (cols[0], cols[-1] + 1)
    lo, hi = adjacency_spans(ring)
    assert np.all(hi[1:-1] - lo[1:-1] == 3) and hi[0] - lo[0] == hi[-1] - lo[-1] == max(n, 3) - 1  # 2 rows wrap


def all_pairs_nearest(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """min over j != i of |p_i - p_j| by its definition: NumPy's squares (x ** 2 is x * x) of the differences
    p_i - p_j, summed x first, the least square's root; NaN sticks."""
    d2 = (px[:, None] - px[None, :]) ** 2 + (py[:, None] - py[None, :]) ** 2
    np.fill_diagonal(d2, np.inf)
    return np.sqrt(d2.min(axis=1))


def _fleets(rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Positions (m) that stress the strips: spread, clustered, on a line, on a lattice (ties, points on strip
    edges), coincident pairs, a far outlier, huge coordinates with close vehicles, a wedge formation."""
    fleets = []
    for n in (STRIPS_MIN_AGENTS, STRIPS_MIN_AGENTS + 1, 64, 100, 256, 257):
        fleets.append((f"uniform {n}", rng.uniform(-500.0, 500.0, n), rng.uniform(-500.0, 500.0, n)))
    centres = rng.uniform(-5e4, 5e4, (4, 2))
    pick = rng.integers(0, 4, 200)
    fleets.append(("clusters", centres[pick, 0] + rng.normal(0, 2, 200), centres[pick, 1] + rng.normal(0, 2, 200)))
    fleets.append(("line", np.sort(rng.uniform(0.0, 3000.0, 128)), np.full(128, 7.5)))
    lattice = np.arange(144, dtype=float)
    fleets.append(("lattice", 15.0 * (lattice % 12), 15.0 * (lattice // 12)))
    px, py = rng.uniform(-100.0, 100.0, 64), rng.uniform(-100.0, 100.0, 64)
    px[10], py[10] = px[20], py[20]  # two vehicles at one point: distance 0
    fleets.append(("coincident pair", px, py))
    px, py = rng.uniform(-100.0, 100.0, 64), rng.uniform(-100.0, 100.0, 64)
    px[0], py[0] = 9e8, -9e8
    fleets.append(("far outlier", px, py))
    fleets.append(("huge coordinates", 9.9e8 + rng.uniform(0.0, 50.0, 80), -9.9e8 + rng.uniform(0.0, 50.0, 80)))
    side = np.arange(1, 129)
    fleets.append(("wedge", np.concatenate([-15.0 * side, [0.0], -15.0 * side[:127]]),
                   np.concatenate([15.0 * side, [0.0], -15.0 * side[:127]])))
    return fleets


def test_nearest_distance_from_strips_has_the_bits_of_all_pairs():
    rng = np.random.default_rng(24)
    for name, px, py in _fleets(rng):
        n = px.shape[0]
        positions = np.ascontiguousarray(px), np.ascontiguousarray(py)
        cells = np.full(4 * n + 1, -1, dtype=np.int64)
        squares = np.full(n, -1.0)
        assert nearest_by_strips(*positions, n, cells, squares), name  # the strips ran (they apply to each fleet)
        nearest = np.full(n, -1.0)
        nearest_distances(*positions, n, cells, nearest)
        want = all_pairs_nearest(*positions)
        np.testing.assert_array_equal(nearest, want, err_msg=name)
        np.testing.assert_array_equal(np.sqrt(squares), want, err_msg=name)


@pytest.mark.parametrize("case", ["nan", "inf", "beyond the plant bound", "one point"])
def test_nearest_distance_falls_back_to_all_pairs_where_strips_do_not_apply(case):
    rng = np.random.default_rng(7)
    n = 64
    px, py = rng.uniform(-100.0, 100.0, n), rng.uniform(-100.0, 100.0, n)
    if case == "nan":
        px[5] = np.nan
    elif case == "inf":
        py[9] = -np.inf
    elif case == "beyond the plant bound":
        px[3] = 2e9
    else:
        px[:], py[:] = 12.5, -3.0
    cells, squares = np.zeros(4 * n + 1, dtype=np.int64), np.full(n, -1.0)
    assert not nearest_by_strips(px, py, n, cells, squares)
    np.testing.assert_array_equal(squares, np.full(n, -1.0))  # untouched
    nearest = np.full(n, -1.0)
    nearest_distances(px, py, n, cells, nearest)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(nearest, all_pairs_nearest(px, py))  # NaN for all with a NaN, as NumPy


@pytest.mark.parametrize("batch", [1, 3])
def test_a_large_fleets_min_distance_is_the_all_pairs_minimum(batch):
    """Through the step kernel (single and batched, each copy's strips in its chunk's scratch): ``min_distance``
    and ``collision`` of a fleet of 64 on a ring are the all-pairs minimum of its positions, step after step."""
    cfg = make_config(n_agents=64, comm_graph="ring", consensus_substeps="degree", formation_spacing=4.0,
                      init_pos_noise=3.0, terminate_on_collision=False)
    sim = FormationSim(cfg, batch)
    out = sim.reset(seeds=np.arange(batch, dtype=np.uint64))
    rng = np.random.default_rng(0)
    for _ in range(20):
        for b in range(batch):
            x = sim.state.x[b]
            want = all_pairs_nearest(x[0::6].copy(), x[1::6].copy())
            np.testing.assert_array_equal(out["min_distance"][b], want)
            np.testing.assert_array_equal(out["collision"][b], want < cfg.safety_radius)
        out = sim.step(rng.uniform(-1.0, 1.0, (batch, 64, cfg.action_dim)))
