"""Domain-randomised training: every episode of every fleet draws a new environment configuration.

:class:`DomainRandomization` is the distribution (a frozen dataclass; ``GENERALIST`` is the shipped one);
:class:`MixtureVecEnv` is an SB3 ``VecEnv`` of ``G`` fleets ("groups"), group ``g`` a one-copy
:class:`~auv_formation_env.vector.AUVFormationVectorEnv` with ``fleet_sizes[g % len]`` vehicles. Its
sub-envs are the vehicles of all groups, concatenated (parameter sharing, as in
:class:`~agents.vec_env.AUVFormationSB3VecEnv`); when a group's episode ends, the group is rebuilt on a new
draw and reset with a new seed, so the fleet size of a sub-env stays fixed (SB3 needs a constant number of
sub-envs) while everything else changes per episode.

What the generalist draws, and why (issue 8):

* fleet sizes 2-10, N = 3 three times as often (the suite's most common size); every named formation but
  ``none`` (all slots at the centre collide); spacing 10-20 m;
* every path (circle, both sinusoids, line, lemniscate), path scale 60-140 m, leader speed 0.7-1.3 m/s;
* currents: none (30 %), constant up to 0.5 m/s (35 %), Gauss-Markov with mean up to 0.4 m/s, sigma up to
  0.15 m/s, tau 30-300 s (35 %);
* payloads: none (40 %), one random event per vehicle up to 60 kg (30 %), steps of -20 ... +60 kg at a
  random time (30 %);
* channel: perfect comms (10 %), otherwise packet loss 0-0.8 (constant or distance-growing), broadcast
  period 1-6 s, latency 0.05-1.5 s, complete / ring / chain graphs, acoustic range unlimited or 30-100 m,
  leader access for all or only the first vehicle;
* control period 0.5 s (80 %), 0.25 s or 0.1 s (10 % each; the paper presets run at 0.1 s), episodes of
  ``episode_s`` seconds;
* the training reward's tracking scale is 1 m (the env default is 10 m): the leaderboard ranks on the RMS
  slot error after convergence, about 0.1 m for the best controller, where the default cost is flat.

Not randomised: the action mode and the actuator envelope (``action_mode``, the default limits). Actions
are converted through the physical tau when a policy runs elsewhere (``agents.sb3_policy.ActionConverter``),
so the policy's own outputs always mean forces of the training envelope; an unlimited env (the paper
presets) changes what the *base* controller of a residual can ask for, not what the policy can add.
A draw that the configuration validator rejects is redrawn (counted in ``rejected_draws``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from auv_formation_env.baselines.base import PUBLIC_INFO_KEYS

from auv_formation_env.config import PATH_NAMES, EnvConfig, make_config
from auv_formation_env.vector import AUVFormationVectorEnv

from .features import extra_dim, policy_input
from .vec_env import SharedVecEnv, _controller_factory, copy_dicts, step_info_list

__all__ = ["GENERALIST", "RANDOMIZATIONS", "DomainRandomization", "MixtureVecEnv"]

_MAX_REDRAWS = 50


@dataclass(frozen=True)
class DomainRandomization:
    """The distribution of training configurations (see the module docstring for the choices)."""

    fleet_sizes: tuple[int, ...] = (2, 3, 3, 3, 4, 5, 6, 8, 10)  # group g has fleet_sizes[g % len] AUVs
    formations: tuple[str, ...] = ("paper", "line_abreast", "column", "wedge", "diamond", "circle")
    spacing: tuple[float, float] = (10.0, 20.0)  # m
    paths: tuple[str, ...] = PATH_NAMES
    path_scale: tuple[float, float] = (60.0, 140.0)  # m
    leader_speed: tuple[float, float] = (0.7, 1.3)  # m/s
    current_probs: tuple[float, float, float] = (0.3, 0.35, 0.35)  # none, constant, gauss_markov
    max_current: float = 0.5  # m/s, constant current speed
    max_gm_mean: float = 0.4  # m/s, Gauss-Markov mean speed
    max_gm_sigma: float = 0.15  # m/s
    gm_tau: tuple[float, float] = (30.0, 300.0)  # s
    payload_probs: tuple[float, float, float] = (0.4, 0.3, 0.3)  # none, random mass, steps
    max_payload: float = 60.0  # kg
    p_perfect_comms: float = 0.1
    max_packet_loss: float = 0.8
    comm_period: tuple[float, float] = (1.0, 6.0)  # s
    modem_latency: tuple[float, float] = (0.05, 1.5)  # s
    graphs: tuple[str, ...] = ("complete", "complete", "ring", "chain")
    p_range_limited: float = 0.25  # acoustic range U(30, 100) m instead of unlimited
    p_leader_first: float = 0.3  # only auv_0 knows the leader
    dts: tuple[float, ...] = (0.5, 0.25, 0.1)
    dt_probs: tuple[float, ...] = (0.8, 0.1, 0.1)
    episode_s: float = 200.0  # s per training episode
    action_mode: str = "force"
    tracking_scale: float = 1.0  # m, training reward (see the module docstring)

    def sample(self, rng: np.random.Generator, n_agents: int) -> dict[str, Any]:
        """One draw of env keywords for a fleet of ``n_agents`` (not yet validated)."""
        dt = float(rng.choice(self.dts, p=self.dt_probs))
        kw: dict[str, Any] = {
            "n_agents": int(n_agents), "dt": dt, "max_cycles": int(round(self.episode_s / dt)),
            "action_mode": self.action_mode, "tracking_scale": self.tracking_scale,
            "formation": str(rng.choice(self.formations)), "formation_spacing": _uniform(rng, self.spacing),
            "path": str(rng.choice(self.paths)), "path_scale": _uniform(rng, self.path_scale),
            "leader_speed": _uniform(rng, self.leader_speed),
        }
        kw.update(self._current(rng))
        kw.update(self._payload(rng, n_agents, kw["max_cycles"] * dt))
        kw.update(self._channel(rng))
        return kw

    def _current(self, rng: np.random.Generator) -> dict[str, Any]:
        kind = rng.choice(("none", "constant", "gauss_markov"), p=self.current_probs)
        if kind == "none":
            return {"current": "none"}
        if kind == "constant":
            return {"current": "constant", "current_speed": _uniform(rng, (0.0, self.max_current))}
        return {"current": "gauss_markov", "current_speed": _uniform(rng, (0.0, self.max_gm_mean)),
                "current_sigma": _uniform(rng, (0.01, self.max_gm_sigma)), "current_tau": _uniform(rng, self.gm_tau)}

    def _payload(self, rng: np.random.Generator, n_agents: int, horizon_s: float) -> dict[str, Any]:
        kind = rng.choice(("none", "random", "steps"), p=self.payload_probs)
        if kind == "random":
            return {"payload_random_mass": _uniform(rng, (5.0, self.max_payload))}
        if kind == "steps":
            t = _uniform(rng, (0.2 * horizon_s, 0.8 * horizon_s))
            return {"payload_events": tuple((round(t, 1), i, round(_uniform(rng, (-20.0, self.max_payload)), 1))
                                            for i in range(n_agents))}
        return {}

    def _channel(self, rng: np.random.Generator) -> dict[str, Any]:
        kw: dict[str, Any] = {"leader_access": "first" if rng.random() < self.p_leader_first else "all"}
        if rng.random() < self.p_perfect_comms:
            return {**kw, "comms": "perfect"}
        kw.update({
            "packet_loss": _uniform(rng, (0.0, self.max_packet_loss)),
            "packet_loss_model": "distance" if rng.random() < 0.3 else "constant",
            "comm_period": _uniform(rng, self.comm_period), "modem_latency": _uniform(rng, self.modem_latency),
            "comm_graph": str(rng.choice(self.graphs)),
        })
        if rng.random() < self.p_range_limited:
            kw["comm_range"] = _uniform(rng, (30.0, 100.0))
        return kw

    def draw(self, rng: np.random.Generator, n_agents: int) -> tuple[EnvConfig, int]:
        """A validated config for ``n_agents`` and the number of rejected draws before it."""
        for rejected in range(_MAX_REDRAWS):
            try:
                return make_config(**self.sample(rng, n_agents)), rejected
            except (TypeError, ValueError):
                continue
        raise RuntimeError(f"{_MAX_REDRAWS} draws in a row were rejected by the config validator: "
                           f"the randomisation ranges are inconsistent")

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return round(float(rng.uniform(*bounds)), 3)


GENERALIST = DomainRandomization()
GENERALIST_THRUST_YAW = dataclasses.replace(GENERALIST, action_mode="thrust_yaw")
#: the named distributions ``agents.train --mixture NAME`` accepts
RANDOMIZATIONS: dict[str, DomainRandomization] = {"generalist": GENERALIST,
                                                  "generalist_thrust_yaw": GENERALIST_THRUST_YAW}


class _Group:
    """One fleet of the mixture: its vector env (one copy), its slice of the sub-envs, its base controller."""

    def __init__(self, n_agents: int, offset: int) -> None:
        self.n = n_agents
        self.sl = slice(offset, offset + n_agents)
        self.venv: AUVFormationVectorEnv | None = None
        self.controller: Any = None
        self.infos: dict[str, Any] = {}
        self.obs: np.ndarray | None = None


class MixtureVecEnv(SharedVecEnv):
    """SB3 ``VecEnv`` over fleets whose configuration is redrawn every episode (module docstring).

    :param randomization: the distribution, or the name of one in :data:`RANDOMIZATIONS`.
    :param n_groups: fleets simulated together (default: one per entry of ``fleet_sizes``, twice).
    :param base: residual mode: a baseline name (``"pd"``, ``"asmc"``, ...) or None for plain RL. A
        ``per_vehicle`` base (``pd``) is evaluated for every vehicle of every fleet in one call.
    :param residual_scale, base_preset, features: as for :class:`~agents.vec_env.AUVFormationSB3VecEnv`.
    :param seed: seeds the draws and the episode seeds (the same seed gives the same sequence of episodes).
    """

    def __init__(
        self,
        randomization: DomainRandomization | str = "generalist",
        n_groups: int | None = None,
        base: str | None = None,
        residual_scale: float = 0.3,
        base_preset: str = "tuned",
        features: str = "none",
        seed: int = 0,
    ) -> None:
        self.randomization = _resolve(randomization)
        sizes = self.randomization.fleet_sizes
        n_groups = 2 * len(sizes) if n_groups is None else int(n_groups)
        if n_groups < 1:
            raise ValueError(f"n_groups must be >= 1, got {n_groups}")
        self.groups, offset = [], 0
        for g in range(n_groups):
            self.groups.append(_Group(sizes[g % len(sizes)], offset))
            offset += sizes[g % len(sizes)]
        self.base_name, self.residual_scale, self.features = base, float(residual_scale), features
        self._factory = _controller_factory(base, base_preset) if base else None
        self.rng = np.random.default_rng(seed)
        self.rejected_draws = 0
        self.episodes = 0
        probe = self.randomization.draw(np.random.default_rng(0), sizes[0])[0]
        self.action_dim = probe.action_dim
        self.n_neighbors = probe.n_neighbors
        self._shared_base = self._factory(probe) if base and _is_per_vehicle(self._factory(probe)) else None
        d = AUVFormationVectorEnv(1, config=probe).single_observation_space.shape[0]
        d += (self.action_dim if base else 0) + extra_dim(features)
        obs_space = gymnasium.spaces.Box(-10.0, 10.0, (d,), np.float32)
        act_space = gymnasium.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32)
        super().__init__(offset, obs_space, act_space)
        self.render_mode = None
        self._base = np.zeros((offset, self.action_dim))
        self._actions: np.ndarray | None = None

    @property
    def residual(self) -> bool:
        return self._factory is not None

    # ------------------------------------------------------------------ groups
    def _redraw(self, group: _Group) -> None:
        """Rebuild ``group`` on a new draw and start its episode with a new seed."""
        cfg, rejected = self.randomization.draw(self.rng, group.n)
        self.rejected_draws += rejected
        if group.venv is None or group.venv.config != cfg:
            group.venv = AUVFormationVectorEnv(1, config=cfg, copy=False)
        obs, infos = group.venv.reset(seed=int(self.rng.integers(0, 2**63)))
        group.obs, group.infos = obs, infos
        if self.residual and self._shared_base is None:
            group.controller = self._factory(cfg)
            group.controller.reset(None)

    def _bases(self, groups: Sequence[_Group], states: Sequence[tuple[np.ndarray, dict[str, Any]]]) -> list[np.ndarray]:
        """(N_g, A) base actions of ``groups`` in the given ``(obs, infos)`` states: a ``per_vehicle`` base in
        one call for every vehicle of every group, a base that couples the vehicles per fleet."""
        if self._shared_base is not None:
            rows = {k: np.concatenate([np.asarray(inf[k])[0] for _, inf in states]) for k in PUBLIC_INFO_KEYS}
            acts = self._shared_base.act_rows(rows)
            return np.split(acts, np.cumsum([g.n for g in groups])[:-1])
        out = []
        for g, (obs, infos) in zip(groups, states, strict=True):
            o, inf = copy_dicts(g.venv, obs, infos, 0)
            act = g.controller(o, inf)
            out.append(np.stack([np.asarray(act[a], dtype=np.float64) for a in g.venv.agents]))
        return out

    def _observe(self, groups: Sequence[_Group], states: Sequence[tuple[np.ndarray, dict[str, Any]]],
                 out: bool = False) -> list[np.ndarray]:
        """Policy inputs of ``groups`` in ``states``; in residual mode their base actions are computed first
        and, unless ``out`` (a finished episode's last state), kept as the next step's base."""
        bases = self._bases(groups, states) if self.residual else [None] * len(groups)
        result = []
        for g, (obs, _), base in zip(groups, states, bases, strict=True):
            if base is not None and not out:
                self._base[g.sl] = base
            result.append(policy_input(obs[0], base, self.features))
        return result

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        for g in self.groups:
            self._redraw(g)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.concatenate(self._observe(self.groups, [(g.obs, g.infos) for g in self.groups]))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        a = np.clip(self._actions.reshape(self.num_envs, -1), -1.0, 1.0)
        if self.residual:
            a = np.clip(self._base + self.residual_scale * a, -1.0, 1.0)
        rew = np.zeros(self.num_envs, np.float32)
        done = np.zeros(self.num_envs, dtype=bool)
        info_lists, states, finished = [], [], []
        for g in self.groups:
            obs, r, term, trunc, infos = g.venv.step(a[g.sl][None])
            rew[g.sl] = r[0]
            info_lists.append(step_info_list(infos, infos["_final"], g.n))
            if infos["_final"][0]:
                done[g.sl] = True
                finished.append((g, infos, term[0], trunc[0], info_lists[-1]))
            states.append((obs, infos))
        if finished:
            self._finish(finished)
            states = [(g.obs, g.infos) if done[g.sl][0] else st for g, st in zip(self.groups, states, strict=True)]
        obs_out = np.concatenate(self._observe(self.groups, states))
        return obs_out, rew, done, [info for infos in info_lists for info in infos]

    def _finish(self, finished: list[tuple[_Group, dict[str, Any], np.ndarray, np.ndarray, list[dict]]]) -> None:
        """Groups whose episode ended: terminal observations into their infos, then a new draw each."""
        groups = [f[0] for f in finished]
        last = self._observe(groups, [(f[1]["final_obs"], f[1]["final_info"]) for f in finished], out=True)
        for (g, _, term, trunc, g_infos), final_obs in zip(finished, last, strict=True):
            for i, info in enumerate(g_infos):
                info["terminal_observation"] = final_obs[i]
                info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            self.episodes += 1
            self._redraw(g)

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        """Reseed the draws and episode seeds (used from the next ``reset()``)."""
        self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def close(self) -> None:
        for g in self.groups:
            if g.venv is not None:
                g.venv.close()


def _is_per_vehicle(ctrl: Any) -> bool:
    return bool(getattr(ctrl, "per_vehicle", False))


def _resolve(randomization: DomainRandomization | str) -> DomainRandomization:
    if isinstance(randomization, DomainRandomization):
        return randomization
    if randomization not in RANDOMIZATIONS:
        from auv_formation_env.errors import did_you_mean

        raise ValueError(f"mixture must be one of {tuple(RANDOMIZATIONS)}, got {randomization!r}"
                         f"{did_you_mean(randomization, tuple(RANDOMIZATIONS))}")
    return RANDOMIZATIONS[randomization]
