"""The compiled core's contracts: plain-Python parity, transactional steps, copies, a user task, the info
schema, env-level input errors and the numba cache's invalidation."""

from __future__ import annotations

import copy
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.core import jit
from auv_formation_env.core.info import INFO_FIELDS, PRIVILEGED_FIELDS, PUBLIC_FIELDS
from auv_formation_env.core.sim import FormationSim, Task
from auv_formation_env.vector import AUVFormationVectorEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]
_TRACE = """
import json, sys
import numpy as np
from auv_formation_env import auv_formation_v0
env = auv_formation_v0.parallel_env(path="sinusoid", current="gauss_markov", packet_loss=0.3, max_cycles=30)
obs, infos = env.reset(seed=5)
rng = np.random.default_rng(0)
rows = []
while env.agents:
    obs, rew, _, _, infos = env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})
    rows.append([float(x) for a in env.possible_agents for x in (*infos[a]["eta"], rew[a], *obs[a][:20])])
json.dump(rows, sys.stdout)
"""


def _trace(disable_jit: bool) -> np.ndarray:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", _TRACE], capture_output=True, text=True, env=env, check=True,
                         cwd=ROOT, timeout=600)
    return np.array(json.loads(out.stdout))


def test_plain_python_runs_the_same_code():
    """NUMBA_DISABLE_JIT=1 (debugging, coverage) runs the one implementation uncompiled: same episode."""
    compiled, plain = _trace(False), _trace(True)
    assert compiled.shape == plain.shape == (30, 3 * 24)
    np.testing.assert_allclose(plain, compiled, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------- transactions
class Boom(RuntimeError):
    pass


class _FailOnce:
    """A reward_fn that raises (or returns garbage) on its n-th call and works otherwise."""

    def __init__(self, at: int, mode: str) -> None:
        self.at, self.mode, self.calls = at, mode, 0

    def __call__(self, terms: dict) -> np.ndarray:
        self.calls += 1
        out = -terms["cost_tracking"]
        if self.calls == self.at:
            if self.mode == "raise":
                raise Boom("user reward failed")
            return out[..., :1] if self.mode == "shape" else out * np.nan
        return out


@pytest.mark.parametrize("mode", ["raise", "shape", "nan"])
def test_failing_reward_fn_leaves_the_parallel_env_unchanged(mode):
    good = auv_formation_v0.parallel_env(reward_fn=_FailOnce(0, mode), max_cycles=20)
    bad = auv_formation_v0.parallel_env(reward_fn=_FailOnce(3, mode), max_cycles=20)
    acts = {a: np.array([0.3, -0.2, 0.1]) for a in good.possible_agents}
    for env in (good, bad):
        env.reset(seed=2)
        env.step(acts)
    with pytest.raises((Boom, ValueError)):
        bad.step(acts)  # its 3rd reward_fn call (reset = 1st)
    for _ in range(3):
        a, b = good.step(acts), bad.step(acts)
        for agent in good.possible_agents:
            np.testing.assert_array_equal(a[0][agent], b[0][agent])
            assert a[1][agent] == b[1][agent]
            np.testing.assert_array_equal(a[4][agent]["eta"], b[4][agent]["eta"])


def test_failing_reward_fn_leaves_the_aec_and_vector_envs_unchanged():
    aec_good = auv_formation_v0.env(reward_fn=_FailOnce(0, "raise"), max_cycles=20)
    aec_bad = auv_formation_v0.env(reward_fn=_FailOnce(3, "raise"), max_cycles=20)
    for env in (aec_good, aec_bad):
        env.reset(seed=1)
        for _ in env.possible_agents:  # one full cycle: the parallel step runs after the last agent
            env.step(np.zeros(3))
    with pytest.raises(Boom):
        for _ in aec_bad.possible_agents:
            aec_bad.step(np.zeros(3))
    np.testing.assert_array_equal(aec_good.unwrapped._sim.state.x, aec_bad.unwrapped._sim.state.x)
    v_good = AUVFormationVectorEnv(num_envs=4, reward_fn=_FailOnce(0, "raise"), max_cycles=20)
    v_bad = AUVFormationVectorEnv(num_envs=4, reward_fn=_FailOnce(2, "raise"), max_cycles=20)
    for venv in (v_good, v_bad):
        venv.reset(seed=3)
    with pytest.raises(Boom):
        v_bad.step(np.zeros(v_bad.action_shape))
    a, b = v_good.step(np.full(v_good.action_shape, 0.2)), v_bad.step(np.full(v_bad.action_shape, 0.2))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[4]["eta"], b[4]["eta"])


# ---------------------------------------------------------------------------------------------- copies
def test_copy_is_independent_of_the_original():
    env = auv_formation_v0.parallel_env(max_cycles=20)
    env.reset(seed=0)
    twin = copy.copy(env)
    before = twin._sim.state.x.copy()
    env.step({a: np.ones(3) for a in env.possible_agents})
    np.testing.assert_array_equal(twin._sim.state.x, before)
    out = twin.step({a: np.ones(3) for a in twin.possible_agents})
    np.testing.assert_array_equal(out[4]["auv_0"]["eta"], env._sim.out["eta"][0, 0])


# ---------------------------------------------------------------------------------------------- user task
class HalfReward(Task):
    """A user task: the built-in layer, then its own reward (no simulator edit)."""

    compiled = False

    def evaluate(self, sim: FormationSim) -> None:
        sim.default_task()
        sim.outputs.reward[...] = 0.5 * sim.outputs.terms.sum(axis=-1)


def test_a_user_task_replaces_the_task_layer():
    cfg = auv_formation_v0.parallel_env().config
    plain, user = FormationSim(cfg, 2), FormationSim(cfg, 2, task=HalfReward())
    seeds = np.array([4, 5], dtype=np.uint64)
    plain.reset(seeds=seeds)
    user.reset(seeds=seeds)
    for _ in range(3):
        a, b = plain.step(np.full((2, 3, 3), 0.1)), user.step(np.full((2, 3, 3), 0.1))
        np.testing.assert_array_equal(a["obs"], b["obs"])
        np.testing.assert_allclose(b["reward"], 0.5 * a["reward"], rtol=1e-12)


# ---------------------------------------------------------------------------------------------- info schema
def test_infos_follow_the_one_schema_and_privileged_truth_is_opt_in():
    assert set(PUBLIC_FIELDS) | set(PRIVILEGED_FIELDS) == {f.name for f in INFO_FIELDS}
    public = auv_formation_v0.parallel_env(leader_access="first", max_cycles=5)
    private = auv_formation_v0.parallel_env(leader_access="first", max_cycles=5, privileged_info=True)
    _, infos = public.reset(seed=0)
    _, pinfos = private.reset(seed=0)
    for a in public.possible_agents:
        assert set(infos[a]) == set(PUBLIC_FIELDS)
        assert set(pinfos[a]) == set(PUBLIC_FIELDS) | set(PRIVILEGED_FIELDS)
    assert infos["auv_0"]["leader_access"] and not infos["auv_1"]["leader_access"]
    assert infos["auv_0"]["leader_theta"] == pinfos["auv_0"]["truth_theta_leader"]
    assert infos["auv_1"]["leader_theta"] == 0.0 and infos["auv_1"]["leader_theta_dot"] == 0.0
    assert infos["auv_0"]["leader_theta_dot"] == pytest.approx(1.0 / (100.0 * 2 * np.pi / 625.0))
    venv = AUVFormationVectorEnv(num_envs=2, max_cycles=5)
    _, vinfos = venv.reset(seed=0)
    assert set(vinfos) == set(PUBLIC_FIELDS) | {"terminated", "truncated", "diverged", "nonfinite"}


def test_vector_env_views_when_copy_is_off():
    fresh, views = AUVFormationVectorEnv(num_envs=2), AUVFormationVectorEnv(num_envs=2, copy=False)
    o1, i1 = fresh.reset(seed=0)
    o2, i2 = views.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    kept = o2.copy()
    fresh.step(np.ones(fresh.action_shape))
    views.step(np.ones(views.action_shape))
    assert not np.array_equal(o2, kept)  # a view: overwritten by the next step, as documented
    np.testing.assert_array_equal(o1, kept)  # a fresh array stays


# ---------------------------------------------------------------------------------------------- env-level errors
@pytest.mark.parametrize(("seed", "exc", "fragment"), [(2**64, ValueError, "2**64 - 1"), (-1, ValueError, "seed"),
                                                       (1.5, TypeError, "integer"), (True, TypeError, "integer")])
def test_bad_seeds_are_named(seed, exc, fragment):
    env = auv_formation_v0.parallel_env()
    with pytest.raises(exc, match=fragment.replace("*", r"\*")):
        env.reset(seed=seed)
    with pytest.raises(exc):
        AUVFormationVectorEnv(num_envs=2).reset(seed=seed)


def test_largest_seed_is_accepted():
    obs, _ = auv_formation_v0.parallel_env().reset(seed=2**64 - 1)
    assert np.all(np.isfinite(obs["auv_0"]))


def test_calls_out_of_order_and_wrong_action_containers_are_named():
    env = auv_formation_v0.parallel_env()
    with pytest.raises(RuntimeError, match="before reset"):
        env.state()
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(3) for a in env.possible_agents})
    env.reset(seed=0)
    with pytest.raises(TypeError, match="dict"):
        env.step(None)
    with pytest.raises(TypeError, match="dict"):
        env.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="did you mean 'auv_1'"):
        env.step({"auv_0": np.zeros(3), "auv_l": np.zeros(3), "auv_2": np.zeros(3)})
    with pytest.raises(KeyError, match=r"unknown agent 'auv_l'.*did you mean 'auv_\d'"):
        env.action_space("auv_l")


# ---------------------------------------------------------------------------------------------- cache
def test_stale_cache_is_dropped_when_a_source_changes(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    (cache / "a.f-1.py311.nbi").write_text("index")
    assert jit.invalidate_stale_cache(tmp_path)  # no stamp yet: dropped, then stamped
    (cache / "a.f-1.py311.nbi").write_text("index")
    assert not jit.invalidate_stale_cache(tmp_path)  # unchanged sources: kept
    assert (cache / "a.f-1.py311.nbi").exists()
    (tmp_path / "b.py").write_text("y = 2\n")  # another file of the package changed
    assert jit.invalidate_stale_cache(tmp_path)
    assert not (cache / "a.f-1.py311.nbi").exists()


# ---------------------------------------------------------------------------------------------- units
def test_nearest_neighbours_is_a_stable_sort_with_invalid_and_nan_last():
    """The neighbour selection of ``task.nearest_neighbours`` against Python's stable sort: valid senders by
    squared distance (NaN positions after everything), then the ones without a valid message, ties by index,
    the agent itself never a neighbour, slots beyond the other vehicles -1."""
    from auv_formation_env.core.task import nearest_neighbours

    rng = np.random.default_rng(3)
    for _ in range(400):
        n = int(rng.integers(1, 7))
        k, i = int(rng.integers(1, n + 3)), int(rng.integers(n))
        x = np.zeros(6 * n)
        x[6 * i:6 * i + 2] = rng.integers(-2, 3, 2)
        table = np.zeros((n, n, 9))
        pos = rng.integers(-2, 3, (n, 2)).astype(float)  # integer grid: many equal distances
        pos[rng.random(n) < 0.15] = np.nan
        table[i, :, 2:4] = pos
        valid = rng.random((n, n)) < 0.6
        order = np.full(k, 99, dtype=np.int64)
        nearest_neighbours(x, table, valid, i, k, 0, n, np.empty(n), order)

        own = x[6 * i:6 * i + 2]
        dist = [np.inf if j == i else (np.sum((pos[j] - own) ** 2) if valid[i, j] else 1e200) for j in range(n)]
        ranked = sorted(range(n), key=lambda j: (bool(np.isnan(dist[j])), 0.0 if np.isnan(dist[j]) else dist[j]))[:k]
        expect = [j if j != i else -1 for j in ranked] + [-1] * (k - len(ranked))
        assert order.tolist() == expect, (n, k, i)


@pytest.mark.parametrize(("n", "copies"), [(3, 8), (3, 1), (10, 4), (10, 16), (1, 5), (40, 1)])
def test_errors_of_many_copies_match_each_copy_alone_bit_for_bit(n, copies):
    """``task.errors`` over C copies at once (component first: the copies innermost where C >= n, else each copy's
    agents, contiguous for a copy alone) against a plain-Python reference of its definition, per copy: the same
    floats, NaN and inf positions included (a formation sum runs over j in order, its own term 0.0 included)."""
    import math

    from auv_formation_env.core.paths import wrap
    from auv_formation_env.core.task import errors

    rng = np.random.default_rng(n * 100 + copies)
    x = rng.normal(0.0, 20.0, (copies, 6 * n))
    ref = rng.normal(0.0, 20.0, (copies, n, 9))
    x[rng.random((copies, 6 * n)) < 0.03] = np.nan
    x[rng.random((copies, 6 * n)) < 0.02] = np.inf
    out = [np.full(copies * n, -7.0) for _ in range(4)]
    collision = np.zeros(copies * n, dtype=bool)
    errors(x.reshape(-1), ref.reshape(-1), n, 4.0, np.empty(6 * copies * n + 4 * n + 1), *out, collision)
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf in the reference, as in the core
        for c in range(copies):
            px, py = x[c, 0::6], x[c, 1::6]
            ex, ey = px - ref[c, :, 0], py - ref[c, :, 1]
            for i in range(n):
                r = c * n + i
                total = 0.0
                for j in range(n):
                    total += math.sqrt((ex[i] - ex[j]) ** 2 + (ey[i] - ey[j]) ** 2)
                nearest = np.inf
                for j in range(n):
                    d2 = (px[i] - px[j]) ** 2 + (py[i] - py[j]) ** 2
                    nearest = nearest if j == i or d2 >= nearest or nearest != nearest else d2
                want = (math.sqrt(ex[i] ** 2 + ey[i] ** 2), wrap(x[c, 6 * i + 2] - ref[c, i, 2]),
                        total / (n - 1) if n > 1 else 0.0, math.sqrt(nearest))
                for got, value in zip(out, want, strict=True):
                    assert np.array_equal(got[r], value, equal_nan=True), (c, i, got[r], value)
                assert collision[r] == (math.sqrt(nearest) < 4.0)


def test_chunk_size_gives_every_thread_two_chunks_and_prefers_long_chunks():
    from auv_formation_env.core.chunks import CHUNK_SIZES, MIN_CHUNKS_PER_THREAD, chunk_size

    assert chunk_size(1, 1) == chunk_size(63, 2) == min(CHUNK_SIZES)
    assert chunk_size(1024, 2) == chunk_size(256, 2) == max(CHUNK_SIZES)
    assert chunk_size(255, 2) == 32 and chunk_size(1024, 16) == 32 and chunk_size(2048, 16) == 64
    for b in (1, 17, 100, 1000, 4096, 10_000):
        for threads in (1, 2, 16):
            size = chunk_size(b, threads)
            assert size in CHUNK_SIZES
            if size != min(CHUNK_SIZES):  # that many full chunks
                assert b // size >= MIN_CHUNKS_PER_THREAD * threads
            longer = [s for s in CHUNK_SIZES if s > size]
            assert all(b // s < MIN_CHUNKS_PER_THREAD * threads for s in longer)


def test_chunk_rows_is_the_flat_view_of_a_chunks_rows_compiled_and_in_python():
    """``chunks.chunk_rows`` (the kernels' flat views of a chunk's rows, without numba's reshape helper) reads and
    writes exactly the rows lo..hi-1 of a C-contiguous (B, ...) array, like ``a[lo:hi].reshape(-1)``."""
    import numba

    from auv_formation_env.core.chunks import _chunk_rows_py, chunk_rows

    @numba.njit
    def mark(a, lo, hi, out):
        v = chunk_rows(a, lo, hi)
        for i in range(v.shape[0]):
            out[i] = v[i]
            v[i] = -v[i] - 1.0

    for shape, lo, hi in (((7, 3), 2, 5), ((5, 3, 4), 0, 5), ((4, 18), 3, 4), ((6, 2), 4, 4)):
        a = np.arange(np.prod(shape), dtype=float).reshape(shape)
        expected, rows = a[lo:hi].reshape(-1).copy(), a.copy()
        out = np.full(expected.size, np.nan)
        mark(a, lo, hi, out)
        np.testing.assert_array_equal(out, expected)
        rows[lo:hi] = -rows[lo:hi] - 1.0  # the writes went through to those rows, and nowhere else
        np.testing.assert_array_equal(a, rows)
        view = _chunk_rows_py(a, lo, hi)  # the NUMBA_DISABLE_JIT form
        assert view.base is not None and np.array_equal(view, a[lo:hi].reshape(-1))


@pytest.mark.parametrize("values", [[np.nan], [np.inf], [-np.inf], [1e308, -1e308, 5e-324, -0.0],
                                    [np.finfo(float).max]])
def test_finite_actions_flags_exactly_the_nan_and_infinite_entries(values):
    from auv_formation_env.core.physics import finite_actions

    a = np.zeros((5, 3, 3))
    for k, v in enumerate(values):
        a.reshape(-1)[7 * k + 3] = v
    assert bool(finite_actions(a)) == bool(np.isfinite(a).all())


@pytest.mark.parametrize("renew", [False, True])
@pytest.mark.parametrize("batch", [1, 3, 70])  # 70: the thread pool's kernel
def test_the_core_refuses_a_non_finite_action_before_any_change(batch, renew):
    """``FormationSim.step`` refuses a NaN or inf anywhere in the batch (``NonFiniteActions``, naming each
    (copy, agent)): every state and output array as before, the same arrays in use, and the next good step the
    one a twin that never saw the bad actions takes."""
    from auv_formation_env.core.sim import NonFiniteActions

    cfg = auv_formation_v0.parallel_env().config
    sim, twin = FormationSim(cfg, batch), FormationSim(cfg, batch)
    sim.reset(seeds=np.arange(batch, dtype=np.uint64))
    twin.reset(seeds=np.arange(batch, dtype=np.uint64))
    state, outputs, obs = sim.state.snapshot(), sim.outputs.snapshot(), sim.out["obs"]
    bad = np.zeros((batch, 3, cfg.action_dim))
    bad[batch - 1, 2, 0], bad[0, 1, cfg.action_dim - 1] = np.nan, -np.inf
    with pytest.raises(NonFiniteActions, match="non-finite") as info:
        sim.step(bad, renew_outputs=renew)
    assert info.value.where.tolist() == [[0, 1], [batch - 1, 2]]
    for before, now in ((state, sim.state), (outputs, sim.outputs)):
        for name, value in before._asdict().items():
            assert np.array_equal(getattr(now, name), value, equal_nan=True), name
    assert sim.out["obs"] is obs
    good = np.random.default_rng(0).uniform(-1, 1, bad.shape)
    a, b = sim.step(good, renew_outputs=renew), twin.step(good, renew_outputs=renew)
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in ("obs", "reward", "info", "messages"))
