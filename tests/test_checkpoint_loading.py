"""Checkpoint loading errors: every damaged or mislabelled checkpoint gives one clear CheckpointError."""

from __future__ import annotations

import json
import os
import re
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from auv_formation_env.agents.sb3_policy import META_NAME, CheckpointError, CheckpointNotFoundError, read_meta  # noqa: E402

from auv_formation_env import (  # noqa: E402
    agents,  # noqa: E402
    auv_formation_v0,  # noqa: E402
)
from auv_formation_env.config import make_config  # noqa: E402

SHIPPED = agents.CHECKPOINT_DIR / "ppo.zip"


@pytest.fixture
def ckpt(tmp_path: Path) -> Path:
    """A copy of the shipped PPO checkpoint (without its JSON card)."""
    return Path(shutil.copy(SHIPPED, tmp_path / "model.zip"))


def _replace_member(path: Path, member: str, data: bytes | None) -> None:
    """Rewrite the zip with ``member`` replaced by ``data`` (removed if None)."""
    with zipfile.ZipFile(path) as z:
        items = [(info, z.read(info.filename)) for info in z.infolist()]
    with zipfile.ZipFile(path, "w") as z:
        for info, raw in items:
            if info.filename != member:
                z.writestr(info, raw)
            elif data is not None:
                z.writestr(info, data)


def _meta(path: Path) -> dict:
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read(META_NAME))


def _set_meta(**changes: object) -> Callable[[Path], None]:
    """A corruption: ``auv_meta.json`` with keys set (a value of ``...`` removes the key)."""

    def corrupt(path: Path) -> None:
        meta = _meta(path)
        for key, value in changes.items():
            if value is ...:
                meta.pop(key, None)
            else:
                meta[key] = value
        _replace_member(path, META_NAME, json.dumps(meta).encode())

    return corrupt


def _set_member(member: str, data: bytes | None) -> Callable[[Path], None]:
    return lambda path: _replace_member(path, member, data)


def _policy_class_module(module: str, algo: str) -> Callable[[Path], None]:
    """The SB3 ``data`` entry claims another policy class module (one we cannot map to an algorithm)."""

    def corrupt(path: Path) -> None:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        data["policy_class"]["__module__"] = module
        _replace_member(path, "data", json.dumps(data).encode())
        _set_meta(algo=algo)(path)

    return corrupt


def _truncate(keep: Callable[[int], int]) -> Callable[[Path], None]:
    def corrupt(path: Path) -> None:
        data = path.read_bytes()
        path.write_bytes(data[: keep(len(data))])

    return corrupt


def _random_bytes(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))


def _flip_bytes_in_a_member(path: Path) -> None:
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("policy.pth")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size // 2
    data[start:start + 16] = bytes(16)
    path.write_bytes(bytes(data))


RESIDUAL = {"base": "asmc", "scale": 0.5, "preset": "tuned"}
NOT_SB3 = r"is not a valid SB3 checkpoint"

CASES: dict[str, tuple[Callable[[Path], None], list[str]]] = {
    # the algorithm
    "mislabelled_sac": (_set_meta(algo="sac"), [r"says algo='sac' but the model in the file is a PPO model",
                                                r"set 'algo' to 'ppo' \(allowed: ppo, sac, td3\)"]),
    "mislabelled_td3": (_set_meta(algo="td3"), [r"says algo='td3' but the model in the file is a PPO model"]),
    "misspelt_algo": (_set_meta(algo="ppoo"), [r"'algo' \(the algorithm\) must be one of ppo, sac, td3 "
                                               r"\(PPO, SAC, TD3\)", r"got 'ppoo'; did you mean 'ppo'\?"]),
    "upper_case_algo": (_set_meta(algo="SAC"), [r"must be one of ppo, sac, td3", r"did you mean 'sac'\?"]),
    "no_algo": (_set_meta(algo=...), [r"must be one of ppo, sac, td3 \(PPO, SAC, TD3\); no 'algo'"]),
    "algo_not_a_string": (_set_meta(algo=3), [r"must be one of ppo, sac, td3.*got 3"]),
    "unmapped_policy_class_loaded_as_sac": (
        _policy_class_module("my_package.policies", "sac"),
        [NOT_SB3 + r": loading it as SAC failed \(AttributeError: "]),
    # metadata keywords and types
    "unknown_key": (_set_meta(residul=None), [r"unknown key 'residul'; allowed: format, algo, env",
                                              r"did you mean 'residual'\?"]),
    "unknown_env_keyword": (_set_meta(env={"scenario": "default", "n_agentz": 3}),
                            [r"'env' is not a valid environment configuration: .*n_agentz"]),
    "wrong_type_env_value": (_set_meta(env={"n_agents": "3"}),
                             [r"'env' is not a valid environment configuration: .*n_agents.*'3'"]),
    "env_not_an_object": (_set_meta(env=["default"]), [r"'env' must be an object of environment keywords, got list"]),
    "misspelt_train_env_value": (_set_meta(train_env={"scenario": "defualt"}),
                                 [r"'train_env' is not a valid environment configuration: .*defualt"]),
    "wrong_type_obs_dim": (_set_meta(obs_dim="34"), [r"'obs_dim' must be a positive integer, got '34'"]),
    "bool_action_dim": (_set_meta(action_dim=True), [r"'action_dim' must be a positive integer, got True"]),
    "obs_dim_not_the_model": (_set_meta(obs_dim=35), [r"says obs_dim=35 but the model's observation space has "
                                                      r"size 34"]),
    "negative_steps": (_set_meta(steps=-1), [r"'steps' must be a non-negative integer, got -1"]),
    "bad_net_arch": (_set_meta(net_arch=[64, "64"]), [r"'net_arch' must be a list of positive integers"]),
    "format_from_the_future": (_set_meta(format=2), [r"'format' must be 1 \(this version of agents\), got 2"]),
    "residual_not_an_object": (_set_meta(residual="asmc"), [r"'residual' must be null or an object with keys "
                                                            r"base, scale, preset, got str"]),
    "residual_unknown_key": (_set_meta(residual={**RESIDUAL, "scael": 0.5}),
                             [r"unknown key 'scael' in 'residual'; allowed: base, scale, preset; did you mean "
                              r"'scale'\?"]),
    "residual_scale_string": (_set_meta(residual={**RESIDUAL, "scale": "0.5"}),
                              [r"'residual.scale' must be a positive finite number, got '0.5'"]),
    "residual_misspelt_base": (_set_meta(residual={**RESIDUAL, "base": "asmcc"}),
                               [r"'residual.base' must be one of asmc, passivity, pd, smc, got 'asmcc'; did you "
                                r"mean 'asmc'\?"]),
    "residual_unknown_preset": (_set_meta(residual={**RESIDUAL, "preset": "tunned"}),
                                [r"'residual.preset' must be one of .*tuned.*did you mean 'tuned'\?"]),
    "meta_not_an_object": (_set_member(META_NAME, b"[1, 2]"), [r"auv_meta.json is invalid: must be a JSON object, "
                                                               r"got list"]),
    "meta_not_json": (_set_member(META_NAME, b'{"algo": "ppo",'), [r"auv_meta.json is corrupt \(not UTF-8 JSON"]),
    "meta_bad_utf8": (_set_member(META_NAME, b'{"algo": "\xff"}'), [r"auv_meta.json is corrupt \(not UTF-8 JSON"]),
    "meta_missing": (_set_member(META_NAME, None), [r"is an SB3 model without auv_meta.json: it was not saved by "
                                                    r"auv-formation train"]),
    # the SB3 members
    "garbage_policy_pth": (_set_member("policy.pth", b"garbage" * 20),
                           [NOT_SB3 + r": its weights cannot be read \(UnpicklingError"]),
    "random_policy_pth": (_set_member("policy.pth", np.random.default_rng(1).bytes(4096)),
                          [NOT_SB3 + r": its weights cannot be read"]),
    "garbage_variables_pth": (_set_member("pytorch_variables.pth", b"xx"), [NOT_SB3 + r": its weights cannot be read"]),
    "no_policy_pth": (_set_member("policy.pth", None), [NOT_SB3 + r": a zip archive without the 'policy.pth' entry"]),
    "no_data": (_set_member("data", None), [NOT_SB3 + r": a zip archive without the 'data' entry, so not a "
                                            r"stable-baselines3 model"]),
    "data_not_json": (_set_member("data", b"{nope"), [NOT_SB3 + r": its 'data' entry is not UTF-8 JSON"]),
    # the archive
    "truncated_half": (_truncate(lambda n: n // 2), [NOT_SB3]),
    "truncated_tail": (_truncate(lambda n: n - 100), [NOT_SB3]),
    "truncated_head": (_truncate(lambda n: 1000), [NOT_SB3 + r" \(not a valid model file: not a zip archive"]),
    "empty_file": (_truncate(lambda n: 0), [NOT_SB3 + r" \(not a valid model file"]),
    "random_bytes": (_random_bytes, [NOT_SB3 + r" \(not a valid model file: not a zip archive"]),
    "flipped_bytes_in_policy_pth": (_flip_bytes_in_a_member, [NOT_SB3 + r": its member 'policy.pth' is corrupt "
                                                              r"\(CRC mismatch\)"]),
}


def _open_fds() -> int | None:
    return len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None


@pytest.mark.parametrize("case", list(CASES))
def test_damaged_checkpoint_gives_one_clear_error(ckpt, case):
    corrupt, patterns = CASES[case]
    corrupt(ckpt)
    damaged = ckpt.read_bytes()
    agents.load(SHIPPED)  # warm up torch / SB3 so the descriptor count below is steady
    fds = _open_fds()
    with pytest.raises(CheckpointError) as err:
        agents.load(ckpt)
    message = str(err.value)
    assert repr(str(ckpt)) in message, message  # names the file
    for pattern in patterns:
        assert re.search(pattern, message), f"{pattern!r} not in {message!r}"
    assert "\n" not in message
    # nothing half-loaded or left open, the file untouched; loading a good copy still works
    assert _open_fds() == fds
    assert ckpt.read_bytes() == damaged
    assert agents.load(SHIPPED) is not None


def test_metadata_errors_come_from_read_meta_too(ckpt):
    """``agents.train --resume`` reads the metadata alone: the same error there."""
    _set_meta(algo="ppoo")(ckpt)
    with pytest.raises(CheckpointError, match=re.escape(repr(str(ckpt))) + r".*did you mean 'ppo'"):
        read_meta(ckpt)


def test_missing_file_says_so_with_the_path(tmp_path, ckpt):
    missing = tmp_path / "missing.zip"
    with pytest.raises(CheckpointNotFoundError, match=re.escape(f"no checkpoint file at {str(missing)!r}")) as err:
        agents.load(missing)
    assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, CheckpointError)
    stem = tmp_path / "model"  # the path without .zip: the file next to it is suggested
    with pytest.raises(CheckpointNotFoundError, match=re.escape(f"did you mean {str(ckpt)!r}?")):
        agents.load(str(stem))


def test_folder_is_not_a_checkpoint(tmp_path):
    folder = tmp_path / "run.zip"
    folder.mkdir()
    with pytest.raises(CheckpointError, match=re.escape(repr(str(folder))) + " is a folder, not a checkpoint file"):
        agents.load(folder)


def test_unknown_shipped_name_suggests_the_closest():
    shipped = ", ".join(agents.available())
    with pytest.raises(CheckpointError, match=rf"unknown checkpoint 'ppp'; shipped: {shipped}; did you mean 'ppo'\?"):
        agents.load("ppp")
    assert agents.CheckpointError is CheckpointError  # also reachable from the package


def test_wrong_argument_types_are_type_errors():
    with pytest.raises(TypeError, match=r"load\(\) takes a checkpoint name .* got int 42"):
        agents.load(42)
    with pytest.raises(TypeError, match=r"config must be an EnvConfig \(env.config\) or None, got str"):
        agents.load("ppo", config="default")


def test_config_the_model_cannot_act_in_is_a_checkpoint_error_naming_the_model():
    agents.load("ppo", config=make_config(n_agents=5))  # any fleet size runs (issue 8): fixed neighbour slots
    with pytest.raises(CheckpointError, match=r"^model 'ppo' cannot run this config: the observation offers 1 "
                                              r"neighbour slot\(s\) \(n_neighbors=1\) but this policy reads 2"):
        agents.load("ppo", config=make_config(n_neighbors=1))


def test_checkpoint_without_its_json_card_loads_and_acts(ckpt):
    """The loader reads only the zip (the card ``<name>.json`` is documentation)."""
    assert not ckpt.with_suffix(".json").exists()
    policy = agents.load(ckpt)
    env = auv_formation_v0.parallel_env(config=make_config(max_cycles=5))
    obs, infos = env.reset(seed=0)
    actions = policy(obs, infos)
    assert set(actions) == set(env.possible_agents)
    assert all(np.shape(a) == (3,) and np.all(np.abs(a) <= 1.0) for a in actions.values())
