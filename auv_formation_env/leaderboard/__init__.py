"""Leaderboard of auv_formation_v0: every available policy x a suite of scenarios x fixed seeds.

``python scripts/leaderboard.py [--quick]`` or ``auv-formation leaderboard``; programmatically::

    from auv_formation_env.leaderboard import run_leaderboard
    summary = run_leaderboard(["smc:tuned", "zero"], ["payload_step"], seeds=2)
    print(summary["table"])

Modules, each importing only those listed before it:

* :mod:`.metrics`: per-episode metrics from infos, bootstrap CIs, ranks;
* :mod:`.scenarios`: the suite (:data:`LEADERBOARD_SCENARIOS`);
* :mod:`.registry`: policy names (``zero``, ``smc:tuned``, ``agent:ppo``, paths, ``module:Class``) to objects;
* :mod:`.jobs`: the job model (one episode: policy x scenario x seed, its record key);
* :mod:`.store`: the episode store (``episodes.jsonl``, its validation and repair, the trajectory files);
* :mod:`.episode`: one episode (what a worker of any backend runs);
* :mod:`.workers`: the local backend's process pool;
* :mod:`.ray_backend`: the same episodes as Ray tasks (``backend="ray", address=None``);
* :mod:`.report`: Markdown, CSV, plots; :mod:`.page`: the static page ``leaderboard.html``;
* :mod:`.runner`: the driver (``run_jobs``, ``run_leaderboard``) and the command line.

Importing this package imports the env (and so PettingZoo) only when an episode is run, and ray only when
the Ray backend runs.
"""

from __future__ import annotations

from .episode import run_episode
from .metrics import METRICS, aggregate, bootstrap_ci, convergence_time, episode_metrics
from .registry import PolicyUnsupported, available_policies, check_policy, make_policy
from .runner import main, run_leaderboard
from .scenarios import LEADERBOARD_SCENARIOS, SCENARIOS, Scenario, get_scenario, resolve_scenarios

__all__ = [
    "LEADERBOARD_SCENARIOS",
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
