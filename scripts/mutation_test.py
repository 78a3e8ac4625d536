"""A small mutation-testing pass over ``auv_formation_env/core/``: do the tests notice a wrong physics line?

``python -m auv_formation_env.scripts.mutation_test [--mutants 40] [--seed 0] [--timeout 240] [--out FILE]
[-- pytest args]``

1. Copies the repository (tracked files) into a temporary folder.
2. Lists every mutation site of the core's model source (``ast``; not ``jit.py``/``warmup.py``): arithmetic
   operators (``+ <-> -``, ``* <-> /``), comparisons (``< <-> <=``, ``> <-> >=``, ``== <-> !=``), boolean operators
   (``and <-> or``), ``min <-> max`` and numeric constants (``c -> c + 1`` for integers, ``c -> 1.5 c``
   otherwise); docstrings, ``__all__`` and type annotations are not mutated.
3. Draws ``--mutants`` of them with ``--seed`` (stratified over the core's files), and for each one writes the
   mutated module into the copy and runs the test selection there. The copy's numba cache is stamped with
   the core's source hash, so each mutant recompiles the kernels it runs (about a minute);
   ``--disable-jit`` runs them as plain Python instead (``NUMBA_DISABLE_JIT=1``: no compilation, but the
   tests run far slower). A mutant is *killed* when the tests fail or run past ``--timeout`` seconds,
   *survived* when they pass.

Writes a JSON report (``--out``, default ``outputs/mutation/report.json``, atomically after every mutant; a
rerun with the same seed skips the mutants already done) and prints the kill rate.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = Path("auv_formation_env/core")
DEFAULT_TESTS = ("tests/test_reference_trajectories.py", "tests/test_physics.py", "tests/test_oracles.py")
NOT_MODEL = ("__init__.py", "jit.py", "warmup.py")  # compiler plumbing and the cache warm-up, not the model
SWAPS: dict[type, type] = {
    ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
    ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
    ast.And: ast.Or, ast.Or: ast.And,
}


@dataclass(frozen=True)
class Mutant:
    file: str  # path relative to the repository
    index: int  # the index-th site of that file, in ast.walk order
    line: int
    kind: str  # what changes, e.g. "Add -> Sub"


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes never mutated: docstrings, ``__all__`` and annotations (and what they contain)."""
    skip: set[int] = set()

    def cover(node: ast.AST | None) -> None:
        if node is not None:
            skip.update(id(n) for n in ast.walk(node))

    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        first = body[0] if isinstance(body, list) and body else None
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
            cover(first)
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            cover(node)
        if isinstance(node, (ast.arg, ast.AnnAssign)):
            cover(node.annotation)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            cover(node.returns)
    return skip


def _site_kind(node: ast.AST) -> str | None:
    """What mutating ``node`` does, or None if it is not a mutation site."""
    if isinstance(node, (ast.BinOp, ast.BoolOp)) and type(node.op) in SWAPS:
        return f"{type(node.op).__name__} -> {SWAPS[type(node.op)].__name__}"
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in SWAPS:
        return f"{type(node.ops[0]).__name__} -> {SWAPS[type(node.ops[0])].__name__}"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("min", "max"):
        return f"{node.func.id} -> {'max' if node.func.id == 'min' else 'min'}"
    if isinstance(node, ast.Constant) and type(node.value) in (int, float) and not isinstance(node.value, bool):
        return f"constant {node.value!r} -> {_mutated_constant(node.value)!r}"
    return None


def _mutated_constant(value: int | float) -> int | float:
    return value + 1 if isinstance(value, int) else (1.5 * value if value != 0.0 else 1.0)


def _sites(tree: ast.AST) -> Iterator[tuple[int, ast.AST, str]]:
    skip = _skipped_nodes(tree)
    i = 0
    for node in ast.walk(tree):
        kind = None if id(node) in skip else _site_kind(node)
        if kind is not None:
            yield i, node, kind
            i += 1


def list_mutants(root: Path = ROOT) -> list[Mutant]:
    out = []
    for path in sorted((root / CORE).glob("*.py")):
        if path.name in NOT_MODEL:
            continue
        tree = ast.parse(path.read_text())
        rel = str(path.relative_to(root))
        out += [Mutant(rel, i, getattr(node, "lineno", 0), kind) for i, node, kind in _sites(tree)]
    return out


def mutate_source(source: str, index: int) -> str:
    """``source`` with its ``index``-th site mutated (re-emitted by ``ast.unparse``)."""
    tree = ast.parse(source)
    for i, node, _ in _sites(tree):
        if i != index:
            continue
        if isinstance(node, (ast.BinOp, ast.BoolOp)):
            node.op = SWAPS[type(node.op)]()
        elif isinstance(node, ast.Compare):
            node.ops = [SWAPS[type(node.ops[0])]()]
        elif isinstance(node, ast.Call):
            node.func.id = "max" if node.func.id == "min" else "min"
        else:
            node.value = _mutated_constant(node.value)
        return ast.unparse(tree)
    raise IndexError(f"no mutation site {index}")


def draw(mutants: list[Mutant], n: int, seed: int) -> list[Mutant]:
    """``n`` mutants, stratified over files (round robin over shuffled per-file lists)."""
    rng = random.Random(seed)
    by_file: dict[str, list[Mutant]] = {}
    for m in mutants:
        by_file.setdefault(m.file, []).append(m)
    for lst in by_file.values():
        rng.shuffle(lst)
    picked, files = [], sorted(by_file)
    while len(picked) < n and any(by_file.values()):
        for f in files:
            if by_file[f] and len(picked) < n:
                picked.append(by_file[f].pop())
    return picked


def copy_repo(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    if (ROOT.parent / "shared").exists() and not (dest.parent / "shared").exists():
        os.symlink(ROOT.parent / "shared", dest.parent / "shared")


def run_tests(copy: Path, tests: list[str], timeout: float, disable_jit: bool) -> tuple[str, float, str]:
    env = {**os.environ, "PYTHONPATH": str(copy), **({"NUMBA_DISABLE_JIT": "1"} if disable_jit else {})}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                              cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "killed (timeout)", time.perf_counter() - t0, ""
    tail = (proc.stdout + proc.stderr).strip().splitlines()[-1:] or [""]
    return ("survived" if proc.returncode == 0 else "killed"), time.perf_counter() - t0, tail[0][:200]


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(prog="python -m auv_formation_env.scripts.mutation_test",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--mutants", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=240.0, help="seconds per mutant's test run")
    parser.add_argument("--disable-jit", action="store_true", help="run the kernels as plain Python")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "mutation" / "report.json")
    args = parser.parse_args(argv)
    tests = extra or list(DEFAULT_TESTS)
    every = list_mutants()
    picked = draw(every, args.mutants, args.seed)
    report = json.loads(args.out.read_text()) if args.out.is_file() else {}
    if report.get("seed") != args.seed or report.get("tests") != tests:
        report = {"seed": args.seed, "tests": tests, "sites": len(every), "disable_jit": args.disable_jit,
                  "results": []}
    done = {(r["file"], r["index"]) for r in report["results"]}
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "repo"
        copy_repo(copy)
        baseline, secs, tail = run_tests(copy, tests, args.timeout * 2, args.disable_jit)
        if baseline != "survived":
            raise SystemExit(f"the unmutated tests do not pass ({tail}); fix them first")
        report["baseline_s"] = round(secs, 1)
        for m in picked:
            if (m.file, m.index) in done:
                continue
            original = (copy / m.file).read_text()
            (copy / m.file).write_text(mutate_source(original, m.index))
            try:
                status, secs, tail = run_tests(copy, tests, args.timeout, args.disable_jit)
            finally:
                (copy / m.file).write_text(original)
            report["results"].append({**asdict(m), "status": status, "seconds": round(secs, 1), "tail": tail})
            _write(args.out, report)
            print(f"[mutation] {m.file}:{m.line} {m.kind}: {status} ({secs:.0f} s)", flush=True)
    res = report["results"]
    killed = sum(r["status"].startswith("killed") for r in res)
    report["kill_rate"] = round(killed / max(len(res), 1), 3)
    _write(args.out, report)
    print(f"[mutation] {killed}/{len(res)} mutants killed ({100 * report['kill_rate']:.0f} %), {len(every)} sites; "
          f"{args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
