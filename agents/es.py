"""Evolution strategies from scratch over the batched core: a decentralised MLP policy, no controller inside.

The learner is OpenAI-ES (Salimans et al. 2017, "Evolution Strategies as a Scalable Alternative to
Reinforcement Learning"): antithetic Gaussian perturbations of the policy's parameters, centred-rank fitness
shaping, weight decay and Adam on the estimated gradient. What makes it fit this benchmark is that a whole
population is one batched rollout: copy ``b`` of an :class:`~auv_formation_env.vector.AUVFormationVectorEnv`
runs candidate ``b``'s parameters (a per-copy batched matmul), so an iteration of 64 candidates x 2 episodes
costs one vector-env rollout of 128 copies. The policy is the one every learner here ships: each AUV maps its
own observation to its own normalised action with shared parameters (``tanh`` MLP, ``tanh`` head), so it runs on
any fleet size; it is exported torch-only (:func:`export_run`, ``agents.mlp_policy``) and loaded by
``agents.load`` like every other agent.

Fitness (what the population is ranked on): the RMS slot error ``|p - p_d|`` over the steps after the first
``window`` fraction of a training episode (capped at ``error_cap`` m per sample; after a termination every
remaining sample counts ``error_cap``), averaged over the candidate's episodes; over several training
configurations ``-mean_c log(rms_c)`` (so a 10 % gain counts the same on an easy and a hard configuration).
It is the quantity the leaderboard ranks on (its ``rms_error`` starts at each AUV's convergence time instead of
a fixed fraction), with the env's own reward terms left out: no shaping, no classical controller. With
``fitness="leaderboard"`` an episode scores the leaderboard's ``rms_error`` itself (from each AUV's convergence to
1 m on, so the convergence tail counts; :func:`leaderboard_fitness_rms`, a terminated episode scoring
``error_cap``): the steady state of the ``window`` fitness can be far below the metric (tuned PD on
``payload_step``: 0.016 m over the second half, 0.127 m on the board).

Training configurations (``scenarios``): ``"default"`` (the default RL scenario), any leaderboard scenario's
configuration by name (its env keywords only, never its seeds), ``"currents_lossy"`` (the MARL ladder's mid
rung), or ``"generalist"``: every iteration draws ``draws`` new configurations from the SB3 generalist's
domain randomisation (``agents.mixture.GENERALIST``: fleet sizes 2-10, paths, currents, payloads, channels),
shared by the whole population (common random numbers). Training seeds are drawn from ``[10**6, 2**31)``;
selection seeds are ``SELECTION_SEED_BASE + k`` (50 000 + k), both disjoint from the leaderboard's (< 1000).

Every ``eval_every`` iterations the centre parameters run deterministically on the selection seeds at the
leaderboard horizon and are scored with the leaderboard's ``rms_error`` (``leaderboard.metrics.rms_metric``);
the best centre so far is kept (checkpoint selection never sees a leaderboard seed). A run directory holds
``config.json``, ``state.npz`` (parameters, Adam moments, the generator's state, best centre; rewritten
atomically every ``checkpoint_every`` iterations) and ``curve.csv``; rerunning the same command resumes, and a
resumed run is bit-identical to an uninterrupted one (the generator's state travels in the checkpoint).

CLI::

    python -m auv_formation_env.agents.es train --out runs/es_default --scenarios default --iterations 600
    python -m auv_formation_env.agents.es export --run runs/es_default --out agents/checkpoints/es_default.pt
    # a later stage: from a run's selected centre, or from an export (a shipped policy: fine-tuning)
    python -m auv_formation_env.agents.es train --out runs/es_ft --init-from agents/checkpoints/es_own_suite.pt \
        --scenarios lossy_acoustics --skip true --obs-slots 0 --obs-norm false --sigma 0.01 --lr 0.005
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.info import C_POS, C_T
from auv_formation_env.core.task import observation_dim
from auv_formation_env.errors import did_you_mean
from auv_formation_env.leaderboard.metrics import rms_metric
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, SELECTION_SEED_BASE
from auv_formation_env.leaderboard.store import write_atomically
from auv_formation_env.vector import AUVFormationVectorEnv

__all__ = ["CURVE_FIELDS", "ESConfig", "MLPShapes", "Net", "SELECTION_SEED_BASE", "export_run", "mlp_act", "train"]

TRAIN_SEED_RANGE = (10**6, 2**31)
FITNESS_FLOOR = 1e-3  # m, inside the log of the multi-configuration fitness
CURVE_FIELDS = ("iteration", "frames", "agent_steps", "wall_s", "fitness_mean", "fitness_best", "sigma", "select_score",
                "select_rms", "select_return")
#: named training configurations besides the leaderboard scenarios (env keywords)
EXTRA_SCENARIOS: dict[str, dict[str, Any]] = {
    "default": {},
    # the MARL ladder's mid rung: current_turbulent's current and lossy_acoustics' channel together
    "currents_lossy": {**LEADERBOARD_SCENARIOS["current_turbulent"].env_kwargs,
                       **LEADERBOARD_SCENARIOS["lossy_acoustics"].env_kwargs},
}
GENERALIST = "generalist"
FITNESS_KINDS = ("window", "leaderboard")


@dataclass(frozen=True)
class ESConfig:
    """One ES run (every field is a CLI flag of the same name)."""

    scenarios: tuple[str, ...] = ("default",)  # training configurations (module docstring)
    hidden: tuple[int, ...] = (32,)  # hidden layer sizes of the tanh MLP
    skip: bool = False  # a linear map from the observation beside the MLP, before the head (MLPShapes)
    obs_slots: int = 3  # neighbour slots the policy reads: the observation's first 18 + 8 obs_slots entries
    pairs: int = 32  # antithetic pairs per iteration (population 2 * pairs)
    episodes: int = 2  # episodes per candidate per training configuration
    draws: int = 4  # configurations per iteration with the "generalist" scenario
    horizon: int = 240  # control steps per training episode
    window: float = 1.0 / 3.0  # fitness counts the steps after this fraction of the episode
    fitness: str = "window"  # what a training episode scores: FITNESS_KINDS (module docstring)
    error_cap: float = 20.0  # m, per-sample cap of the fitness error
    obs_norm: bool = True  # normalise observations by running training statistics (ARS V2, OpenAI-ES)
    obs_std_floor: float = 0.01  # smallest standard deviation a feature is divided by
    sigma: float = 0.05  # perturbation standard deviation (parameter units) at the first iteration
    sigma_decay: float = 1.0  # sigma at iteration k: max(sigma_min, sigma * sigma_decay**k)
    sigma_min: float = 0.01
    lr: float = 0.03  # Adam step size
    weight_decay: float = 0.005  # L2 pull towards 0 added to the gradient estimate
    iterations: int = 600
    eval_every: int = 25  # iterations between selection evaluations of the centre
    checkpoint_every: int = 25
    select_seeds: int = 8  # selection episodes per evaluation configuration
    eval_horizon: int = 600  # control steps of a selection episode (the leaderboard's horizon)
    seed: int = 0
    init_from: str = ""  # a run directory whose selected centre (and statistics) this run starts from, or an
    # ES export (.pt, e.g. a shipped agent) whose network it starts from

    def __post_init__(self) -> None:
        _check_config(self)

    def as_json(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def is_export(path: str | Path) -> bool:
    """Whether ``path`` names an export file (``.pt``) rather than a run directory."""
    return Path(path).suffix == ".pt"


def scenario_names() -> tuple[str, ...]:
    return (*EXTRA_SCENARIOS, *LEADERBOARD_SCENARIOS, GENERALIST)


def _check_config(cfg: ESConfig) -> None:
    names = scenario_names()
    if not cfg.scenarios:
        raise ValueError(f"scenarios must name at least one of {', '.join(names)}")
    for name in cfg.scenarios:
        if name not in names:
            raise ValueError(f"scenarios: unknown {name!r}; allowed: {', '.join(names)}{did_you_mean(name, names)}")
    if not isinstance(cfg.init_from, str):
        raise ValueError(f"init_from must be a run directory (a string), got {cfg.init_from!r}")
    if cfg.init_from and is_export(cfg.init_from):
        if not Path(cfg.init_from).is_file():
            raise ValueError(f"init_from: no export at {cfg.init_from!r} (a shipped one: agents/checkpoints/<name>.pt)")
        if cfg.obs_norm:
            raise ValueError("init_from: an export holds its normaliser folded into its weights; start from it "
                             "with obs_norm false")
    elif cfg.init_from and not (Path(cfg.init_from) / "state.npz").is_file():
        raise ValueError(f"init_from: {cfg.init_from!r} holds no ES run (no state.npz) and is no ES export (.pt)")
    if GENERALIST in cfg.scenarios and len(cfg.scenarios) > 1:
        raise ValueError(f"scenarios: {GENERALIST!r} draws its own configurations; give it alone")
    ints = {"obs_slots": 0, "pairs": 1, "episodes": 1, "draws": 1, "horizon": 2, "iterations": 0, "eval_every": 1,
            "checkpoint_every": 1, "select_seeds": 1, "eval_horizon": 2, "seed": 0}
    for key, floor in ints.items():
        value = getattr(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < floor:
            raise ValueError(f"{key} must be an integer >= {floor}, got {value!r}")
    slots = make_config().n_neighbors  # every training configuration's observation has the default's slots
    if cfg.obs_slots > slots:
        raise ValueError(f"obs_slots must be an integer in [0, {slots}] (the observation's neighbour slots), got "
                         f"{cfg.obs_slots!r}")
    if not cfg.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in cfg.hidden):
        raise ValueError(f"hidden must be one or more positive integers, got {cfg.hidden!r}")
    if not (isinstance(cfg.sigma_decay, (int, float)) and 0 < cfg.sigma_decay <= 1):
        raise ValueError(f"sigma_decay must be a number in (0, 1], got {cfg.sigma_decay!r}")
    for key in ("obs_norm", "skip"):
        if not isinstance(getattr(cfg, key), bool):
            raise ValueError(f"{key} must be True or False, got {getattr(cfg, key)!r}")
    for key in ("sigma", "sigma_min", "lr", "error_cap", "obs_std_floor"):
        value = getattr(cfg, key)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{key} must be a finite number > 0, got {value!r}")
    if not (isinstance(cfg.weight_decay, (int, float)) and 0 <= cfg.weight_decay < 1):
        raise ValueError(f"weight_decay must be a number in [0, 1), got {cfg.weight_decay!r}")
    if cfg.fitness not in FITNESS_KINDS:
        raise ValueError(f"fitness must be one of {', '.join(FITNESS_KINDS)}, got {cfg.fitness!r}"
                         f"{did_you_mean(str(cfg.fitness), FITNESS_KINDS)}")
    if not (isinstance(cfg.window, (int, float)) and 0 <= cfg.window < 1):
        raise ValueError(f"window must be a number in [0, 1), got {cfg.window!r}")


# ---------------------------------------------------------------------------------------------------
# the policy: a tanh MLP with a tanh head, one parameter vector per copy


class Net(NamedTuple):
    """The policy's parameters (of one copy, or of many along leading axes): the MLP's layers
    ``[(W (..., out, in), b (..., out)), ...]`` and the linear skip ``S (..., A, D)`` (None without one)."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    skip: np.ndarray | None


@dataclass(frozen=True)
class MLPShapes:
    """Layer shapes of ``obs_dim -> hidden... -> act_dim`` in a flat vector: ``[(W (out, in), b (out,)), ...]``,
    then, with ``skip``, a linear map ``S (act_dim, obs_dim)`` whose output adds to the last layer's, before the
    head: ``a = tanh(W_L h + b_L + S x)``. The skip puts the linear policies of random search (ARS, Mania et al.
    2018) inside the MLP's class, so that a law linear in the observation (a PD-like law near the slot) is
    reachable exactly; it starts at zero like the output layer."""

    obs_dim: int
    hidden: tuple[int, ...]
    act_dim: int
    skip: bool = False

    @property
    def layers(self) -> list[tuple[int, int]]:
        sizes = [self.obs_dim, *self.hidden, self.act_dim]
        return list(zip(sizes[1:], sizes[:-1], strict=True))  # (out, in)

    @property
    def mlp_size(self) -> int:
        return sum(o * i + o for o, i in self.layers)

    @property
    def size(self) -> int:
        return self.mlp_size + (self.act_dim * self.obs_dim if self.skip else 0)

    def unpack(self, theta: np.ndarray) -> Net:
        """(..., P) parameters -> :class:`Net` of float32 views."""
        lead, at, out = theta.shape[:-1], 0, []
        flat = np.asarray(theta, dtype=np.float32)
        for o, i in self.layers:
            w = flat[..., at:at + o * i].reshape(*lead, o, i)
            at += o * i
            out.append((w, flat[..., at:at + o]))
            at += o
        skip = flat[..., at:].reshape(*lead, self.act_dim, self.obs_dim) if self.skip else None
        return Net(out, skip)

    def pack(self, net: Net) -> np.ndarray:
        """The inverse of :meth:`unpack` for one copy: :class:`Net` -> (P,) float64 parameters."""
        parts = [np.concatenate([np.ravel(w), np.ravel(b)]) for w, b in net.layers]
        if self.skip:
            parts.append(np.ravel(net.skip))
        theta = np.concatenate(parts).astype(np.float64)
        if theta.size != self.size:
            raise ValueError(f"a network of {theta.size} parameters does not fit {self}")
        return theta

    def init(self, rng: np.random.Generator) -> np.ndarray:
        """Hidden layers ~ N(0, 1/fan_in); biases, the output layer and the skip zero: the initial policy acts 0."""
        theta, at = np.zeros(self.size), 0
        for k, (o, i) in enumerate(self.layers):
            if k < len(self.layers) - 1:
                theta[at:at + o * i] = rng.standard_normal(o * i) / math.sqrt(i)
            at += o * i + o
        return theta


Normaliser = tuple[np.ndarray, np.ndarray]  # (mean (D,), 1 / std (D,)) float32


class ObsStats:
    """Running per-feature sums of the observations seen in training; :meth:`normaliser` gives the policy's
    ``(obs - mean) / max(std, floor)`` (ARS V2, Mania et al. 2018; OpenAI-ES). Updated once per iteration from
    every candidate's rollouts, after the update (a candidate always acts with the statistics of before)."""

    def __init__(self, dim: int) -> None:
        self.count = 0.0
        self.total = np.zeros(dim)
        self.total_sq = np.zeros(dim)

    def add(self, obs: np.ndarray) -> None:
        x = np.asarray(obs, dtype=np.float64).reshape(-1, self.total.size)
        self.count += x.shape[0]
        self.total += x.sum(axis=0)
        self.total_sq += (x * x).sum(axis=0)

    def merge(self, other: ObsStats) -> None:
        self.count += other.count
        self.total += other.total
        self.total_sq += other.total_sq

    def normaliser(self, floor: float) -> Normaliser:
        if self.count == 0:
            return np.zeros(self.total.size, np.float32), np.ones(self.total.size, np.float32)
        mean = self.total / self.count
        var = np.maximum(self.total_sq / self.count - mean * mean, 0.0)
        return mean.astype(np.float32), (1.0 / np.maximum(np.sqrt(var), floor)).astype(np.float32)

    def as_array(self) -> np.ndarray:
        return np.concatenate([[self.count], self.total, self.total_sq])

    @classmethod
    def from_array(cls, a: np.ndarray) -> ObsStats:
        dim = (a.size - 1) // 2
        out = cls(dim)
        out.count, out.total, out.total_sq = float(a[0]), a[1:1 + dim].copy(), a[1 + dim:].copy()
        return out


def fold_normaliser(net: Net, norm: Normaliser | None) -> Net:
    """The same policy without an input normaliser (for the export): W1' = W1 / std, b1' = b1 - W1' mean, and
    with a skip S' = S / std, b_L' = b_L - S' mean (float64)."""
    layers = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in net.layers]
    skip = None if net.skip is None else np.asarray(net.skip, dtype=np.float64)
    if norm is None:
        return Net(layers, skip)
    mean, inv_std = (np.asarray(v, dtype=np.float64) for v in norm)
    w1 = layers[0][0] * inv_std[None, :]
    layers[0] = (w1, layers[0][1] - w1 @ mean)
    if skip is not None:
        skip = skip * inv_std[None, :]
        layers[-1] = (layers[-1][0], layers[-1][1] - skip @ mean)
    return Net(layers, skip)


def mlp_act(net: Net, obs: np.ndarray, norm: Normaliser | None = None) -> np.ndarray:
    """(B, N, D) observations (normalised by ``norm`` if given) through per-copy parameters (:class:`Net`:
    W (B, out, in), b (B, out), S (B, A, D)) -> (B, N, A) in [-1, 1]."""
    x = np.asarray(obs, dtype=np.float32)
    if norm is not None:
        x = (x - norm[0]) * norm[1]
    h = x
    for k, (w, b) in enumerate(net.layers):  # tanh between the layers and as the head
        z = np.matmul(h, np.swapaxes(w, -1, -2)) + b[..., None, :]
        if k == len(net.layers) - 1 and net.skip is not None:
            z = z + np.matmul(x, np.swapaxes(net.skip, -1, -2))
        h = np.tanh(z)
    return h


# ---------------------------------------------------------------------------------------------------
# rollouts


def scenario_config(name: str, horizon: int) -> EnvConfig:
    """The env configuration of a named training / evaluation scenario with episodes of ``horizon`` steps."""
    if name in EXTRA_SCENARIOS:
        return make_config(max_cycles=horizon, **EXTRA_SCENARIOS[name])
    return LEADERBOARD_SCENARIOS[name].config(horizon=horizon)


def env_action(a: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """The policy's (X, Y, N) action in the env's action mode (``thrust_yaw`` drops Y, as
    ``agents.sb3_policy.ActionConverter`` does when the policy travels there)."""
    return np.ascontiguousarray(a[..., [0, 2]] if cfg.action_dim == 2 else a, dtype=np.float64)


def rollout_errors(venv: AUVFormationVectorEnv, net: Net,
                   seeds: Sequence[int], steps: int, norm: Normaliser | None = None, stats: ObsStats | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run every copy ``steps`` steps from ``seeds`` (no auto-reset: the simulator is stepped directly),
    acting with ``net`` on observations normalised by ``norm``; ``stats`` (if given) gathers every
    observation the copies act on while their episode runs.

    Returns ``t`` (B, T + 1) s, ``err`` (B, T + 1, N) m (the slot errors, the reset's included) and
    ``ended`` (B,) int: the step at which each copy's episode ended (``steps`` if it did not); samples after
    it repeat the last ones and must not be counted; ``ret`` (B,) the env's return up to the end (sum over
    steps of the shaped reward, mean over agents: the leaderboard's ``return``).
    """
    cfg = venv.config
    _, infos = venv.reset(seed=list(seeds))
    sim = venv.sim
    b = venv.num_envs
    t = np.empty((b, steps + 1))
    err = np.empty((b, steps + 1, cfg.n_agents))
    t[:, 0], err[:, 0] = infos["t"], infos["pos_error"]
    ended = np.full(b, steps)
    ret = np.zeros(b)
    alive = np.ones(b, dtype=bool)
    width = net.layers[0][0].shape[-1]  # the policy reads the first 18 + 8 k entries (ESConfig.obs_slots)
    obs = sim.out["obs"][..., :width]
    for k in range(steps):
        if stats is not None:
            stats.add(obs[alive])
        out = sim.step(env_action(mlp_act(net, obs, norm), cfg))
        obs = out["obs"][..., :width]
        t[:, k + 1] = out["info"][:, 0, C_T]
        err[:, k + 1] = out["info"][..., C_POS]
        ret += np.where(alive, out["reward"].mean(axis=1), 0.0)
        stop = alive & (out["terminated"] | out["truncated"])
        ended[stop] = k + 1
        alive &= ~stop
        if not alive.any():
            t[:, k + 2:], err[:, k + 2:] = t[:, k + 1:k + 2], err[:, k + 1:k + 2]
            break
    return t, err, ended, ret


def fitness_rms(err: np.ndarray, ended: np.ndarray, window: float, cap: float) -> np.ndarray:
    """(B,) the training fitness's RMS error per copy (module docstring): samples after ``window`` of the
    episode, capped at ``cap`` m, every sample after the end counting ``cap``."""
    steps = err.shape[1] - 1
    k = np.arange(1, steps + 1)
    e = np.minimum(err[:, 1:], cap)
    e = np.where((k[None, :] > ended[:, None])[..., None], cap, e)
    counted = k > int(window * steps)
    return np.sqrt(np.mean(e[:, counted] ** 2, axis=(1, 2)))


def leaderboard_fitness_rms(t: np.ndarray, err: np.ndarray, ended: np.ndarray, horizon: int, cap: float
                            ) -> np.ndarray:
    """(B,) the ``leaderboard`` fitness's RMS error per copy: the leaderboard's ``rms_error`` of the episode
    (:func:`selection_rms`), capped at ``cap`` m; an episode that ended before ``horizon`` (terminated) scores
    ``cap``, so that ending one early never pays."""
    rms = selection_rms(t, err, ended, ended < horizon)
    return np.where((ended < horizon) | ~np.isfinite(rms), cap, np.minimum(rms, cap))


def selection_rms(t: np.ndarray, err: np.ndarray, ended: np.ndarray, terminated: np.ndarray) -> np.ndarray:
    """(B,) the leaderboard's ``rms_error`` of each copy's episode (fleet mean; NaN if none is finite)."""
    out = np.empty(t.shape[0])
    for b in range(t.shape[0]):
        k = int(ended[b]) + 1
        rms = rms_metric(t[b, :k], err[b, :k], bool(terminated[b]))
        finite = rms[np.isfinite(rms)]
        out[b] = finite.mean() if finite.size else math.nan
    return out


# ---------------------------------------------------------------------------------------------------
# the trainer


class _Trainer:
    """State and steps of one run (see :func:`train`)."""

    def __init__(self, cfg: ESConfig, run_dir: Path) -> None:
        self.cfg, self.dir = cfg, run_dir
        # every training configuration has the default's observation layout (the policy reads its first
        # 18 + 8 obs_slots entries) and (X, Y, N) force actions
        self.shapes = MLPShapes(observation_dim(cfg.obs_slots),
                                tuple(cfg.hidden), 3, cfg.skip)
        self.rng = np.random.default_rng(cfg.seed)
        self.theta = self.shapes.init(self.rng)
        self.m = np.zeros_like(self.theta)
        self.v = np.zeros_like(self.theta)
        self.best = self.theta.copy()
        self.stats = ObsStats(self.shapes.obs_dim)
        self.best_norm = self.norm()
        self.best_score = -math.inf
        self.iteration = 0
        self.frames = 0
        self.agent_steps = 0
        self.wall = 0.0
        self.curve: list[dict[str, float]] = []
        self.parent: dict[str, Any] = {}  # the budget of the run this one started from (init_from)
        self._venvs: dict[Any, AUVFormationVectorEnv] = {}

    # -- environments -------------------------------------------------------------------------------

    def _venv(self, cfg: EnvConfig, copies: int) -> AUVFormationVectorEnv:
        key = (cfg, copies)
        if key not in self._venvs:
            if len(self._venvs) > 16:
                self._venvs.clear()
            self._venvs[key] = AUVFormationVectorEnv(num_envs=copies, config=cfg)
        return self._venvs[key]

    def training_configs(self) -> list[EnvConfig]:
        """This iteration's training configurations (drawn from the generator for ``generalist``)."""
        if self.cfg.scenarios != (GENERALIST,):
            return [scenario_config(n, self.cfg.horizon) for n in self.cfg.scenarios]
        from .mixture import GENERALIST as DISTRIBUTION

        sizes = DISTRIBUTION.fleet_sizes
        out = []
        for _ in range(self.cfg.draws):
            n = int(sizes[self.rng.integers(len(sizes))])
            drawn, _ = DISTRIBUTION.draw(self.rng, n)
            out.append(dataclasses.replace(drawn, max_cycles=self.cfg.horizon))
        return out

    def selection_configs(self) -> list[tuple[str, EnvConfig]]:
        """What the centre is selected on: the training scenarios, or for ``generalist`` a fixed set of draws
        from a generator of its own (the same in every run and evaluation)."""
        h = self.cfg.eval_horizon
        if self.cfg.scenarios != (GENERALIST,):
            return [(n, scenario_config(n, h)) for n in self.cfg.scenarios]
        from .mixture import GENERALIST as DISTRIBUTION

        rng = np.random.default_rng(SELECTION_SEED_BASE)
        out = []
        for k, n in enumerate((3, 3, 5, 10)):
            drawn, _ = DISTRIBUTION.draw(rng, n)
            out.append((f"draw_{k}_n{n}", dataclasses.replace(drawn, max_cycles=h)))
        return out

    # -- one iteration ------------------------------------------------------------------------------

    def step(self) -> dict[str, float]:
        cfg = self.cfg
        sigma = self.sigma()
        eps = self.rng.standard_normal((cfg.pairs, self.theta.size))
        cand = np.concatenate([self.theta + sigma * eps, self.theta - sigma * eps])
        pop = cand.shape[0]
        net = self.shapes.unpack(np.repeat(cand, cfg.episodes, axis=0))
        norm, seen = self.norm(), ObsStats(self.shapes.obs_dim)
        logs = []
        for env_cfg in self.training_configs():
            seeds = self.rng.integers(*TRAIN_SEED_RANGE, size=cfg.episodes)
            venv = self._venv(env_cfg, pop * cfg.episodes)
            t, err, ended, _ = rollout_errors(venv, net, np.tile(seeds, pop).tolist(), cfg.horizon, norm, seen)
            if cfg.fitness == "leaderboard":
                rms = leaderboard_fitness_rms(t, err, ended, cfg.horizon, cfg.error_cap)
            else:
                rms = fitness_rms(err, ended, cfg.window, cfg.error_cap)
            rms = rms.reshape(pop, cfg.episodes).mean(1)
            logs.append(np.log(np.maximum(rms, FITNESS_FLOOR)))
            self.frames += venv.num_envs * cfg.horizon
            self.agent_steps += venv.num_envs * cfg.horizon * env_cfg.n_agents
        fitness = -np.mean(logs, axis=0)
        self._update(eps, fitness, sigma)
        self.stats.merge(seen)
        self.iteration += 1
        return {"fitness_mean": float(np.mean(fitness)), "fitness_best": float(np.max(fitness)), "sigma": sigma}

    def norm(self) -> Normaliser | None:
        return self.stats.normaliser(self.cfg.obs_std_floor) if self.cfg.obs_norm else None

    def sigma(self) -> float:
        cfg = self.cfg
        return max(cfg.sigma_min, cfg.sigma * cfg.sigma_decay**self.iteration) if cfg.sigma_decay < 1 else cfg.sigma

    def _update(self, eps: np.ndarray, fitness: np.ndarray, sigma: float) -> None:
        """Centred ranks, the antithetic gradient estimate, weight decay, one Adam step."""
        cfg = self.cfg
        ranks = np.argsort(np.argsort(fitness)).astype(float) / (fitness.size - 1) - 0.5
        grad = (ranks[:cfg.pairs] - ranks[cfg.pairs:]) @ eps / (2 * cfg.pairs * sigma)
        descent = -grad + cfg.weight_decay * self.theta
        self.m = 0.9 * self.m + 0.1 * descent
        self.v = 0.999 * self.v + 0.001 * descent * descent
        k = self.iteration + 1
        self.theta = self.theta - cfg.lr * (self.m / (1 - 0.9**k)) / (np.sqrt(self.v / (1 - 0.999**k)) + 1e-8)

    # -- selection ----------------------------------------------------------------------------------

    def evaluate(self, theta: np.ndarray, norm: Normaliser | None) -> tuple[dict[str, float], float]:
        """The leaderboard's RMS metric of ``theta`` (with ``norm``) on every selection configuration (selection
        seeds), and the mean env return over all of them."""
        n = self.cfg.select_seeds
        net = self.shapes.unpack(np.repeat(theta[None], n, axis=0))
        out, returns = {}, []
        for name, env_cfg in self.selection_configs():
            venv = self._venv(env_cfg, n)
            seeds = [SELECTION_SEED_BASE + k for k in range(n)]
            t, err, ended, ret = rollout_errors(venv, net, seeds, env_cfg.max_cycles, norm)
            terminated = ended < env_cfg.max_cycles
            rms = selection_rms(t, err, ended, terminated)
            out[name] = float(np.nanmean(rms)) if np.isfinite(rms).any() else math.inf
            returns.append(float(ret.mean()))
        return out, float(np.mean(returns))

    def select(self, row: dict[str, float], wall: float) -> None:
        norm = self.norm()
        per, ret = self.evaluate(self.theta, norm)
        score = -float(np.mean([math.log(max(v, FITNESS_FLOOR)) for v in per.values()]))
        if score > self.best_score:
            self.best_score, self.best, self.best_norm = score, self.theta.copy(), norm
        self.curve.append({"iteration": self.iteration, "frames": self.frames, "agent_steps": self.agent_steps,
                           "wall_s": wall, **row, "select_score": score, "select_return": ret,
                           "select_rms": float(math.exp(-score)), **{f"rms_{k}": v for k, v in per.items()}})
        print(f"[es] {self.dir.name} it {self.iteration} frames {self.frames} fitness {row['fitness_mean']:.3f} "
              f"select rms {math.exp(-score):.4f} m (" + ", ".join(f"{k} {v:.3f}" for k, v in per.items()) + ")",
              flush=True)

    # -- checkpoints --------------------------------------------------------------------------------

    def save(self) -> None:
        state = {"theta": self.theta, "m": self.m, "v": self.v, "best": self.best, "stats": self.stats.as_array(),
                 "best_norm": np.zeros((2, 0)) if self.best_norm is None else np.stack(self.best_norm),
                 "scalars": np.array([self.iteration, self.frames, self.agent_steps]),
                 "floats": np.array([self.best_score, self.wall]),
                 "rng": np.array(json.dumps(self.rng.bit_generator.state)), "parent": np.array(json.dumps(self.parent))}
        buf = io.BytesIO()
        np.savez(buf, **state)
        write_atomically(self.dir / "state.npz", buf.getvalue())
        write_atomically(self.dir / "curve.csv", curve_csv(self.curve).encode())

    def start_from_export(self, path: Path) -> None:
        """A stage after an exported ES policy (``agents.mlp_policy``): its network is the start; its card's
        budget, curve and stages come before this run's (:func:`stage_curve`, :func:`stage_configs`)."""
        from .mlp_policy import export_arrays

        meta, layers, skip = export_arrays(path)
        theirs = MLPShapes(meta["obs_dim"], tuple(meta["hidden"]), meta["action_dim"], skip is not None)
        if meta.get("kind") != "es" or (meta["activation"], meta["head"], meta["output"]) != ("tanh", "tanh", "mean"):
            raise ValueError(f"init_from: {str(path)!r} is not an ES export (kind {meta.get('kind')!r}, "
                             f"activation {meta['activation']!r}, head {meta['head']!r})")
        if theirs != self.shapes:
            raise ValueError(f"init_from: {str(path)!r} has the network {theirs}, this run {self.shapes}")
        self.theta = self.shapes.pack(Net(layers, skip))
        self.best = self.theta.copy()
        budget = meta["budget"]
        self.parent = {"export": str(path), "iterations": int(budget.get("iterations", 0)),
                       "frames": int(budget.get("frames", 0)), "agent_steps": int(budget.get("agent_steps", 0)),
                       "wall_s": float(budget["wall_s"])}

    def start_from(self, parent_dir: Path) -> None:
        """A curriculum stage: start at another run's selected centre and observation statistics."""
        if is_export(parent_dir):
            self.start_from_export(parent_dir)
            return
        parent = _Trainer(ESConfig(**_config_fields(json.loads((parent_dir / "config.json").read_text()))),
                          parent_dir)
        parent.load()
        if parent.shapes != self.shapes:
            raise ValueError(f"init_from: {str(parent_dir)!r} has the network {parent.shapes}, this run {self.shapes}")
        self.theta, self.stats, self.best_norm = parent.best.copy(), parent.stats, parent.best_norm
        self.best = self.theta.copy()
        ancestors = parent.parent.get("frames", 0), parent.parent.get("agent_steps", 0), parent.parent.get("wall_s", 0)
        self.parent = {"run": str(parent_dir), "iterations": parent.iteration + parent.parent.get("iterations", 0),
                       "frames": parent.frames + ancestors[0], "agent_steps": parent.agent_steps + ancestors[1],
                       "wall_s": parent.wall + ancestors[2]}

    def load(self) -> None:
        with np.load(self.dir / "state.npz") as z:
            self.theta, self.m, self.v, self.best = z["theta"], z["m"], z["v"], z["best"]
            self.iteration, self.frames, self.agent_steps = (int(x) for x in z["scalars"])
            self.best_score, self.wall = (float(x) for x in z["floats"])
            self.parent = json.loads(str(z["parent"])) if "parent" in z else {}
            self.rng.bit_generator.state = json.loads(str(z["rng"]))
            if "stats" in z:  # a run from before observation normalisation has neither (and obs_norm False)
                self.stats = ObsStats.from_array(z["stats"])
                self.best_norm = (z["best_norm"][0], z["best_norm"][1]) if z["best_norm"].size else None
        self.curve = read_curve_csv(self.dir / "curve.csv")


def curve_csv(rows: list[dict[str, float]]) -> str:
    fields = list(CURVE_FIELDS) + sorted({k for r in rows for k in r} - set(CURVE_FIELDS))
    lines = [",".join(fields)] + [",".join(repr(float(r.get(k, math.nan))) for k in fields) for r in rows]
    return "\n".join(lines) + "\n"


def read_curve_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _open_run(cfg: ESConfig, run_dir: Path) -> _Trainer:
    """A trainer for ``run_dir``: fresh, or resumed from its checkpoint when the configuration matches."""
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = _Trainer(cfg, run_dir)
    saved_path = run_dir / "config.json"
    if saved_path.exists():
        saved = json.loads(saved_path.read_text())
        mine = cfg.as_json()
        # a key the saved run lacks was added later, with a default that keeps the old behaviour
        defaults = ESConfig().as_json()
        differ = [k for k in mine if k != "iterations" and saved.get(k, defaults[k]) != mine[k]]
        if differ:
            raise ValueError(f"{run_dir} holds a run with another configuration ({', '.join(differ)} differ: "
                             f"{ {k: saved.get(k) for k in differ} }); use another --out or the same flags")
        if (run_dir / "state.npz").exists():
            trainer.load()
    if cfg.init_from and not (run_dir / "state.npz").exists():
        trainer.start_from(Path(cfg.init_from))
    write_atomically(saved_path, json.dumps(cfg.as_json(), indent=1).encode())
    return trainer


def _config_fields(saved: dict[str, Any]) -> dict[str, Any]:
    """``ESConfig`` keywords from a saved ``config.json`` (lists back to tuples)."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}


def train(cfg: ESConfig, run_dir: str | Path) -> dict[str, Any]:
    """Run (or resume) ``cfg`` in ``run_dir`` up to ``cfg.iterations``; returns the run's summary."""
    trainer = _open_run(cfg, Path(run_dir))
    start = time.perf_counter() - trainer.wall
    if trainer.iteration == 0 and not trainer.curve:
        trainer.select({"fitness_mean": math.nan, "fitness_best": math.nan, "sigma": trainer.sigma()}, 0.0)
    while trainer.iteration < cfg.iterations:
        row = trainer.step()
        trainer.wall = time.perf_counter() - start
        if trainer.iteration % cfg.eval_every == 0 or trainer.iteration == cfg.iterations:
            trainer.select(row, trainer.wall)
        if trainer.iteration % cfg.checkpoint_every == 0 or trainer.iteration == cfg.iterations:
            trainer.save()
    trainer.save()
    return {"iterations": trainer.iteration, "frames": trainer.frames, "agent_steps": trainer.agent_steps,
            "wall_s": trainer.wall, "best_select_rms": math.exp(-trainer.best_score)}


# ---------------------------------------------------------------------------------------------------
# export


def _parent_trainer(trainer: _Trainer) -> _Trainer:
    """The loaded run ``trainer`` started from (``init_from``)."""
    parent_dir = Path(trainer.parent["run"])
    parent = _Trainer(ESConfig(**_config_fields(json.loads((parent_dir / "config.json").read_text()))), parent_dir)
    parent.load()
    return parent


def stage_configs(trainer: _Trainer) -> list[dict[str, Any]]:
    """Every stage's configuration, first stage first, each with the iterations it ran: what reruns the lineage
    (each stage's ``init_from`` is the directory of the stage before it)."""
    if "export" in trainer.parent:
        from .mlp_policy import read_mlp_meta

        card = read_mlp_meta(trainer.parent["export"])
        before = card.get("stages") or [{**card["train_config"], "iterations_run": card["train_config"]["iterations"],
                                         "note": "the export's card lists no stages: its last stage's configuration"}]
    else:
        before = stage_configs(_parent_trainer(trainer)) if trainer.parent else []
    return [*before, {**trainer.cfg.as_json(), "iterations_run": trainer.iteration}]


def stage_curve(trainer: _Trainer) -> list[dict[str, float]]:
    """The run's curve after the curves of the stages it started from (``init_from``), each row numbered
    (``stage``) and counted from the start of the first stage (frames, agent steps, iterations, wall time)."""
    if not trainer.parent:
        return [{**r, "stage": 1.0} for r in trainer.curve]
    if "export" in trainer.parent:
        from .mlp_policy import curve_rows

        before = [{"stage": 1.0, **r} for r in curve_rows(trainer.parent["export"])]
    else:
        before = stage_curve(_parent_trainer(trainer))
    stage = before[-1]["stage"] + 1.0 if before else 1.0
    offset = {k: trainer.parent.get(k, 0) for k in ("iterations", "frames", "agent_steps")}
    offset["iteration"], offset["wall_s"] = offset.pop("iterations"), trainer.parent.get("wall_s", 0.0)
    return before + [{**r, **{k: r[k] + v for k, v in offset.items() if k in r}, "stage": stage} for r in trainer.curve]


def export_run(run_dir: str | Path, path: str | Path, name: str = "") -> Path:
    """The run's selected centre as a torch-only policy file (``agents.mlp_policy``) with its card."""
    from auv_formation_env import __version__

    from .make_checkpoints import CARD_SEEDS
    from .mlp_policy import evaluate_export, export_mlp_policy, load_mlp_policy, plot_curve

    run_dir = Path(run_dir)
    cfg = ESConfig(**_config_fields(json.loads((run_dir / "config.json").read_text())))
    trainer = _open_run(cfg, run_dir)
    folded = fold_normaliser(trainer.shapes.unpack(trainer.best), trainer.best_norm)
    layers = [(w.astype(np.float32), b.astype(np.float32)) for w, b in folded.layers]
    best_row = max(trainer.curve, key=lambda r: r["select_score"])
    curve = stage_curve(trainer)
    card = {"kind": "es", "algo": "OpenAI-ES",
            "library": f"auv_formation_env.agents.es {__version__}", "residual": "none",
            "budget": {"iterations": trainer.iteration + trainer.parent.get("iterations", 0),
                       "frames": trainer.frames + trainer.parent.get("frames", 0),
                       "agent_steps": trainer.agent_steps + trainer.parent.get("agent_steps", 0),
                       "wall_s": round(trainer.wall + trainer.parent.get("wall_s", 0.0), 1)},
            "seeds": [cfg.seed], "selection_seeds": [SELECTION_SEED_BASE + k for k in range(cfg.select_seeds)],
            "selected": {"iteration": int(best_row["iteration"]), "frames": int(best_row["frames"]),
                         "select_rms": best_row["select_rms"]},
            "train_config": cfg.as_json(), "stages": stage_configs(trainer), "curve": curve,
            "name": name or Path(path).stem}
    env: dict[str, Any] = {}  # the default scenario's units and layout (every training configuration shares them)
    net = {"layers": layers, "activation": "tanh", "head": "tanh", "env": env, "skip": folded.skip}
    path = export_mlp_policy(path, card=card, **net)
    # the SB3 cards' held-out evaluation (seeds 20000-20009: seen by no selection) against zero and tuned PD
    card["extras"] = {"held_out": evaluate_export(load_mlp_policy(path), CARD_SEEDS)}
    path = export_mlp_policy(path, card=card, **net)
    plot_curve(path)
    return path


# ---------------------------------------------------------------------------------------------------
# CLI


def _flag(text: str) -> bool:
    words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
    if text.lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
    return words[text.lower()]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m auv_formation_env.agents.es", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train (or resume) an ES run")
    t.add_argument("--out", required=True, help="run directory (resumes when it holds the same run)")
    defaults = ESConfig()
    for f in dataclasses.fields(ESConfig):
        value = getattr(defaults, f.name)
        if isinstance(value, tuple):
            kind = int if f.name == "hidden" else str
            t.add_argument(f"--{f.name.replace('_', '-')}", nargs="+", type=kind, default=list(value))
        elif isinstance(value, bool):
            t.add_argument(f"--{f.name.replace('_', '-')}", type=_flag, default=value, metavar="{true,false}")
        else:
            t.add_argument(f"--{f.name.replace('_', '-')}", type=type(value), default=value)
    e = sub.add_parser("export", help="export a run's selected policy")
    e.add_argument("--run", required=True)
    e.add_argument("--out", required=True, help="the .pt file to write (its .json card beside it)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "export":
            print(export_run(args.run, args.out))
            return 0
        kw = {f.name: getattr(args, f.name) for f in dataclasses.fields(ESConfig)}
        cfg = ESConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()})
        print(json.dumps(train(cfg, args.out)))
        return 0
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
