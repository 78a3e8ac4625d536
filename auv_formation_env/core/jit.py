"""The core's one compilation policy: numba ``njit`` with an on-disk cache and NumPy's float semantics.

The few functions Python calls, the kernels, are decorated with :func:`njit_kernel` (:func:`njit_serial` for
the single env's loops over copies); everything they call, the units, with :func:`njit` (:func:`njit_unit`
for those taking the ``core.state`` namedtuples, :func:`njit_parallel` for the loops over copies of a batched
env). A unit is compiled to LLVM IR only, and each kernel optimises and emits the whole tree below it as
machine code once (:class:`UnitDispatcher`, "units" below; ``docs/reliability.md``, "First start"). With
``NUMBA_DISABLE_JIT=1`` in the environment numba returns the plain Python functions, so the same code runs
uncompiled (slowly) under a debugger or a coverage tool.

* ``cache=True``: compiled code is stored next to the sources (``__pycache__``) and reused by later
  processes, so only the first start after an install or an edit pays for compilation.
* ``error_model="numpy"``: a division by zero gives inf/NaN as in NumPy instead of raising.
* no ``fastmath``: results are IEEE-exact and reproducible bit for bit.
* no reference counting in :func:`njit` functions (numba's ``_nrt=False``): they never allocate, they only
  read and write the arrays they are given in place, so counting the references of every array they
  receive, take from a namedtuple or slice is pure overhead. It was most of the cost of a step: a unit
  taking the ``core.state`` namedtuples made ~140 calls to the runtime's incref/decref on entry and exit.
  The loops over copies (:func:`njit_parallel`) keep the runtime (the thread pool needs it).
* idle pool threads spin briefly, then sleep (``GOMP_SPINCOUNT=10000``, unless the environment sets
  ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``). OpenMP's default spins for much longer after every parallel
  kernel: on a machine whose cores are busy (two trainings beside a benchmark on 2 cores) the spinning
  thread competed with the ones doing the work, and a batched step at B = 1024 took 3x, at B = 64 40x, as
  long on 2 threads as on 1. Sleeping at once (``OMP_WAIT_POLICY=PASSIVE``, 0.2.0-0.2.1) instead made
  every step wait for the sleeping thread to wake up. Measured on 2 cores (full vector-env steps, N = 3),
  the short spin against sleeping at once: with the second core free 2.4x as fast at B = 64, 1.5x at
  B = 256, 1.2x at B = 1024; with two busy processes beside it 0.7x at B = 64, 1.6x at B = 256, 0.85x at
  B = 1024. The variables must be set before OpenMP is loaded (numba loads it with its thread pool, at the
  first parallel kernel); a process that loaded it earlier keeps its own settings.
* the orchestrators (:func:`njit_unit`: the per-copy and per-chunk units that take the ``core.state``
  namedtuples) carry LLVM's ``alwaysinline`` attribute (:func:`_mark_always_inline`), so the kernel's one
  optimisation inlines each into its caller. numba's calling convention passes a namedtuple field by field
  (an array as its pointer, shape, strides and sizes), and the four namedtuples are 114 fields, about a
  thousand words per call: the single env's step made ten such calls, and inlined it runs 1.37x as fast
  at N = 3 (1.18x at N = 10; batched, where a call serves a whole chunk of copies, 1.01-1.02x). LLVM's
  inlining changes no operation and no order, so the same bits. (numba's own ``inline="always"`` works on
  its IR instead, and inside a parallel loop numba 0.68 lost the array writes of units inlined that way.)
  Since 0.6.3 the elementwise units that a vectorised loop calls and that exceed LLVM's inlining threshold
  carry it too (:func:`njit_inline`: ``mathfn.atan2``, ``paths.path_heading``): a loop that calls a function
  stays scalar.
* LLVM's loop vectoriser may emit more run-time checks that a loop's arrays do not overlap (numba cannot
  tell LLVM that they never do): :data:`LLVM_OPTIONS`, set on import, before anything is compiled. By
  default it gives up on a loop that needs more than 8 such checks, which left the plant's loop over a
  chunk's vehicles (``vehicle.plant_rhs``: 6 state components in, 6 out, tau, 1/M~, current) scalar; the
  plant's RK4 step over a chunk took half the time vectorised. The checks only choose between a loop's
  vectorised and scalar versions, which compute the same bits (no fast-math, so no reassociation). The
  options are LLVM's, for the whole process: other numba code compiled in it may vectorise more loops.

Process models (``docs/reliability.md`` has the measurements). numba's default threading layer on Linux is
GNU OpenMP, which does not survive a fork: numba kills a forked child at its first parallel kernel if the
parent had started the pool ("fork() called from a process already using GNU OpenMP"). So:

* a simulator of fewer than ``core.sim.PARALLEL_MIN_BATCH`` copies (every single env: PettingZoo, AEC, the
  SB3 adapter's copies, the centralised wrapper) runs its loop over copies compiled without the pool
  (:func:`njit_serial`) and never starts a threading layer; forked children, threads (the kernels release the
  GIL and share no state) and spawn/forkserver all work, with any layer;
* a batched simulator uses the pool; in a child forked after its parent started GNU OpenMP,
  :func:`pool_usable` is False (an ``os.register_at_fork`` hook) and the child's simulators step on the
  calling thread instead: same numbers, one core;
* the layer itself stays numba's choice (``NUMBA_THREADING_LAYER`` is respected): TBB (fork-safe) is not
  loadable from its pip wheel without ``LD_LIBRARY_PATH`` and measured no faster in the same run (1.05x the
  steps per second of GNU OpenMP at B = 1024, 0.83x at B = 4096; load 12), and workqueue is not thread-safe
  (two threads launching kernels abort the process).

numba keys a cached function on its own source file only, not on the files of the functions it calls, so
after an edit of, say, ``physics.py`` the cached step kernel of ``sim.py`` would still run the old physics.
:func:`invalidate_stale_cache` (run on import) therefore stamps the core's cache with a hash of every
source file of ``core/`` and drops the cached machine code when the hash changes.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import sys
import types as types_module
import warnings
from collections.abc import Callable
from typing import Any

import numba
from numba import types
from numba.core.registry import CPUDispatcher
from numba.extending import intrinsic

__all__ = ["announce_cold_start", "invalidate_stale_cache", "is_cached", "njit", "njit_kernel", "njit_parallel",
           "install_unit_codegen", "njit_serial", "njit_unit", "pool_usable", "prange", "unmanaged", "UnitDispatcher"]

prange = numba.prange
OPENMP_SPIN_COUNT = "10000"  # GOMP_SPINCOUNT of numba's pool threads (module docstring)


def set_openmp_wait_default() -> None:
    """Let OpenMP's idle threads spin ``OPENMP_SPIN_COUNT`` times before sleeping, unless the environment
    already says how they wait (module docstring). Run on import; must precede the loading of OpenMP."""
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["GOMP_SPINCOUNT"] = OPENMP_SPIN_COUNT


set_openmp_wait_default()

_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "nogil": True}
LLVM_OPTIONS = (  # module docstring; LLVM's defaults are 8, 128 and 100
    "-runtime-memory-check-threshold=64",
    "-vectorize-memory-check-threshold=512",
    "-memory-check-merge-threshold=512",
)


def _set_llvm_options() -> None:
    import llvmlite.binding as llvm

    for option in LLVM_OPTIONS:
        llvm.set_option("auv_formation_env", option)


_set_llvm_options()


# ------------------------------------------------------------------------------ one optimisation per kernel
_UNITS: set[str] = set()  # numba library names (qualified names, ending in UNIT_MARK) of the kernels' units
_INLINED: set[str] = set()  # the mangled module-qualified names of the units LLVM inlines into every caller


def _mark_always_inline(library: Any) -> None:
    """Give the functions of ``library`` that are :func:`njit_inline` units (:data:`_INLINED`) LLVM's
    ``alwaysinline`` attribute. Matched by module as well as name: two copies of the package in one process
    (``scripts/ablate_core.py``) have units of the same names."""
    for fn in library._final_module.functions:
        if not fn.is_declaration and any(name in fn.name for name in _INLINED):
            fn.add_function_attribute("alwaysinline")


def _mangled(fn: Callable) -> str:
    """The part of numba's mangled symbol of ``fn`` that names it: its module and qualified name (as numba's
    ``itanium_mangler`` writes them, without the nesting marks around them)."""
    from numba.core.itanium_mangler import mangle_identifier

    return mangle_identifier(f"{fn.__module__}.{fn.__qualname__}")[1:-1]


def _optimise_once(optimise_final_module: Callable) -> Callable:
    """numba's ``CPUCodeLibrary._optimize_final_module``, without LLVM's full module pipeline for the core's units.

    numba compiles every ``@njit`` function as its own library and optimises each library after linking in
    the (already optimised) libraries of its callees: the core's call tree is 5-6 levels deep, so the units
    at the bottom went through LLVM's O3 pipeline once per level above them, and most of a cold start was
    that (``docs/reliability.md``, "First start"). A unit's library now gets only numba's function passes
    and its cheap (O0) inlining pass; the kernel that Python calls links them all and runs the full pipeline
    once, over the whole tree. No fast-math and no FP contraction at any level: the same IEEE operations in
    the same order, so the same bits.
    """
    def optimise(library: Any) -> None:
        if library.name not in _UNITS:
            optimise_final_module(library)
            return
        _mark_always_inline(library)
        mpm_cheap, mpb_cheap = library._codegen._module_pass_manager(
            loop_vectorize=library._codegen._loopvect, slp_vectorize=False, opt=library._codegen._opt_level,
            cost="cheap")
        mpm_cheap.run(library._final_module, mpb_cheap)

    optimise.__wrapped__ = optimise_final_module  # type: ignore[attr-defined]
    return optimise


def njit_kernel(fn: Callable) -> Callable:
    """:func:`njit` for a kernel that Python calls: its library gets LLVM's full pipeline, over the linked
    libraries of all the units it calls (:func:`_optimise_once`), and numba's Python and C entry points."""
    return numba.njit(_nrt=False, **_OPTIONS)(fn)


def njit_unit(fn: Callable) -> Callable:
    """:func:`njit` for a unit taking the ``core.state`` namedtuples ``P``, ``S``, ...: the per-copy and per-chunk
    orchestrators of the kernels' call tree, compiled like any other unit and inlined by LLVM into every
    caller (:func:`njit_inline`; module docstring; until 0.6.2 a call, which passed the namedtuples field by
    field)."""
    return njit_inline(fn)


def njit_inline(fn: Callable) -> Callable:
    """:func:`njit` for a unit that LLVM inlines into every caller (its ``alwaysinline`` attribute,
    :func:`_mark_always_inline`): the orchestrators (:func:`njit_unit`) and the elementwise functions of
    ``core.mathfn`` too large for LLVM's own threshold, whose callers' loops vectorise only with them inlined."""
    unit = njit(fn)
    if not numba.config.DISABLE_JIT:
        _INLINED.add(_mangled(unit.py_func))
    return unit


def njit(fn: Callable) -> Callable:
    """Compile ``fn`` for the CPU, cached, single-threaded, without reference counting (module docstring):
    ``fn`` must not allocate arrays (no ``np.empty``, no array expressions) nor return one.

    ``fn`` is a unit of the kernels (:func:`_unit`): compiled code calls its LLVM IR, which the kernel that
    Python calls optimises and emits as machine code with its own (:func:`njit_kernel`); a call from Python
    (tests, the warm-up) runs a twin compiled with entry points.

    Not ``inline="always"`` for the per-copy units: inside a parallel loop numba 0.68 loses the array writes
    of inlined units (seen here). A real call passes the ``core.state`` namedtuples by value, so the units
    below the per-copy orchestrators take the copy's arrays and scalars instead, and the orchestrators
    themselves are inlined by LLVM (:func:`njit_unit`).
    """
    return _unit(fn, _nrt=False)


def njit_parallel(fn: Callable) -> Callable:
    """Compile ``fn`` with ``prange`` loops spread over numba's thread pool; a unit of a kernel
    (:func:`njit_kernel`, :func:`_unit`)."""
    return _unit(fn, parallel=True)


# ------------------------------------------------------------------------------ units: IR only, no machine code
_NO_ENTRY = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}


class UnitDispatcher(CPUDispatcher):
    """numba's dispatcher for a unit of the kernels: compiled without entry points and without machine code.

    Compiled code (a kernel, or another unit) calls the unit's LLVM IR, linked into the caller's library;
    a unit's own library is optimised cheaply (:func:`_optimise_once`) and never emitted as machine code
    (:func:`_finalize_unit`): most of a cold start was numba's Python and C entry points of every unit and
    the machine code of every unit's library, once per level of the call tree above it, none of which a
    kernel runs (``docs/reliability.md``, "First start"). A call from Python instead runs a twin of the
    function with entry points (:meth:`python_twin`), compiled (or loaded from the cache) on the first such
    call: the tests and the warm-up call some units directly, the env never does.
    """

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.python_twin()(*args, **kwargs)

    def get_call_template(self, args: tuple, kws: dict) -> Any:
        """numba types a call from compiled code with the literal types of constant arguments first
        (``uniform_at(key, 0, 4, i)``: ``Literal[int](0)``, ``Literal[int](4)``), and a dispatcher compiles one
        specialisation per literal: ``uniform_at`` was compiled seven times. A unit compiles for the
        non-literal types (int64) only; the kernel that links it sees the constants anyway. Integer
        arguments only change type, not value, so the same bits."""
        return super().get_call_template(tuple(types.unliteral(a) for a in args),
                                         {k: types.unliteral(v) for k, v in kws.items()})

    def python_twin(self) -> Any:
        """The dispatcher of ``<name>_py``: the same code and options, with entry points (made once)."""
        twin = self.__dict__.get("_python_twin")
        if twin is None:
            options = {k: v for k, v in self.targetoptions.items() if k not in _NO_ENTRY and k != "nopython"}
            name = self.py_func.__name__.removesuffix(UNIT_MARK) + "_py"
            twin = numba.njit(cache=True, **options)(_renamed(self.py_func, name))
            self._python_twin = twin
        return twin


def _renamed(fn: Callable, name: str) -> Callable:
    """A copy of ``fn`` called ``name`` (its qualified name: the same prefix). numba's cache names a function's
    files after its qualified name and keys them on bytecode and signature only, and the codegen patches know
    a unit by its library's name, the qualified name: a compilation with other options needs its own name."""
    twin = types_module.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = fn.__qualname__[:len(fn.__qualname__) - len(fn.__name__)] + name
    twin.__doc__, twin.__module__ = fn.__doc__, fn.__module__
    return twin


UNIT_MARK = "<unit>"  # ends the qualified name of a unit's compiled copy: no Python function is named so


def _unit(fn: Callable, **options: Any) -> Callable:
    """``fn`` compiled as a unit of the kernels (:class:`UnitDispatcher`), as a copy named ``<name><unit>``
    (:data:`UNIT_MARK`): the codegen patches must never take another numba function of the same name (a
    user's ``reset`` or ``tanh``) for a unit; ``fn`` itself under ``NUMBA_DISABLE_JIT``."""
    if numba.config.DISABLE_JIT:
        return fn
    unit = _renamed(fn, fn.__name__ + UNIT_MARK)
    _UNITS.add(unit.__qualname__)
    targetoptions = {"nopython": True, "boundscheck": None, **_OPTIONS, **options, **_NO_ENTRY}
    del targetoptions["cache"]
    dispatcher = UnitDispatcher(py_func=unit, locals={}, targetoptions=targetoptions)
    dispatcher.enable_caching()
    return dispatcher


def _finalize_unit(finalize_final_module: Callable) -> Callable:
    """numba's ``CPUCodeLibrary._finalize_final_module``, which hands a library's module to LLVM's JIT to be
    emitted as machine code, without that for the units' libraries (:class:`UnitDispatcher`): they are only
    ever linked into the libraries of their callers, which are emitted."""
    def finalize(library: Any) -> None:
        if library.name not in _UNITS:
            finalize_final_module(library)
            return
        library._finalize_dynamic_globals()
        library._verify_declare_only_symbols()
        library._finalized = True

    finalize.__wrapped__ = finalize_final_module  # type: ignore[attr-defined]
    return finalize


def _serialize_unit(serialize_using_object_code: Callable) -> Callable:
    """numba's cache serialises a library as its machine code (and bitcode); a unit's library has none, so
    the cache keeps its bitcode, which is all its callers link."""
    def serialize(library: Any) -> tuple:
        if library.name not in _UNITS:
            return serialize_using_object_code(library)
        return library.serialize_using_bitcode()

    serialize.__wrapped__ = serialize_using_object_code  # type: ignore[attr-defined]
    return serialize


def _set_env_if_emitted(set_env: Callable) -> Callable:
    """numba's ``JITCPUCodegen.set_env`` writes the address of a function's environment into its global in
    the JIT; a unit's global is not there (never emitted), so there is nothing to write (address 0)."""
    def set_env_if_emitted(codegen: Any, env_name: str, env: Any) -> None:
        if codegen._engine.get_global_value_address(env_name):
            set_env(codegen, env_name, env)

    set_env_if_emitted.__wrapped__ = set_env  # type: ignore[attr-defined]
    return set_env_if_emitted


def install_unit_codegen() -> None:
    """Patch numba's code generation for the units (:func:`_optimise_once`, :func:`_finalize_unit`,
    :func:`_serialize_unit`, :func:`_set_env_if_emitted`); run on import, once (a second call changes nothing).
    Each patch leaves every library that is not a unit's to numba's own method."""
    from numba.core import codegen

    patches = ((codegen.CPUCodeLibrary, "_optimize_final_module", _optimise_once),
               (codegen.CPUCodeLibrary, "_finalize_final_module", _finalize_unit),
               (codegen.CPUCodeLibrary, "serialize_using_object_code", _serialize_unit),
               (codegen.JITCPUCodegen, "set_env", _set_env_if_emitted))
    for owner, name, patch in patches:
        if not hasattr(getattr(owner, name), "__wrapped__"):
            setattr(owner, name, patch(getattr(owner, name)))


install_unit_codegen()


def _strip_meminfo(context, builder, ty, value):
    """The array struct ``value`` of type ``ty`` with a null meminfo: a view the runtime does not count."""
    src = context.make_array(ty)(context, builder, value=value)
    out = context.make_array(ty)(context, builder)
    for name in ("nitems", "itemsize", "data", "shape", "strides", "parent"):
        setattr(out, name, getattr(src, name))
    out.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
    return out._getvalue()


@intrinsic
def _unmanaged(typingctx, value):
    """The same arrays (or namedtuple of arrays and scalars) as views without reference counting.

    numba increments and decrements the reference count of every array a function receives, also of each
    array inside a namedtuple argument, with atomic operations: passing the core's namedtuples (about a
    hundred arrays) to a per-copy unit cost ~0.3 us per call, more than the unit's work, and the counters
    are shared by all threads. The kernels therefore strip the counts once per call, before their loop over
    copies; the views live only inside that call, while the caller holds the arrays.
    """
    if isinstance(value, types.Array):
        def codegen(context, builder, signature, args):
            return _strip_meminfo(context, builder, value, args[0])

        return value(value), codegen
    if isinstance(value, types.BaseTuple):
        def codegen(context, builder, signature, args):
            out = args[0]
            for i, ty in enumerate(value.types):
                if isinstance(ty, types.Array):
                    member = builder.extract_value(out, i)
                    out = builder.insert_value(out, _strip_meminfo(context, builder, ty, member), i)
            return out

        return value(value), codegen
    return None


if numba.config.DISABLE_JIT:  # plain Python: nothing is reference-counted by numba

    def unmanaged(value: Any) -> Any:
        return value

    # uint64 arithmetic wraps by design (core.rng); NumPy scalars warn about it outside compiled code
    warnings.filterwarnings("ignore", message="overflow encountered in scalar", category=RuntimeWarning,
                            module=r"auv_formation_env\.core\.rng")
else:
    unmanaged = _unmanaged


def njit_serial(fn: Callable) -> Callable:
    """Compile a loop over copies (``fn``, also compiled by :func:`njit_parallel`) for the calling thread alone:
    its ``prange`` runs as ``range`` and never touches numba's threading layer (module docstring, "process
    models"). Same loop, same chunks, so the same bits as the parallel compilation.

    numba's cache names a function's files after its qualified name and keys them on its bytecode and
    signature, not on ``parallel``: the serial compilation is therefore a copy of ``fn`` under its own name
    (``<name>_serial``), or it would load the parallel one's machine code from the cache (or overwrite it).
    """
    return njit_kernel(_renamed(fn, f"{fn.__name__}_serial"))


_POOL = {"forked_gnu_openmp": False}  # set in a forked child whose parent had started GNU OpenMP


def _gnu_openmp_started() -> bool:
    """numba's threading layer is started, and it is the OpenMP of GNU (libgomp), which does not survive a fork."""
    from numba.np.ufunc import parallel

    if not parallel._is_initialized or parallel._threading_layer != "omp":
        return False
    from numba.np.ufunc import omppool

    return getattr(omppool, "openmp_vendor", "GNU") == "GNU"


def _after_fork_in_child() -> None:
    if _gnu_openmp_started():
        _POOL["forked_gnu_openmp"] = True


def pool_usable() -> bool:
    """False in a process forked from one that had started GNU OpenMP: its thread pool is gone and numba kills
    the process ("fork() called from a process already using GNU OpenMP") at the first parallel kernel, so
    the simulators of such a child step on their calling thread (:func:`njit_serial`; module docstring)."""
    return not _POOL["forked_gnu_openmp"]


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


# ---------------------------------------------------------------------------------------------- cold start
COLD_START_NOTE = (
    "auv_formation_env: compiling the simulator core (numba machine code for this CPU) once; this takes "
    "{seconds} on 2 cores, and later processes load it from the cache in about a second. Pre-warm it with "
    "`python -m auv_formation_env.warmup` (e.g. in a Dockerfile or a CI step)."
)
COLD_START_SECONDS = "about half a minute"  # a single env's cold start, measured (docs/reliability.md)
_ANNOUNCED = {"done": False}


def is_cached(kernel: Any) -> bool | None:
    """Whether numba's cache holds current machine code of ``kernel`` (a dispatcher with ``cache=True``);
    None when it cannot tell (no cache, plain Python under ``NUMBA_DISABLE_JIT``, a numba without this API)."""
    try:
        return bool(kernel._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - numba internals: any failure means "cannot tell"
        return None


def announce_cold_start(kernels: tuple[Any, ...]) -> bool:
    """Say on stderr, once per process, that the core is about to be compiled, if any of ``kernels`` is not in
    numba's cache (a fresh install, an upgrade, an edit of ``core/``); returns whether it did."""
    if _ANNOUNCED["done"] or not any(is_cached(k) is False for k in kernels):
        return False
    _ANNOUNCED["done"] = True
    print(COLD_START_NOTE.format(seconds=COLD_START_SECONDS), file=sys.stderr, flush=True)
    return True


_CORE = pathlib.Path(__file__).parent
_STAMP = "core-sources.sha256"


def sources_hash(folder: pathlib.Path = _CORE) -> str:
    """SHA-256 of the core's Python sources (names and contents, in name order)."""
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def invalidate_stale_cache(folder: pathlib.Path = _CORE) -> bool:
    """Remove numba's cached code of ``folder`` if any of its sources changed since it was cached.

    Returns True when stale files were removed. A read-only install (nothing cached beside the sources)
    is left alone.
    """
    cache = folder / "__pycache__"
    stamp = cache / _STAMP
    current = sources_hash(folder)
    try:
        if stamp.read_text() == current:
            return False
    except OSError:
        pass
    removed = False
    try:
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
            removed = True
        cache.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(".tmp")
        tmp.write_text(current)
        tmp.replace(stamp)
    except OSError:  # read-only install: numba caches elsewhere (or not at all)
        return removed
    return removed


invalidate_stale_cache()
