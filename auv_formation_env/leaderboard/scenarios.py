"""The leaderboard's scenario suite: named env configurations with fixed seeds.

Every policy sees, for a given scenario and seed, the same initial state, current, packet losses and
payload events (the env draws all of them from the reset seed). All scenarios except the two paper ones
start from the default RL scenario of ``auv_formation_v0`` (N = 3 in a 15 m wedge on the 100 m circle,
dt = 0.5 s, actuator limits on, acoustic channel with 10 % loss, collisions terminate) and change what
their description says.

Horizons (documented choices, sized so the full default leaderboard runs within 15 minutes on 2 CPU
cores):

* RL-style scenarios: 600 control steps = 300 s (the env's own default is 1000 steps);
* ``paper_circle`` / ``paper_sinusoid``: the paper presets (dt = 0.1 s, unlimited actuators, perfect
  comms, the paper's initial conditions) **shortened to 600 s** (6000 steps; the paper and
  ``scripts/reproduce_paper.py`` run 1800 s). The paper's initial conditions are fixed, so one seed is
  enough (every seed gives the same episode). The circle's payload events (450 s) fall inside the
  shortened horizon, the sinusoid's (1200 s) do not: payload changes are covered by ``payload_step``.

``--quick`` runs :data:`QUICK_SCENARIOS` with 2 seeds and horizons scaled by :data:`QUICK_HORIZON_SCALE`.

Measured on the project's 2-core machine (shared with other jobs, load 2-6), 2 workers: the full default
(11 policies x 9 scenarios = 407 episodes, 265 s of episode CPU time) took 5-7 min wall; ``--quick``
(77 episodes) about 30 s.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..config import EnvConfig, make_config

__all__ = [
    "QUICK_HORIZON_SCALE",
    "QUICK_SCENARIOS",
    "QUICK_SEEDS",
    "SCENARIOS",
    "Scenario",
    "get_scenario",
    "resolve_scenarios",
]


@dataclass(frozen=True)
class Scenario:
    """One leaderboard scenario.

    ``env_kwargs`` are ``auv_formation_v0.parallel_env`` keywords (stored as sorted items so the
    dataclass stays hashable); ``horizon`` is the episode length in control steps (``max_cycles``);
    ``seeds`` are the reset seeds every policy is evaluated on.
    """

    name: str
    description: str
    env_items: tuple = ()
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    horizon: int = 600
    tags: tuple[str, ...] = field(default=())

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.env_items)

    @property
    def dt(self) -> float:
        return self.config().dt

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.dt

    def config(self, horizon: int | None = None, **overrides: Any) -> EnvConfig:
        """The scenario's :class:`EnvConfig` (``max_cycles`` = horizon), with optional overrides."""
        kw = self.env_kwargs
        kw["max_cycles"] = int(self.horizon if horizon is None else horizon)
        kw.update(overrides)
        return make_config(**kw)

    def with_(self, *, seeds: tuple[int, ...] | None = None, horizon: int | None = None) -> Scenario:
        """A copy with other seeds and/or horizon (``--seeds``, ``--horizon-scale``, ``--quick``)."""
        return Scenario(
            self.name, self.description, self.env_items,
            tuple(self.seeds if seeds is None else seeds),
            int(self.horizon if horizon is None else horizon), self.tags,
        )

    def fingerprint(self) -> str:
        """Short hash of everything that defines an episode but the seed (env kwargs and horizon)."""
        blob = json.dumps([sorted(self.env_items, key=lambda kv: kv[0]), self.horizon], default=repr)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]


def _scenario(
    name: str, description: str, seeds: tuple[int, ...], horizon: int, tags: tuple[str, ...] = (), **env: Any
) -> Scenario:
    make_config(**env)  # validate at import time
    return Scenario(name, description, tuple(sorted(env.items())), seeds, horizon, tags)


def _seeds(base: int, n: int = 5) -> tuple[int, ...]:
    return tuple(range(base, base + n))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        _scenario(
            "paper_circle",
            "Paper circle (preset paper_circle: dt 0.1 s, unlimited actuators, perfect comms, paper initial "
            "conditions, payload +20/+30/+50 kg at 450 s), shortened to 600 s (paper: 1800 s); deterministic, "
            "1 seed",
            (0,), 6000, ("deterministic",), scenario="paper_circle",
        ),
        _scenario(
            "paper_sinusoid",
            "Paper sinusoid (preset paper_sinusoid), shortened to 600 s (paper: 1800 s, payload at 1200 s is "
            "beyond the shortened horizon); deterministic, 1 seed",
            (0,), 6000, ("deterministic",), scenario="paper_sinusoid",
        ),
        _scenario(
            "payload_step",
            "Default RL scenario with payload steps mid-episode: +50 kg (auv_0), +30 kg (auv_1), -20 kg "
            "(auv_2) at 150 s",
            _seeds(100), 600, payload_events=((150.0, 0, 50.0), (150.0, 1, 30.0), (150.0, 2, -20.0)),
        ),
        _scenario(
            "current_constant",
            "Default RL scenario in a constant 0.3 m/s current, direction random per seed",
            _seeds(200), 600, current="constant", current_speed=0.3,
        ),
        _scenario(
            "current_turbulent",
            "Default RL scenario in a Gauss-Markov current: mean 0.2 m/s, sigma 0.1 m/s per axis, tau 60 s",
            _seeds(300), 600, current="gauss_markov", current_speed=0.2, current_sigma=0.1, current_tau=60.0,
        ),
        _scenario(
            "lossy_acoustics",
            "Default RL scenario with a poor acoustic channel: 50 % packet loss, 4 s broadcast period, 1 s "
            "modem latency",
            _seeds(400), 600, packet_loss=0.5, comm_period=4.0, modem_latency=1.0,
        ),
        _scenario(
            "sparse_range_limited",
            "Default RL scenario on a chain graph with 30 m acoustic range, distance-growing loss and only "
            "auv_0 knowing the leader",
            _seeds(500), 600, comm_graph="chain", comm_range=30.0, packet_loss_model="distance",
            leader_access="first",
        ),
        _scenario(
            "fleet_wedge_10",
            "Default RL scenario with N = 10 AUVs in a wedge",
            _seeds(600), 600, n_agents=10, formation="wedge",
        ),
        _scenario(
            "underactuated",
            "Default RL scenario with action_mode='thrust_yaw' (surge force and yaw moment only, no sway)",
            _seeds(700), 600, action_mode="thrust_yaw",
        ),
    )
}

QUICK_SCENARIOS = ("paper_circle", "payload_step", "lossy_acoustics", "underactuated")
QUICK_SEEDS = 2
QUICK_HORIZON_SCALE = 0.25


def get_scenario(name: str) -> Scenario:
    """The named scenario; ``ValueError`` naming the allowed ones otherwise."""
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; allowed: {', '.join(SCENARIOS)}") from None


def resolve_scenarios(
    names: list[str] | None = None,
    *,
    quick: bool = False,
    n_seeds: int | None = None,
    horizon_scale: float | None = None,
) -> list[Scenario]:
    """Scenarios by name (default: all, or the quick subset), with seeds cut and horizons scaled."""
    if names is None or len(names) == 0:
        names = list(QUICK_SCENARIOS if quick else SCENARIOS)
    out = []
    for name in names:
        s = get_scenario(name)
        seeds = s.seeds
        k = n_seeds if n_seeds is not None else (QUICK_SEEDS if quick else None)
        if k is not None:
            if k < 1:
                raise ValueError(f"number of seeds must be >= 1, got {k}")
            if k <= len(seeds) or "deterministic" in s.tags:  # every seed gives the same episode there
                seeds = tuple(seeds[:k])
            else:
                seeds = tuple(range(seeds[0], seeds[0] + k))
        scale = horizon_scale if horizon_scale is not None else (QUICK_HORIZON_SCALE if quick else 1.0)
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"horizon scale must be a positive number, got {scale!r}")
        out.append(s.with_(seeds=seeds, horizon=max(2, round(s.horizon * scale))))
    return out


def scenario_table(scenarios: Mapping[str, Scenario] | None = None) -> str:
    """Markdown list of the scenarios (name, horizon, seeds, description)."""
    rows = ["| scenario | horizon | seeds | description |", "|---|---|---|---|"]
    for s in (scenarios or SCENARIOS).values():
        rows.append(f"| `{s.name}` | {s.horizon} steps ({s.horizon_s:g} s) | {len(s.seeds)} | {s.description} |")
    return "\n".join(rows)
