"""Configuration validation: every field rejects a wrong type and an out-of-range value with a message that names
the field and what is allowed; misspelt names get the closest valid spelling; checks that combine fields
(payload mass, consensus sub-steps, channel buffers, plant RK4 step) fail fast with the reason; every accepted
configuration gives finite observations from ``reset``; a rejected call changes nothing."""

from __future__ import annotations

import dataclasses
import math
import re
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from auv_formation_env import auv_formation_v0
from auv_formation_env import config as C
from auv_formation_env.config import SCENARIOS, EnvConfig, make_config
from auv_formation_env.core.consensus import consensus_substeps, steady_lag
from auv_formation_env.core.vehicle import VehicleParams
from auv_formation_env.leaderboard import scenarios as leaderboard

FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig))

# field: (wrong type, fragments of its message), (out of range, exception, fragments of its message).
# A value given as a zero-argument lambda is built inside pytest.raises (VehicleParams validates itself).
# Booleans have no range: their second case is a truthy int, also a TypeError.
CASES: dict[str, tuple] = {
    "n_agents": ((2.5, ["integer", "[1, 256]"]), (0, ValueError, ["[1, 256]"])),
    "dt": (("0.5", ["real number", "(0.0, 10.0]"]), (11.0, ValueError, ["(0.0, 10.0]"])),
    "substeps": ((2.0, ["integer", "[1, 1000]"]), (1001, ValueError, ["[1, 1000]"])),
    "max_cycles": ((10.0, ["integer", "[1, 1000000000]"]), (0, ValueError, ["[1, 1000000000]"])),
    "scenario": ((["default"], ["paper_circle", "str"]), ("paper_circel", ValueError, ["did you mean 'paper_circle'"])),
    "path": ((3, ["circle", "lemniscate", "Path"]), ("circel", ValueError, ["did you mean 'circle'"])),
    "path_scale": (("100", ["real number"]), (0.0, ValueError, ["[0.001, 10000000.0]", "m"])),
    "path_wavelength": ((True, ["real number"]), (-1.0, ValueError, ["[0.001, 10000000.0]"])),
    "line_heading": ((None, ["real number", "[-1000.0, 1000.0]"]), (1e4, ValueError, ["[-1000.0, 1000.0] rad"])),
    "leader_speed": (("1", ["real number"]), (0.0, ValueError, ["(0.0, 10.0] m/s"])),
    "formation": ((5, ["wedge", "(3, 2)"]), ("wegde", ValueError, ["did you mean 'wedge'"])),
    "formation_spacing": (("15", ["real number"]), (0.0, ValueError, ["(0.0, 10000000.0]"])),
    "consensus_gamma": (("1", ["real number"]), (-1.0, ValueError, ["[0.0, 10000.0]"])),
    "consensus_beta": (([1.5], ["real number"]), (1e5, ValueError, ["[0.0, 10000.0]"])),
    "consensus_eps": ((True, ["real number"]), (0.0, ValueError, ["[1e-09, 10000.0]"])),
    "leader_access": ((5, ["'all', 'first'", "3 bools"]), ((False, False, False), ValueError, ["at least one"])),
    "theta_init": ((0, ["'steady'", "'zero'"]), ("stedy", ValueError, ["did you mean 'steady'"])),
    "consensus_range": (("50", ["real number"]), (0.0, ValueError, ["(0.0, inf]"])),
    "consensus_substeps": ((2.5, ["'n_agents', 'degree'", "an int"]),
                           ("degre", ValueError, ["did you mean 'degree'"])),
    "comms": ((None, ["'acoustic'", "'perfect'"]), ("acustic", ValueError, ["did you mean 'acoustic'"])),
    "comm_period": (("1", ["real number"]), (0.0, ValueError, ["[0.001, 10000.0] s"])),
    "comm_range": (("1000", ["real number"]), (-1.0, ValueError, ["(0.0, inf] m"])),
    "comm_range_rule": ((1, ["'distance'", "'theta'"]), ("distanse", ValueError, ["did you mean 'distance'"])),
    "comm_graph": ((7, ["'ring'", "3 x 3"]), ("rign", ValueError, ["did you mean 'ring'"])),
    "sound_speed": (("1500", ["real number"]), (0.0, ValueError, ["(0.0, 100000.0] m/s"])),
    "modem_latency": (("0.1", ["real number"]), (-0.1, ValueError, ["[0.0, 1000.0] s"])),
    "packet_loss": (("0.1", ["real number"]), (1.0, ValueError, ["[0.0, 0.999999]"])),
    "packet_loss_model": ((0, ["'constant'", "'distance'"]), ("distanse", ValueError, ["did you mean 'distance'"])),
    "message_timeout": (("10", ["real number"]), (math.inf, ValueError, ["(0.0, 1000000.0] s"])),
    "comm_stagger": (("yes", ["bool"]), (1, TypeError, ["bool"])),
    "vehicle": (({"m": 3.0}, ["VehicleParams"]), (lambda: VehicleParams(Xuu=35.4), ValueError, ["Xuu", "< 0"])),
    "actuator_limits": (("False", ["bool"]), (0, TypeError, ["bool"])),
    "tau_max": ((("250", 250, 500), ["3 real numbers", "(0, 1e+06]"]), ((250, -1.0, 500), ValueError, ["> 0"])),
    "tau_min": (("abc", ["3 real numbers"]), ((-125, 250, -500), ValueError, ["< 0"])),
    "action_mode": ((1, ["'force'", "'thrust_yaw'"]), ("thrust", ValueError, ["did you mean 'thrust_yaw'"])),
    "current": ((1, ["'gauss_markov'"]), ("gaussmarkov", ValueError, ["did you mean 'gauss_markov'"])),
    "current_speed": (("0.2", ["real number"]), (11.0, ValueError, ["[0.0, 10.0] m/s"])),
    "current_direction": (("north", ["real number"]), (1e4, ValueError, ["[-1000.0, 1000.0] rad", "None"])),
    "current_sigma": (("0.05", ["real number"]), (-0.1, ValueError, ["[0.0, 10.0] m/s"])),
    "current_tau": (("300", ["real number"]), (0.0, ValueError, ["(0.0, 1000000000.0] s"])),
    "payload_events": ((5, ["(time s, agent index, delta mass kg)"]), (((10.0, 5, 20.0),), ValueError,
                                                                         ["agent in [0, 2]"])),
    "payload_random_mass": (("10", ["real number"]), (-1.0, ValueError, ["[0.0, 10000.0] kg"])),
    "init_eta": (("origin", ["shape (3, 3)", "real numbers"]), (((0, 0, 0),), ValueError, ["(3, 3)"])),
    "init_nu": (([["a", "b", "c"]] * 3, ["real numbers"]), (((100.0, 0, 0),) * 3, ValueError, ["(u m/s", "<="])),
    "init_pos_noise": (("10", ["real number"]), (-1.0, ValueError, ["[0.0, 1000000.0] m"])),
    "init_heading_noise": (("0.5", ["real number"]), (4.0, ValueError, ["[0.0, 3.14159", "rad"])),
    "init_speed": (("1", ["real number"]), (11.0, ValueError, ["[-10.0, 10.0] m/s"])),
    "init_speed_noise": (("0.2", ["real number"]), (11.0, ValueError, ["[0.0, 10.0] m/s"])),
    "n_neighbors": ((2.0, ["integer", "[0, 256]"]), (-1, ValueError, ["[0, 256]"])),
    "reward_weights": (("", ["mapping", "tracking"]), ({"tracking": -1.0}, ValueError, ["[0, 1e+06]"])),
    "tracking_scale": (("10", ["real number"]), (0.0, ValueError, ["(0.0, 10000000.0] m"])),
    "formation_scale": (("10", ["real number"]), (0.0, ValueError, ["(0.0, 10000000.0] m"])),
    "reward_fn": ((3, ["callable", "one positional argument"]), (lambda: (lambda: 0.0), ValueError,
                                                                  ["one positional argument"])),
    "safety_radius": (("3", ["real number"]), (-1.0, ValueError, ["[0.0, 1000000.0] m"])),
    "terminate_on_collision": (("no", ["bool"]), (1, TypeError, ["bool"])),
    "divergence_bound": (("500", ["real number"]), (0.0, ValueError, ["(0.0, inf] m"])),
    "render_mode": ((1, ["'rgb_array'", "None"]), ("rgb", ValueError, ["did you mean 'rgb_array'"])),
    "render_size": ((512.0, ["integer", "[64, 4096]"]), (32, ValueError, ["[64, 4096]"])),
    "render_fps": ((10.0, ["integer", "[1, 240]"]), (0, ValueError, ["[1, 240]"])),
    "privileged_info": (("yes", ["bool"]), (1, TypeError, ["bool"])),
    "render_camera": ((3, ["'path'", "'fleet'"]), ("pth", ValueError, ["did you mean 'path'"])),
}


def _build(value):
    return value() if callable(value) and getattr(value, "__name__", "") == "<lambda>" else value


def _raises(kw: dict, exc: type, fragments: list[str]) -> str:
    with pytest.raises(exc) as info:
        make_config(**{k: _build(v) for k, v in kw.items()})
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


def test_every_field_has_cases():
    assert set(CASES) == set(FIELDS)


@pytest.mark.parametrize("name", FIELDS)
def test_wrong_type_is_a_type_error_naming_field_and_allowed_values(name):
    value, fragments = CASES[name][0]
    _raises({name: value}, TypeError, [name, "must be", *fragments])


@pytest.mark.parametrize("name", FIELDS)
def test_out_of_range_names_field_and_allowed_values(name):
    value, exc, fragments = CASES[name][1]
    field_name = "VehicleParams." if name == "vehicle" else name  # VehicleParams names its own field
    _raises({name: value}, exc, [field_name, *fragments])


@pytest.mark.parametrize(("kw", "exc", "fragment"), [
    ({"m": 0.0}, ValueError, "> 0 (kg)"), ({"L": "4"}, TypeError, "> 0 (m)"), ({"Iz": True}, TypeError, "or None"),
    ({"Xuu": 1.0}, ValueError, "< 0"), ({"Yvv": 0.0}, ValueError, "< 0"), ({"Nrr": math.nan}, ValueError, "< 0"),
    ({"Nur": 3560.0}, ValueError, "<= 0"), ({"Yuv": 1.0}, ValueError, "<= 0"),
    ({"Nvv": math.inf}, ValueError, "finite"),
    ({"payload_gyration_radius": -1.0}, ValueError, ">= 0"), ({"Xudot": 3000.0}, ValueError, "m11 = m - Xudot"),
    ({"Yur": np.bool_(True)}, TypeError, "real number"),
])
def test_vehicle_params_name_the_field_and_the_sign_the_model_needs(kw, exc, fragment):
    with pytest.raises(exc) as info:
        VehicleParams(**kw)
    assert fragment in str(info.value) and next(iter(kw)) in str(info.value)


@pytest.mark.parametrize("value", [np.int64(4), np.int32(4)])
def test_numpy_integers_are_integers_and_stored_as_int(value):
    cfg = make_config(n_agents=value, n_neighbors=np.int64(2))
    assert cfg.n_agents == 4 and type(cfg.n_agents) is int and type(cfg.n_neighbors) is int


def test_numpy_bools_are_bools_and_stored_as_bool():
    cfg = make_config(terminate_on_collision=np.False_, comm_stagger=np.True_, actuator_limits=np.True_)
    assert cfg.terminate_on_collision is False and cfg.comm_stagger is True


@pytest.mark.parametrize(("kw", "fragment"), [
    ({"payload_events": ((np.float64(5.0), np.int64(1), np.float32(20.0)),)}, None),
    ({"payload_events": ((5.0, True, 20.0),)}, "agent index"),
    ({"payload_events": ((5.0, 1.0, 20.0),)}, "agent index"),
    ({"payload_events": ((math.nan, 1, 20.0),)}, "time >= 0"),
    ({"payload_events": ((-1.0, 1, 20.0),)}, "time >= 0"),
    ({"payload_events": ((1.0, 1, math.inf),)}, "delta mass"),
    ({"payload_events": (1.0, 1, 20.0)}, "triples"),
    ({"payload_events": ((1.0, 0, 1.0),) * 1001}, "at most 1000"),
])
def test_payload_event_entries_are_typed(kw, fragment):
    if fragment is None:
        assert make_config(**kw).payload_events[0][1] == 1
    else:
        with pytest.raises((TypeError, ValueError), match=re.escape(fragment)) as info:
            make_config(**kw)
        assert "payload_events" in str(info.value)


@pytest.mark.parametrize("given", [{"tracking": 3.0}, (("tracking", 3.0),), [["tracking", 3.0]]])
def test_reward_weights_given_as_a_mapping_or_pairs_keep_the_other_defaults(given):
    assert make_config(reward_weights=given).weights == {**C.DEFAULT_REWARD_WEIGHTS, "tracking": 3.0}


def test_reward_weight_named_twice_is_rejected():
    _raises({"reward_weights": (("tracking", 1.0), ("tracking", 2.0))}, ValueError, ["reward_weights", "tracking"])


# ---------------------------------------------------------------------------------------------- spelling
@pytest.mark.parametrize(("kw", "suggestion"), [
    ({"path": "circel"}, "'circle'"), ({"path": "Circle"}, "'circle'"), ({"formation": "diamnd"}, "'diamond'"),
    ({"comms": "perfekt"}, "'perfect'"), ({"current": "constnat"}, "'constant'"), ({"scenario": "paper_sinus"},
                                                                                   "'paper_sinusoid'"),
    ({"reward_weights": {"trackng": 1.0}}, "'tracking'"), ({"leader_access": "firts"}, "'first'"),
])
def test_misspelt_names_suggest_the_closest_valid_spelling(kw, suggestion):
    message = _raises(kw, ValueError, ["did you mean", suggestion])
    assert next(iter(kw)) in message


def test_unknown_keyword_lists_the_closest_matches_before_all_allowed():
    with pytest.raises(TypeError) as info:
        make_config(packetloss=0.2, comm_rnage=3.0, zzzzzz=1)
    message = str(info.value)
    assert "['comm_rnage', 'packetloss', 'zzzzzz']" in message
    assert message.index("did you mean 'comm_range'") < message.index("allowed:")
    assert message.index("did you mean 'packet_loss'") < message.index("allowed:")
    assert all(name in message[message.index("allowed:"):] for name in FIELDS)


@pytest.mark.parametrize("base", ["abc", {"n_agents": 3}, 3, SCENARIOS["default"]])
def test_make_config_rejects_a_base_that_is_not_an_env_config(base):
    with pytest.raises(TypeError, match=r"config .*must be an auv_formation_env\.config\.EnvConfig"):
        make_config(base=base, n_agents=2)


def test_scenario_must_be_a_known_str():
    _raises({"scenario": ["default"]}, TypeError, ["scenario", "list"])
    _raises({"scenario": None}, TypeError, ["scenario", "'default'"])


@pytest.mark.parametrize("kw", [{"consensus_eps": 1e-8}, {"leader_access": 5}, {"path": "circel"},
                                {"n_agents": 256, "comm_period": 1e-3}])
def test_the_vector_env_rejects_the_same_way(kw):
    from auv_formation_env.vector import AUVFormationVectorEnv

    with pytest.raises((TypeError, ValueError)) as direct:
        make_config(**kw)
    with pytest.raises(type(direct.value)) as vector:
        AUVFormationVectorEnv(num_envs=2, **kw)
    assert str(vector.value) == str(direct.value)


# ---------------------------------------------------------------------------------------------- payload mass
M, M11, M22 = VehicleParams().m, VehicleParams().m11, VehicleParams().m22


@pytest.mark.parametrize(("events", "random_mass", "ok"), [
    (((10.0, 0, -(M - 1.0)),), 0.0, True),
    (((10.0, 0, -M),), 0.0, False),
    (((10.0, 0, 500.0), (20.0, 0, -(M + 400.0))), 0.0, True),  # the gain comes first: the sum stays positive
    (((10.0, 0, -(M + 400.0)), (20.0, 0, 500.0)), 0.0, False),  # the same events in the other order
    (((10.0, 0, -(M - 1.0)), (10.0, 1, -(M - 1.0))), 0.0, True),  # two agents, each above the floor
    (((10.0, 0, -1200.0), (20.0, 0, -1200.0)), 0.0, False),  # cumulative on one agent
    ((), M - 1.0, True),
    ((), M, False),
    (((10.0, 2, -1000.0),), 1300.0, False),  # an event plus the random draw at worst
])
def test_total_mass_stays_positive_through_every_payload_event(events, random_mass, ok):
    kw = {"payload_events": events, "payload_random_mass": random_mass}
    if ok:
        make_config(**kw)
    else:
        _raises(kw, ValueError, ["payload_events", "payload_random_mass", "m + dm must stay > 0"])


def test_payload_yaw_inertia_stays_positive():
    vehicle = VehicleParams(payload_gyration_radius=20.0)  # m33 + dm r_p^2 > 0  <=>  dm > -9.58 kg
    make_config(vehicle=vehicle, payload_events=((1.0, 0, -9.0),), dt=0.1)  # a light yaw inertia is fast
    _raises({"vehicle": vehicle, "payload_events": ((1.0, 0, -10.0),)}, ValueError, ["m33 + dm r_p^2"])


def test_payload_mass_range_sums_events_per_agent_in_time_order():
    cfg = make_config(payload_events=((30.0, 0, -50.0), (10.0, 0, 20.0), (20.0, 1, 70.0)), payload_random_mass=5.0)
    assert C.payload_mass_range(cfg) == (-30.0 - 5.0, 70.0 + 5.0)


# ---------------------------------------------------------------------------------------------- consensus cost
def _fails_fast(kw: dict, seconds: float = 10.0) -> BaseException:
    """make_config(**kw) must raise within ``seconds`` (run in a daemon thread so a hang fails the test)."""
    box: dict[str, BaseException] = {}

    def target() -> None:
        try:
            make_config(**kw)
        except BaseException as exc:  # noqa: BLE001 - the test inspects whatever was raised
            box["exc"] = exc

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), f"make_config({kw}) did not return within {seconds} s"
    assert "exc" in box, f"make_config({kw}) was accepted"
    return box["exc"]


def _suggested(message: str, field_name: str) -> float:
    match = re.search(rf"{field_name} to at (?:least|most) ([0-9.e+-]+)", message)
    assert match, f"no suggestion for {field_name} in {message!r}"
    return float(match.group(1))


@pytest.mark.parametrize("eps", [1e-8, 1e-6, 2e-5])
def test_tiny_consensus_eps_fails_fast_and_says_how_far_to_raise_it(eps):
    exc = _fails_fast({"consensus_eps": eps})
    message = str(exc)
    assert isinstance(exc, ValueError) and "limit 10000" in message and "RK4 sub-steps" in message
    fixed = _suggested(message, "consensus_eps")
    assert eps < fixed
    assert C.consensus_substep_count(make_config(consensus_eps=fixed)) <= C.MAX_CONSENSUS_SUBSTEPS
    assert consensus_substeps(3, 0.5, 1.0, 1.5, fixed * 0.9) > C.MAX_CONSENSUS_SUBSTEPS  # and not far above it


@pytest.mark.parametrize("eps", [1e-300, 5e-324])
def test_eps_so_small_that_one_over_eps_overflows_is_out_of_range(eps):
    exc = _fails_fast({"consensus_eps": eps})
    assert isinstance(exc, ValueError) and "consensus_eps" in str(exc)


def test_a_stiff_linear_gain_names_every_lever_and_each_one_works():
    kw = {"consensus_gamma": 1e4, "n_agents": 100}
    message = str(_fails_fast(kw))
    for field_name in ("consensus_gamma", "dt"):
        make_config(**{**kw, field_name: _suggested(message, field_name)})
    assert "consensus_eps to at least" not in message  # raising eps alone cannot fix the linear gain


@pytest.mark.parametrize(("kw", "fragment"), [
    ({"consensus_gamma": 0.0, "consensus_beta": 0.0}, "must not both be 0"),
    ({"consensus_gamma": 0.0, "consensus_beta": 0.5}, "fall behind"),
    ({"consensus_gamma": 1e-308, "path_scale": 1e-3}, "fall behind"),  # found by the property test: NaN from reset
    ({"consensus_gamma": 1e-5, "consensus_beta": 0.5, "path": "sinusoid"}, "limit 10000"),
])
def test_consensus_gains_must_let_the_followers_keep_up(kw, fragment):
    _raises(kw, ValueError, ["consensus_gamma", "consensus_beta", fragment])


def test_steady_lag_bound_brackets_the_solved_lag():
    for gamma, beta, eps, rate in [(1.0, 1.5, 0.5, 0.9947), (0.0, 2.0, 0.1, 1.0), (0.1, 0.5, 0.5, 3.0)]:
        bound = C.steady_lag_bound(gamma, beta, eps, rate)
        xi = steady_lag(rate, gamma, beta, eps)
        assert gamma * xi + beta * np.tanh(xi / eps) == pytest.approx(rate)
        assert xi <= bound + 1e-12


def test_zero_linear_gain_with_enough_switching_gain_is_fine():
    env = auv_formation_v0.parallel_env(consensus_gamma=0.0, consensus_beta=1.5, max_cycles=3)
    obs, _ = env.reset(seed=0)
    assert all(np.all(np.isfinite(o)) for o in obs.values())


# ---------------------------------------------------------------------------------------------- channel buffer
@pytest.mark.parametrize("kw", [
    {"n_agents": 256, "comm_period": 1e-3},
    {"n_agents": 64, "comm_period": 1e-3, "comm_range": 1e4},
    {"sound_speed": 1e-300},
    {"comm_range": 1e300, "comm_range_rule": "distance"},
    {"n_agents": 256, "modem_latency": 1e3, "comm_period": 1.0},
])
def test_channel_buffers_are_bounded_with_the_fields_named(kw):
    exc = _fails_fast(kw)
    message = str(exc)
    assert isinstance(exc, ValueError)
    for fragment in ("MiB", "limit 64 MiB", "n_agents", "comm_period", "sound_speed", "modem_latency"):
        assert fragment in message


def test_buffer_depth_follows_the_channel_formula():
    cfg = make_config(comm_range=3000.0, sound_speed=1500.0, modem_latency=0.5, comm_period=0.5)
    assert C.message_buffer_depth(cfg) == math.ceil((3000.0 / 1500.0 + 0.5) / 0.5) + 1
    assert C.message_buffer_depth(make_config(comm_range=math.inf, comm_period=1.0)) == math.ceil(5000 / 1500 + 0.1) + 1
    assert C.message_buffer_depth(make_config(comms="perfect")) == 1


def test_perfect_comms_need_no_buffer_even_with_extreme_acoustic_fields():
    make_config(comms="perfect", n_agents=256, comm_period=1e-3, sound_speed=1e-3)


def test_message_timeout_must_be_finite_and_cover_one_control_period():
    _raises({"message_timeout": math.inf}, ValueError, ["message_timeout", "1000000.0"])
    _raises({"message_timeout": 0.2, "dt": 0.5}, ValueError, ["message_timeout", "dt", "acoustic"])
    make_config(message_timeout=0.2, dt=0.5, comms="perfect")
    env = auv_formation_v0.parallel_env(message_timeout=C.MAX_MESSAGE_TIMEOUT, max_cycles=3)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step({a: np.ones(3) for a in env.agents})
    assert all(np.all(np.isfinite(o)) for o in obs.values())


# ---------------------------------------------------------------------------------------------- leader reach
def test_every_agent_must_reach_the_leader_through_the_graph():
    cut = ((0, 1, 0), (1, 0, 0), (0, 0, 0))  # agent 2 hears nobody
    _raises({"comm_graph": cut, "leader_access": "first"}, ValueError, ["agents [2]", "comm_graph", "leader_access"])
    make_config(comm_graph=cut, leader_access=(True, False, True))
    make_config(comm_graph="chain", leader_access="first")
    _raises({"comm_graph": ((0, 1, 1), (1, 0, 1), (1, 1, 0.0))}, TypeError, ["comm_graph", "int or bool"])


def test_formation_slots_must_be_further_apart_than_the_safety_radius_when_collisions_end_the_episode():
    _raises({"formation": "column", "formation_spacing": 2.0}, ValueError,
            ["safety_radius = 3 m", "formation_spacing", "2 m", "terminate_on_collision"])
    _raises({"formation": "none"}, ValueError, ["safety_radius", "formation"])
    make_config(formation="none", terminate_on_collision=False)
    make_config(formation="column", formation_spacing=2.0, safety_radius=1.5)


@pytest.mark.parametrize("value", [np.int8(100), np.int16(200)])
def test_small_numpy_integers_do_not_overflow_in_the_checks(value):
    assert make_config(n_agents=value, comms="perfect").n_agents == int(value)


# ---------------------------------------------------------------------------------------------- plant step
def test_rk4_disc_radius_is_inside_the_rk4_stability_region():
    """|R(z)| <= 1 on the left half-disc of radius RK4_DISC_RADIUS, and not on the radius-2.7 half-circle."""
    phi = np.linspace(np.pi / 2, np.pi, 721)

    def amplification(z: np.ndarray) -> np.ndarray:
        return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)

    disc = np.linspace(0.0, C.RK4_DISC_RADIUS, 261)[:, None] * np.exp(1j * phi)[None, :]
    assert amplification(disc).max() <= 1.0 + 1e-12
    assert amplification(2.7 * np.exp(1j * phi)).max() > 1.0


def test_fastest_mode_is_at_least_the_straight_line_sway_yaw_mode():
    """Independent oracle: at speed U with v = r = 0 the sway-yaw pair of Table 6 has eigenvalues U x eig(A)."""
    v = VehicleParams()
    a = np.array([[v.Yuv / v.m22, (v.Yur - v.m) / v.m22], [v.Nuv / v.m33, v.Nur / v.m33]])
    per_speed = np.abs(np.linalg.eigvals(a)).max()
    assert per_speed == pytest.approx(0.572, abs=1e-3)
    for speed in (0.0, 2.0, 5.0):
        cfg = make_config(current="constant", current_speed=speed, dt=0.1)
        assert C.plant_fastest_mode(cfg) >= per_speed * C.speed_envelope(cfg)["U"] - 1e-9


def _stable_substeps(kw: dict) -> int:
    message = _raises(kw, ValueError, ["dt / substeps", "RK4", "current_speed", "raise substeps to at least"])
    return int(re.search(r"raise substeps to at least (\d+)", message).group(1))


@pytest.mark.parametrize("kw", [
    {"current": "constant", "current_speed": 10.0, "current_direction": 0.0, "dt": 1.0},
    {"current": "gauss_markov", "current_speed": 4.0, "current_sigma": 2.0, "dt": 2.0, "substeps": 2},
    {"init_speed": 10.0, "init_speed_noise": 0.0, "dt": 1.0},
])
def test_unstable_plant_step_is_rejected_and_the_named_substeps_run_finite(kw):
    need = _stable_substeps(kw)
    env = auv_formation_v0.parallel_env(**{**kw, "substeps": need}, max_cycles=100, terminate_on_collision=False,
                                        divergence_bound=math.inf)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        act = {a: np.array([1.0, rng.uniform(-1, 1), rng.uniform(-1, 1)]) for a in env.agents}
        obs, _, term, _, infos = env.step(act)
        assert not any(term.values()), "the plant diverged"
        assert all(np.all(np.isfinite(infos[a]["nu"])) for a in infos)


def test_too_many_substeps_needed_suggests_a_shorter_dt():
    vehicle = VehicleParams(Xuu=-1e6, Yvv=-1e6, Nrr=-1e6)
    _raises({"vehicle": vehicle, "dt": 10.0, "substeps": 1000}, ValueError, ["lower dt to at most",
                                                                            "substeps = 1000"])


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_preset_validates(name):
    cfg = make_config(scenario=name)
    assert cfg.dt / cfg.substeps <= C.max_stable_plant_step(cfg)


@pytest.mark.parametrize("name", list(leaderboard.SCENARIOS))
def test_every_leaderboard_scenario_validates(name):
    cfg = leaderboard.SCENARIOS[name].config()
    assert cfg.dt / cfg.substeps <= C.max_stable_plant_step(cfg)


# ---------------------------------------------------------------------------------------------- nothing changes
BAD_REPLACEMENTS = [
    {"n_agents": 0}, {"dt": "0.5"}, {"terminate_on_collision": "no"}, {"consensus_eps": 1e-8},
    {"payload_events": ((1.0, 0, -5000.0),)}, {"path": "circel"}, {"bogus": 1}, {"n_agents": 256, "comm_period": 1e-3},
    {"current": "constant", "current_speed": 10.0, "dt": 1.0},
]


@pytest.mark.parametrize("bad", BAD_REPLACEMENTS, ids=[str(b) for b in BAD_REPLACEMENTS])
def test_a_rejected_replace_changes_nothing(bad):
    env = auv_formation_v0.parallel_env(max_cycles=10)
    twin = auv_formation_v0.parallel_env(max_cycles=10)
    for e in (env, twin):
        e.reset(seed=4)
        e.step({a: np.full(3, 0.5) for a in e.agents})
    before = env.config
    with pytest.raises((TypeError, ValueError)):
        env.config.replace(**bad)
    assert env.config is before and env.config == twin.config
    assert np.array_equal(env.state(), twin.state())
    act = {a: np.full(3, -0.3) for a in env.agents}
    assert np.array_equal(env.step(act)[0]["auv_1"], twin.step(act)[0]["auv_1"])


GARBAGE = [None, "abc", "", -1, 0, 1, 2, 3.0, 0.5, 1e308, -1e308, math.nan, math.inf, -math.inf, 5e-324, 1e-300,
           True, False, [], (), {}, object(), np.array([1, 2]), 2**70, 1j, b"x", np.float32(0.5), np.int8(3),
           [[0, 0, 0]] * 3, ((1.0, 0, 5.0),), {"tracking": 1}, 10**9]


@pytest.mark.parametrize("name", [f for f in FIELDS if f != "max_cycles"])
def test_garbage_in_any_field_is_rejected_clearly_or_resets_finite(name):
    """Each value of a garbage pool: a TypeError/ValueError naming the field, or a config whose reset and first
    step give finite observations. Nothing else (no bare NumPy error, no NaN)."""
    for value in GARBAGE:
        try:
            cfg = make_config(max_cycles=2, **{name: value})
        except (TypeError, ValueError) as exc:
            assert name in str(exc) or (name == "vehicle" and "VehicleParams" in str(exc)), (value, str(exc))
            continue
        env = auv_formation_v0.parallel_env(config=cfg)
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step({a: np.full(cfg.action_dim, float(cfg.actuator_limits)) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values()), (name, value)


# ---------------------------------------------------------------------------------------------- property test
def _real(lo: float, hi: float, *, lo_open: bool = False) -> st.SearchStrategy:
    edges = [hi] if lo_open else [lo, hi]
    inner = st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min=lo_open)
    return st.one_of(st.sampled_from(edges), inner)


ALLOWED = {
    "n_agents": st.one_of(st.integers(1, 6), st.sampled_from([1, 2, 64])),
    "dt": _real(0.0, 10.0, lo_open=True),
    "substeps": st.sampled_from([1, 2, 10, 100]),
    "path": st.sampled_from(["circle", "sinusoid", "sinusoid_sin", "line", "lemniscate"]),
    "path_scale": _real(1e-3, 1e7),
    "path_wavelength": _real(1e-3, 1e7),
    "line_heading": _real(-1e3, 1e3),
    "leader_speed": _real(0.0, 10.0, lo_open=True),
    "formation": st.sampled_from(list(C.FORMATION_SHAPES)),
    "formation_spacing": _real(0.0, 1e7, lo_open=True),
    "consensus_gamma": _real(0.0, 1e4),
    "consensus_beta": _real(0.0, 1e4),
    "consensus_eps": _real(1e-9, 1e4),
    "leader_access": st.sampled_from(["all", "first"]),
    "theta_init": st.sampled_from(["steady", "zero"]),
    "consensus_range": st.one_of(_real(0.0, 1e9, lo_open=True), st.just(math.inf)),
    "comms": st.sampled_from(["acoustic", "perfect"]),
    "comm_period": _real(1e-3, 1e4),
    "comm_range": st.one_of(_real(0.0, 1e9, lo_open=True), st.just(math.inf)),
    "comm_range_rule": st.sampled_from(["distance", "theta"]),
    "comm_graph": st.sampled_from(["complete", "ring", "chain"]),
    "sound_speed": _real(0.0, 1e5, lo_open=True),
    "modem_latency": _real(0.0, 1e3),
    "packet_loss": _real(0.0, 0.999999),
    "packet_loss_model": st.sampled_from(["constant", "distance"]),
    "message_timeout": _real(0.0, 1e6, lo_open=True),
    "comm_stagger": st.booleans(),
    "actuator_limits": st.booleans(),
    "action_mode": st.sampled_from(["force", "thrust_yaw"]),
    "current": st.sampled_from(["none", "constant", "gauss_markov"]),
    "current_speed": _real(0.0, 10.0),
    "current_direction": st.one_of(st.none(), _real(-1e3, 1e3)),
    "current_sigma": _real(0.0, 10.0),
    "current_tau": _real(0.0, 1e9, lo_open=True),
    "payload_random_mass": _real(0.0, 1e4),
    "init_pos_noise": _real(0.0, 1e6),
    "init_heading_noise": _real(0.0, math.pi),
    "init_speed": _real(-10.0, 10.0),
    "init_speed_noise": _real(0.0, 10.0),
    "n_neighbors": st.integers(0, 256),
    "tracking_scale": _real(0.0, 1e7, lo_open=True),
    "formation_scale": _real(0.0, 1e7, lo_open=True),
    "safety_radius": _real(0.0, 1e6),
    "terminate_on_collision": st.booleans(),
    "divergence_bound": st.one_of(_real(0.0, 1e9, lo_open=True), st.just(math.inf)),
}


def _rows(n: int, bounds: tuple[float, ...]) -> st.SearchStrategy:
    row = st.tuples(*(_real(-b, b) for b in bounds))
    return st.lists(row, min_size=n, max_size=n).map(tuple)


def _per_fleet(n: int) -> dict[str, st.SearchStrategy]:
    """Settings whose shape depends on the number of agents, and the vehicle and actuator settings."""
    return {
        "init_eta": _rows(n, (1e7, 1e7, 1e3)),
        "init_nu": _rows(n, (10.0, 10.0, 5.0)),
        "formation": _rows(n, (1e7, 1e7)),
        "leader_access": st.lists(st.booleans(), min_size=n, max_size=n).map(lambda a: (True, *a[1:]) if not any(a)
                                                                              else tuple(a)),
        "comm_graph": st.lists(st.lists(st.integers(0, 1), min_size=n, max_size=n), min_size=n, max_size=n)
        .map(lambda g: tuple(map(tuple, g))),
        "payload_events": st.lists(st.tuples(_real(0.0, 5.0), st.integers(0, n - 1), _real(-1e3, 1e4)), max_size=4)
        .map(tuple),
        "tau_max": st.tuples(*(_real(0.0, 1e6, lo_open=True) for _ in range(3))),
        "tau_min": st.tuples(*(_real(0.0, 1e6, lo_open=True).map(lambda x: -x) for _ in range(3))),
        "reward_weights": st.dictionaries(st.sampled_from(C.REWARD_TERMS), _real(0.0, 1e6)),
        "vehicle": st.builds(VehicleParams, m=_real(1.0, 1e5), payload_gyration_radius=_real(0.0, 10.0),
                             Xuu=_real(-1e4, -1e-3), Nur=_real(-1e4, 0.0)),
    }


@st.composite
def _settings(draw: st.DrawFn) -> dict:
    kw = draw(st.fixed_dictionaries({}, optional=ALLOWED))
    n = kw.get("n_agents", 3)
    kw.update(draw(st.fixed_dictionaries({}, optional=_per_fleet(n))))
    return kw


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kw=_settings())
def test_every_accepted_configuration_resets_to_finite_observations(kw):
    """Draw settings from the allowed ranges (extremes included): a rejection must be a clear TypeError/ValueError
    that names one of the drawn fields; an accepted configuration must reset (and take two full-thrust steps) to
    finite observations."""
    try:
        cfg = make_config(max_cycles=2, **kw)
    except (TypeError, ValueError) as exc:
        assert any(name in str(exc) for name in kw), f"{exc} names none of {sorted(kw)}"
        event(f"rejected: {str(exc).split(' ')[0]}")
        return
    event("accepted")
    env = auv_formation_v0.parallel_env(config=cfg)
    obs, _ = env.reset(seed=0)
    assert all(np.all(np.isfinite(o)) for o in obs.values()), kw
    # full thrust; with actuator_limits=False (1e6 N per unit action) only a controller keeps the vehicle inside
    # the validated speed envelope (UNLIMITED_SPEED_CAP), so coast instead
    action = np.full(cfg.action_dim, 1.0 if cfg.actuator_limits else 0.0)
    for _ in range(2):
        if not env.agents:
            break
        obs, *_ = env.step({a: action for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values()), kw
