"""Torch-only export of a BenchMARL policy (IPPO, MAPPO, MASAC, MADDPG with BenchMARL's MLP) and its loader.

Format (``torch.save`` of plain tensors and JSON-able values, loadable with ``weights_only=True``)::

    {"format": "auv_formation_env.torchrl_policy", "version": 1,
     "obs_dim": D, "act_dim": A, "activation": "tanh", "head": "tanh",
     "weights": [W_0, b_0, W_1, b_1, ...],   # W_k (out, in), shared by every agent (BenchMARL's share_params)
     "card": {...}}                           # algo, library and version, residual "none", budget, seeds, curve

The deterministic action is the one BenchMARL evaluates with: the MLP's first A outputs through tanh (the
mode of the TanhNormal of IPPO/MAPPO/MASAC, the TanhDelta of MADDPG), already in the env's normalised
[-1, 1] action box. The policy is decentralised (each AUV maps its own observation to its own action), so one
file runs on any fleet size whose observation width is D. The file of a 256 x 256 MLP on D = 42 is about
0.3 MB (the limit of issue 21 is 2 MB).

``export_benchmarl_policy(experiment, path, card)`` writes the file (and ``path.with_suffix(".json")``, the
card alone); ``TorchRLPolicy.load(path)`` reads it; ``policy.act(obs)`` maps (..., N, D) observations to
(..., N, A) actions. ``agents.load`` can dispatch to :meth:`TorchRLPolicy.load` on the format name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["FORMAT", "MAX_BYTES", "TorchRLPolicy", "export_benchmarl_policy"]

FORMAT = "auv_formation_env.torchrl_policy"
VERSION = 1
MAX_BYTES = 2 * 2**20
_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "ELU": "elu"}
_APPLY = {"tanh": torch.tanh, "relu": torch.relu, "elu": torch.nn.functional.elu}


class TorchRLPolicy:
    """A loaded export: a plain MLP and the tanh head (see the module docs)."""

    def __init__(self, weights: list[torch.Tensor], activation: str, act_dim: int, card: dict[str, Any]) -> None:
        if activation not in _APPLY:
            raise ValueError(f"activation must be one of {tuple(_APPLY)}, got {activation!r}")
        self.weights = [w.to(torch.float32) for w in weights]
        self.activation = activation
        self.act_dim = int(act_dim)
        self.obs_dim = int(self.weights[0].shape[1])
        self.card = card

    @classmethod
    def load(cls, path: str | Path) -> TorchRLPolicy:
        blob = torch.load(Path(path), map_location="cpu", weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
            raise ValueError(f"{path} is not a {FORMAT} file (found {found!r})")
        if blob.get("version") != VERSION:
            raise ValueError(f"{path}: format version {blob.get('version')!r}, this loader reads version {VERSION}")
        return cls(list(blob["weights"]), blob["activation"], blob["act_dim"], json.loads(blob["card"]))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.to(torch.float32)
        layers = list(zip(self.weights[0::2], self.weights[1::2], strict=True))
        for k, (w, b) in enumerate(layers):
            x = torch.nn.functional.linear(x, w, b)
            if k < len(layers) - 1:
                x = _APPLY[self.activation](x)
        return torch.tanh(x[..., : self.act_dim])

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(..., N, D) observations -> (..., N, A) float32 actions in [-1, 1]."""
        a = np.asarray(obs, dtype=np.float32)
        if a.shape[-1] != self.obs_dim:
            raise ValueError(f"observations must have width {self.obs_dim} (the exported policy's), got {a.shape}")
        with torch.no_grad():
            return self.forward(torch.from_numpy(a)).numpy()


def _mlp_layers(experiment: Any, group: str) -> tuple[list[torch.Tensor], str]:
    """The shared MLP's weights and activation of BenchMARL's policy for ``group``."""
    from torchrl.modules.models.multiagent import MultiAgentMLP

    mlps = [m for m in experiment.group_policies[group].modules() if isinstance(m, MultiAgentMLP)]
    if len(mlps) != 1:
        raise ValueError(f"expected one MultiAgentMLP in the {group!r} policy, found {len(mlps)} (export needs "
                         "BenchMARL's MLP model)")
    mlp = mlps[0]
    if not mlp.share_params or mlp.centralized:
        raise ValueError("export needs a decentralised policy with shared parameters (share_policy_params=True)")
    params = mlp.params.flatten_keys(".")
    index = sorted({int(k.split(".")[0]) for k in params.keys()})
    weights = [params[f"{i}.{name}"].detach().clone() for i in index for name in ("weight", "bias")]
    names = {type(m).__name__ for m in mlp.modules()} & set(_ACTIVATIONS)
    if len(names) != 1:
        raise ValueError(f"export needs one activation among {tuple(_ACTIVATIONS)}, found {sorted(names)}")
    return weights, _ACTIVATIONS[names.pop()]


def export_benchmarl_policy(experiment: Any, path: str | Path, card: dict[str, Any], group: str = "auv") -> Path:
    """Write ``experiment``'s policy for ``group`` as a torch-only file (and its card as JSON beside it)."""
    import benchmarl
    import torchrl

    weights, activation = _mlp_layers(experiment, group)
    act_dim = int(experiment.action_spec[group, "action"].shape[-1])
    full_card = {"library": f"benchmarl {benchmarl.__version__} / torchrl {torchrl.__version__}",
                 "residual": "none", **card}
    blob = {"format": FORMAT, "version": VERSION, "obs_dim": int(weights[0].shape[1]), "act_dim": act_dim,
            "activation": activation, "head": "tanh", "weights": weights, "card": json.dumps(full_card)}
    path = Path(path)
    torch.save(blob, path)
    size = path.stat().st_size
    if size > MAX_BYTES:
        path.unlink()
        raise ValueError(f"the export is {size} bytes, over the limit of {MAX_BYTES} (a smaller MLP fits)")
    path.with_suffix(".json").write_text(json.dumps(full_card, indent=2))
    return path
