"""The physics keeps its reference trajectories (tests/reference_cases.py): 13 configurations, 2000 steps.

The stored actions are replayed open-loop; every recorded quantity must agree to 1e-9 (absolute, or
relative for large values), angles modulo 2 pi, float32 observations to a few of their ulps.
"""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from tests import reference_cases as ref

TOL = 1e-9
ANGLE_COLUMNS = {"eta": 2, "eta_d": 2}  # heading columns, compared modulo 2 pi
ANGLE_FIELDS = ("heading_error",)


@pytest.fixture(scope="module")
def stored() -> dict[str, np.ndarray]:
    with np.load(ref.DATA) as data:
        return {k: data[k] for k in data.files}


def _replay(case: str, stored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    env = auv_formation_v0.parallel_env(**ref.env_kwargs(case), **ref.privileged_kwargs())
    obs, infos = env.reset(seed=ref.SEEDS[case])
    agents = env.possible_agents
    actions = stored[f"{case}/actions"].astype(np.float64)
    kept = set(stored[f"{case}/kept_steps"].tolist())
    rows, cum, cums = [ref.row(obs, infos, agents)], np.zeros(len(agents)), [np.zeros(len(agents))]
    for k, a in enumerate(actions, start=1):
        assert env.agents, f"{case}: the episode ended at step {k - 1}, the reference ran {len(actions)} steps"
        obs, rew, _, _, infos = env.step({ag: a[i] for i, ag in enumerate(agents)})
        cum = cum + np.array([rew[ag] for ag in agents])
        if k in kept:
            rows.append(ref.row(obs, infos, agents))
            cums.append(cum)
    assert not env.agents, f"{case}: the episode should have ended after {len(actions)} steps"
    out = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    out["cum_reward"] = np.stack(cums)
    return out


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * (a - b)))


def _compare(case: str, field: str, new: np.ndarray, old: np.ndarray) -> None:
    assert new.shape == old.shape, f"{case}/{field}: shape {new.shape} != reference {old.shape}"
    if field == "obs":
        np.testing.assert_allclose(new, old, rtol=1e-6, atol=4e-6, err_msg=f"{case}/{field}")
        return
    new, old = np.array(new, dtype=float), np.array(old, dtype=float)
    if field in ANGLE_COLUMNS or field in ANGLE_FIELDS:
        col = (..., ANGLE_COLUMNS[field]) if field in ANGLE_COLUMNS else (...,)
        finite = np.isfinite(old[col])
        diff = _angle_diff(new[col][finite], old[col][finite])
        assert np.all(np.abs(diff) <= TOL * np.maximum(1.0, np.abs(old[col][finite]))), f"{case}/{field} angle"
        new[col] = old[col]
    np.testing.assert_allclose(new, old, rtol=TOL, atol=TOL, err_msg=f"{case}/{field}")


@pytest.mark.parametrize("case", list(ref.CASES))
def test_reference_trajectory(case: str, stored: dict[str, np.ndarray]) -> None:
    new = _replay(case, stored)
    fields = [k.split("/", 1)[1] for k in stored if k.startswith(f"{case}/")]
    for field in fields:
        if field in ("actions", "kept_steps"):
            continue
        _compare(case, field, new[field], stored[f"{case}/{field}"])
