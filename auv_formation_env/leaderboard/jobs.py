"""The leaderboard's job model: one job is one (policy, scenario, seed) episode, named by its record key.

The key is ``scenario|policy|seed|fingerprint|v<RECORD_VERSION>``: the fingerprint hashes the scenario's env
keywords and horizon by content (stable across processes), so ``--quick`` and full runs can share an output
folder, and the version invalidates records of older metric definitions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .scenarios import Scenario

__all__ = ["RECORD_VERSION", "Job", "make_jobs", "pending_jobs", "record_key"]

RECORD_VERSION = 2  # bump when a metric definition changes: older records are then not resumed


@dataclass(frozen=True)
class Job:
    policy: str
    scenario: Scenario
    seed: int
    save_trajectory: bool = False

    @property
    def key(self) -> str:
        return record_key(self.scenario, self.policy, self.seed)


def record_key(scenario: Scenario, policy: str, seed: int) -> str:
    return f"{scenario.name}|{policy}|{int(seed)}|{scenario.fingerprint()}|v{RECORD_VERSION}"


def make_jobs(policies: Sequence[str], scenarios: Sequence[Scenario]) -> list[Job]:
    """Every policy x scenario x seed; the first seed of each pair also saves its trajectory."""
    return [
        Job(p, s, seed, save_trajectory=(k == 0))
        for s in scenarios
        for p in policies
        for k, seed in enumerate(s.seeds)
    ]



def pending_jobs(tasks: Sequence[Job], done: dict[str, dict], max_episodes: int | None) -> list[Job]:
    """The tasks not in ``done``, each key once, long episodes first (load balance), at most ``max_episodes``."""
    seen: set[str] = set(done)
    todo = [t for t in tasks if not (t.key in seen or seen.add(t.key))]
    todo.sort(key=lambda t: -t.scenario.horizon * t.scenario.config().n_agents)
    return todo if max_episodes is None else todo[: max(0, int(max_episodes))]
