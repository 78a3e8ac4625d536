"""What each unit of the compiled core costs in its context: how much faster a step runs without it.

``profile_core`` attributes each sample to the function it lands in, and LLVM inlines most units into their
callers, so its shares are of whatever a function took in (``task.task_chunk`` holds the reference, the
errors, the rewards ...), and timing a unit alone measures it without the caches, the branch history and the
calling context of the step. An ablation measures the unit where it runs: this script copies the package
twice into a temporary folder under other names, a copy as it is and one with the unit's call removed (the
statement replaced by ``pass``), imports both into one process, and times their steps alternately, each
round the same number of steps of the same configuration under the same actions::

    python -m auv_formation_env.scripts.ablate_core
    python -m auv_formation_env.scripts.ablate_core --cases 3x4096 3x1 --units observation broadcast
    python -m auv_formation_env.scripts.ablate_core --cases 3x4096 --together --without-infos \
        --units broadcast delivery sums feed-forward observation

A unit's figure is ``1 - r0 / r``, with r the median over the rounds of the intact copy's time over the
ablated copy's, and r0 the same median for a second intact copy (the harness's own bias, a few per cent: two
imported copies of the same code do not time the same): the share of the step that goes when the unit does.
Removing a unit also removes the work its results would cause downstream (without ``channel.broadcast`` no
message arrives, so the deliveries, the consensus sums and the neighbour slots get cheaper) and leaves the
episode on another course, so a figure is an upper bound of the unit's own cost and the figures do not add up
to 100 %. With ``--together`` the chosen units go from one copy at once, in one row: what the step would save
if they all cost nothing (``docs/performance.md``, "What the last target needs", has such a run of the per-copy
units). Every copy compiles the core afresh: about 1.5 minutes per unit on 2 cores, one numba thread
(``NUMBA_NUM_THREADS=1``) in the timed process. ``docs/performance.md`` ("After 0.6.0: where the rest of the N = 3
step goes") has a run of every unit.
This is a development tool: nothing imports it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from auv_formation_env.scripts._bench import THROUGHPUT_KW

PACKAGE = "auv_formation_env"
# unit -> (module of the call site in core/, the first characters of the call statement: unique in the module)
UNITS: dict[str, tuple[str, str]] = {
    "reference (task.chunk_reference)": ("task", "    chunk_reference(P, S, O, W, lo, hi)"),
    "errors (task.errors)": ("task", "        errors(chunk_rows(S.x, start, stop)"),
    "observation (task.observation)": ("task", "    observation(x, S.cos_psi[b]"),
    "rewards (task.rewards)": ("task", "    rewards(chunk_rows(O.pos_error"),
    "infos' message table (task.message_table)": ("task", "        message_table(table"),
    "packed infos (info.info_copy)": ("sim", "                info_copy(P, S, O, b)"),
    "broadcast (channel.broadcast)": ("physics", "        channel.broadcast(fire"),
    "delivery (channel.deliver)": ("physics", "    channel.deliver(t, arrival"),
    "sums (physics.consensus_terms)": ("physics", "        consensus_terms(S.t[b]"),
    "feed-forward (physics.feedforward_terms)": ("physics", "        feedforward_terms(S.t[b]"),
    "consensus RK4 (physics.advance_consensus)": ("physics", "    advance_consensus(chunk_rows(S.theta"),
    "plant RK4 (physics.advance_plant)": ("physics", "    advance_plant(x, tau"),
}
ROUNDS = 30
AGENT_STEPS = 60_000  # agent-steps per round of one side


def _statement_end(lines: list[str], start: int) -> int:
    """The index of the last line of the statement (a call, maybe over several lines) that starts at ``start``."""
    depth, end = 0, start
    while True:
        depth += lines[end].count("(") - lines[end].count(")")
        if depth <= 0:
            return end
        end += 1


def without_call(source: str, call: str) -> str:
    """``source`` with the statement starting with ``call`` (at the start of a line, once) replaced by ``pass``."""
    lines = source.split("\n")
    starts = [i for i, line in enumerate(lines) if line.startswith(call)]
    if len(starts) != 1:
        raise ValueError(f"the call {call.strip()!r} starts {len(starts)} lines, not one: update ablate_core.UNITS")
    start = starts[0]
    indent = lines[start][: len(lines[start]) - len(lines[start].lstrip())]
    lines[start:_statement_end(lines, start) + 1] = [indent + "pass  # ablated"]
    return "\n".join(lines)


def copy_package(source: Path, root: Path, name: str, units: Sequence[str] = ()) -> None:
    """The package at ``source`` as package ``name`` under ``root`` (every ``auv_formation_env`` in its Python
    sources renamed), with the call of each of ``units`` (keys of :data:`UNITS`) removed."""
    target = root / name
    shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    for path in target.rglob("*.py"):
        path.write_text(path.read_text().replace(PACKAGE, name))
    for unit in units:
        module, call = UNITS[unit]
        path = target / "core" / f"{module}.py"
        path.write_text(without_call(path.read_text(), call))


def time_pair(base: str, other: str, cases: list[tuple[int, int]], infos: bool = True) -> list[float]:
    """Per case (N, B), the median over :data:`ROUNDS` alternating rounds of package ``base``'s step time over
    package ``other``'s (both importable, compiled here); ``infos=False``: the step without its infos
    (``FormationSim.step(action, infos=False)``, the core the benchmark's "without infos" rows time)."""
    import importlib

    import numba

    jits = [importlib.import_module(f"{p}.core.jit") for p in (PACKAGE, base, other)]
    jits[0]._UNITS.update(jits[1]._UNITS, jits[2]._UNITS)  # the codegen patches are the first package's (core.jit)
    jits[0]._INLINED.update(jits[1]._INLINED, jits[2]._INLINED)
    numba.set_num_threads(1)
    medians = []
    for n, b in cases:
        sides = []
        for p in (base, other):
            config, sim_module = importlib.import_module(f"{p}.config"), importlib.import_module(f"{p}.core.sim")
            cfg = config.make_config(n_agents=n, **THROUGHPUT_KW)
            sim = sim_module.FormationSim(cfg, b)
            sim.reset(seeds=np.arange(b, dtype=np.uint64))
            actions = [np.random.default_rng(k).uniform(-1.0, 1.0, (b, n, cfg.action_dim)) for k in range(4)]
            sim.step(actions[0], infos=infos)
            sides.append((sim, actions))
        steps = max(3, AGENT_STEPS // (b * n))
        ratios = []
        for r in range(ROUNDS):
            took = [0.0, 0.0]
            for side in ((0, 1) if r % 2 == 0 else (1, 0)):
                sim, actions = sides[side]
                start = time.perf_counter()
                for k in range(steps):
                    sim.step(actions[k % 4], infos=infos)
                took[side] = time.perf_counter() - start
            ratios.append(took[0] / took[1])
        medians.append(float(np.median(ratios)))
    return medians


def run_child(root: Path, other: str, cases: list[tuple[int, int]], infos: bool = True) -> list[float]:
    """:func:`time_pair` of the intact copy against ``other`` in a fresh process of one numba thread."""
    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONPATH=f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    flags = ["--cases", *(f"{n}x{b}" for n, b in cases), *([] if infos else ["--without-infos"])]
    out = subprocess.run([sys.executable, "-m", f"{PACKAGE}.scripts.ablate_core", "--child", other, *flags], env=env,
                         check=True, capture_output=True, text=True).stdout
    return [float(v) for v in out.split()[-len(cases):]]


def shares(bias: list[float], ratios: list[float]) -> list[float]:
    """The share of the step (0..1) that goes without the unit, per case: 1 - r0 / r."""
    return [1.0 - r0 / r for r0, r in zip(bias, ratios, strict=True)]


def parse_case(text: str) -> tuple[int, int]:
    n, _, b = text.partition("x")
    if not (n.isdigit() and b.isdigit()) or int(n) < 2 or int(b) < 1:
        raise argparse.ArgumentTypeError(f"a case is NxB (agents x copies, N >= 2, B >= 1), got {text!r}")
    return int(n), int(b)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", type=parse_case, default=[(3, 4096), (3, 1)],
                        help="NxB configurations to time (default 3x4096 3x1)")
    parser.add_argument("--units", nargs="+", default=None, help="units to ablate, by the word before the "
                        f"parenthesis (default all: {', '.join(u.split()[0] for u in UNITS)})")
    parser.add_argument("--together", action="store_true", help="remove the chosen units from one copy at once "
                        "(one row) instead of one copy per unit")
    parser.add_argument("--without-infos", action="store_true", help="time the step without its infos "
                        "(the core of the benchmark's 'without infos' rows)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        ratios = time_pair("auv_ablate_base", args.child, args.cases, not args.without_infos)
        print(" ".join(f"{r:.6f}" for r in ratios))
        return 0
    chosen = [u for u in UNITS if args.units is None or u.split()[0] in args.units]
    if not chosen:
        parser.error(f"--units: none of {args.units} is a unit; choose from {[u.split()[0] for u in UNITS]}")
    source = Path(__import__(PACKAGE).__file__).parent
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        copy_package(source, root, "auv_ablate_base")
        copy_package(source, root, "auv_ablate_same")
        infos = not args.without_infos
        bias = run_child(root, "auv_ablate_same", args.cases, infos)
        header = " | ".join(f"N = {n}, B = {b}" for n, b in args.cases)
        print(f"| unit removed{'' if infos else ' (the step without infos)'} | {header} |")
        print("|---|" + "---:|" * len(args.cases))
        print("| (nothing: the harness's bias, intact / intact) | " + " | ".join(f"{r:.3f}x" for r in bias) + " |")
        groups = [chosen] if args.together else [[unit] for unit in chosen]
        for k, units in enumerate(groups):
            name = f"auv_ablate_{k}"
            copy_package(source, root, name, units)
            got = shares(bias, run_child(root, name, args.cases, infos))
            label = units[0] if len(units) == 1 else "together: " + ", ".join(u.split()[0] for u in units)
            print(f"| {label} | " + " | ".join(f"{100 * s:.1f} %" for s in got) + " |", flush=True)
            shutil.rmtree(root / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
