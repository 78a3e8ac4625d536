"""A short soak (``scripts/soak.py`` runs 10^6 agent-steps): memory stays flat over many episodes, with every
step's infos read, through the parallel API and the vector env."""

from __future__ import annotations

import pytest
from auv_formation_env.scripts.soak import rss_mb, soak


def test_rss_is_read():
    assert rss_mb() > 10.0


@pytest.mark.parametrize(("api", "agent_steps"), [("parallel", 60_000), ("vector", 200_000)])
def test_short_soak_memory_flat(api, agent_steps):
    result = soak(api, agent_steps, max_cycles=50, batch=256, reports=5, tolerance_mb=16.0, echo=False)
    assert result["agent_steps"] >= agent_steps
    assert result["env_steps"] * (3 if api == "parallel" else 256 * 3) == result["agent_steps"]
    assert len(result["samples"]) >= 5
    assert result["flat"], result["samples"]
