"""BenchMARL policies (IPPO, MAPPO, MASAC, MADDPG, ISAC, IDDPG with BenchMARL's MLP) exported for the board.

The export is the one format of :mod:`agents.mlp_policy` (``kind`` ``benchmarl``): the shared MLP as a
``torch.nn.Sequential`` state_dict, its ``.json`` (network, env, card) beside it, loaded by ``agents.load``
with torch alone. The deterministic action is the one BenchMARL evaluates with: the MLP's first A outputs (the
``loc`` of the TanhNormal of IPPO / MAPPO / MASAC / ISAC, which BenchMARL's ``NormalParamExtractor`` takes
from the first half of the 2 A outputs; the A outputs of MADDPG / IDDPG's TanhDelta) through tanh (``head``
``tanh``; ``clip`` when the algorithm was configured without the tanh squashing). Only the means are exported
(the scale of a TanhNormal is a softplus mapping, not a log standard deviation), so the export gives
deterministic actions. The policy is decentralised with shared parameters (each AUV maps its own observation
to its own action), so it runs on every fleet size; a 256 x 256 MLP on D = 42 is about 0.3 MB.

* :func:`export_benchmarl_policy` exports a live ``benchmarl.experiment.Experiment``;
* :func:`export_benchmarl_checkpoint` exports a BenchMARL checkpoint file (``checkpoint_<frames>.pt``, with the
  experiment's ``config.pkl`` two folders up, as BenchMARL writes them) without rebuilding the experiment: the
  actor's weights are read from the checkpoint memory-mapped (an off-policy checkpoint carries a replay buffer
  of gigabytes), the activation, head and env from the pickled configs. Both files are the run's own
  (``torch.load(weights_only=False)`` and ``pickle``: only for checkpoints you trust).

``card``: the keys of :data:`~agents.mlp_policy.CARD_KEYS` the caller knows (``budget``, ``seeds``,
``selection_seeds``, ``curve``, ``name``, ``extras``); ``kind``, ``algo``, ``library``, ``library_version`` and
``residual`` (``"none"``) are filled in.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from .mlp_policy import MAX_BYTES, export_mlp_policy

__all__ = ["ALGORITHMS", "MAX_BYTES", "export_benchmarl_checkpoint", "export_benchmarl_policy", "library_card"]

KIND = "benchmarl"
#: BenchMARL's algorithm config class -> (the card's algo, the config flag that squashes actions with tanh)
ALGORITHMS = {"IppoConfig": ("ippo", "use_tanh_normal"), "MappoConfig": ("mappo", "use_tanh_normal"),
              "MasacConfig": ("masac", "use_tanh_normal"), "IsacConfig": ("isac", "use_tanh_normal"),
              "MaddpgConfig": ("maddpg", "use_tanh_mapping"), "IddpgConfig": ("iddpg", "use_tanh_mapping")}
#: the keys of a BenchMARL task's config that are not environment keywords
_TASK_ONLY = ("max_cycles", "render_mode")
_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "ELU": "elu", "SiLU": "silu"}

Layers = list[tuple[np.ndarray, np.ndarray]]


def library_card() -> dict[str, str]:
    """``library`` and ``library_version`` of the card: BenchMARL, with the TorchRL and torch it ran on."""
    import benchmarl
    import torch
    import torchrl

    return {"library": "benchmarl",
            "library_version": f"{benchmarl.__version__} (torchrl {torchrl.__version__}, torch {torch.__version__})"}


def _algorithm(algorithm_config: Any) -> tuple[str, str]:
    """(algo, head) of a BenchMARL algorithm config; ValueError for an algorithm without a continuous MLP actor."""
    name = type(algorithm_config).__name__
    if name not in ALGORITHMS:
        raise ValueError(f"cannot export a {name} policy; exportable: {', '.join(ALGORITHMS)} (continuous actions)")
    algo, flag = ALGORITHMS[name]
    return algo, "tanh" if getattr(algorithm_config, flag) else "clip"


def _activation(model_config: Any) -> str:
    """The activation of a BenchMARL ``MlpConfig``; ValueError for anything the format cannot rebuild."""
    if type(model_config).__name__ != "MlpConfig":
        raise ValueError(f"cannot export a {type(model_config).__name__} model (export needs BenchMARL's MLP)")
    act = getattr(model_config.activation_class, "__name__", str(model_config.activation_class))
    layer = getattr(model_config.layer_class, "__name__", str(model_config.layer_class))
    if layer != "Linear" or model_config.norm_class is not None or act not in _ACTIVATIONS \
            or model_config.activation_kwargs:
        raise ValueError(f"cannot export an MLP of {layer} layers with {act} activations and norm "
                         f"{model_config.norm_class}; the format rebuilds Linear layers with one of "
                         f"{', '.join(_ACTIVATIONS)} and no norm")
    return _ACTIVATIONS[act]


def _env_keywords(task_config: dict[str, Any]) -> dict[str, Any]:
    """The ``make_config`` keywords of a BenchMARL task config (without its episode length and render mode)."""
    return {k: v for k, v in task_config.items() if k not in _TASK_ONLY}


def _means_only(layers: Layers, action_dim: int) -> Layers:
    """The layers with the last one cut to its first ``action_dim`` outputs (the ``loc`` of a TanhNormal)."""
    w, b = layers[-1]
    if w.shape[0] not in (action_dim, 2 * action_dim):
        raise ValueError(f"the policy's last layer has {w.shape[0]} outputs; actions have {action_dim}")
    return [*layers[:-1], (w[:action_dim], b[:action_dim])]


def _params_layers(params: dict[str, Any], what: str) -> Layers:
    """``[(W, b), ...]`` from the ``<i>.weight`` / ``<i>.bias`` entries of an MLP's parameters, in layer order."""
    index = sorted({int(k.split(".")[0]) for k in params})
    layers = [(np.array(params[f"{i}.weight"].detach().cpu(), dtype=np.float32),
               np.array(params[f"{i}.bias"].detach().cpu(), dtype=np.float32)) for i in index]
    if any(w.ndim != 2 for w, _ in layers):
        raise ValueError(f"{what}: the MLP's weights have an agent dimension (share_policy_params=False); export "
                         "needs one set of parameters shared by every agent")
    return layers


def _experiment_layers(experiment: Any, group: str) -> Layers:
    """The shared MLP's layers of BenchMARL's policy for ``group``."""
    from torchrl.modules.models.multiagent import MultiAgentMLP

    mlps = [m for m in experiment.group_policies[group].modules() if isinstance(m, MultiAgentMLP)]
    if len(mlps) != 1:
        raise ValueError(f"expected one MultiAgentMLP in the {group!r} policy, found {len(mlps)} (export needs "
                         "BenchMARL's MLP model)")
    mlp = mlps[0]
    if not mlp.share_params or mlp.centralized:
        raise ValueError("export needs a decentralised policy with shared parameters (share_policy_params=True)")
    return _params_layers(dict(mlp.params.flatten_keys(".").items()), "the experiment's policy")


def _export(path: str | Path, layers: Layers, algorithm_config: Any, model_config: Any, env: dict[str, Any],
            card: dict[str, Any]) -> Path:
    from auv_formation_env.config import make_config

    algo, head = _algorithm(algorithm_config)
    activation = _activation(model_config)
    means = _means_only(layers, make_config(**env).action_dim)
    full = {"kind": KIND, "algo": algo, **library_card(), "residual": "none", **card}
    return export_mlp_policy(path, means, activation=activation, head=head, env=env, card=full)


def export_benchmarl_policy(experiment: Any, path: str | Path, card: dict[str, Any], group: str = "auv") -> Path:
    """Write ``experiment``'s policy for ``group`` to ``path`` (``.pt`` + ``.json``); returns the ``.pt`` path."""
    env = _env_keywords(dict(experiment.task.config))
    return _export(path, _experiment_layers(experiment, group), experiment.algorithm_config,
                   experiment.model_config, env, card)


def read_experiment_configs(checkpoint: str | Path) -> dict[str, Any]:
    """The objects BenchMARL pickled in ``config.pkl`` beside the ``checkpoints/`` folder of ``checkpoint``
    (the order of ``Experiment.reload_from_file``)."""
    config_file = Path(checkpoint).resolve().parent.parent / "config.pkl"
    if not config_file.is_file():
        raise FileNotFoundError(f"no config.pkl at {str(config_file)!r} (BenchMARL writes it two folders above "
                                "checkpoints/checkpoint_<frames>.pt)")
    names = ("task", "task_config", "algorithm_config", "model_config", "seed", "experiment_config",
             "critic_model_config", "callbacks")
    with config_file.open("rb") as f:
        return {name: pickle.load(f) for name in names}  # noqa: S301 - the run's own file (see the module docs)


def checkpoint_layers(checkpoint: str | Path, group: str = "auv") -> Layers:
    """The policy MLP's layers in a BenchMARL checkpoint (memory-mapped: the replay buffer is not read)."""
    import torch

    state = torch.load(Path(checkpoint), map_location="cpu", mmap=True, weights_only=False)
    loss = state.get(f"loss_{group}")
    if loss is None:
        raise ValueError(f"{str(checkpoint)!r} has no 'loss_{group}' entry (groups: "
                         f"{', '.join(k[5:] for k in state if k.startswith('loss_'))}): not a BenchMARL checkpoint of "
                         f"group {group!r}")
    prefix = next((k[: k.index(".mlp.params.") + len(".mlp.params.")] for k in loss
                   if k.startswith("actor_network_params.") and ".mlp.params." in k), None)
    if prefix is None:
        raise ValueError(f"{str(checkpoint)!r}: no actor MLP parameters in 'loss_{group}' (export needs BenchMARL's "
                         "MLP model)")
    params = {k[len(prefix):]: v for k, v in loss.items() if k.startswith(prefix)}
    return _params_layers(params, str(checkpoint))


def export_benchmarl_checkpoint(checkpoint: str | Path, path: str | Path, card: dict[str, Any],
                                group: str = "auv") -> Path:
    """Write the policy of a BenchMARL checkpoint file to ``path`` (``.pt`` + ``.json``); returns the ``.pt``
    path. The env is the task's config the run was trained on (without ``max_cycles``)."""
    cfg = read_experiment_configs(checkpoint)
    if not cfg["experiment_config"].share_policy_params:
        raise ValueError(f"{str(checkpoint)!r}: export needs share_policy_params=True (one set of parameters shared "
                         "by every agent)")
    env = _env_keywords(dict(cfg["task_config"]))
    return _export(path, checkpoint_layers(checkpoint, group), cfg["algorithm_config"], cfg["model_config"], env,
                   card)
