"""
# AUV Formation

| Import             | `from auv_formation_env import auv_formation_v0`                       |
|--------------------|------------------------------------------------------------------------|
| Actions            | Continuous                                                             |
| Parallel API       | Yes (native; the AEC `env()` is derived with `parallel_to_aec`)        |
| Manual Control     | No                                                                     |
| Agents             | `agents = ['auv_0', 'auv_1', ..., 'auv_{N-1}']`                        |
| Agents             | N (1 to 256; default 3)                                                |
| Action Shape       | (3,) (`action_mode="force"`) or (2,) (`"thrust_yaw"`)                  |
| Action Values      | Box(-1.0, 1.0, (A,), float32)                                          |
| Observation Shape  | (18 + 8 K,), K = n_neighbors at every N (default 42 for N = 1 ... 256) |
| Observation Values | Box(-10.0, 10.0, (18 + 8 K,), float32)                                 |
| State Shape        | (21 N + 3,)                                                            |

N autonomous underwater vehicles follow a virtual leader that moves along a path at U_0 m/s, each in
its own slot of a formation. Every vehicle is a 3-DOF (surge, sway, yaw) marine craft with added mass,
Coriolis and nonlinear hydrodynamic damping (Infante-class AUV, paper Table 6), optional payload mass
changes, ocean current and actuator limits. The vehicles agree on where along the path they are by a
distributed consensus on their path parameters theta_i (paper Eq. 16), fed only by what an acoustic
channel delivers: broadcasts at a fixed period, range limit, propagation delay of sound in water,
modem latency and packet loss. Model: Das, Subudhi & Pati, "Adaptive sliding mode formation control
of multiple underwater robots", corrected as in the project's modelling spec (`shared/spec`).

### Action space

Normalised generalised force in the body frame, applied (zero-order hold) over the control period.
`a_j >= 0` is scaled by `tau_max[j]`, `a_j < 0` by `-tau_min[j]`; out-of-box actions are clipped,
NaN/inf actions raise `ValueError`, and so do actions that are not real numbers (bool, complex, datetime,
string or object arrays: NumPy would convert them silently).

| Index | `force` mode       | `thrust_yaw` mode | Unit  | Default range (actuator limits on) |
|-------|--------------------|-------------------|-------|------------------------------------|
| 0     | surge force X      | surge force X     | N     | [-125, 250]                        |
| 1     | sway force Y       | yaw moment N      | N / N m | [-250, 250] / [-500, 500]        |
| 2     | yaw moment N       | -                 | N m   | [-500, 500]                        |

With `actuator_limits=False` (the paper presets) one unit of action is 1e6 N (N m): effectively
unlimited, as in the paper.

### Observation space

Per agent, normalised and clipped to [-10, 10]; only onboard navigation and received messages:

| Index        | Meaning                                                                 | Scale            |
|--------------|-------------------------------------------------------------------------|------------------|
| 0:2          | own position error p - p_d in the body frame                            | / 20 m           |
| 2:4          | sin, cos of the heading error psi - psi_d (wrapped)                     | -                |
| 4:7          | own body velocity u, v, r                                               | / (2, 1, 0.5)    |
| 7:10         | reference velocity (R^T p_d_dot, psi_d_dot), feed-forward               | / (2, 1, 0.5)    |
| 10:13        | reference acceleration (R^T p_d_ddot, psi_d_ddot), feed-forward         | / (0.2, 0.2, 0.05) |
| 13           | consensus error xi_i (theta units)                                      | 1                |
| 14           | path-parameter rate theta_dot_i (1/s)                                   | 1                |
| 15:18        | previous normalised action (X, Y, N); Y = 0 in `thrust_yaw`             | 1                |
| 18+8k:26+8k  | neighbour slot k < K = `n_neighbors` (the same K at every fleet size), nearest first by last known position, from its last received message: relative position in the body frame (/ 100 m), sin and cos of the relative heading, relative velocity in the body frame (/ 2 m/s), message age (/ 10 s), valid flag. A slot with no valid message, or beyond the N - 1 other vehicles, is all zero | |

`state()` (centralised critics) concatenates every agent's own block (indices 0:18), the true relative
positions of every agent to its slot and its true payload (kg / 100), plus the true current (m/s) and
the episode time fraction.

### Rewards

Per agent and step, `r = -sum_k w_k c_k` with every cost c_k in [0, 1], so `r` is in
`[-sum_k w_k, 0]` (default [-6.8, 0]):

| Term        | Cost c_k                                                 | Default w_k |
|-------------|----------------------------------------------------------|-------------|
| tracking    | e / (e + tracking_scale), e = own position error (m)     | 1.0         |
| heading     | (1 - cos(psi - psi_d)) / 2                               | 0.2         |
| formation   | f / (f + formation_scale), f = mean_j |e_i - e_j| (m)    | 0.5         |
| effort      | mean of the squared normalised action                    | 0.05        |
| rate        | mean of ((a - a_prev) / 2)^2                             | 0.05        |
| collision   | 1 if the nearest vehicle is closer than `safety_radius`  | 5.0         |

`reward_weights={...}` changes weights; `reward_fn(terms) -> (B, N) array` replaces the sum (see
`core/task.py`). `infos[agent]["reward_<term>"]` holds each weighted term.

### Starting state

By default every vehicle starts uniformly within `init_pos_noise` m of its slot (vehicles at least
2 `safety_radius` apart), heading the path tangent +- `init_heading_noise` rad, surge speed
`init_speed` +- `init_speed_noise` m/s, at rest in sway and yaw. The leader starts at theta_0 = 0 and
the followers at the spec's steady consensus lag (`theta_init="steady"`). `reset(options={"eta": ...,
"nu": ...})` sets poses / body velocities, as an (N, 3) array of real numbers or a dict keyed by agent;
any other key is an error naming the known ones (PettingZoo's `api_test` probe `{"options": 1}`
excepted, which is ignored). Scenario
presets `paper_circle`, `paper_sinusoid` and `paper_sinusoid_sin` use the paper's initial conditions.

### Episode end

* Termination (the whole fleet): a collision (centres closer than `safety_radius`, unless
  `terminate_on_collision=False`, as in the paper presets, where it is only reported in `infos`),
  divergence (a position error above `divergence_bound`), or a non-finite plant (a plant step that would
  leave 1e9 in any component of eta or nu, e.g. bang-bang actions with unlimited actuators, is undone:
  the terminal step's outputs describe the last state within that bound and are finite).
  `infos[agent]["end_reason"]` says which (1, 2, 3).
* Truncation: `max_cycles` control steps.

### Info

`infos[agent]` is flat (no nested dicts; RL libraries that build specs from it, e.g. TorchRL's
`PettingZooWrapper`, take it unchanged). Each `infos[agent]` is a `dict` (the subclass `core.info.AgentInfo`)
holding that step's values: the step copies its packed fields, and an agent's dict is built from that copy
the first time it is used (any dict method, `len`, iteration, comparison, printing, pickling or copying),
so a training loop that never reads the infos pays nothing for them. The standard library (`json`, `pickle`,
`copy`) and the tested RL libraries see the full dict; a C extension that reads a dict's storage without
calling any of its methods (orjson, a pybind11 `py::dict`) sees only the first field of an unused one: hand
it `dict(info)`. The fields, one schema for every entry point (`auv_formation_env/core/info.py`,
`INFO_FIELDS`):

| Key | Type | Meaning |
|---|---|---|
| `eta`, `nu` | (3,) | pose x, y (m), psi (rad); body velocity u, v (m/s), r (rad/s) |
| `eta_d`, `eta_d_dot`, `eta_d_ddot` | (3,) | the agent's slot reference and its time derivatives |
| `tau`, `action` | (3,) | applied force after saturation (N, N, N m); applied normalised action |
| `formation_offset` | (3,) | designation vector l_i (m, m, rad) |
| `theta`, `theta_dot`, `theta_ddot` | float | own path parameter, its consensus rate (Eq. 16) and feed-forward acceleration |
| `pos_error`, `heading_error`, `formation_error`, `consensus_error` | float | m, rad, m, xi_i |
| `n_heard` | int | acoustic messages received this step |
| `collision`, `min_distance` | bool, float | nearest vehicle closer than `safety_radius`; its distance (m) |
| `leader_access`, `leader_theta`, `leader_theta_dot` | bool, float, float | a_i0 this step, and theta_0 and U_0/|p'(theta_0)| as the agent knows them (0 without access) |
| `t` | float | time (s) |
| `end_reason` | int | why the fleet's episode ended at this step: 0 it did not (or truncation), 1 collision, 2 divergence (position error above `divergence_bound`), 3 non-finite plant: a plant step that would leave 1e9 (m, rad, m/s, rad/s) in any component is undone and ends the episode, so every output stays finite |
| `messages` | (N, 10) | last message from every vehicle: valid, age s, theta, theta_dot, x, y, psi, u, v, r |
| `reward_tracking` ... `reward_collision` | float | each weighted reward term -w_k c_k |
| `truth_payload_mass`, `truth_current`, `truth_theta_leader` | float, (2,), float | privileged ground truth, only with `privileged_info=True` (evaluation code opts in) |

### Arguments

```python
auv_formation_v0.parallel_env(n_agents=3, dt=0.5, substeps=1, max_cycles=1000, scenario="default",
    path="circle", formation="wedge", comms="acoustic", current="none", action_mode="force",
    actuator_limits=True, render_mode=None, ...)
```

| Argument | Default | Meaning (allowed) |
|---|---|---|
| `n_agents` | 3 | number of AUVs, 1-256 |
| `dt`, `substeps` | 0.5 s, 1 | control period (0, 10] s; RK4 steps per period (dt / substeps <= 1 s) |
| `max_cycles` | 1000 | truncation horizon (steps) |
| `scenario` | "default" | preset: "default", "paper_circle", "paper_sinusoid", "paper_sinusoid_sin"; explicit keywords override it |
| `path` | "circle" | "circle", "sinusoid", "sinusoid_sin", "line", "lemniscate" or a built-in `core.paths` instance (`Circle(radius=...)`, ...) |
| `path_scale`, `path_wavelength`, `line_heading` | 100 m, 625, 0 rad | path geometry |
| `leader_speed` | 1.0 m/s | U_0 of the virtual leader (Eq. 79) |
| `formation`, `formation_spacing` | "wedge", 15 m | "paper", "none", "line_abreast", "column", "wedge", "diamond", "circle", or an (N, 2/3) array |
| `consensus_gamma`, `consensus_beta`, `consensus_eps` | 1, 1.5, 0.5 | Eq. 16 gains and boundary layer |
| `consensus_substeps` | "n_agents" | consensus RK4 sub-steps per step: "n_agents" (stable for any graph on N vehicles), "degree" (for this graph's largest deg_i = sum_j a_ij + a_i0: a sparse fleet's cost per vehicle no longer grows with N) or a count at least "degree"'s |
| `leader_access` | "all" | a_i0: "all", "first" or N booleans |
| `theta_init` | "steady" | "steady" or "zero" |
| `comms` | "acoustic" | "acoustic" or "perfect" (every vehicle hears everyone each step, no delay/loss) |
| `comm_period`, `comm_range`, `comm_range_rule` | 1 s, 1000 m, "distance" | broadcast period; range; "distance" or the paper's "theta" rule with `consensus_range` (50) |
| `comm_graph` | "complete" | "complete", "ring", "chain" or an N x N 0/1 matrix |
| `sound_speed`, `modem_latency` | 1500 m/s, 0.1 s | delay = d / sound_speed + latency |
| `packet_loss`, `packet_loss_model` | 0.1, "constant" | loss probability p0; "distance": p0 + (1 - p0)(d / range)^2 |
| `message_timeout` | 10 s | older messages drop out of the consensus graph |
| `action_mode` | "force" | "force" or "thrust_yaw" |
| `actuator_limits`, `tau_max`, `tau_min` | True, (250, 250, 500), (-125, -250, -500) | actuator envelope (spec §1.6) |
| `vehicle` | `VehicleParams()` | hydrodynamic parameters (Table 6; `Iz` configurable) |
| `current`, `current_speed`, `current_direction`, `current_sigma`, `current_tau` | "none", 0.2 m/s, random, 0.05 m/s, 300 s | "none", "constant", "gauss_markov" |
| `payload_events`, `payload_random_mass` | (), 0 kg | ((t s, agent, dm kg), ...); random events U(-m, m) |
| `init_eta`, `init_nu`, `init_*_noise`, `init_speed` | random | starting state |
| `n_neighbors` | 3 | K neighbour slots in the observation (the same at every fleet size) |
| `reward_weights`, `reward_fn`, `tracking_scale`, `formation_scale` | see Rewards | reward |
| `safety_radius`, `terminate_on_collision`, `divergence_bound` | 3 m, True, 500 m | termination |
| `privileged_info` | False | add the `truth_*` fields to the infos (evaluation only) |
| `task` | None | a user task, an `auv_formation_env.Task` instance: its own observation (and `obs_dim`), reward, termination, infos (`docs/tasks.md`) |
| `render_mode`, `render_size`, `render_fps`, `render_camera` | None, 512, 10, "path" | "human" or "rgb_array"; camera "path" (keeps the path in view) or "fleet" |

### Version History

See `CHANGELOG.md` at the root of the repository.
"""

from __future__ import annotations

import copy
import math
import operator
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from ..config import EnvConfig, make_config
from ..core.info import agent_infos
from ..core.sim import FormationSim, NonFiniteActions, non_finite_message
from ..core.task import OWN_DIM
from ..errors import close_matches, did_you_mean
from ..task import Task, bind_task, task_obs_space_bounds

__all__ = ["REAL_DTYPES", "REAL_KINDS", "RESET_OPTIONS", "AUVFormationParallelEnv", "agent_values", "check_real",
           "check_reset_option_keys", "env", "finite_sum", "non_real_reason", "parallel_env", "raw_env", "step_core",
           "validate_actions", "validate_seed"]

TRAIL_LENGTH = 400
_SMALL_ACTIONS = 256  # validate_actions sums up to this many values as Python floats (faster than np.sum)
MAX_SEED = 2**64 - 1


def finite_sum(actions: np.ndarray) -> bool:
    """True if the sum of ``actions`` is finite, and then every action is: a NaN or inf makes the sum non-finite
    (so may a huge sum of finite values: False only says to look closer). Summed as Python floats when small
    (faster than ``np.sum``)."""
    return math.isfinite(sum(actions.ravel().tolist()) if actions.size <= _SMALL_ACTIONS else np.sum(actions))


def validate_actions(actions: np.ndarray, agent_names: list[str], action_dim: int) -> None:
    """Reject wrong shapes and non-finite actions, naming the offending copy (if batched) and agent(s)."""
    if actions.ndim < 2 or actions.shape[-1] != action_dim or actions.shape[-2] != len(agent_names):
        raise ValueError(
            f"actions must have shape (..., {len(agent_names)}, {action_dim}) as (agents, action), got {actions.shape}"
        )
    if finite_sum(actions):
        return
    finite = np.isfinite(actions).all(axis=-1)
    if not finite.all():
        raise ValueError(non_finite_message(np.argwhere(~finite), agent_names))


def step_core(sim: FormationSim, actions: np.ndarray, agent_names: list[str], renew_outputs: bool = False,
              infos: bool = True) -> dict:
    """``sim.step(actions, renew_outputs, infos)`` for actions (B, N, A) of the right shape and type, whose
    finiteness the core checks: its refusal of a NaN or inf, before any change (``core.sim.NonFiniteActions``),
    raised as :func:`validate_actions`' error, each copy and agent named. The batched envs step through it."""
    try:
        return sim.step(actions, renew_outputs, infos)
    except NonFiniteActions as exc:
        raise ValueError(non_finite_message(exc.where, agent_names)) from None


REAL_KINDS = frozenset("iuf")  # NumPy dtype kinds of real numbers: signed and unsigned integers, floats
_REAL_TYPES = "an int or float array (or list)"
# the dtypes that step's one pass takes as they are (AUVFormationParallelEnv._stack_actions): NumPy's integers and
# floats (REAL_KINDS) in the machine's byte order, what check_real accepts of an array, or of an array-like by the
# dtype np.asarray gives it (its own)
REAL_DTYPES = frozenset(np.dtype(c) for c in np.typecodes["AllInteger"] + np.typecodes["Float"])
_DTYPE = operator.attrgetter("dtype")


def agent_values(agents: Sequence[str]) -> Callable[[dict], tuple]:
    """``values(d)``: the values of ``d`` for ``agents``, in their order, as a tuple, in one C call
    (``operator.itemgetter``, which returns a bare value for one key: wrapped here); a KeyError names a missing
    agent. The env gathers a step's actions with it, and the benchmark's layer floor does the same."""
    if len(agents) == 1:
        only = agents[0]
        return lambda d: (d[only],)
    return operator.itemgetter(*agents)


def non_real_reason(value: object) -> str | None:
    """Why ``value`` is not real numbers (an action, a pose), or None: booleans, complex numbers, dates, strings
    and objects are refused instead of being converted (NumPy turns True into 1.0, drops an imaginary part
    with only a ComplexWarning, and reads "1.5" as 1.5). Array-likes (torch tensors, ...) are judged by the
    dtype NumPy gives them."""
    if isinstance(value, (np.ndarray, np.generic)):
        kind = value.dtype.kind
        return None if kind in REAL_KINDS else f"dtype {value.dtype}"
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, (int, float)):
        return None
    if isinstance(value, (list, tuple)):
        return next((r for r in map(non_real_reason, value) if r is not None), None)
    if isinstance(value, (str, bytes, complex, dict, set)) or value is None:
        return f"a {type(value).__name__}"
    try:
        kind = np.asarray(value).dtype.kind
    except Exception:  # noqa: BLE001 - an object NumPy cannot read is not numbers
        return f"a {type(value).__name__}"
    return None if kind in REAL_KINDS else f"a {type(value).__name__} of dtype kind {kind!r}"


def check_real(value: object, what: str, shape: str) -> None:
    """Raise ValueError naming ``what`` (e.g. ``"action for auv_1"``) if ``value`` is not real numbers."""
    reason = non_real_reason(value)
    if reason is not None:
        raise ValueError(f"{what} must be numeric, real numbers ({_REAL_TYPES}) of shape {shape}, got {reason}: "
                         f"{_short_repr(value)}")


def _short_repr(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _did_you_mean(name: object, allowed: list[str]) -> str:
    close = close_matches(str(name), allowed)
    return f" (did you mean {close[0]!r}?)" if close else ""


def validate_seed(seed: object) -> int:
    """A seed is None or an integer in [0, 2^64 - 1] (not a bool, not a float)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be None or an integer in [0, 2**64 - 1], got {type(seed).__name__} {seed!r}")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"seed must be None or an integer in [0, 2**64 - 1], got {seed!r}")
    return int(seed)


RESET_OPTIONS = ("eta", "nu")
_API_TEST_PROBE = "options"  # pettingzoo.test.api_test calls reset(seed=0, options={"options": 1})


def check_reset_option_keys(options: dict) -> None:
    """Unknown reset options are an error naming the known ones and the closest spelling, like unknown config
    keywords. One exception: the key ``"options"`` with a value that is not a dict is PettingZoo's
    ``api_test`` checking that ``reset`` takes an ``options`` argument (it passes ``{"options": 1}``), and is
    ignored; ``{"options": {...}}`` (options nested in options) is an error."""
    unknown = [k for k in options if k not in RESET_OPTIONS]
    if unknown == [_API_TEST_PROBE] and not isinstance(options[_API_TEST_PROBE], dict):
        return
    if unknown:
        named = ", ".join(f"{k!r}" + _did_you_mean(k, list(RESET_OPTIONS)) for k in unknown)
        nested = " (options nested inside options: pass options={'eta': ..., 'nu': ...})" \
            if isinstance(options.get(_API_TEST_PROBE), dict) else ""
        raise ValueError(f"unknown reset option(s) {named}{nested}; the reset options are {list(RESET_OPTIONS)}")


class AUVFormationParallelEnv(ParallelEnv):
    """PettingZoo parallel env of an N-AUV formation; see the module docstring for the docs page."""

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "name": "auv_formation_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(self, **kwargs: Any) -> None:
        config = kwargs.pop("config", None)
        task = kwargs.pop("task", None)
        self.config: EnvConfig = make_config(base=config, **kwargs)
        c = self.config
        self.render_mode = c.render_mode
        self.metadata = dict(self.metadata, render_fps=c.render_fps)
        self.possible_agents = [f"auv_{i}" for i in range(c.n_agents)]
        self.agents: list[str] = []
        self.max_cycles = c.max_cycles
        self.task: Task | None = task
        self._sim = FormationSim(c, 1, task=bind_task(task, c))
        bound, dim = task_obs_space_bounds(task, c)
        self._obs_space = gymnasium.spaces.Box(-bound, bound, (dim,), np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, (c.action_dim,), np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        n = c.n_agents
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (n * (OWN_DIM + 3) + 3,), np.float32)
        self._renderer = None
        self._trails: deque = deque(maxlen=TRAIL_LENGTH)
        self._out: dict[str, Any] = {}
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._actions = np.zeros((1, n, c.action_dim))
        self._values = agent_values(self.possible_agents)  # a step's N actions in one call (_stack_actions)
        self._n_agents, self._action_shape = n, self._actions.shape
        self._privileged = c.privileged_info

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: str) -> str:
        if agent not in self._index:
            hint = did_you_mean(str(agent), self.possible_agents, cutoff=0.6)
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}{hint}")
        return agent

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        eta, nu = self._parse_options(options)
        seeds = None
        if seed is not None:
            seed = validate_seed(seed)
            seeds = np.array([seed], dtype=np.uint64)
            for i, space in enumerate(self.action_spaces.values()):
                space.seed((seed + i) % 2**32)
        self._out = self._sim.reset(seeds=seeds, eta=eta, nu=nu)
        self.agents = list(self.possible_agents)
        self._trails.clear()
        self._record_trail()
        obs, _, _, _, infos = self._agent_dicts()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() called before reset() or on a finished episode: call reset() first")
        actions = self._stack_actions(actions)
        try:  # the core refuses a NaN or inf before any change (core.sim.NonFiniteActions)
            self._out = out = self._sim.step(actions)
        except NonFiniteActions as exc:
            raise ValueError(non_finite_message(exc.where[:, 1:], self.possible_agents)) from None
        if self.render_mode is not None:
            self._record_trail()
        dicts = self._agent_dicts()
        if out["terminated"].item() or out["truncated"].item():  # the fleet's flags, every agent's in the dicts
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return dicts

    def _agent_dicts(self) -> tuple[dict, dict, dict, dict, dict]:
        """The per-agent dicts of the last step's (or reset's) outputs: observations, rewards, terminations,
        truncations, infos; the one place they are built (the benchmark's step split times this on its own).

        Observations: fresh arrays (the simulator writes its block in place at the next step). Infos: each an
        :class:`~auv_formation_env.core.info.AgentInfo` built on first use (``core.info.agent_infos``), with a
        task's extra infos. Every array here has exactly one row per agent, so the zips are not ``strict``: on
        Python 3.11 a ``zip(..., strict=True)`` of three agents costs half as much again as a plain one (the
        keyword argument), about 0.1 us a dict. ``tolist()`` of the whole (1, N) rewards skips a view of copy 0.
        """
        out, agents = self._out, self.possible_agents
        rewards = dict(zip(agents, out["reward"].tolist()[0]))  # noqa: B905 - docstring
        term, trunc = out["terminated"].item(), out["truncated"].item()  # (1,) bool arrays: Python bools
        infos = agent_infos(out["info"][0], out["messages"][0], agents, self._privileged)
        if self._sim.task_info:
            self._add_task_infos(infos)
        return (dict(zip(agents, out["obs"][0].copy())), rewards, dict.fromkeys(agents, term),  # noqa: B905
                dict.fromkeys(agents, trunc), infos)

    def _add_task_infos(self, infos: dict[str, dict]) -> None:
        """A task's extra infos (``sim.task_info``: (1, N) or (1, N, ...) arrays) into each agent's infos."""
        for name, value in self._sim.task_info.items():
            for agent, v in zip(self.possible_agents, value[0].tolist() if value.ndim == 2 else value[0], strict=True):
                infos[agent][name] = v

    def _stack_actions(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """(1, N, A) float64 actions from the {agent: action} dict, every problem named before any change.

        The common case takes one pass: an exact ``dict`` of the N agents (a missing key raises there, and
        inserts nothing), each action of one of :data:`REAL_DTYPES` (arrays, and array-likes that carry a NumPy
        dtype: what :func:`check_real` accepts without a closer look), together of shape (N, A). Its
        finiteness, the last check, is the core's: the step kernel refuses a NaN or inf before any change
        (``core.sim.NonFiniteActions``, which :meth:`step` raises as :func:`validate_actions` would; until 0.6.2
        a finite sum here, 0.5 us of a 20 us step). Anything else, and every other error, goes through
        :meth:`_checked_actions`, each check in turn: the same errors, in the same order, as if the one pass
        did not exist.
        """
        if type(actions) is dict and len(actions) == self._n_agents:
            try:
                values = self._values(actions)
                real = REAL_DTYPES.issuperset(map(_DTYPE, values))  # in C; a list or a float has no dtype: raises
                out = np.array(values, dtype=np.float64)[None] if real else None
            except Exception:  # noqa: BLE001 - a missing agent, no (or an unreadable) dtype, mixed shapes: not this case
                out = None
            if out is not None and out.shape == self._action_shape:
                return out  # finiteness: the core's (step)
        return self._checked_actions(actions)

    def _checked_actions(self, actions: object) -> np.ndarray:
        """:meth:`_stack_actions` one check at a time: the type of ``actions``, its keys, each action's type,
        then its shape, then finiteness, the first problem raised with the agent's name."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict {{agent: action of shape ({self.config.action_dim},)}} for the agents "
                f"{self.possible_agents}, got {type(actions).__name__}"
            )
        if actions.keys() != self._index.keys():
            self._check_agent_keys(actions)
        dim = self.config.action_dim
        for name in self.possible_agents:  # before any conversion: NumPy would turn bools, strings, ... into floats
            value = actions[name]
            if type(value) is not np.ndarray or value.dtype.kind not in REAL_KINDS:
                check_real(value, f"action for {name}", f"({dim},)")
        try:  # one conversion for all agents; if it fails, the loop below names the agent whose action is wrong
            out = np.array([actions[name] for name in self.possible_agents], dtype=np.float64)[None]
        except (TypeError, ValueError):
            out = None
        if out is None or out.shape != self._actions.shape:
            out = self._actions
            for name, i in self._index.items():
                out[0, i] = self._agent_row(name, actions[name])
        validate_actions(out[0], self.possible_agents, dim)
        return out

    def _agent_row(self, name: str, value: object) -> np.ndarray:
        """One agent's action as a float64 (A,) row, or a ValueError naming the agent (type, then shape)."""
        dim = self.config.action_dim
        check_real(value, f"action for {name}", f"({dim},)")
        try:
            row = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action for {name} must be numeric of shape ({dim},), got {value!r}") from exc
        if row.shape != (dim,):
            raise ValueError(f"action for {name} must have shape ({dim},), got {row.shape}")
        return row

    def check_agent_action(self, name: str, value: object) -> None:
        """Everything ``step`` checks of one agent's action (type, shape, finiteness); the AEC env runs it at each
        agent's turn, so that a bad action is refused when it is given, not at the last agent's turn."""
        row = self._agent_row(name, value)
        validate_actions(row[None], [name], self.config.action_dim)

    def _check_agent_keys(self, actions: dict) -> None:
        missing = [a for a in self.possible_agents if a not in actions]
        unknown = [a for a in actions if a not in self._index]
        parts = []
        if missing:
            parts.append(f"missing for agent(s) {missing}")
        if unknown:
            candidates = missing or self.possible_agents  # a misspelt key most likely means a missing agent
            named = ", ".join(f"{u!r}" + _did_you_mean(u, candidates) for u in unknown)
            parts.append(f"given for unknown agent(s) {named}")
        raise ValueError(f"actions {'; '.join(parts)}; the agents are {self.possible_agents}")

    def _parse_options(self, options: dict | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        if options is None:
            return None, None
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        check_reset_option_keys(options)
        return (self._fleet_option(options, "eta"), self._fleet_option(options, "nu"))

    def _fleet_option(self, options: dict, key: str) -> np.ndarray | None:
        value = options.get(key)
        if value is None:
            return None
        n = self.config.n_agents
        if isinstance(value, dict):
            if set(value) != set(self.possible_agents):
                raise ValueError(f"options[{key!r}] as a dict needs exactly the agents {self.possible_agents}")
            value = [value[a] for a in self.possible_agents]
        check_real(value, f"options[{key!r}]", f"({n}, 3)")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"options[{key!r}] must be numeric of shape ({n}, 3)") from exc
        if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
            raise ValueError(f"options[{key!r}] must be a finite array of shape ({n}, 3), got {arr.shape}")
        if np.any(np.abs(arr) > 1e7):
            raise ValueError(f"options[{key!r}] entries must be within +-1e7 (m, rad, m/s, rad/s)")
        return arr

    def state(self) -> np.ndarray:
        """Centralised-critic state (see the docs page); needs a reset first."""
        out = self._out
        if not out:
            raise RuntimeError("state() called before reset(): call reset() first")
        own = out["default_obs"][0, :, :OWN_DIM]
        rel = (out["eta"][0, :, :2] - out["eta_d"][0, :, :2]) / 20.0
        payload = out["truth_payload"][0][:, None] / 100.0
        extra = np.concatenate([out["truth_current"][0], [float(self._sim.step_count[0]) / self.max_cycles]])
        return np.concatenate([np.concatenate([own, rel, payload], axis=1).ravel(), extra]).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def _record_trail(self) -> None:
        """Keep the fleet's positions for the renderer's trails (only an env that renders draws them)."""
        if self.render_mode is not None:
            self._trails.append(self._out["eta"][0, :, :2].copy())

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._out:
            raise RuntimeError("render() called before reset()")
        from .rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self, self.render_mode)
        return self._renderer.draw()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ copying and pickling
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __copy__(self) -> AUVFormationParallelEnv:
        """An independent env in the same state (a shallow copy would share the simulator)."""
        return copy.deepcopy(self)


def parallel_env(**kwargs: Any) -> AUVFormationParallelEnv:
    """The parallel-API environment (see the module docstring)."""
    return AUVFormationParallelEnv(**kwargs)


class _CheckedAEC(parallel_to_aec_wrapper):
    """PettingZoo's ``parallel_to_aec`` wrapper that checks each agent's action at its own turn (a bad one raises
    then and is not stored), instead of at the last agent's turn, when the parallel step runs."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations.get(agent) or self.truncations.get(agent)):
            self.env.check_agent_action(agent, action)
        super().step(action)


def raw_env(**kwargs: Any):
    """The AEC environment derived from the parallel one (``parallel_to_aec``, each action checked at its turn)."""
    return OrderEnforcingWrapper(_CheckedAEC(AUVFormationParallelEnv(**kwargs)))


def env(**kwargs: Any):
    """The AEC environment, order-enforced (``parallel_to_aec`` already adds that wrapper)."""
    return raw_env(**kwargs)
