"""The one torch-only policy export (agents.mlp_policy): round trips for each head, the loader's errors, the
shipped exports on other fleets and action modes, and a quick leaderboard run of one of them."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the policy exports need torch (the rl extra)")
torch.set_num_threads(1)

from auv_formation_env.agents import CheckpointError, CheckpointNotFoundError  # noqa: E402
from auv_formation_env.agents.mlp_policy import (  # noqa: E402
    MAX_BYTES,
    MLPPolicy,
    curve_rows,
    export_mlp_policy,
    load_mlp_policy,
    plot_curve,
)

from auv_formation_env import agents, auv_formation_v0  # noqa: E402
from auv_formation_env.config import make_config  # noqa: E402
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS  # noqa: E402
from auv_formation_env.policy import FleetPolicy  # noqa: E402

OBS, ACT, HIDDEN = 42, 3, (16, 8)
CARD = {"kind": "es", "algo": "openai-es", "library": "auv_formation_env.agents.es", "library_version": "0.0-test",
        "residual": "none", "budget": {"env_steps": 1000, "wall_s": 2.5}, "seeds": [0, 1],
        "selection_seeds": [50_000, 50_001], "curve": [{"env_steps": 500, "rms_error": 9.0, "return": -3.0},
                                                      {"env_steps": 1000, "rms_error": 7.5, "return": None}],
        "extras": {"population": 8}}
SHIPPED = agents.available(".pt")


def _layers(out: int = ACT, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    sizes = (OBS, *HIDDEN, out)
    return [(rng.normal(0, 1 / math.sqrt(i), (o, i)).astype(np.float32), rng.normal(0, 0.5, o).astype(np.float32))
            for i, o in zip(sizes[:-1], sizes[1:], strict=True)]


def _numpy_means(layers, obs: np.ndarray, activation=np.tanh) -> np.ndarray:
    x = obs.astype(np.float64)
    for k, (w, b) in enumerate(layers):
        x = x @ w.T.astype(np.float64) + b
        if k < len(layers) - 1:
            x = activation(x)
    return x[:, :ACT]


def _export(tmp_path: Path, head: str = "tanh", out: int = ACT, **card) -> tuple[Path, list]:
    layers = _layers(out)
    path = export_mlp_policy(tmp_path / "es" / "policy.pt", layers, activation="tanh", head=head, env={},
                             card={**CARD, **card})
    return path, layers


@pytest.mark.parametrize(("head", "out", "squash"), [("tanh", ACT, np.tanh), ("clip", ACT, None),
                                                     ("clip", 2 * ACT, None), ("tanh", 2 * ACT, np.tanh)])
def test_round_trip_acts_as_the_source_network(tmp_path, head, out, squash):
    path, layers = _export(tmp_path, head=head, out=out)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert (meta["hidden"], meta["head"], meta["obs_slots"]) == (list(HIDDEN), head, 3)
    assert meta["output"] == ("mean" if out == ACT else "mean_log_std")
    policy = agents.load(path)  # dispatched on the kind
    assert isinstance(policy, MLPPolicy) and isinstance(policy, FleetPolicy) and policy.card["kind"] == "es"
    assert policy.card["extras"] == {"population": 8} and policy.card["curve"][1]["return"] is None
    env = auv_formation_v0.parallel_env()
    obs, infos = env.reset(seed=3)
    for _ in range(3):
        stacked = np.stack([obs[a] for a in env.agents])
        actions = policy(obs, infos)
        means = _numpy_means(layers, stacked)
        want = squash(means) if squash else np.clip(means, -1, 1)
        np.testing.assert_allclose(np.stack([actions[a] for a in env.agents]), want, rtol=1e-5, atol=1e-6)
        obs, _, _, _, infos = env.step(actions)
    if out == 2 * ACT:  # sampled actions: the exported log standard deviations; reset(seed) seeds them
        sampled = [policy.predict(stacked, deterministic=False)[0] for _ in range(2) if policy.reset(seed=7) is None]
        np.testing.assert_array_equal(sampled[0], sampled[1])
        assert not np.allclose(sampled[0], policy.predict(stacked)[0])
    else:
        with pytest.raises(ValueError, match="no noise model"):
            policy.predict(stacked, deterministic=False)


def test_a_linear_skip_round_trips_and_adds_to_the_last_layer(tmp_path):
    layers = _layers()
    skip = np.random.default_rng(4).normal(0, 0.3, (ACT, OBS)).astype(np.float32)
    path = export_mlp_policy(tmp_path / "s.pt", layers, activation="tanh", head="tanh", env={}, card=CARD, skip=skip)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["skip"] is True and meta["hidden"] == list(HIDDEN)
    assert set(torch.load(path, weights_only=True)) >= {"skip.weight", "body.0.weight"}
    policy = agents.load(path)
    obs = np.random.default_rng(5).normal(0, 1, (4, OBS)).astype(np.float32)
    want = np.tanh(_numpy_means(layers, obs) + obs.astype(np.float64) @ skip.T.astype(np.float64))
    actions = policy.model.predict(obs)[0]  # the network itself (the fleet wrapper adapts observations)
    np.testing.assert_allclose(actions, want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(actions, np.tanh(_numpy_means(layers, obs)), atol=1e-3)
    _rewrite(path, skip="yes")
    with pytest.raises(CheckpointError, match=r"'skip' must be true or false, got 'yes'"):
        agents.load(path)
    _rewrite(path, skip=False)  # the file holds a skip the metadata does not describe
    with pytest.raises(CheckpointError, match=r"does not hold the network its s.json describes"):
        agents.load(path)
    with pytest.raises(ValueError, match=r"skip has shape \(3, 41\); it must be \(out, obs_dim\) = \(3, 42\)"):
        export_mlp_policy(tmp_path / "t.pt", layers, activation="tanh", head="tanh", env={}, card=CARD,
                          skip=skip[:, :41])
    assert not (tmp_path / "t.pt").exists()


def test_export_is_deterministic_and_log_std_gives_a_noise_model(tmp_path):
    a = export_mlp_policy(tmp_path / "a.pt", _layers(), activation="relu", head="clip", env={}, card=CARD,
                          log_std=[-1.0, -2.0, -3.0])
    b = export_mlp_policy(tmp_path / "b.pt", _layers(), activation="relu", head="clip", env={}, card=CARD,
                          log_std=[-1.0, -2.0, -3.0])
    assert a.with_suffix(".json").read_text() == b.with_suffix(".json").read_text()
    wa, wb = torch.load(a, weights_only=True), torch.load(b, weights_only=True)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    zero = [(np.zeros_like(w), np.zeros_like(b)) for w, b in _layers()]  # mean 0: the clip does not bite
    c = export_mlp_policy(tmp_path / "c.pt", zero, activation="relu", head="clip", env={}, card=CARD,
                          log_std=[-1.0, -2.0, -3.0])
    policy = load_mlp_policy(c)
    policy.reset(seed=1)
    draws = np.array([policy.predict(np.zeros((3, OBS), dtype=np.float32), deterministic=False)[0]
                      for _ in range(300)])
    np.testing.assert_allclose(draws.std(axis=(0, 1)), np.exp([-1.0, -2.0, -3.0]), rtol=0.15)


def test_curve_as_a_csv_beside_the_export_and_its_figure(tmp_path):
    folder = tmp_path / "es"
    folder.mkdir()
    (folder / "curve.csv").write_text("env_steps,rms_error,return\n500,9.0,-3.0\n1000,7.5,\n")
    path, _ = _export(tmp_path, curve="curve.csv")
    assert curve_rows(path)[0] == {"env_steps": 500.0, "rms_error": 9.0, "return": -3.0}
    assert math.isnan(curve_rows(path)[1]["return"])
    png = plot_curve(path, x="env_steps")
    assert png == path.with_suffix(".png") and png.stat().st_size > 1000
    (folder / "curve.csv").unlink()
    with pytest.raises(CheckpointError, match=r"'curve' names 'curve.csv', but there is no such file"):
        agents.load(path)


# ---------------------------------------------------------------------------------------------- errors


def _rewrite(path: Path, **changes) -> None:
    meta_file = path.with_suffix(".json")
    meta = json.loads(meta_file.read_text())
    for key, value in changes.items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    meta_file.write_text(json.dumps(meta))


@pytest.mark.parametrize(("changes", "message"), [
    ({"selection_sedes": [1]}, r"unknown key 'selection_sedes'; allowed: .*did you mean 'selection_seeds'\?"),
    ({"kind": "benchmrl"}, r"'kind' must be one of rllib-ppo-actor, benchmarl, es, got 'benchmrl'; did you mean "
                           r"'benchmarl'\?"),
    ({"head": "tahn"}, r"'head' must be one of clip, tanh, got 'tahn'; did you mean 'tanh'\?"),
    ({"residual": "pd"}, r"'residual' must be one of none, got 'pd'"),
    ({"selection_seeds": [0, 50_000]}, r"'selection_seeds' must be disjoint from the leaderboard's seeds; \[0\]"),
    ({"budget": {"frames": 10}}, r"'budget' needs 'wall_s' and at least one of frames"),
    ({"budget": {"frames": 10, "wall_s": 1, "wal": 2}}, r"'budget' unknown key 'wal'; .*did you mean 'wall_s'\?"),
    ({"curve": [{"frames": "many"}]}, r"'curve' row 0 must be an object of finite numbers"),
    ({"seeds": []}, r"'seeds' \(the training seeds\) must not be empty"),
    ({"library": None}, r"missing card key\(s\) 'library' \(a es export has library, residual, budget"),
    ({"train_config": [1]}, r"'train_config' must be an object, got list"),
    ({"stages": [{"seed": 0}, 3]}, r"'stages' must be a list of objects \(one configuration per stage\)"),
    ({"iterations": 3}, r"key 'iterations' belongs to rllib-ppo-actor exports \(put it in 'extras'\)"),
    ({"action_dim": 2}, r"'action_dim' is 2 but 'env' has action_mode='force' \(3 entries\)"),
    ({"obs_slots": 2}, r"'obs_dim' 42 does not match 'obs_slots' 2"),
    ({"hidden": [16]}, r"does not hold the network its policy.json describes"),
    ({"env": {"n_agent": 3}}, r"'env' is not a valid environment configuration.*n_agents"),
])
def test_bad_metadata_names_the_file_and_the_key(tmp_path, changes, message):
    path, _ = _export(tmp_path)
    _rewrite(path, **changes)
    with pytest.raises(CheckpointError, match=message) as info:
        agents.load(path)
    assert "policy." in str(info.value)  # the file is named


def test_corrupt_foreign_and_missing_files_are_clear_errors(tmp_path):
    path, _ = _export(tmp_path)
    meta_text = path.with_suffix(".json").read_text()
    path.with_suffix(".json").write_text(meta_text[:50])
    with pytest.raises(CheckpointError, match=r"policy.json' is corrupt \(not UTF-8 JSON"):
        agents.load(path)
    path.with_suffix(".json").write_text(meta_text)
    weights = path.read_bytes()
    path.write_bytes(weights[: len(weights) // 2])  # truncated
    with pytest.raises(CheckpointError, match=r"policy.pt' does not hold the network its policy.json describes"):
        agents.load(path)
    torch.save({"format": "auv_formation_env.torchrl_policy", "weights": [torch.zeros(2)]}, path)  # a foreign file
    with pytest.raises(CheckpointError, match=r"does not hold the network"):
        agents.load(path)
    state = dict(zip(("0.weight", "0.bias"), (torch.full((16, OBS), math.nan), torch.zeros(16)), strict=True))
    torch.save({**torch.load(io.BytesIO(weights), weights_only=True), **state}, path)
    with pytest.raises(CheckpointError, match=r"holds NaN or infinite weights"):
        agents.load(path)
    path.with_suffix(".json").write_text(json.dumps([1, 2]))
    with pytest.raises(CheckpointError, match=r"must be a JSON object, got list"):
        agents.load(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(CheckpointNotFoundError, match=r"no metadata file at .*policy.json"):
        agents.load(path)
    with pytest.raises(CheckpointNotFoundError, match="no policy file at"):
        agents.load(path.with_name("other.pt"))


def test_bad_exports_are_refused_before_any_file_is_written(tmp_path):
    target = tmp_path / "x" / "p.pt"
    cases = [
        (dict(card={**CARD, "selection_seeds": [7, 101]}),
         r"'selection_seeds' must be disjoint from the leaderboard's seeds; \[101\] are leaderboard seeds"),
        (dict(card={**CARD, "kind": "rllib"}), r"'kind' must be one of .*did you mean 'rllib-ppo-actor'\?"),
        (dict(card={**CARD, "curv": []}), r"the card unknown key 'curv'; .*did you mean 'curve'\?"),
        (dict(head="sigmoid"), r"'head' must be one of clip, tanh, got 'sigmoid'"),
        (dict(activation="gelu"), r"'activation' must be one of tanh, relu, silu, swish, elu, linear, got 'gelu'"),
        (dict(env={"action_mode": "thrust_yaw"}), r"the last layer has 3 outputs; the env's actions have 2"),
        (dict(env={"n_agents": 0}), r"'env' is not a valid environment configuration"),
        (dict(layers=[(np.zeros((8, OBS)), np.zeros(8)), (np.zeros((3, 9)), np.zeros(3))]),
         r"layers\[1\] has W \(3, 9\) and b \(3,\); W must be \(out, in\) with in = 8"),
        (dict(layers=[(np.full((3, OBS), np.nan), np.zeros(3))]), r"layers\[0\] holds NaN"),
        (dict(layers=[(np.zeros((3, 41)), np.zeros(3))]), r"a model observation of size 41 is not 18 \+ 8 k"),
    ]
    for kwargs, message in cases:
        args = {"layers": _layers(), "activation": "tanh", "head": "tanh", "env": {}, "card": CARD, **kwargs}
        with pytest.raises(ValueError, match=message):
            export_mlp_policy(target, args.pop("layers"), **args)
        assert not target.parent.exists() or not any(target.parent.iterdir()), kwargs
    big = [(np.zeros((1024, OBS)), np.zeros(1024)), (np.zeros((512, 1024)), np.zeros(512)),
           (np.zeros((3, 512)), np.zeros(3))]
    with pytest.raises(ValueError, match=rf"over the limit of {MAX_BYTES}"):
        export_mlp_policy(target, big, activation="tanh", head="tanh", env={}, card=CARD)
    assert not any(target.parent.iterdir())  # nothing half-written


def test_unrunnable_config_is_refused_with_the_reason(tmp_path):
    path, _ = _export(tmp_path)
    with pytest.raises(CheckpointError, match=r"policy reads 3; use n_neighbors >= 3"):
        agents.load(path, config=make_config(n_neighbors=1))
    with pytest.raises(TypeError, match="config must be an EnvConfig"):
        load_mlp_policy(path, config={"n_agents": 3})
    with pytest.raises(CheckpointError, match=r"a policy export is a .pt file"):
        load_mlp_policy(path.with_suffix(".pth"))


# ---------------------------------------------------------------------------------------------- shipped exports


def test_shipped_exports_are_listed_and_found_by_name():
    assert {"benchmarl_ippo", "benchmarl_mappo", "benchmarl_masac", "benchmarl_maddpg"} <= set(SHIPPED)
    assert set(SHIPPED) <= set(agents.available()) and set(agents.available(".zip")) <= set(agents.available())
    with pytest.raises(ValueError, match=r"suffix must be one of .zip, .pt or None, got 'pt'; did you mean '.pt'\?"):
        agents.available("pt")
    from auv_formation_env.leaderboard.registry import agent_names

    assert {f"agent:{n}" for n in SHIPPED} <= set(agent_names())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_export_on_ten_auvs_and_under_thrust_yaw(name):
    wedge = LEADERBOARD_SCENARIOS["fleet_wedge_10"].config(horizon=5)
    for cfg in (wedge, make_config(action_mode="thrust_yaw", max_cycles=5)):
        policy = agents.load(name, config=cfg)
        assert policy.can_run(cfg) == (True, "") and policy.name == name
        env = auv_formation_v0.parallel_env(config=cfg)
        obs, infos = env.reset(seed=0)
        for _ in range(3):
            actions = policy(obs, infos)
            assert all(a.shape == (cfg.action_dim,) and np.all(np.abs(a) <= 1) for a in actions.values())
            obs, _, _, _, infos = env.step(actions)
        assert len(actions) == cfg.n_agents


def test_quick_leaderboard_runs_a_shipped_export(tmp_path):
    from auv_formation_env.leaderboard.runner import main

    out = tmp_path / "lb"
    assert main(["--quick", "--policies", "agent:benchmarl_mappo", "--scenarios", "payload_step,underactuated",
                 "--out", str(out), "--workers", "1", "--no-plots", "--no-progress"]) == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert records and {r["status"] for r in records} == {"ok"}, [r["reason"] for r in records]
    assert all(math.isfinite(r["metrics"]["rms_error"]) for r in records)
    assert "agent:benchmarl_mappo" in (out / "leaderboard.md").read_text()


def test_a_copied_export_loads_from_its_path_with_its_card_name(tmp_path):
    name = SHIPPED[0]
    for suffix in (".pt", ".json"):
        shutil.copy(agents.CHECKPOINT_DIR / f"{name}{suffix}", tmp_path / f"copy{suffix}")
    policy = agents.load(tmp_path / "copy.pt")
    assert policy.name == name and repr(policy).startswith(f"MLPPolicy({name!r}")


def test_an_rllib_export_written_before_the_card_loads_unchanged(tmp_path):
    """The ``policy.json`` of an RLlib export as agents.rllib wrote it before the card and the head existed."""
    from auv_formation_env.agents.rllib_policy import RLlibPolicy

    layers = _layers(out=2 * ACT)
    path = export_mlp_policy(tmp_path / "run" / "policy.pt", layers, activation="tanh", head="clip", env={},
                             card={**CARD, "kind": "rllib-ppo-actor", "algo": "ppo"})
    old = {"format": 1, "kind": "rllib-ppo-actor", "algo": "ppo", "env": {}, "action_dim": ACT, "name": "old_run",
           "iterations": 2, "env_steps": 400, "ray_version": "2.61.0", "checkpoint": "runs/old_run/checkpoint",
           "train_config": {"lr": 3e-4}, "obs_dim": OBS, "hidden": list(HIDDEN), "activation": "tanh",
           "output": "mean_log_std", "obs_slots": 3}
    path.with_suffix(".json").write_text(json.dumps(old))
    policy = agents.load(path)
    assert isinstance(policy, RLlibPolicy) and policy.name == "old_run" and policy.meta["head"] == "clip"
    obs = np.random.default_rng(0).uniform(-1, 1, (3, OBS)).astype(np.float32)
    np.testing.assert_allclose(policy.act(obs, None), np.clip(_numpy_means(layers, obs), -1, 1), rtol=1e-5,
                               atol=1e-6)
    _rewrite(path, head="tanh")  # an RLlib export reads its Gaussian's mean clipped, as RLlib does
    with pytest.raises(CheckpointError, match=r"'kind', 'algo', 'head' must be 'rllib-ppo-actor', 'ppo', 'clip'"):
        agents.load(path)


def test_the_seeds_an_export_must_avoid_are_the_leaderboards():
    from auv_formation_env.agents.make_checkpoints import leaderboard_seeds
    from auv_formation_env.agents.mlp_policy import leaderboard_seed_set

    assert leaderboard_seed_set() == {x for v in leaderboard_seeds().values() for x in v}
