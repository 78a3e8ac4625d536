"""Where a step's time goes, unit by unit of the compiled core, from Linux ``perf``.

numba's machine code has no symbols that ``perf`` can read, so a profile of a step is a list of bare
addresses. This script compiles the step kernel afresh (into a temporary numba cache: code loaded from the
cache keeps no per-function addresses), writes ``/tmp/perf-<pid>.map`` (perf's map of JIT code: start, size and
name of every function the kernel's library holds; LLVM's own inlining decides which units keep a function of
their own) and then steps the simulator for a while. With ``--report`` it runs itself under ``perf record``
and prints each unit's share of the core's samples as a Markdown table (``docs/performance.md``, "Where the
time goes")::

    python -m auv_formation_env.scripts.profile_core --report --batch 4096 --agents 3 --seconds 20
    python -m auv_formation_env.scripts.profile_core --report --batch 1 --agents 256
    python -m auv_formation_env.scripts.profile_core --report --units-apart

Samples outside the core are listed under their own names when they are the C library functions of
``_OUTSIDE`` (glibc's ``atan2``, which the step called until 0.6.3; the Gauss-Markov current's ``log`` and
``cos`` are not listed) and left out otherwise (Python). A unit that LLVM inlined counts towards its caller:
since 0.6.2 the orchestrators (``core.jit.njit_unit``: ``_step_chunk``, ``task_chunk``, ``info_copy``, ...)
are inlined into the kernel, and their work shows as the kernel's. ``--units-apart`` compiles them without
their ``alwaysinline`` attribute (nor that of ``core.jit.njit_inline``'s other units, ``mathfn.atan2`` among
them), so that each is a row of its own; that is not the shipped build (its loop of ``atan2`` calls, for one,
stays scalar). The compilation takes one to three minutes; the shares are of one thread
(``NUMBA_NUM_THREADS=1``, set here).
This is a development tool: nothing imports it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

_OUTSIDE = ("atan2",)  # C library functions reported by name (module docstring)
_CORE_MODULES = ("sim", "physics", "task", "info", "channel", "consensus", "vehicle", "paths", "mathfn", "rk4",
                 "chunks", "current", "rng")  # the first part of a core unit's short name


def short_name(symbol: str) -> str:
    """``module.function`` of a numba symbol (``_ZN17auv_formation_env4core7physics13sense_chunk...``)."""
    names, rest = [], symbol.removeprefix("_ZN")
    while rest[:1].isdigit():
        length = re.match(r"\d+", rest)
        if length is None:
            break
        n = int(length.group())
        start = len(length.group())
        names.append(rest[start:start + n])
        rest = rest[start + n:]
        if rest[:1] == "B" or len(names) > 6:
            break
    qualified = [n for n in names if n not in ("auv_formation_env", "core")]
    return ".".join(qualified).replace("_3cunit_3e", "").replace("_3clocals_3e", "<locals>") or symbol[:60]


def write_perf_map(kernel, path: Path) -> int:
    """Write perf's map of the functions in ``kernel``'s last compiled library; the number written."""
    library = list(kernel.overloads.values())[-1].library
    rows = []
    for fn in library._final_module.functions:  # noqa: SLF001 - numba keeps no public list
        if fn.is_declaration:
            continue
        address = library.get_pointer_to_function(fn.name)
        if address:
            rows.append((address, short_name(fn.name)))
    rows.sort()
    with path.open("w") as fh:
        for (start, name), (following, _) in zip(rows, rows[1:] + [(rows[-1][0] + 4096, "")], strict=True):
            fh.write(f"{start:x} {following - start:x} {name}\n")
    return len(rows)


def run_steps(batch: int, agents: int, seconds: float, graph: str = "complete", substeps: str = "n_agents",
              units_apart: bool = False) -> None:
    """Compile, map and step a ``batch``-copy simulator of ``agents`` AUVs on the ``comm_graph`` ``graph`` (with
    ``consensus_substeps`` ``substeps``) for ``seconds`` (the profiled part); ``units_apart``: without the
    inlined units' ``alwaysinline`` attribute (module docstring)."""
    import numpy as np

    if units_apart:  # before anything is compiled: the attribute is set as each unit's library is optimised
        from auv_formation_env.core import jit

        jit._mark_always_inline = lambda library: None
    from auv_formation_env.core import sim as simmod
    from auv_formation_env.vector import AUVFormationVectorEnv

    env = AUVFormationVectorEnv(num_envs=batch, n_agents=agents, max_cycles=10**9, terminate_on_collision=False,
                                divergence_bound=1e9, comm_graph=graph, consensus_substeps=substeps)
    env.reset(seed=0)
    sim = env.sim
    action = np.ascontiguousarray(np.random.default_rng(0).uniform(-1.0, 1.0, (batch, agents, sim.A)))
    kernel = simmod.step_kernel_serial
    args = (sim.params, sim.state, sim.outputs, sim.work, action, True, True)  # the task layer, the infos
    step = simmod.entry_point(kernel, args)
    step(*args)
    n = write_perf_map(kernel, Path(f"/tmp/perf-{os.getpid()}.map"))
    print(f"mapped {n} functions of the step kernel; stepping for {seconds} s", file=sys.stderr)
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        step(*args)


def shares(report: str) -> list[tuple[str, float]]:
    """(unit, share of the core's samples) from ``perf report --sort sym --stdio``, largest first."""
    totals: dict[str, float] = defaultdict(float)
    for line in report.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+\[\.\]\s+(\S+)", line)
        if not m:
            continue
        name = m.group(2)
        if "." in name and not name.startswith("0x") and name.split(".")[0] in _CORE_MODULES:
            totals[name] += float(m.group(1))
        elif any(f in name for f in _OUTSIDE):
            totals[f"libm {name.strip('_')}"] += float(m.group(1))
    core = sum(totals.values()) or 1.0
    return sorted(((k, 100.0 * v / core) for k, v in totals.items()), key=lambda kv: -kv[1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=4096, help="copies B (default 4096)")
    parser.add_argument("--agents", type=int, default=3, help="AUVs N (default 3)")
    parser.add_argument("--seconds", type=float, default=20.0, help="stepping time after compilation (s)")
    parser.add_argument("--graph", default="complete", choices=("complete", "ring", "chain"),
                        help="comm_graph (default complete)")
    parser.add_argument("--substeps", default="n_agents", choices=("n_agents", "degree"),
                        help="consensus_substeps (default n_agents)")
    parser.add_argument("--report", action="store_true", help="run under `perf record` and print the shares")
    parser.add_argument("--units-apart", action="store_true",
                        help="compile the inlined units (the orchestrators, mathfn.atan2) as functions of their own")
    args = parser.parse_args(argv)
    if args.batch < 1 or args.agents < 2 or args.seconds <= 0:
        parser.error("--batch must be >= 1, --agents >= 2 and --seconds > 0")
    if not args.report:
        run_steps(args.batch, args.agents, args.seconds, args.graph, args.substeps, args.units_apart)
        return 0
    if shutil.which("perf") is None:
        parser.error("--report needs Linux perf on PATH (apt-get install linux-perf)")
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp, NUMBA_NUM_THREADS="1")
        data = Path(tmp) / "perf.data"
        child = [sys.executable, "-m", "auv_formation_env.scripts.profile_core", "--batch", str(args.batch),
                 "--agents", str(args.agents), "--seconds", str(args.seconds), "--graph", args.graph,
                 "--substeps", args.substeps] + (["--units-apart"] if args.units_apart else [])
        subprocess.run(["perf", "record", "-q", "-o", str(data), "--", *child], env=env, check=True)
        report = subprocess.run(["perf", "report", "-i", str(data), "--sort", "sym", "--stdio"], env=env,
                                check=True, capture_output=True, text=True).stdout
    apart = ", units apart" if args.units_apart else ""
    case = f"B = {args.batch}, N = {args.agents}, {args.graph} graph, {args.substeps} sub-steps, 1 thread{apart}"
    print(f"| unit ({case}) | share of the core's samples |")
    print("| --- | ---: |")
    for name, share in shares(report):
        if share >= 0.1:
            print(f"| `{name}` | {share:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
