"""The PettingZoo layer's one-pass action check (issue 24): ``env._stack_actions`` takes the common case, an exact
dict of the agents' real-number arrays, in one pass, and everything else through ``env._checked_actions``. Both
must give the same array, or the same error, for every input. And the benchmark's layer floor, the least env over
the same simulator, steps it as the env does."""

from __future__ import annotations

import collections

import numpy as np
import pytest
from auv_formation_env.scripts import benchmark

from auv_formation_env import auv_formation_v0
from auv_formation_env.auv_formation.auv_formation import REAL_DTYPES, REAL_KINDS, agent_values


class _Subclass(np.ndarray):
    """An ndarray subclass: check_real judges it (the one pass takes plain ndarrays only)."""


class _BadDtype:
    """An object whose dtype cannot be read."""

    @property
    def dtype(self) -> np.dtype:
        raise RuntimeError("no dtype here")


def _rows(n: int, dtype: object = np.float32) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(n)
    return {f"auv_{i}": rng.uniform(-1, 1, 3).astype(dtype) for i in range(n)}


def _with(actions: dict, agent: str, value: object) -> dict:
    return {**actions, agent: value}


def _cases() -> list[tuple[str, object]]:
    good = _rows(3)
    big_endian = {a: v.astype(">f8") for a, v in good.items()}
    return [
        ("float32", good),
        ("float64", _rows(3, np.float64)),
        ("int", {a: np.array([1, 0, -1]) for a in good}),
        ("uint8", {a: np.array([1, 0, 2], dtype=np.uint8) for a in good}),
        ("float16", _rows(3, np.float16)),
        ("big_endian", big_endian),
        ("lists", {a: v.tolist() for a, v in good.items()}),
        ("masked", _with(good, "auv_1", np.ma.array([0.1, 0.2, 0.3], mask=[0, 1, 0]))),
        ("subclass", _with(good, "auv_0", np.array([0.1, 0.2, 0.3]).view(_Subclass))),
        ("scalar", _with(good, "auv_2", np.float32(0.5))),
        ("all_scalars", {a: np.float64(0.5) for a in good}),
        ("ordered_dict", collections.OrderedDict(good)),
        ("reversed_keys", dict(reversed(list(good.items())))),
        ("huge_finite", {a: np.full(3, 1e308) for a in good}),  # the sum overflows; every action is finite
        ("nan", _with(good, "auv_1", np.array([0.0, np.nan, 0.0], np.float32))),
        ("inf", _with(good, "auv_2", np.array([np.inf, 0.0, 0.0]))),
        ("bool", _with(good, "auv_1", np.array([True, False, True]))),
        ("strings", _with(good, "auv_0", np.array(["1.0", "0", "0"]))),
        ("object", _with(good, "auv_1", np.array([0.1, 0.0, 0.0], dtype=object))),
        ("complex", _with(good, "auv_2", np.array([0.1, 0.0, 0.0], dtype=complex))),
        ("all_row_vectors", {a: v[None] for a, v in good.items()}),  # (1, 3) each: (N, 1, A) together
        ("all_short", {a: v[:2] for a, v in good.items()}),
        ("ragged", _with(good, "auv_0", np.zeros(4))),
        ("missing", {"auv_0": good["auv_0"], "auv_2": good["auv_2"]}),
        ("extra", _with(good, "auv_3", np.zeros(3))),
        ("misspelt", {"auv_0": good["auv_0"], "auv_1": good["auv_1"], "auv2": good["auv_2"]}),
        ("not_a_dict", list(good.values())),
        ("none_value", _with(good, "auv_1", None)),
        ("unreadable_dtype", _with(good, "auv_1", _BadDtype())),
    ]


def _outcome(env: object, actions: object) -> tuple[str, object]:
    """What ``env.step(actions)`` gives (the error, or the observations), and whether a refusal left the
    simulator's state as it was."""
    before = env._sim.state.x.copy()
    try:
        obs = env.step(actions)[0]
    except Exception as exc:  # noqa: BLE001 - the outcome compared is the exception itself
        assert np.array_equal(env._sim.state.x, before), "a refused step changed the state"
        return "raised", (type(exc), str(exc))
    return "returned", np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize(("name", "actions"), _cases(), ids=[c[0] for c in _cases()])
def test_one_pass_gives_what_every_check_in_turn_gives(name: str, actions: object) -> None:
    """The step with the one pass (its finiteness checked by the core) against the same step with every check in
    turn (``_checked_actions``, finiteness included): the same error, or the same observations."""
    fast, checked = (auv_formation_v0.parallel_env(n_agents=3) for _ in range(2))
    checked._stack_actions = checked._checked_actions
    for env in (fast, checked):
        env.reset(seed=0)
    (kind, value), (kind_c, value_c) = _outcome(fast, actions), _outcome(checked, actions)
    assert kind == kind_c, (value, value_c)
    if kind == "raised":
        assert value == value_c
    else:
        assert np.array_equal(value, value_c)
    if name in ("nan", "inf"):
        assert kind == "raised" and "non-finite (NaN or inf) action for auv_" in value[1]


def test_the_one_pass_leaves_finiteness_to_the_core() -> None:
    """The one pass returns a NaN action as it is: the step kernel refuses it (``core.sim.NonFiniteActions``)."""
    env = auv_formation_v0.parallel_env(n_agents=3)
    env.reset(seed=0)
    out = env._stack_actions(_with(_rows(3), "auv_1", np.array([0.0, np.nan, 0.0])))
    assert out.shape == (1, 3, 3) and np.isnan(out[0, 1, 1])


def test_a_defaultdict_missing_an_agent_is_refused_and_left_as_it_was() -> None:
    env = auv_formation_v0.parallel_env(n_agents=3)
    env.reset(seed=0)
    actions = collections.defaultdict(lambda: np.zeros(3), {"auv_0": np.zeros(3), "auv_1": np.zeros(3),
                                                             "auv_x": np.zeros(3)})
    with pytest.raises(ValueError, match=r"missing for agent\(s\) \['auv_2'\]"):
        env.step(actions)
    assert sorted(actions) == ["auv_0", "auv_1", "auv_x"]  # the lookup inserted nothing


def test_the_stacked_actions_never_alias_the_callers_arrays() -> None:
    env = auv_formation_v0.parallel_env(n_agents=3)
    env.reset(seed=0)
    actions = _rows(3, np.float64)
    out = env._stack_actions(actions)
    assert not any(np.shares_memory(out, v) for v in actions.values())
    np.testing.assert_array_equal(out[0], np.stack(list(actions.values())))


@pytest.mark.parametrize("n", [1, 2, 5])
def test_agent_values_is_a_tuple_in_the_agents_order_at_every_fleet_size(n: int) -> None:
    agents = [f"auv_{i}" for i in range(n)]
    values = agent_values(agents)
    d = {a: i for i, a in enumerate(reversed(agents))}
    assert values(d) == tuple(d[a] for a in agents)
    with pytest.raises(KeyError):
        values({})


def test_the_one_pass_dtypes_are_the_real_kinds_in_the_machines_byte_order() -> None:
    assert {d.kind for d in REAL_DTYPES} == set(REAL_KINDS) and all(d.isnative for d in REAL_DTYPES)
    for dtype in (np.float16, np.float32, np.float64, np.longdouble, np.int8, np.int64, np.uint8, np.uint64):
        assert np.dtype(dtype) in REAL_DTYPES, dtype
    for dtype in (bool, complex, object, "U3", "S3", "datetime64[s]", "timedelta64[s]", np.dtype("f8").newbyteorder()):
        assert np.dtype(dtype) not in REAL_DTYPES, dtype


def test_every_fleet_size_steps_through_the_one_pass_path_like_the_checked_one() -> None:
    for n in (1, 10):
        env, twin = (auv_formation_v0.parallel_env(n_agents=n, max_cycles=20) for _ in range(2))
        for e in (env, twin):
            e.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(5):
            actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.possible_agents}
            fast = env.step(actions)
            twin._stack_actions = twin._checked_actions  # the same env, with every check in turn
            slow = twin.step(actions)
            for a in env.possible_agents:
                np.testing.assert_array_equal(fast[0][a], slow[0][a])
                assert fast[1][a] == slow[1][a]


def test_the_layer_floor_is_a_least_env_stepping_the_same_simulator_under_the_same_actions() -> None:
    """The floor's loop hands the simulator the actions an env would (the same trajectory as ``env.step``)."""
    env, twin = (auv_formation_v0.parallel_env(n_agents=3, max_cycles=50) for _ in range(2))
    for e in (env, twin):
        e.reset(seed=5)
    pool = [_rows(3), {a: -v for a, v in _rows(3).items()}]
    benchmark.layer_floor_loop(env._sim, env.possible_agents, pool)(4)
    for k in range(4):
        twin.step(pool[k % 2])
    np.testing.assert_array_equal(env._sim.out["obs"], twin._sim.out["obs"])
    np.testing.assert_array_equal(env.state(), twin.state())
