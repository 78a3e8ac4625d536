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

import dataclasses
import enum
import functools
import hashlib
import inspect
import json
import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any

import numpy as np

from ..config import EnvConfig, make_config

__all__ = [
    "QUICK_HORIZON_SCALE",
    "QUICK_SCENARIOS",
    "QUICK_SEEDS",
    "LEADERBOARD_SCENARIOS",
    "SCENARIOS",
    "SELECTION_SEED_BASE",
    "Scenario",
    "canonical",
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
        """Short hash of everything that defines an episode but the seed (env kwargs and horizon).

        Stable across processes and runs: values are hashed by content (see :func:`canonical`), never by
        ``repr`` with a memory address, so a resumed run in a fresh process finds its records again. Plain
        keywords (numbers, strings, tuples) hash exactly as JSON, as they always did.
        """
        items = sorted(self.env_items, key=lambda kv: str(kv[0]))
        blob = json.dumps(canonical([items, self.horizon]), allow_nan=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]


# ---------------------------------------------------------------------------------------------------
# content hashing for the fingerprint

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_CYCLE = "<cycle>"
_PLAIN = (bool, int, float, str)


def canonical(x: Any) -> Any:
    """A JSON-able form of ``x`` that depends on its content only (same in every process and run).

    JSON scalars and lists stay as they are (tuples become lists); mappings and sets are sorted;
    dataclasses (e.g. an ``EnvConfig``) and plain objects are taken field by field with their class's
    ``module:qualname``; NumPy arrays by dtype, shape and a digest of their bytes; functions, methods,
    ``functools.partial`` and classes by ``module:qualname`` plus their source (or, without a source
    file, their code object), default arguments and closure values, so two callables with the same
    name but different code or captured parameters differ. No memory address enters the result.
    """
    return _canonical(x, frozenset())


def _canonical(x: Any, path: frozenset[int]) -> Any:
    if x is None or type(x) in _PLAIN:
        return x
    if isinstance(x, _PLAIN):  # subclasses (NumPy float64, IntEnum, str enums): their plain value
        return next(base(x) for base in _PLAIN if isinstance(x, base))
    if id(x) in path:
        return _CYCLE
    path = path | {id(x)}
    for kind, fn in _CANONICAL_RULES:
        if isinstance(x, kind):
            return fn(x, path)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {f.name: _canonical(getattr(x, f.name), path) for f in dataclasses.fields(x)}
        return {"__dataclass__": _qualified_name(type(x)), "fields": fields}
    if callable(x) and hasattr(x, "__code__"):
        return _callable_form(x, path)
    if isinstance(x, type):
        return _class_form(x)
    return _object_form(x, path)


def _sorted_json(values: list) -> list:
    return sorted(values, key=lambda v: json.dumps(v, sort_keys=True))


def _mapping_form(x: Mapping, path: frozenset[int]) -> Any:
    if all(isinstance(k, str) for k in x):
        return {k: _canonical(x[k], path) for k in sorted(x)}
    return {"__mapping__": _sorted_json([[_canonical(k, path), _canonical(v, path)] for k, v in x.items()])}


def _array_form(x: Any, path: frozenset[int]) -> Any:
    if isinstance(x, np.generic):
        return _canonical(x.item(), path)
    if x.dtype.hasobject:
        return {"__ndarray__": "object", "shape": list(x.shape), "data": _canonical(x.tolist(), path)}
    data = np.ascontiguousarray(x)
    return {"__ndarray__": data.dtype.str, "shape": list(x.shape), "sha1": hashlib.sha1(data.tobytes()).hexdigest()}


def _qualified_name(obj: Any) -> str:
    module = getattr(obj, "__module__", None) or type(obj).__module__
    name = getattr(obj, "__qualname__", None) or getattr(obj, "__name__", None) or type(obj).__qualname__
    return f"{module}:{name}"


def _source_form(obj: Any) -> str | None:
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return None


def _code_form(code: types.CodeType, path: frozenset[int]) -> Any:
    consts = [_code_form(c, path) if isinstance(c, types.CodeType) else _canonical(c, path) for c in code.co_consts]
    return {"bytecode": code.co_code.hex(), "consts": consts, "names": list(code.co_names),
            "varnames": list(code.co_varnames)}


def _callable_form(fn: Any, path: frozenset[int]) -> Any:
    """A Python function or lambda: name, source (code object without one), defaults and closure."""
    source = _source_form(fn)
    cells = fn.__closure__ or ()
    closure = {}
    for name, cell in zip(fn.__code__.co_freevars, cells, strict=False):
        try:
            closure[name] = _canonical(cell.cell_contents, path)
        except ValueError:  # an empty cell
            closure[name] = None
    return {
        "__callable__": _qualified_name(fn),
        "source": source if source is not None else _code_form(fn.__code__, path),
        "defaults": _canonical(fn.__defaults__ or (), path),
        "kwdefaults": _canonical(fn.__kwdefaults__ or {}, path),
        "closure": closure,
    }


def _class_form(cls: type) -> Any:
    return {"__class__": _qualified_name(cls), "source": _source_form(cls)}


def _method_form(m: types.MethodType, path: frozenset[int]) -> Any:
    return {"__method__": _canonical(m.__func__, path), "self": _canonical(m.__self__, path)}


def _partial_form(p: functools.partial, path: frozenset[int]) -> Any:
    return {"__partial__": _canonical(p.func, path), "args": _canonical(p.args, path),
            "keywords": _canonical(p.keywords, path)}


def _object_form(x: Any, path: frozenset[int]) -> Any:
    """Any other object: its class (with source) and its attributes (``__dict__`` and ``__slots__``); an
    object without attributes (a builtin function, a ufunc, ...) by name, or by its repr without addresses."""
    state = dict(getattr(x, "__dict__", None) or {})
    for slot in _slot_names(type(x)):
        if slot not in state and hasattr(x, slot):
            state[slot] = getattr(x, slot)
    if state:
        return {"__object__": _class_form(type(x)), "state": _canonical(state, path)}
    if isinstance(x, (types.BuiltinFunctionType, types.BuiltinMethodType)) or hasattr(x, "__qualname__"):
        return {"__builtin__": _qualified_name(x)}
    return {"__object__": _class_form(type(x)), "repr": _ADDRESS.sub("", repr(x))}


def _slot_names(cls: type) -> list[str]:
    names = []
    for klass in cls.__mro__:
        slots = klass.__dict__.get("__slots__", ())
        names += [slots] if isinstance(slots, str) else [n for n in slots if n not in ("__dict__", "__weakref__")]
    return names


def _sequence_form(x: Any, path: frozenset[int]) -> Any:
    return [_canonical(v, path) for v in x]


def _set_form(x: Any, path: frozenset[int]) -> Any:
    return {"__set__": _sorted_json([_canonical(v, path) for v in x])}


def _enum_form(x: enum.Enum, path: frozenset[int]) -> Any:
    return {"__enum__": _qualified_name(type(x)), "name": x.name}


_CANONICAL_RULES: tuple[tuple[Any, Any], ...] = (
    (enum.Enum, _enum_form),
    ((np.ndarray, np.generic), _array_form),
    (Mapping, _mapping_form),
    ((list, tuple), _sequence_form),
    ((set, frozenset), _set_form),
    (PurePath, lambda x, path: {"__path__": str(x)}),
    ((bytes, bytearray), lambda x, path: {"__bytes__": hashlib.sha1(bytes(x)).hexdigest()}),
    (complex, lambda x, path: {"__complex__": [x.real, x.imag]}),
    (types.MethodType, _method_form),
    (functools.partial, _partial_form),
)


def _scenario(
    name: str, description: str, seeds: tuple[int, ...], horizon: int, tags: tuple[str, ...] = (), **env: Any
) -> Scenario:
    make_config(**env)  # validate at import time
    return Scenario(name, description, tuple(sorted(env.items())), seeds, horizon, tags)


def _seeds(base: int, n: int = 5) -> tuple[int, ...]:
    return tuple(range(base, base + n))


LEADERBOARD_SCENARIOS: dict[str, Scenario] = {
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
# The name this registry had before the env presets (``auv_formation_env.config.SCENARIOS``) and it were
# told apart; kept importable for code written against it.
SCENARIOS = LEADERBOARD_SCENARIOS

QUICK_SCENARIOS = ("paper_circle", "payload_step", "lossy_acoustics", "underactuated")
QUICK_SEEDS = 2
#: first seed for choosing a checkpoint (``SELECTION_SEED_BASE + k``): above every scenario's seeds (all < 1000)
SELECTION_SEED_BASE = 50_000
QUICK_HORIZON_SCALE = 0.25


def get_scenario(name: str) -> Scenario:
    """The named scenario; ``ValueError`` naming the allowed ones otherwise."""
    try:
        return LEADERBOARD_SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; allowed: {', '.join(LEADERBOARD_SCENARIOS)}") from None


def resolve_scenarios(
    names: list[str] | None = None,
    *,
    quick: bool = False,
    n_seeds: int | None = None,
    horizon_scale: float | None = None,
) -> list[Scenario]:
    """Scenarios by name (default: all, or the quick subset), with seeds cut and horizons scaled."""
    if names is None or len(names) == 0:
        names = list(QUICK_SCENARIOS if quick else LEADERBOARD_SCENARIOS)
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
    for s in (scenarios or LEADERBOARD_SCENARIOS).values():
        rows.append(f"| `{s.name}` | {s.horizon} steps ({s.horizon_s:g} s) | {len(s.seeds)} | {s.description} |")
    return "\n".join(rows)
