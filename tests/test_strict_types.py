"""Strict types: only real numeric actions and poses (parallel, AEC, vector and centralised envs), reset options
checked like config keywords, an unusable ``--out`` as one line with exit 2 for every subcommand, flat infos
from the centralised wrapper, and ``leaderboard --help`` naming ``policy.pt``."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import random_actions
from test_bad_input import _assert_same_future, _twins

from auv_formation_env import auv_formation_v0, cli
from auv_formation_env.vector import AUVFormationVectorEnv

BAD_ROWS = [
    ("complex", np.array([0.1 + 1j, 0.0, 0.0]), "complex"),
    ("complex_real", np.array([0.1, 0.0, 0.0], dtype=complex), "complex"),
    ("bool", np.array([True, False, True]), "bool"),
    ("datetime64", np.array(["2024-01-01"] * 3, dtype="datetime64[D]"), "datetime64"),
    ("timedelta64", np.array([1, 2, 3], dtype="timedelta64[s]"), "timedelta64"),
    ("str_numbers", np.array(["1.0", "0", "0"]), "<U3"),
    ("object", np.array([0.1, 0.0, 0.0], dtype=object), "object"),
    ("list_with_bool", [True, 0.0, 0.0], "bool"),
    ("list_of_str", ["0.1", "0", "0"], "str"),
    ("python_complex", [0.1j, 0.0, 0.0], "complex"),
    ("none", None, "NoneType"),
]


@pytest.mark.parametrize(("name", "row", "fragment"), BAD_ROWS, ids=[b[0] for b in BAD_ROWS])
def test_parallel_env_rejects_non_real_actions_and_changes_nothing(name, row, fragment):
    env, twin = _twins()
    actions = {**random_actions(env, np.random.default_rng(1)), "auv_1": row}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning either: an error, not a conversion
        with pytest.raises(ValueError) as info:
            env.step(actions)
    message = str(info.value)
    assert "auv_1" in message and fragment in message and "real numbers" in message, message
    _assert_same_future(env, twin)


@pytest.mark.parametrize(("name", "row", "fragment"), BAD_ROWS[:7], ids=[b[0] for b in BAD_ROWS[:7]])
def test_aec_env_rejects_non_real_actions_at_their_turn(name, row, fragment):
    env, twin = (auv_formation_v0.env(max_cycles=10) for _ in range(2))
    for e in (env, twin):
        e.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers") as info:
        env.step(row)  # the first agent's turn: refused now, nothing stored
    assert fragment in str(info.value) and "auv_0" in str(info.value)
    assert env.agent_selection == "auv_0"
    for _ in range(len(env.possible_agents)):
        env.step(np.full(3, 0.3))
        twin.step(np.full(3, 0.3))
    assert np.array_equal(env.observe("auv_1"), twin.observe("auv_1"))


def test_aec_env_refuses_a_nan_action_at_its_turn():
    env = auv_formation_v0.env(max_cycles=10)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="auv_0"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    env.step(np.zeros(3))
    assert env.agent_selection == "auv_1"


@pytest.mark.parametrize("dtype", [complex, bool, "datetime64[s]", "U4", object])
def test_vector_env_rejects_non_real_actions_and_changes_nothing(dtype):
    venvs = [AUVFormationVectorEnv(num_envs=3, max_cycles=20) for _ in range(2)]
    for v in venvs:
        v.reset(seed=4)
    bad = np.zeros(venvs[0].action_shape).astype(dtype)
    with pytest.raises(ValueError, match="real numbers"):
        venvs[0].step(bad)
    a = np.full(venvs[0].action_shape, 0.2)
    assert np.array_equal(venvs[0].step(a)[0], venvs[1].step(a)[0])


def test_real_dtypes_still_accepted_and_equal():
    env, twin = _twins()
    for dtype in (np.float32, np.float16, np.int8, np.uint8, np.int64):
        a = {name: np.zeros(3, dtype=dtype) for name in env.agents}
        b = {name: np.zeros(3) for name in env.agents}
        assert np.array_equal(env.step(a)[0]["auv_0"], twin.step(b)[0]["auv_0"])
    env.step({name: [0, 0.0, 0] for name in env.agents})  # lists of Python ints and floats


def test_centralised_env_rejects_non_real_actions_and_has_flat_infos():
    pytest.importorskip("stable_baselines3")
    from auv_formation_env.agents.centralized import CentralizedAUVFormationEnv

    env = CentralizedAUVFormationEnv(max_cycles=10)
    _, info = env.reset(seed=0)
    for bad in (np.zeros(9, dtype=bool), np.zeros(9, dtype=complex), np.array(["0"] * 9)):
        with pytest.raises(ValueError, match="real numbers"):
            env.step(bad)
    _, _, _, _, info = env.step(np.zeros(9))
    assert not any(isinstance(v, dict) for v in info.values())
    assert {"reward_tracking", "reward_collision"} <= set(info)
    with pytest.raises(ValueError, match="did you mean 'eta'"):
        env.reset(options={"etta": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="bool"):
        env.reset(options={"eta": np.zeros((3, 3), dtype=bool)})


BAD_POSES = [
    ("bool_array", np.zeros((3, 3), dtype=bool), "bool"),
    ("bool_lists", [[True, False, True]] * 3, "bool"),
    ("complex", np.zeros((3, 3), dtype=complex), "complex"),
    ("strings", np.full((3, 3), "1.0"), "<U3"),
    ("dict_with_bool", {"auv_0": [0, 0, 0], "auv_1": [True, 0, 0], "auv_2": [0, 0, 0]}, "bool"),
]


@pytest.mark.parametrize(("name", "value", "fragment"), BAD_POSES, ids=[b[0] for b in BAD_POSES])
@pytest.mark.parametrize("key", ["eta", "nu"])
def test_non_real_poses_rejected_and_state_unchanged(key, name, value, fragment):
    env, twin = _twins()
    with pytest.raises(ValueError) as info:
        env.reset(seed=5, options={key: value})
    assert key in str(info.value) and fragment in str(info.value)
    _assert_same_future(env, twin)


@pytest.mark.parametrize(("options", "fragment"), [
    ({"etaa": np.zeros((3, 3))}, "did you mean 'eta'"),
    ({"seed": 3}, "'eta', 'nu'"),
    ({"options": {"eta": np.zeros((3, 3))}}, "nested"),
])
def test_unknown_reset_options_rejected_and_state_unchanged(options, fragment):
    env, twin = _twins()
    with pytest.raises(ValueError, match="unknown reset option") as info:
        env.reset(seed=5, options=options)
    assert fragment in str(info.value)
    _assert_same_future(env, twin)


def test_pettingzoo_api_test_probe_is_quiet(capsys):
    env = auv_formation_v0.env(max_cycles=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0, options={"options": 1})  # what pettingzoo.test.api_test passes
    captured = capsys.readouterr()
    assert "ignoring" not in captured.out + captured.err


SUBCOMMANDS_WITH_OUT = sorted(cli.OUT_KINDS)


@pytest.mark.parametrize("cmd", SUBCOMMANDS_WITH_OUT)
@pytest.mark.parametrize("out", ["/dev/null/x", "/dev/null/x/y.json"])
def test_unusable_out_is_one_line_and_exit_2(cmd, out, capsys):
    assert cli.main([cmd, "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "/dev/null" in err and "Traceback" not in err, err


def test_benchmark_train_out_checked_too(capsys):
    assert cli.main(["benchmark", "--train", "--out=/dev/null/x"]) == 2
    assert "/dev/null" in capsys.readouterr().err


def test_out_that_is_a_folder_where_a_file_is_needed(tmp_path, capsys):
    assert cli.main(["reward-report", "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_leaderboard_help_names_policy_pt(capsys):
    assert cli.main(["leaderboard", "--help"]) == 0
    assert "policy.pt" in capsys.readouterr().out
