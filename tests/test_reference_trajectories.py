"""The physics keeps its reference trajectories (tests/reference_cases.py): 13 configurations, 2000 steps.

The same closed loop runs again (``reference_cases.feedback``); every recorded quantity must agree to 1e-9
(absolute, or relative for large values), angles modulo 2 pi, float32 observations to a few of their ulps.
"""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from tests import reference_cases as ref

TOL = 1e-9
# Per-case tolerances where round-off alone moves the trajectory further (explained in the closing note of
# issue 9): NumPy 2 evaluates float64 tanh with its own SIMD routine, which differs in the last bit from the C
# library's tanh (the compiled core's) for about a third of all arguments; the consensus law calls tanh at
# every RK4 stage. In the N = 10 lossy sinusoid the fleet passes through close encounters (2.1 m centre
# distance) where the closed loop is sensitive, and the 1e-16 difference grows to ~1e-6 m in position (1e-5
# relative in tau) while every discrete event (deliveries, packet losses, neighbour order, termination) stays identical.
CASE_TOL = {"n10_sinusoid_lossy": 1e-5}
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
    n_steps = int(stored[f"{case}/n_steps"])
    kept = set(stored[f"{case}/kept_steps"].tolist())
    rows, cum, cums = [ref.row(obs, infos, agents)], np.zeros(len(agents)), [np.zeros(len(agents))]
    for k in range(1, n_steps + 1):
        assert env.agents, f"{case}: the episode ended at step {k - 1}, the reference ran {n_steps} steps"
        a = ref.feedback(infos, agents, env.config, case, k - 1)
        obs, rew, _, _, infos = env.step({ag: a[i] for i, ag in enumerate(agents)})
        cum = cum + np.array([rew[ag] for ag in agents])
        if k in kept:
            rows.append(ref.row(obs, infos, agents))
            cums.append(cum)
    assert not env.agents, f"{case}: the episode should have ended after {n_steps} steps"
    out = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    out["cum_reward"] = np.stack(cums)
    return out


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * (a - b)))


def _compare(case: str, field: str, new: np.ndarray, old: np.ndarray) -> None:
    if field == "obs" and new.shape[-1] > old.shape[-1]:
        # 0.2.0: K = n_neighbors slots at every fleet size (0.1.0 had min(n_neighbors, N - 1)); the extra
        # slots of a small fleet hold no vehicle and must be all zero
        assert not np.any(new[..., old.shape[-1]:]), f"{case}/obs: slots beyond the N - 1 other vehicles"
        new = new[..., : old.shape[-1]]
    assert new.shape == old.shape, f"{case}/{field}: shape {new.shape} != reference {old.shape}"
    tol = CASE_TOL.get(case, TOL)
    if field == "n_heard":
        np.testing.assert_array_equal(new, old, err_msg=f"{case}/{field}")
        return
    if field == "obs":
        np.testing.assert_allclose(new, old, rtol=1e-6, atol=max(4e-6, tol), err_msg=f"{case}/{field}")
        return
    new, old = np.array(new, dtype=float), np.array(old, dtype=float)
    if field in ANGLE_COLUMNS or field in ANGLE_FIELDS:
        col = (..., ANGLE_COLUMNS[field]) if field in ANGLE_COLUMNS else (...,)
        finite = np.isfinite(old[col])
        diff = _angle_diff(new[col][finite], old[col][finite])
        assert np.all(np.abs(diff) <= tol * np.maximum(1.0, np.abs(old[col][finite]))), f"{case}/{field} angle"
        new[col] = old[col]
    np.testing.assert_allclose(new, old, rtol=tol, atol=tol, err_msg=f"{case}/{field}")


@pytest.mark.parametrize("case", list(ref.CASES))
def test_reference_trajectory(case: str, stored: dict[str, np.ndarray]) -> None:
    new = _replay(case, stored)
    fields = [k.split("/", 1)[1] for k in stored if k.startswith(f"{case}/")]
    for field in fields:
        if field in ("n_steps", "kept_steps"):
            continue
        _compare(case, field, new[field], stored[f"{case}/{field}"])
