"""Cost per agent-step of the simulator core at N = 10 and N = 256, on the complete graph and on a ring.

Issue 24 asks that N = 256 cost at most 2x N = 10 per agent-step where the physics allows it, and that the
complete graph say what the physics forces. This script times ``FormationSim.step`` (the compiled core, no
env layer) on one numba thread, the single env (B = 1) and a batch (B = 64 at N = 10, 8 at N = 256), each
cell the best of ``--repeats`` rounds interleaved with the other cells', the ring on
``consensus_substeps="degree"`` and the complete graph on the default (the two rules agree there), and prints
the Markdown table of ``docs/performance.md`` ("0.6.0")::

    python -m auv_formation_env.scripts.graph_scaling
    python -m auv_formation_env.scripts.graph_scaling --agents 10 64 --repeats 5

The ratios are within one run; the machine's speed drifts between sittings (``docs/performance.md``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
from auv_formation_env.scripts._bench import THROUGHPUT_KW

GRAPHS = {"complete": "n_agents", "ring": "degree"}  # comm_graph -> consensus_substeps
AGENT_STEPS = 20_000  # agent-steps per timing window


def batch_for(n_agents: int) -> int:
    """The batched cell's B: 64 copies up to N = 32, fewer above (2048 vehicles at most)."""
    return max(1, min(64, 2048 // n_agents))


class Cell:
    """One timed configuration: ``batch`` copies of ``n_agents`` on ``graph``, stepped with random actions."""

    def __init__(self, n_agents: int, batch: int, graph: str) -> None:
        from auv_formation_env.config import make_config
        from auv_formation_env.core.sim import FormationSim

        cfg = make_config(n_agents=n_agents, comm_graph=graph, consensus_substeps=GRAPHS[graph], **THROUGHPUT_KW)
        self.agent_steps = batch * n_agents
        self.sim = FormationSim(cfg, batch)
        self.sim.reset(seeds=np.arange(batch, dtype=np.uint64))
        rng = np.random.default_rng(0)
        self.actions = [rng.uniform(-1.0, 1.0, (batch, n_agents, cfg.action_dim)) for _ in range(8)]
        self.steps = max(4, AGENT_STEPS // self.agent_steps)
        self.best = np.inf
        self.window()  # compiled and warm before the timed rounds

    def window(self) -> None:
        """One timing window; keeps the fastest microseconds per agent-step in ``best``."""
        start = time.perf_counter()
        for k in range(self.steps):
            self.sim.step(self.actions[k % 8])
        self.best = min(self.best, 1e6 * (time.perf_counter() - start) / (self.steps * self.agent_steps))


def table(agents: Sequence[int], repeats: int) -> list[str]:
    """Markdown rows: per graph and B, the cost at each N and the ratio of the largest N to the smallest. Every
    cell is timed in each of ``repeats`` rounds, the cells interleaved, and keeps its fastest round: the
    machine's drift (up to 2x within minutes here) then reaches every cell alike."""
    import numba

    numba.set_num_threads(1)
    lo, hi = min(agents), max(agents)
    kinds = (("single (B = 1)", lambda n: 1), ("batched", batch_for))
    cells = {(g, label, n): Cell(n, batch(n), g) for g in GRAPHS for label, batch in kinds for n in agents}
    for _ in range(repeats):
        for cell in cells.values():
            cell.window()
    rows = [f"| graph | copies | {' | '.join(f'N = {n} (us)' for n in agents)} | N = {hi} / N = {lo} |",
            "|---|---|" + "---:|" * (len(agents) + 1)]
    for g in GRAPHS:
        for label, batch in kinds:
            cost = {n: cells[g, label, n].best for n in agents}
            text = " | ".join(f"{cost[n]:.3f} (B = {batch(n)})" for n in agents)
            rows.append(f"| {g} | {label} | {text} | {cost[hi] / cost[lo]:.2f}x |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 256], help="fleet sizes N (default 10 256)")
    parser.add_argument("--repeats", type=int, default=5, help="timing rounds (default 5)")
    args = parser.parse_args(argv)
    if len(args.agents) < 2 or min(args.agents) < 3 or args.repeats < 1:
        parser.error("--agents needs two or more N >= 3 and --repeats >= 1")
    print("\n".join(table(sorted(set(args.agents)), args.repeats)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
