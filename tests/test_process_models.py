"""The env, the vector env and the SB3 adapter in forked children (after the parent used them), in several
threads at once, and under spawn and forkserver: for real, each with a timeout (a killed worker fails the
test at once through ``BrokenProcessPool``; nothing waits forever). See ``docs/reliability.md``."""

from __future__ import annotations

import multiprocessing as mp
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.core import jit
from auv_formation_env.core.sim import PARALLEL_MIN_BATCH, FormationSim
from auv_formation_env.vector import AUVFormationVectorEnv

TIMEOUT_S = 240.0  # per pool (children load the compiled core from the cache: seconds)
METHODS = [m for m in ("fork", "forkserver", "spawn") if m in mp.get_all_start_methods()]


def single_episode(seed: int, steps: int = 30) -> np.ndarray:
    """Observations of a seeded single-env episode under seeded random actions, stacked (steps + 1, N, D)."""
    env = auv_formation_v0.parallel_env(max_cycles=steps)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trace = [np.stack([obs[a] for a in env.possible_agents])]
    while env.agents:
        obs, *_ = env.step({a: rng.uniform(-1.0, 1.0, 3) for a in env.agents})
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
    return np.stack(trace)


def batched_episode(seed: int, batch: int = PARALLEL_MIN_BATCH, steps: int = 8) -> np.ndarray:
    """Observations of a vector env on the thread pool (B = PARALLEL_MIN_BATCH), (steps + 1, B, N, D)."""
    venv = AUVFormationVectorEnv(num_envs=batch, max_cycles=50)
    rng = np.random.default_rng(seed)
    obs, _ = venv.reset(seed=seed)
    trace = [obs]
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
        trace.append(obs)
    return np.stack(trace)


def both(seed: int) -> tuple[np.ndarray, np.ndarray]:
    return single_episode(seed), batched_episode(seed)


def sb3_steps(seed: int) -> np.ndarray:
    from auv_formation_env.agents.vec_env import AUVFormationSB3VecEnv

    ad = AUVFormationSB3VecEnv(2, max_cycles=20)
    ad.seed(seed)
    obs = [ad.reset()]
    for _ in range(5):
        obs.append(ad.step(np.zeros((ad.num_envs, 3), dtype=np.float32))[0])
    return np.stack(obs)


def _in_pool(method: str, fn, seeds: list[int]) -> list:
    """``fn(seed)`` for each seed on a pool of 2 workers started by ``method``. A worker that has not answered
    within ``TIMEOUT_S`` of the pool's start fails the test, naming the method and the seed, and the pool's
    workers are killed: leaving a ``with ProcessPoolExecutor`` block waits for every worker, forever for a
    hung one."""
    pool = ProcessPoolExecutor(2, mp_context=mp.get_context(method))
    deadline = time.monotonic() + TIMEOUT_S
    try:
        futures = [pool.submit(fn, s) for s in seeds]
        results = []
        for seed, future in zip(seeds, futures, strict=True):
            try:
                results.append(future.result(timeout=max(deadline - time.monotonic(), 0.0)))
            except TimeoutError:
                pytest.fail(f"a {method!r} worker hung: no result for seed {seed} within {TIMEOUT_S:g} s")
        return results
    finally:
        _stop(pool)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Shut ``pool`` down, killing its workers first if any is still busy (hung)."""
    workers = list((pool._processes or {}).values())  # noqa: SLF001 - the executor has no public kill
    busy = any(w.is_alive() for w in workers) and bool(pool._pending_work_items)  # noqa: SLF001
    if busy:
        for w in workers:
            w.kill()
    pool.shutdown(wait=not busy, cancel_futures=True)
    for w in workers:
        w.join(10.0)


def _sleep(seconds: int) -> int:
    time.sleep(seconds)
    return seconds


def test_a_hung_worker_fails_the_test_instead_of_hanging_it(monkeypatch):
    method = "fork" if "fork" in METHODS else METHODS[0]
    monkeypatch.setattr(sys.modules[__name__], "TIMEOUT_S", 3.0)
    start = time.monotonic()
    with pytest.raises(pytest.fail.Exception, match=rf"a '{method}' worker hung: no result for seed 600"):
        _in_pool(method, _sleep, [0, 600])
    assert time.monotonic() - start < 60.0  # not the 600 s the worker sleeps


@pytest.mark.parametrize("method", METHODS)
def test_workers_after_the_parent_used_single_and_batched_envs(method):
    expected = {s: both(s) for s in (3, 4)}  # the parent has now used the serial kernels and the thread pool
    results = _in_pool(method, both, [3, 4])
    for seed, (single, batched) in zip((3, 4), results, strict=True):
        assert np.array_equal(single, expected[seed][0])
        assert np.array_equal(batched, expected[seed][1])


def test_forked_child_of_an_openmp_parent_steps_batched_envs_serially():
    if "fork" not in METHODS:
        pytest.skip("no fork on this platform")
    batched_episode(0)  # starts numba's thread pool in this process
    flags = _in_pool("fork", _child_pool_state, [0])[0]
    gnu = jit._gnu_openmp_started()
    assert flags == {"pool_usable": not gnu, "serial": True if gnu else False}


def _child_pool_state(_: int) -> dict[str, bool]:
    sim = FormationSim(auv_formation_v0.parallel_env().config, PARALLEL_MIN_BATCH)
    return {"pool_usable": jit.pool_usable(), "serial": sim._serial_now()}


def test_sb3_adapter_in_forked_workers():
    pytest.importorskip("stable_baselines3")
    if "fork" not in METHODS:
        pytest.skip("no fork on this platform")
    expected = sb3_steps(7)
    assert np.array_equal(_in_pool("fork", sb3_steps, [7])[0], expected)


def test_supersuit_concat_vec_envs_with_forked_workers():
    ss = pytest.importorskip("supersuit")
    if "fork" not in METHODS:
        pytest.skip("no fork on this platform")
    both(0)  # the PettingZoo SB3 tutorial's pattern after the parent used an env

    def make():
        return ss.pettingzoo_env_to_vec_env_v1(auv_formation_v0.parallel_env(max_cycles=20))

    box: dict[str, object] = {}

    def run() -> None:
        venv = ss.concat_vec_envs_v1(make(), 2, num_cpus=2, base_class="gymnasium")
        try:
            obs, _ = venv.reset(seed=0)
            for _ in range(25):  # past max_cycles: the workers' auto-reset runs too
                obs, *_ = venv.step(np.zeros((venv.num_envs, 3), dtype=np.float32))
            box["obs"] = obs
        finally:
            venv.close()

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(TIMEOUT_S)
    assert not worker.is_alive(), "SuperSuit's forked workers hung"
    assert "obs" in box and np.all(np.isfinite(box["obs"]))


@pytest.mark.parametrize("kind", ["single", "batched"])
def test_threads_each_stepping_their_own_env_match_serial(kind):
    episode = single_episode if kind == "single" else batched_episode
    seeds = list(range(4))
    serial = [episode(s) for s in seeds]
    results: dict[int, np.ndarray] = {}
    errors: list[BaseException] = []

    def work(seed: int) -> None:
        try:
            results[seed] = episode(seed)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s,), daemon=True) for s in seeds]
    for t in threads:
        t.start()
    for t in threads:
        t.join(TIMEOUT_S)
    assert not any(t.is_alive() for t in threads), "a thread hung"
    assert not errors, errors
    for s in seeds:
        assert np.array_equal(results[s], serial[s])


def test_a_single_env_starts_no_threading_layer():
    code = ("from auv_formation_env import auv_formation_v0\n"
            "import numpy as np, numba.np.ufunc.parallel as p\n"
            "e = auv_formation_v0.parallel_env(); e.reset(seed=0)\n"
            "e.step({a: np.zeros(3) for a in e.agents})\n"
            "print(p._is_initialized)\n")
    import subprocess

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_serial_and_pooled_kernels_give_the_same_bits():
    cfg = auv_formation_v0.parallel_env(current="gauss_markov", payload_random_mass=20.0).config
    sims = [FormationSim(cfg, PARALLEL_MIN_BATCH) for _ in range(2)]
    sims[1].serial = True  # the same simulator on the calling thread (as in a forked child of an OpenMP parent)
    rng = np.random.default_rng(0)
    seeds = np.arange(PARALLEL_MIN_BATCH, dtype=np.uint64)
    outs = [sim.reset(seeds=seeds) for sim in sims]
    for _ in range(10):
        a = rng.uniform(-1.0, 1.0, (PARALLEL_MIN_BATCH, cfg.n_agents, cfg.action_dim))
        outs = [{k: np.array(v) for k, v in sim.step(a).items() if k != "terms"} for sim in sims]
        for k in outs[0]:
            assert np.array_equal(outs[0][k], outs[1][k], equal_nan=True), k


def test_a_batched_env_steps_on_the_callers_numba_thread_count():
    """``numba.set_num_threads(k)`` before a batched env's first reset and step holds through them (until 0.6.5
    the first batched kernel of each calling thread reset the count to the whole pool), and the numbers do not
    depend on it: the chunks are fixed when the simulator is built (``core.chunks``)."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs a numba pool of at least 2 threads")
    results: dict[int, tuple[int, np.ndarray]] = {}

    def run(threads: int) -> None:  # on a thread of its own: numba's count is per calling thread
        numba.set_num_threads(threads)
        venv = AUVFormationVectorEnv(num_envs=PARALLEL_MIN_BATCH, max_cycles=50)
        venv.reset(seed=3)
        rng = np.random.default_rng(3)
        for _ in range(5):
            obs, *_ = venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
        results[threads] = (numba.get_num_threads(), obs)

    for threads in (1, 2):
        worker = threading.Thread(target=run, args=(threads,))
        worker.start()
        worker.join(TIMEOUT_S)
        assert threads in results, f"the env on {threads} thread(s) did not finish"
    assert [results[k][0] for k in (1, 2)] == [1, 2]
    np.testing.assert_array_equal(results[1][1], results[2][1])
