"""The leaderboard's policy registry: names -> objects with ``reset(seed)`` and ``__call__(obs, infos)``.

Policy names:

``zero``                 all-zero action (drift)
``random``               uniform actions in [-1, 1], seeded by ``reset(seed)``
``<controller>:<preset>`` every classical controller of ``baselines.REGISTRY`` x its gain presets,
                          e.g. ``smc:tuned``, ``asmc:paper`` (``baselines.make_controller``)
``agent:<name>``         every shipped checkpoint (``agents.available()`` or ``agents/checkpoints/*.zip`` and
                          ``*.pt``: SB3 models and torch-only policy exports), loaded with
                          ``agents.load(name, config=...)``
``path/to/model.zip``    a checkpoint file (``agents.load(path, config=...)``; also a policy export's ``.pt``)
``module:Class``         a user policy: ``Class(config)`` (or ``Class()`` if it takes no argument); it must
                          be callable as ``policy(observations, infos) -> {agent: action}`` and may define
                          ``reset(seed=None)``, ``can_run(config) -> (bool, reason)`` (the
                          ``FleetPolicy`` interface; the reason becomes the skipped cell's) or
                          ``supports(config) -> bool``

The ``baselines`` and ``agents`` packages are optional: when one is missing (or lacks the function the
leaderboard needs) :func:`available_policies` lists what is there and :func:`skipped_sources` says what
was left out and why. Errors are explicit: an unknown name raises ``ValueError`` listing the allowed
ones; a missing checkpoint ``FileNotFoundError``; an unreadable one ``ValueError`` naming the file.
"""

from __future__ import annotations

import importlib
import inspect
import os
from typing import Any

import numpy as np

from ..config import EnvConfig

__all__ = [
    "BUILTIN",
    "PolicyUnsupported",
    "RandomPolicy",
    "ZeroPolicy",
    "available_policies",
    "check_policy",
    "make_policy",
    "policy_family",
    "skipped_sources",
]

BUILTIN = ("zero", "random")
DEFAULT_PRESETS = ("tuned", "paper")
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class PolicyUnsupported(Exception):
    """The policy cannot run this scenario (e.g. a 3-D action policy under ``action_mode="thrust_yaw"``)."""


class ZeroPolicy:
    """All-zero normalised action: the vehicles coast and drift."""

    def __init__(self, config: EnvConfig) -> None:
        self.agents = [f"auv_{i}" for i in range(config.n_agents)]
        self.zero = np.zeros(config.action_dim, dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        pass

    def __call__(self, observations: dict, infos: dict) -> dict[str, np.ndarray]:
        return {a: self.zero.copy() for a in self.agents}


class RandomPolicy:
    """Uniform random actions in [-1, 1], reproducible from ``reset(seed)``."""

    def __init__(self, config: EnvConfig) -> None:
        self.agents = [f"auv_{i}" for i in range(config.n_agents)]
        self.dim = config.action_dim
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, observations: dict, infos: dict) -> dict[str, np.ndarray]:
        a = self.rng.uniform(-1.0, 1.0, (len(self.agents), self.dim)).astype(np.float32)
        return {ag: a[i] for i, ag in enumerate(self.agents)}


# ---------------------------------------------------------------------------------------------------
# optional packages


def _import_repo_package(name: str) -> Any:
    """``auv_formation_env.<name>``: the repository's top-level ``baselines/`` and ``agents/`` folders, which
    the package installs under its own namespace (pyproject ``package-dir``)."""
    return importlib.import_module(f"auv_formation_env.{name}")


def _baselines() -> tuple[Any | None, str | None]:
    try:
        mod = _import_repo_package("baselines")
    except Exception as exc:  # noqa: BLE001 - any import failure means "not available"
        return None, f"package 'baselines' not importable ({type(exc).__name__}: {exc})"
    if not hasattr(mod, "REGISTRY") or not hasattr(mod, "make_controller"):
        return None, "package 'baselines' lacks REGISTRY / make_controller"
    return mod, None


def _agents() -> tuple[Any | None, str | None]:
    try:
        mod = _import_repo_package("agents")
    except Exception as exc:  # noqa: BLE001
        return None, f"package 'agents' not importable ({type(exc).__name__}: {exc})"
    if not hasattr(mod, "load"):
        return None, "package 'agents' lacks load()"
    return mod, None


def _same_gains(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return False
    try:
        return a.keys() == b.keys() and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)
    except Exception:  # noqa: BLE001 - incomparable values: treat as different presets
        return False


def _baseline_presets() -> tuple[list[str], list[str]]:
    """(listed, aliases): ``controller:preset`` names; a preset with the same gains as one already listed
    for that controller (e.g. a controller without printed paper gains) is an alias, not listed."""
    mod, _ = _baselines()
    if mod is None:
        return [], []
    out, aliases = [], []
    for name, cls in mod.REGISTRY.items():
        table = getattr(cls, "PRESETS", None) or dict.fromkeys(DEFAULT_PRESETS)
        presets = tuple(table)
        ordered = [p for p in DEFAULT_PRESETS if p in presets] + [p for p in presets if p not in DEFAULT_PRESETS]
        kept: list[str] = []
        for p in ordered:
            same = [k for k in kept if _same_gains(table[k], table[p])]
            if same:
                aliases.append(f"{name}:{p} (same gains as {name}:{same[0]})")
            else:
                kept.append(p)
                out.append(f"{name}:{p}")
    return out, aliases


def baseline_names() -> list[str]:
    """``controller:preset`` for every registered controller and distinct preset (empty without baselines)."""
    return _baseline_presets()[0]


def agent_names() -> list[str]:
    """``agent:<name>`` for every shipped checkpoint (empty if agents is missing or ships none)."""
    mod, _ = _agents()
    if mod is None:
        return []
    names: list[str] = []
    if hasattr(mod, "available"):
        try:
            names = [str(n) for n in mod.available()]
        except Exception:  # noqa: BLE001 - fall back to the files
            names = []
    if not names:
        ckpt_dir = os.path.join(os.path.dirname(os.path.abspath(mod.__file__)), "checkpoints")
        if os.path.isdir(ckpt_dir):
            names = sorted({os.path.splitext(f)[0] for f in os.listdir(ckpt_dir) if f.endswith((".zip", ".pt"))})
    return [f"agent:{n}" for n in names]


def available_policies() -> list[str]:
    """Every policy name the leaderboard runs by default, in display order."""
    return list(BUILTIN) + baseline_names() + agent_names()


def skipped_sources() -> list[str]:
    """Human-readable reasons for policy families that are not available."""
    out = []
    _, why = _baselines()
    if why:
        out.append(why)
    aliases = _baseline_presets()[1]
    if aliases:
        out.append("not listed, identical to another preset: " + ", ".join(aliases))
    mod, why = _agents()
    if why:
        out.append(why)
    elif not agent_names():
        out.append("package 'agents' ships no checkpoint (agents.available() / agents/checkpoints/*.zip, *.pt empty)")
    return out


# ---------------------------------------------------------------------------------------------------
# resolving names


def _kind(name: str) -> tuple[str, str, str]:
    """(kind, a, b) of a policy name: builtin, baseline, agent, checkpoint or user."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"policy name must be a non-empty string, got {name!r}")
    if name in BUILTIN:
        return "builtin", name, ""
    if name.endswith((".zip", ".pt")) or os.sep in name or name.startswith("."):
        return "checkpoint", name, ""
    if ":" in name:
        a, b = name.split(":", 1)
        if a == "agent":
            return "agent", b, ""
        mod, _ = _baselines()
        if mod is not None and a in mod.REGISTRY:
            return "baseline", a, b
        return "user", a, b
    return "unknown", name, ""


def policy_family(name: str) -> str:
    """``"learned"`` (a shipped agent or a checkpoint), ``"classical"`` (a baselines controller),
    ``"builtin"`` (zero, random) or ``"user"`` (module:Class or unknown) for a policy name."""
    kind = _kind(name)[0]
    return {"agent": "learned", "checkpoint": "learned", "baseline": "classical", "builtin": "builtin"}.get(kind,
                                                                                                         "user")


def _allowed() -> str:
    return ", ".join(available_policies()) + ", a checkpoint path (*.zip, or a policy export's *.pt) or module:Class"


def check_policy(name: str) -> str:
    """Validate a policy name cheaply (no env needed); returns its kind or raises a clear error."""
    kind, a, b = _kind(name)
    if kind == "builtin":
        return kind
    if kind == "baseline":
        mod, _ = _baselines()
        presets = tuple(getattr(mod.REGISTRY[a], "PRESETS", None) or DEFAULT_PRESETS)
        if b not in presets:
            raise ValueError(f"unknown preset {b!r} for controller {a!r}; allowed: {', '.join(presets)}")
        return kind
    if kind == "agent":
        names = agent_names()
        if name not in names:
            mod, why = _agents()
            extra = f" ({why})" if why else ""
            raise ValueError(f"unknown agent {a!r}{extra}; shipped agents: {', '.join(names) or 'none'}")
        return kind
    if kind == "checkpoint":
        _check_checkpoint(a)
        return kind
    if kind == "user":
        _user_class(a, b)
        return kind
    mod, why = _baselines()
    hint = ""
    if mod is None and name in {"passivity", "smc", "asmc", "pd"}:
        hint = f" ({why})"
    elif mod is not None and name in mod.REGISTRY:
        hint = f"; give a preset, e.g. {name}:tuned"
    raise ValueError(f"unknown policy {name!r}{hint}; allowed: {_allowed()}")


def _check_checkpoint(path: str) -> None:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint file not found: {path!r}")
    mod, why = _agents()
    if mod is None:
        raise ValueError(f"cannot load checkpoint {path!r}: {why}")
    try:
        mod.load(path, config=None)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure to read means a corrupt / foreign file
        raise ValueError(f"corrupt or unreadable checkpoint {path!r}: {type(exc).__name__}: {exc}") from exc


def _user_class(module: str, attr: str) -> Any:
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(
            f"unknown policy {module + ':' + attr!r}: cannot import module {module!r} ({exc}); allowed: {_allowed()}"
        ) from exc
    obj = getattr(mod, attr, None)
    if obj is None:
        raise ValueError(f"module {module!r} has no attribute {attr!r} (policy {module}:{attr})")
    if not callable(obj):
        raise ValueError(f"{module}:{attr} is not a class or callable")
    return obj


def _construct_user(cls: Any, config: EnvConfig) -> Any:
    try:
        sig = inspect.signature(cls)
        takes_arg = any(
            p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in sig.parameters.values()
        )
    except (TypeError, ValueError):
        takes_arg = True
    policy = cls(config) if takes_arg else cls()
    if not callable(policy):
        raise TypeError(f"{cls!r}(config) must return a callable policy(observations, infos) -> actions")
    return policy


def make_policy(name: str, config: EnvConfig) -> Any:
    """Build the policy ``name`` for ``config``; ``PolicyUnsupported`` if it cannot run that config."""
    kind = check_policy(name) if _kind(name)[0] not in ("checkpoint",) else "checkpoint"
    _, a, b = _kind(name)
    if kind == "builtin":
        policy = ZeroPolicy(config) if a == "zero" else RandomPolicy(config)
    elif kind == "baseline":
        mod, _ = _baselines()
        policy = mod.make_controller(a, config, preset=b)
    elif kind in ("agent", "checkpoint"):
        mod, why = _agents()
        if mod is None:
            raise ValueError(f"cannot load {name!r}: {why}")
        target = a
        if kind == "checkpoint" and not os.path.isfile(target):
            raise FileNotFoundError(f"checkpoint file not found: {target!r}")
        try:
            policy = mod.load(target, config=config)
        except (FileNotFoundError, PolicyUnsupported):
            raise
        except (ValueError, TypeError, NotImplementedError) as exc:
            raise PolicyUnsupported(f"{name}: {exc}") from exc
    else:
        policy = _construct_user(_user_class(a, b), config)
    _check_can_run(name, policy, config)
    return policy


def _check_can_run(name: str, policy: Any, config: EnvConfig) -> None:
    """``PolicyUnsupported`` with the policy's own reason when ``can_run(config)`` is ``(False, why)``, or when
    a user policy's ``supports(config)`` is False."""
    can_run = getattr(policy, "can_run", None)
    if callable(can_run):
        ok, why = can_run(config)
        if not ok:
            raise PolicyUnsupported(f"{name} cannot run this scenario: {why}")
    supports = getattr(policy, "supports", None)
    if callable(supports) and not supports(config):
        raise PolicyUnsupported(f"{name}.supports(config) is False for this scenario")
