"""Leaderboard of auv_formation_v0: every available policy x a suite of scenarios x fixed seeds.

``python scripts/leaderboard.py [--quick]`` or ``auv-formation leaderboard``; programmatically::

    from auv_formation_env.leaderboard import run_leaderboard
    summary = run_leaderboard(["smc:tuned", "zero"], ["payload_step"], seeds=2)
    print(summary["table"])

Modules: :mod:`.scenarios` (the suite), :mod:`.policies` (the registry), :mod:`.metrics` (per-episode
metrics from infos, bootstrap CIs, ranks), :mod:`.runner` (parallel, resumable execution, CLI),
:mod:`.ray_backend` (the same episodes as Ray tasks: ``run_leaderboard(..., backend="ray", address=None)``,
``--backend ray [--address ADDR]``) and :mod:`.report` (Markdown, CSV, plots). Importing this package imports
the env (and so PettingZoo) only when an episode is run, and ray only when the Ray backend runs.
"""

from __future__ import annotations

from .metrics import METRICS, aggregate, bootstrap_ci, convergence_time, episode_metrics
from .policies import PolicyUnsupported, available_policies, check_policy, make_policy
from .runner import main, run_episode, run_leaderboard
from .scenarios import SCENARIOS, Scenario, get_scenario, resolve_scenarios

__all__ = [
    "METRICS",
    "SCENARIOS",
    "PolicyUnsupported",
    "Scenario",
    "aggregate",
    "available_policies",
    "bootstrap_ci",
    "check_policy",
    "convergence_time",
    "episode_metrics",
    "get_scenario",
    "main",
    "make_policy",
    "resolve_scenarios",
    "run_episode",
    "run_leaderboard",
]
