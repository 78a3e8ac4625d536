"""Policy inputs built from the env observation: the base action of a residual agent, and fine-scale errors.

The env observation scales the position error by 20 m and the velocities by 2 m/s (docs page), so a 10 cm
slot error is 0.005: invisible next to the O(1) entries a first layer sees. A residual agent that should
improve on a controller which already holds its slot to about 0.1 m needs that scale, so the ``"fine"``
feature set appends four saturating entries (:func:`fine_errors`):

* ``tanh(e_body / 0.5 m)``: the body-frame position error (observation 0:2), resolved at centimetres;
* ``tanh((u - u_d, v - v_d) / 0.1 m/s)``: the surge and sway speed error against the reference velocity
  (observation 4:6 minus 7:9), the damping term of the same loop.

They are functions of the observation alone (no privileged field, no memory), so an agent with them runs
wherever the observation exists. A model's ``auv_meta.json`` records its feature set as ``features``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FEATURE_SETS", "extra_dim", "fine_errors", "policy_input"]

POS_SCALE_OBS = 20.0  # m per observation unit of entries 0:2
SPEED_SCALE_OBS = 2.0  # m/s per observation unit of entries 4:6 and 7:9
FINE_POS = 0.5  # m
FINE_SPEED = 0.1  # m/s
FINE_DIM = 4

#: feature set name -> entries appended after the observation (and the base action)
FEATURE_SETS = {"none": 0, "fine": FINE_DIM}


def fine_errors(obs: np.ndarray) -> np.ndarray:
    """(..., 4) fine-scale errors of (..., D) env observations (see the module docstring)."""
    obs = np.asarray(obs, dtype=np.float64)
    pos = np.tanh(obs[..., 0:2] * (POS_SCALE_OBS / FINE_POS))
    speed = np.tanh((obs[..., 4:6] - obs[..., 7:9]) * (SPEED_SCALE_OBS / FINE_SPEED))
    return np.concatenate([pos, speed], axis=-1)


def extra_dim(features: str) -> int:
    """Entries the feature set ``features`` appends."""
    if features not in FEATURE_SETS:
        raise ValueError(f"features must be one of {tuple(FEATURE_SETS)}, got {features!r}")
    return FEATURE_SETS[features]


def policy_input(obs: np.ndarray, base: np.ndarray | None, features: str = "none") -> np.ndarray:
    """The model's input: ``[obs, clip(base, -1, 1)]`` for a residual agent (``base`` given), then the
    feature set's entries; float32, same leading shape as ``obs``."""
    parts = [np.asarray(obs, dtype=np.float64)]
    if base is not None:
        parts.append(np.clip(np.asarray(base, dtype=np.float64), -1.0, 1.0))
    if extra_dim(features):
        parts.append(fine_errors(obs))
    return np.concatenate(parts, axis=-1).astype(np.float32)
