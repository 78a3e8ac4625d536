"""The first start says what it does: a one-time notice on stderr when the kernels an env will run are not in
numba's cache (``core.jit.announce_cold_start``), and the warm-up compiles without the layers above core."""

from __future__ import annotations

import subprocess
import sys
import types

import numpy as np
import pytest

from auv_formation_env.core import jit, sim


def _kernel(index: dict):
    """A stand-in dispatcher whose cache index is ``index`` (empty: nothing cached)."""
    cache_file = types.SimpleNamespace(_load_index=lambda: index)
    return types.SimpleNamespace(_cache=types.SimpleNamespace(_cache_file=cache_file))


@pytest.fixture
def fresh_notice(monkeypatch):
    monkeypatch.setitem(jit._ANNOUNCED, "done", False)


def test_notice_once_per_process_when_cold(fresh_notice, capsys):
    cold = _kernel({})
    assert jit.announce_cold_start((cold,)) is True
    err = capsys.readouterr().err
    assert "compiling the simulator core" in err and "python -m auv_formation_env.warmup" in err
    assert len(err.strip().splitlines()) == 1
    assert jit.announce_cold_start((cold,)) is False  # once per process
    assert capsys.readouterr().err == ""


def test_no_notice_when_warm_or_unknown(fresh_notice, capsys):
    assert jit.announce_cold_start((_kernel({"sig": 1}), object())) is False
    assert capsys.readouterr().err == ""


def test_the_real_kernels_are_cached_once_used():
    from auv_formation_env.config import make_config

    cfg = make_config()
    single = sim.FormationSim(cfg, 1)
    single.reset(seeds=None)
    single.step(np.zeros((1, cfg.n_agents, cfg.action_dim)))  # compiled (and cached) now at the latest
    assert jit.is_cached(sim.step_kernel_serial) in (True, None)  # None: NUMBA_DISABLE_JIT or no cache API


def test_warm_up_does_not_import_the_vector_env():
    code = "import sys, auv_formation_env.warmup; print('auv_formation_env.vector' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


KERNELS = ("step_kernel", "reset_kernel", "step_kernel_serial", "reset_kernel_serial", "task_kernel", "info_kernel",
           "fill_kernel")
UNITS = ("_step_chunk", "_reset_one", "_reset_copy", "_initial_state")


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_only_the_kernels_python_calls_get_the_full_llvm_pipeline():
    for name in KERNELS:
        assert getattr(sim, name).py_func.__qualname__ not in jit._UNITS, name
    for name in UNITS:
        assert getattr(sim, name).py_func.__qualname__ in jit._UNITS, name
    assert sim._step_copies.py_func.__qualname__ in jit._UNITS  # the pooled loops: units of step/reset_kernel
    assert sim._fill_rows.py_func.__qualname__ in jit._UNITS


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_units_have_no_python_entry_points_and_kernels_do():
    for name in UNITS:
        options = getattr(sim, name).targetoptions
        assert options.get("no_cpython_wrapper") and options.get("no_cfunc_wrapper"), name
    for name in KERNELS:
        assert not getattr(sim, name).targetoptions.get("no_cpython_wrapper"), name


def test_the_codegen_patches_are_installed_once():
    from numba.core import codegen

    jit.install_unit_codegen()  # a second import of the policy must not wrap numba's methods twice
    for owner, name in ((codegen.CPUCodeLibrary, "_optimize_final_module"),
                        (codegen.CPUCodeLibrary, "_finalize_final_module"),
                        (codegen.CPUCodeLibrary, "serialize_using_object_code"), (codegen.JITCPUCodegen, "set_env")):
        installed = getattr(owner, name)
        assert hasattr(installed, "__wrapped__") and not hasattr(installed.__wrapped__, "__wrapped__"), name


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_a_unit_called_from_python_runs_its_twin_with_entry_points():
    from auv_formation_env.core import rng

    assert isinstance(rng.uniform_at, jit.UnitDispatcher)
    key = np.uint64(12345)
    value = rng.uniform_at(key, 3, 4, 5)  # would jump to a null entry point without the twin
    twin = rng.uniform_at.python_twin()
    assert twin is rng.uniform_at.python_twin()  # made once
    assert twin.py_func.__qualname__ == "uniform_at_py" and not twin.targetoptions.get("no_cpython_wrapper")
    assert value == twin(key, 3, 4, 5) == rng.uniform(np.array([key]), 3, 4, (6,))[0, 5]
    assert 0.0 <= value < 1.0


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_units_compile_no_literal_specialisations_and_keep_the_bits():
    from numba.core import types as nb_types

    from auv_formation_env.core import rng

    @jit.numba.njit
    def draws(key, i):  # constant arguments: numba types them as literals first
        return rng.uniform_at(key, 0, 4, i), rng.uniform_at(key, 10_000, 1, i), rng.normal_at(key, 1, 2, i, 2)

    key = np.uint64(2**63 + 7)
    got = draws(key, 1)
    assert got == (rng.uniform_at(key, 0, 4, 1), rng.uniform_at(key, 10_000, 1, 1), rng.normal_at(key, 1, 2, 1, 2))
    for unit in (rng.uniform_at, rng.normal_at):
        for sig in unit.overloads:
            assert not any(isinstance(t, nb_types.Literal) for t in sig), (unit, sig)


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_a_units_library_has_no_machine_code_and_caches_its_bitcode():
    from numba.core import types as nb_types

    from auv_formation_env.core import rng

    sig = (nb_types.uint64, nb_types.int64, nb_types.int64, nb_types.int64)
    rng.uniform_at.compile(sig)  # compiled, or loaded from the cache
    cres = rng.uniform_at.overloads[sig]
    assert not getattr(cres.library, "_compiled", False)  # LLVM's JIT never made machine code of it
    assert cres.library.serialize_using_object_code()[1] == "bitcode"
    twin = rng.uniform_at.python_twin()
    twin(np.uint64(1), 0, 0, 0)
    twin_cres = next(iter(twin.overloads.values()))
    assert twin_cres.library.codegen._engine.is_symbol_defined(twin_cres.fndesc.llvm_func_name)  # machine code


def test_a_numba_function_named_like_a_unit_keeps_its_machine_code():
    """The codegen patches know a unit by its compiled copy's name (``<name><unit>``), never by the plain name:
    a user's ``tanh`` or ``reset`` compiled in the same process is numba's as always (without the mark it
    would have had no machine code, and calling it would crash the process)."""
    code = ("import numba\n"
            "from auv_formation_env.core import channel, mathfn\n"
            "def tanh(x):\n    return x + 1.0\n"
            "def reset(x):\n    return 2.0 * x\n"
            "print(numba.njit(tanh)(1.0), numba.njit(reset)(3.0), mathfn.tanh(0.0))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2.0", "6.0", "0.0"]


_ORCHESTRATED = '''
from typing import NamedTuple

import numpy as np

from auv_formation_env.core.jit import njit_kernel, njit_unit


class Pair(NamedTuple):
    a: np.ndarray
    b: np.ndarray


@njit_unit
def orchestrate(p, k):
    for i in range(p.a.shape[0]):
        p.b[i] = p.a[i] * k


@njit_kernel
def kernel(p, k):
    orchestrate(p, k)
    orchestrate(p, k + 1.0)
    return p.b[0]
'''


@pytest.mark.skipif(jit.numba.config.DISABLE_JIT, reason="plain Python: nothing is compiled")
def test_the_orchestrators_are_inlined_into_their_kernel(tmp_path, monkeypatch):
    """An ``njit_unit`` carries LLVM's ``alwaysinline`` (``core.jit._mark_always_inline``, found by its mangled
    module and name): the kernel's optimised code has no call left to it, and computes what the calls did."""
    import importlib

    (tmp_path / "orchestrated_mod.py").write_text(_ORCHESTRATED)
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("orchestrated_mod")
    p = mod.Pair(np.arange(4.0), np.zeros(4))
    assert mod.kernel(p, 2.0) == 0.0 and p.b.tolist() == [0.0, 3.0, 6.0, 9.0]
    name = jit._mangled(mod.orchestrate.py_func)
    assert name in jit._INLINED and name.endswith("orchestrate_3cunit_3e")
    unit_lib = next(iter(mod.orchestrate.overloads.values())).library
    own = [f for f in unit_lib._final_module.functions if name in f.name and not f.is_declaration]
    assert own and all("alwaysinline" in " ".join(map(str, f.attributes)) for f in own)
    ir = next(iter(mod.kernel.inspect_llvm().values()))
    assert not [line for line in ir.splitlines() if "call " in line and name in line]
