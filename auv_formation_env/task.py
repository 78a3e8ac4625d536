"""The user's own task: subclass :class:`Task`, override what changes, pass it as ``task=`` to an env.

In the spirit of VMAS's ``BaseScenario``, but batched over the copies *and* the agents: every method gets
the read-only :class:`TaskView` ``s`` of one step (the physics state and the default task's values, arrays
``(B, N, ...)``) and returns batched arrays::

    class HalfReward(auv_formation_env.Task):
        def reward(self, s):
            return 0.5 * s.reward                       # (B, N)

    env = auv_formation_v0.parallel_env(task=HalfReward())   # also raw_env / env / AUVFormationVectorEnv

What a method returns, and when it is called (only the overridden ones are; the others keep the default):

* ``observation(s)`` -> ``(B, N, obs_dim)`` finite values within ``[-obs_bound, obs_bound]`` (float32 in
  the env), after every reset and step. ``obs_dim`` None keeps the default width (``s.obs.shape[-1]``).
* ``reward(s)`` -> ``(B, N)`` finite, after every step (``s.reward`` is the default reward, after
  ``reward_fn``).
* ``done(s)`` -> ``(B,)`` bool, the task's own termination of the whole fleet, after every step. It adds
  to the default termination (non-finite state, divergence, collision with ``terminate_on_collision``):
  ``terminated = s.terminated | done(s)``, and a terminated episode is not truncated.
* ``info(s)`` -> ``{name: (B, N) or (B, N, k) array}`` extra infos, after every reset and step; the names
  must not be those of the built-in infos.
* ``reset(s, mask)`` -> None, after the copies of ``mask`` (B,) bool started new episodes, before
  ``observation`` and ``info``: set the task's own per-copy state there (``s.keys`` are the episodes'
  random keys, so a task that draws from ``np.random.default_rng(s.keys[b])`` stays deterministic).

Each method sees the default values, not the other overrides. Whatever a method returns is checked
(type, shape, dtype, finiteness, bounds) before anything is written; a method that raises or returns
something invalid raises :class:`TaskError` naming the method and what was expected, and the env is
exactly as before the call. The default :class:`Task` (no override) runs the compiled core alone, as fast
as no task.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from .core.info import INFO_FIELDS
from .core.sim import Task as _CoreHook
from .core.task import REWARD_TERMS, observation_dim
from .errors import did_you_mean

if TYPE_CHECKING:
    from .config import EnvConfig
    from .core.sim import FormationSim

__all__ = ["METHODS", "Task", "TaskError", "TaskView", "bind_task", "task_obs_space_bounds"]

METHODS = ("observation", "reward", "done", "info", "reset")
_RESERVED_INFOS = frozenset(f.name for f in INFO_FIELDS) | {
    "terminated", "truncated", "diverged", "nonfinite", "final_obs", "final_info", "_final"}


class TaskError(ValueError):
    """A user task's method raised, or returned something the env cannot take; the env is unchanged."""


# ---------------------------------------------------------------------------------------------- the view
def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


# TaskView attribute -> (key of FormationSim.out, meaning); every one a read-only (B, ...) view
_OUT_FIELDS: dict[str, tuple[str, str]] = {
    "eta": ("eta", "(B, N, 3) pose x, y (m), psi (rad), earth frame"),
    "nu": ("nu", "(B, N, 3) body velocity u, v (m/s), r (rad/s)"),
    "eta_d": ("eta_d", "(B, N, 3) the agent's slot reference eta_d (Eq. 20)"),
    "eta_d_dot": ("eta_d_dot", "(B, N, 3) its time derivative (Eq. 21)"),
    "eta_d_ddot": ("eta_d_ddot", "(B, N, 3) its second derivative (Eq. 22)"),
    "tau": ("tau", "(B, N, 3) applied force after saturation X, Y (N), N (N m)"),
    "action": ("action", "(B, N, 3) applied normalised action (X, Y, N)"),
    "theta": ("theta", "(B, N) path parameters theta_i"),
    "theta_dot": ("theta_dot", "(B, N) their consensus rates (Eq. 16)"),
    "theta_ddot": ("theta_ddot", "(B, N) their feed-forward accelerations"),
    "pos_error": ("pos_error", "(B, N) distance to the slot |p - p_d| (m)"),
    "heading_error": ("heading_error", "(B, N) wrapped psi - psi_d (rad)"),
    "formation_error": ("formation_error", "(B, N) mean_j |e_i - e_j| (m)"),
    "consensus_error": ("consensus_error", "(B, N) xi_i of Eq. 16"),
    "n_heard": ("n_heard", "(B, N) int acoustic messages received this step"),
    "min_distance": ("min_distance", "(B, N) distance to the nearest vehicle (m)"),
    "collision": ("collision", "(B, N) bool nearest vehicle closer than safety_radius"),
    "messages": ("messages", "(B, N receiver, N sender, 10) last heard message: valid, age s, theta, "
                             "theta_dot, x, y, psi, u, v, r"),
    "t": ("t", "(B,) time (s)"),
    "obs": ("default_obs", "(B, N, 18 + 8 K) float32 the default observation"),
    "reward": ("reward", "(B, N) the default reward (after reward_fn)"),
    "terminated": ("terminated", "(B,) bool the default termination"),
    "truncated": ("truncated", "(B,) bool truncation at max_cycles"),
    "truth_payload": ("truth_payload", "(B, N) true payload (kg; privileged: not for observations)"),
    "truth_current": ("truth_current", "(B, 2) true current (m/s; privileged)"),
    "truth_theta0": ("truth_theta0", "(B,) the virtual leader's theta_0 (privileged)"),
}


class TaskView:
    """The read-only batched view of one step that a :class:`Task`'s methods get (shapes ``(B, N, ...)``).

    Attributes (read-only arrays): see ``TaskView.FIELDS`` for the physics state and the default task's
    values, plus ``terms`` (name -> (B, N) weighted default reward terms), ``prev_action`` (B, N, 3),
    ``step`` (B,) int, ``keys`` (B,) uint64 episode keys, ``offsets`` (N, 3) formation designation vectors,
    and the plain values ``config`` (the env's frozen ``EnvConfig``), ``batch_size`` B, ``n_agents`` N and
    ``dt`` (s).
    """

    FIELDS = MappingProxyType({name: meaning for name, (_, meaning) in _OUT_FIELDS.items()})
    __slots__ = ("_sim", "batch_size", "config", "dt", "n_agents")

    def __init__(self, sim: FormationSim) -> None:
        self._sim = sim
        self.config: EnvConfig = sim.cfg
        self.batch_size, self.n_agents = sim.B, sim.N
        self.dt = float(sim.cfg.dt)

    def __getattr__(self, name: str) -> np.ndarray:
        field = _OUT_FIELDS.get(name)
        if field is None:
            known = sorted([*_OUT_FIELDS, "terms", "prev_action", "step", "keys", "offsets"])
            raise AttributeError(f"TaskView has no field {name!r}{did_you_mean(name, known)}; fields: {known}")
        return _read_only(self._sim.out[field[0]])

    @property
    def terms(self) -> Mapping[str, np.ndarray]:
        out = self._sim.out["terms"]
        return MappingProxyType({k: _read_only(out[k]) for k in REWARD_TERMS})

    @property
    def prev_action(self) -> np.ndarray:
        return _read_only(self._sim.state.prev_action)

    @property
    def step(self) -> np.ndarray:
        return _read_only(self._sim.state.step)

    @property
    def keys(self) -> np.ndarray:
        return _read_only(self._sim.state.keys)

    @property
    def offsets(self) -> np.ndarray:
        return _read_only(self._sim.offsets)

    def __dir__(self) -> list[str]:
        return sorted({*object.__dir__(self), *_OUT_FIELDS})


# ---------------------------------------------------------------------------------------------- the task
class Task:
    """A user task: override any of ``observation``, ``reward``, ``done``, ``info``, ``reset`` (module
    docstring); each default returns the built-in value. ``obs_dim``: width of ``observation``'s output
    (None: the default width); ``obs_bound``: the observation space is ``Box(-obs_bound, obs_bound)``.
    """

    obs_dim: int | None = None
    obs_bound: float = 10.0

    def observation(self, s: TaskView) -> np.ndarray:
        """(B, N, obs_dim) per-agent observations."""
        return s.obs

    def reward(self, s: TaskView) -> np.ndarray:
        """(B, N) per-agent rewards of the step."""
        return s.reward

    def done(self, s: TaskView) -> np.ndarray:
        """(B,) bool: the task ends these copies' episodes (added to the default termination)."""
        return s.terminated

    def info(self, s: TaskView) -> dict[str, np.ndarray]:
        """Extra infos: name -> (B, N) or (B, N, k) array."""
        return {}

    def reset(self, s: TaskView, mask: np.ndarray) -> None:
        """The copies of ``mask`` (B,) bool started new episodes."""

    @classmethod
    def overridden(cls) -> tuple[str, ...]:
        """The methods of :data:`METHODS` this class overrides."""
        return tuple(m for m in METHODS if getattr(cls, m) is not getattr(Task, m))


def task_obs_space_bounds(task: Task | None, cfg: EnvConfig) -> tuple[float, int]:
    """(bound, width) of the per-agent observation ``Box(-bound, bound, (width,))`` under ``task``."""
    default = observation_dim(cfg.n_neighbors_observed)
    if task is None or "observation" not in task.overridden():
        return 10.0, default
    return float(task.obs_bound), default if task.obs_dim is None else int(task.obs_dim)


def bind_task(task: object, cfg: EnvConfig) -> _TaskHook | None:
    """The simulator hook running ``task`` (None for no task, or a task that overrides nothing: the compiled
    core alone). Checks ``task``'s type and attributes, naming what is wrong."""
    if task is None:
        return None
    if isinstance(task, type) and issubclass(task, Task):
        raise TypeError(f"task must be an instance of auv_formation_env.Task, got the class {task.__name__}; "
                        f"pass task={task.__name__}()")
    if not isinstance(task, Task):
        raise TypeError(f"task must be None or an instance of a subclass of auv_formation_env.Task (overriding any "
                        f"of {', '.join(METHODS)}), got {type(task).__name__} {task!r}")
    _check_attributes(task)
    if not task.overridden():
        return None
    return _TaskHook(task, observation_dim(cfg.n_neighbors_observed))


def _check_attributes(task: Task) -> None:
    name = type(task).__name__
    dim = task.obs_dim
    if dim is not None and (isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1):
        raise ValueError(f"{name}.obs_dim must be None (the default observation width) or an integer >= 1, "
                         f"got {dim!r}")
    if dim is not None and "observation" not in task.overridden():
        raise ValueError(f"{name}.obs_dim = {dim} but {name} does not override observation(s): override it to "
                         "return (B, N, obs_dim) observations, or leave obs_dim = None")
    bound = task.obs_bound
    if isinstance(bound, bool) or not isinstance(bound, (int, float, np.integer, np.floating)) or not bound > 0:
        raise ValueError(f"{name}.obs_bound must be a positive number or inf, got {bound!r}")


# ---------------------------------------------------------------------------------------------- the hook
class _TaskHook(_CoreHook):
    """Runs a user :class:`Task` after the simulator's compiled task layer (``core.sim.Task``'s hooks):
    evaluates the overridden methods on a :class:`TaskView`, checks every result, then writes them all."""

    def __init__(self, task: Task, default_dim: int) -> None:
        self.user = task
        self.methods = frozenset(task.overridden())
        dim = task.obs_dim if task.obs_dim is not None else default_dim
        self.obs_dim = int(dim) if "observation" in self.methods else None
        self.obs_bound = float(task.obs_bound)

    def after_reset(self, sim: FormationSim, mask: np.ndarray) -> None:
        s = TaskView(sim)
        if "reset" in self.methods:
            self._call("reset", s, mask.copy())
        obs = self._observation(s)
        info = self._info(s)
        if obs is not None:
            sim.task_obs[mask] = obs[mask]
        if info is not None:
            sim.task_info = _merge_rows(info, sim.task_info, mask)

    def after_step(self, sim: FormationSim) -> None:
        s = TaskView(sim)
        obs = self._observation(s)
        reward = self._reward(s)
        done = self._done(s)
        info = self._info(s)
        o = sim.outputs
        if obs is not None:
            sim.task_obs[...] = obs
        if reward is not None:
            o.reward[...] = reward
        if done is not None:
            np.logical_or(o.terminated, done, out=o.terminated)
            np.logical_and(o.truncated, ~o.terminated, out=o.truncated)
        if info is not None:
            sim.task_info = info

    # ------------------------------------------------------------------ calls and checks
    def _call(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self.user, method)(*args)
        except TaskError:
            raise
        except Exception as exc:
            raise TaskError(f"{self._name(method)} raised {type(exc).__name__}: {exc}; the env is unchanged") from exc

    def _name(self, method: str) -> str:
        return f"{type(self.user).__name__}.{method}(s{', mask' if method == 'reset' else ''})"

    def _array(self, method: str, value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
        """``value`` as an array of ``shape``, numeric (or bool), else a TaskError naming ``method``."""
        try:
            arr = np.asarray(value)
        except Exception as exc:  # ragged lists and the like
            raise self._error(method, what, f"{type(value).__name__} that is not an array ({exc})") from exc
        if arr.dtype.kind not in "biuf":
            raise self._error(method, what, f"an array of dtype {arr.dtype}")
        if arr.shape != shape:
            raise self._error(method, what, f"shape {arr.shape}")
        return arr

    def _error(self, method: str, what: str, got: str) -> TaskError:
        return TaskError(f"{self._name(method)} must return {what}, got {got}; the env is unchanged")

    def _finite(self, method: str, arr: np.ndarray, what: str) -> None:
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise self._error(method, what, f"a non-finite value {arr[tuple(bad)]} at index {tuple(bad.tolist())}")

    def _observation(self, s: TaskView) -> np.ndarray | None:
        if "observation" not in self.methods:
            return None
        b, n, bound = s.batch_size, s.n_agents, self.obs_bound
        what = f"a finite float array of shape ({b}, {n}, {self.obs_dim}) (copies, agents, obs_dim) within +-{bound:g}"
        arr = self._array("observation", self._call("observation", s), (b, n, self.obs_dim), what)
        obs = arr.astype(np.float32)  # a new array: the method may return a view of s
        self._finite("observation", obs, what)
        if math.isfinite(bound) and obs.size and float(np.abs(obs).max()) > bound:
            worst = np.unravel_index(int(np.abs(obs).argmax()), obs.shape)
            raise self._error("observation", what, f"{obs[worst]} at index {tuple(int(i) for i in worst)} (clip it, "
                                                    "or raise obs_bound)")
        return obs

    def _reward(self, s: TaskView) -> np.ndarray | None:
        if "reward" not in self.methods:
            return None
        what = f"a finite array of shape ({s.batch_size}, {s.n_agents}) (copies, agents)"
        arr = self._array("reward", self._call("reward", s), (s.batch_size, s.n_agents), what)
        reward = arr.astype(np.float64)
        self._finite("reward", reward, what)
        return reward

    def _done(self, s: TaskView) -> np.ndarray | None:
        if "done" not in self.methods:
            return None
        what = (f"a bool array of shape ({s.batch_size},) (one flag per copy: the whole fleet's episode ends; "
                "per-agent flags can be combined with .any(axis=1))")
        arr = self._array("done", self._call("done", s), (s.batch_size,), what)
        if arr.dtype.kind != "b":
            raise self._error("done", what, f"dtype {arr.dtype}")
        return arr.copy()

    def _info(self, s: TaskView) -> dict[str, np.ndarray] | None:
        if "info" not in self.methods:
            return None
        value = self._call("info", s)
        what = f"a dict of name -> (B, N) or (B, N, k) array, B = {s.batch_size}, N = {s.n_agents}"
        if not isinstance(value, Mapping):
            raise self._error("info", what, type(value).__name__)
        out = {}
        for key, v in value.items():
            if not isinstance(key, str) or key in _RESERVED_INFOS:
                raise self._error("info", what + ", names other than the built-in infos' and the flags'",
                                  f"the name {key!r}")
            arr = np.array(v)  # a copy, handed out as it is
            if arr.dtype.kind not in "biuf" or arr.shape[:2] != (s.batch_size, s.n_agents) or arr.ndim > 3:
                raise self._error("info", what, f"{key!r}: shape {arr.shape}, dtype {arr.dtype}")
            self._finite("info", arr, what + f" (at {key!r})")
            out[key] = arr
        return out


def _merge_rows(fresh: dict[str, np.ndarray], old: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """Infos after a reset of the copies in ``mask``: their rows from ``fresh``, the others' from ``old``
    (where ``old`` has that field in the same shape; else ``fresh``'s)."""
    merged = {}
    for k, v in fresh.items():
        prev = old.get(k)
        if prev is None or prev.shape != v.shape or prev.dtype != v.dtype:
            merged[k] = v
        else:
            merged[k] = np.where(mask.reshape((-1,) + (1,) * (v.ndim - 1)), v, prev)
    return merged
