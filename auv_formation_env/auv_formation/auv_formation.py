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
| Observation Shape  | (18 + 8 K,), K = min(n_neighbors, N - 1) (default 34 for N = 3)        |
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
NaN/inf actions raise `ValueError`.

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
| 18+8k:26+8k  | neighbour k, nearest first, from its last received message: relative position in the body frame (/ 100 m), sin and cos of the relative heading, relative velocity in the body frame (/ 2 m/s), message age (/ 10 s), valid flag | |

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
`core/task.py`). `infos[agent]["reward_terms"]` holds each weighted term.

### Starting state

By default every vehicle starts uniformly within `init_pos_noise` m of its slot (vehicles at least
2 `safety_radius` apart), heading the path tangent +- `init_heading_noise` rad, surge speed
`init_speed` +- `init_speed_noise` m/s, at rest in sway and yaw. The leader starts at theta_0 = 0 and
the followers at the spec's steady consensus lag (`theta_init="steady"`). `reset(options={"eta": ...,
"nu": ...})` sets poses / body velocities, as an (N, 3) array or a dict keyed by agent. Scenario
presets `paper_circle`, `paper_sinusoid` and `paper_sinusoid_sin` use the paper's initial conditions.

### Episode end

* Termination (the whole fleet): a collision (centres closer than `safety_radius`, unless
  `terminate_on_collision=False`, as in the paper presets, where it is only reported in `infos`),
  divergence (a position error above `divergence_bound`), or a non-finite state.
* Truncation: `max_cycles` control steps.

### Info

`infos[agent]` (documented, stable): `eta`, `nu`, `eta_d`, `eta_d_dot`, `eta_d_ddot` (3,) each;
`theta`, `theta_dot`, `theta_ddot`; `tau` (applied force after saturation, (3,)); `action` (applied,
normalised, (3,)); `pos_error` (m), `heading_error` (rad), `formation_error` (m), `consensus_error` (xi_i),
`n_heard` (messages received this step), `reward_terms` (dict), `collision`, `min_distance` (m),
`t` (s), `formation_offset` (the agent's designation vector l_i, (3,)), `messages` (the last received
message from every vehicle, (N, 10): valid, age s, theta, theta_dot, x, y, psi, u, v, r) and `truth`
(`payload_mass` kg, `current` (2,) m/s, `theta_leader`): privileged, for evaluation only.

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
| `path` | "circle" | "circle", "sinusoid", "sinusoid_sin", "line", "lemniscate" or a `core.paths.Path` |
| `path_scale`, `path_wavelength`, `line_heading` | 100 m, 625, 0 rad | path geometry |
| `leader_speed` | 1.0 m/s | U_0 of the virtual leader (Eq. 79) |
| `formation`, `formation_spacing` | "wedge", 15 m | "paper", "none", "line_abreast", "column", "wedge", "diamond", "circle", or an (N, 2/3) array |
| `consensus_gamma`, `consensus_beta`, `consensus_eps` | 1, 1.5, 0.5 | Eq. 16 gains and boundary layer |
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
| `n_neighbors` | 3 | K neighbours in the observation |
| `reward_weights`, `reward_fn`, `tracking_scale`, `formation_scale` | see Rewards | reward |
| `safety_radius`, `terminate_on_collision`, `divergence_bound` | 3 m, True, 500 m | termination |
| `render_mode`, `render_size`, `render_fps` | None, 512, 10 | "human" or "rgb_array" |

### Version History

* v0: initial release (auv-formation-env 0.1.0).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from ..config import EnvConfig, make_config
from ..core.sim import FormationSim
from ..core.task import OWN_DIM, observation_dim

__all__ = ["AUVFormationParallelEnv", "env", "parallel_env", "raw_env", "validate_actions"]

INFO_KEYS = (
    "eta", "nu", "eta_d", "eta_d_dot", "eta_d_ddot", "theta", "theta_dot", "theta_ddot", "tau", "action",
    "pos_error", "heading_error", "formation_error", "consensus_error", "n_heard", "collision",
    "min_distance",
)
TRAIL_LENGTH = 400


def validate_actions(actions: np.ndarray, agent_names: list[str], action_dim: int) -> None:
    """Reject wrong shapes and non-finite actions, naming the offending agent(s)."""
    if actions.shape[-1] != action_dim or actions.shape[-2] != len(agent_names):
        raise ValueError(
            f"actions must have shape (..., {len(agent_names)}, {action_dim}), got {actions.shape}"
        )
    if not np.all(np.isfinite(actions)):
        bad = np.nonzero(~np.all(np.isfinite(actions), axis=-1).reshape(-1, len(agent_names)).any(0))[0]
        names = [agent_names[i] for i in bad]
        raise ValueError(f"non-finite (NaN or inf) action for agent(s) {names}; actions must be finite")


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
        self.config: EnvConfig = make_config(**kwargs) if config is None else config.replace(**kwargs)
        c = self.config
        self.render_mode = c.render_mode
        self.metadata = dict(self.metadata, render_fps=c.render_fps)
        self.possible_agents = [f"auv_{i}" for i in range(c.n_agents)]
        self.agents: list[str] = []
        self.max_cycles = c.max_cycles
        self._sim = FormationSim(c, 1)
        dim = observation_dim(c.n_neighbors_observed)
        self._obs_space = gymnasium.spaces.Box(-10.0, 10.0, (dim,), np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, (c.action_dim,), np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        n = c.n_agents
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (n * (OWN_DIM + 3) + 3,), np.float32)
        self._renderer = None
        self._trails: deque = deque(maxlen=TRAIL_LENGTH)
        self._out: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        eta, nu = self._parse_options(options)
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
            seeds = np.array([seed], dtype=np.uint64)
            for i, space in enumerate(self.action_spaces.values()):
                space.seed(int(seed) + i)
        else:
            seeds = None
        self._out = self._sim.reset(seeds=seeds, eta=eta, nu=nu)
        self.agents = list(self.possible_agents)
        self._trails.clear()
        self._trails.append(self._out["eta"][0, :, :2].copy())
        obs = self._observations()
        infos = self._infos()
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for agent(s) {missing}")
        unknown = [a for a in actions if a not in self.possible_agents]
        if unknown:
            raise ValueError(f"actions given for unknown agent(s) {unknown}")
        a = self._stack_actions(actions)
        self._out = out = self._sim.step(a[None])
        self._trails.append(out["eta"][0, :, :2].copy())
        obs = self._observations()
        rewards = dict(zip(self.agents, out["reward"][0].tolist(), strict=True))
        term = bool(out["terminated"][0])
        trunc = bool(out["truncated"][0])
        terminations = {ag: term for ag in self.agents}
        truncations = {ag: trunc for ag in self.agents}
        infos = self._infos()
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _stack_actions(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        dim = self.config.action_dim
        rows = []
        for name in self.possible_agents:
            try:
                a = np.asarray(actions[name], dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action for {name} must be numeric, got {actions[name]!r}") from exc
            if a.shape != (dim,):
                raise ValueError(f"action for {name} must have shape ({dim},), got {a.shape}")
            rows.append(a)
        stacked = np.stack(rows)
        validate_actions(stacked, self.possible_agents, dim)
        return stacked

    def _parse_options(self, options: dict | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        if options is None:
            return None, None
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = set(options) - {"eta", "nu"}
        if unknown:  # tolerated (pettingzoo's api_test passes arbitrary options), but never silently
            gymnasium.logger.warn(f"ignoring unknown reset option(s) {sorted(unknown)}; known: 'eta', 'nu'")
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
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"options[{key!r}] must be numeric of shape ({n}, 3)") from exc
        if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
            raise ValueError(f"options[{key!r}] must be a finite array of shape ({n}, 3), got {arr.shape}")
        return arr

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self._out["obs"][0].copy()  # the simulator's arrays change in place at the next step
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, dict]:
        out = self._out
        sim = self._sim
        rows = {k: out[k][0].copy() for k in INFO_KEYS}
        terms = {k: v[0] for k, v in out["terms"].items()}
        messages = self._messages()
        t = float(out["t"][0])
        infos = {}
        for i, a in enumerate(self.possible_agents):
            info = {k: v[i] for k, v in rows.items()}
            info["reward_terms"] = {k: float(v[i]) for k, v in terms.items()}
            info["t"] = t
            info["formation_offset"] = sim.offsets[i]
            info["messages"] = messages[i]
            info["truth"] = {
                "payload_mass": float(out["truth_payload"][0, i]),
                "current": out["truth_current"][0],
                "theta_leader": float(out["truth_theta0"][0]),
            }
            infos[a] = info
        return infos

    def _messages(self) -> np.ndarray:
        """(N receiver, N sender, 10): valid, age, then the message fields (theta ... r)."""
        return self._sim.channel.messages(self._out["t"], self.config.message_timeout)[0]

    def state(self) -> np.ndarray:
        out = self._out
        own = out["obs"][0, :, :OWN_DIM]
        rel = (out["eta"][0, :, :2] - out["eta_d"][0, :, :2]) / 20.0
        payload = out["truth_payload"][0][:, None] / 100.0
        extra = np.concatenate([out["truth_current"][0], [float(self._sim.step_count[0]) / self.max_cycles]])
        return np.concatenate([np.concatenate([own, rel, payload], axis=1).ravel(), extra]).astype(np.float32)

    # ------------------------------------------------------------------ rendering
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

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


def parallel_env(**kwargs: Any) -> AUVFormationParallelEnv:
    """The parallel-API environment (see the module docstring)."""
    return AUVFormationParallelEnv(**kwargs)


def raw_env(**kwargs: Any):
    """The AEC environment derived from the parallel one (``parallel_to_aec``)."""
    return parallel_to_aec(AUVFormationParallelEnv(**kwargs))


def env(**kwargs: Any):
    """The AEC environment, order-enforced (``parallel_to_aec`` already adds that wrapper)."""
    return raw_env(**kwargs)
