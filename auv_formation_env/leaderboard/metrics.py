"""Per-episode metrics from the env's ``infos`` time series, and aggregates over seeds.

Every metric is a small pure function of arrays and never reads the shaped reward (except
:func:`episode_return`, which is the env's reward by definition). Conventions:

* ``t`` (T,) are the sample times in s: the reset sample (t = 0) and then one sample per control step.
* ``err`` (T, N) is ``infos[agent]["pos_error"]`` (m, x-y distance of each AUV to its own slot).
* ``tau`` (K, N, 3) is ``infos[agent]["tau"]`` after each of the K steps (the applied, saturated force,
  N / N / N m); ``action`` (K, N, 3) is ``infos[agent]["action"]`` (normalised, applied); ``nu``
  (K, N, 3) the body velocity after each step.

Definitions (documented choices):

``t_conv`` (spec §6.2)
    per AUV, the first sample time t* with ``err(t) <= tol`` for *every* later sample (tol = 1 m);
    ``inf`` ("> T_end", never) if the last sample is above tol. An episode that *terminated* before its
    horizon (collision, divergence, non-finite state) counts as never converged for every AUV.
``conv_frac``
    fraction of the AUVs with a finite t_conv (within tol from some sample on, to the end).
``rms_error``, ``iae``
    RMS (m) and integral of the absolute error (m s, rectangle rule ``sum |e| dt``) of the position error
    over the *evaluation window* of each AUV: the samples from its t_conv to the end for converged AUVs,
    the last half of the samples otherwise; averaged over AUVs. After convergence the RMS is <= tol by
    construction, so an unconverged AUV shows up as a larger value.
``final_error``
    mean over AUVs of the error at the last sample (spec §6.2 asks for e(T_end) beside t_conv).
``formation_error``, ``consensus_error``
    time and fleet mean of ``infos["formation_error"]`` (m) and of ``|infos["consensus_error"]|`` (|xi|).
``leader_lag`` (leader-referenced)
    time and fleet mean of the along-path distance by which each AUV's formation reference trails the
    virtual leader's: ``|theta_0 - theta_i| * U_0 / theta_dot_0`` (m), with theta_0 the privileged leader
    path parameter (``infos["truth_theta_leader"]``, the runner builds its envs with ``privileged_info=True``),
    theta_i the AUV's own path parameter, U_0 the leader speed and theta_dot_0 the leader's nominal rate
    (``infos["leader_theta_dot"]``), so ``U_0 / theta_dot_0 = |p'(theta_0)|`` turns theta units into metres
    (samples with a stopped leader count 0). Followers whose theta freezes (no leader access, every packet
    lost) sit on a frozen reference: their tracking error looks excellent while this grows with time. The
    steady consensus lag (bounded, ``config.steady_lag_bound``) is included: it is common to every policy
    of a scenario unless the controller changes who hears whom.
``energy``
    control effort ``sum_k |tau_k|^2 dt`` per AUV (the Euclidean norm mixes N and N m, as is usual for a
    quadratic effort index; units "N^2 s"), mean over AUVs. ``work`` is the mechanical alternative
    ``sum_k |tau_k . nu_k| dt`` (J), mean over AUVs.
``chattering``
    spec §6.3: ``mean_k |tau_{k+1} - tau_k| / dt`` over the second half of the steps (L1 norm over X, Y,
    N, i.e. the sum of the per-axis indices, as ``scripts/reproduce_paper.py``), mean over AUVs.
``saturation``
    fraction of (step, AUV) samples where any axis of the applied normalised action has ``|a| >= 0.999``.
``collision_steps``, ``collided``
    number of steps in which any AUV has its collision flag set, and whether there was any.
``completion``
    fraction of the horizon the episode ran (< 1 after a termination: collision, divergence).
``return``
    sum over the steps of the env reward, mean over agents. Caveat: every step's reward is <= 0, so an
    episode that terminates early (e.g. diverges at once) can score a *better* return than one that
    tracks badly for the whole horizon; read it beside ``completion``.
``wall_time_per_step``
    wall-clock time per control step of the episode loop (ms: policy + env step + bookkeeping), from the
    record's ``timing``; it depends on the machine and its load, not only on the policy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "DEFAULT_TOL",
    "METRICS",
    "aggregate",
    "bootstrap_ci",
    "chattering_index",
    "collision_count",
    "consensus_error_mean",
    "control_energy",
    "control_work",
    "convergence_time",
    "episode_metrics",
    "evaluation_window",
    "formation_error_mean",
    "iae",
    "leader_lag",
    "mean_rank",
    "mean_rank_ci",
    "paired_difference_ci",
    "rank_table",
    "rms_error",
    "rms_metric",
    "saturation_fraction",
]

DEFAULT_TOL = 1.0  # m, spec §6.2 primary tolerance
SATURATION_LEVEL = 0.999

#: metric name -> (label, unit, lower is better)
METRICS: dict[str, tuple[str, str, bool]] = {
    "rms_error": ("RMS pos. error after conv.", "m", True),
    "iae": ("IAE after conv.", "m s", True),
    "final_error": ("final pos. error", "m", True),
    "t_conv": ("t_conv (1 m, censored at T_end)", "s", True),
    "conv_frac": ("AUVs converged", "-", False),
    "formation_error": ("formation error", "m", True),
    "consensus_error": ("consensus |xi|", "-", True),
    "leader_lag": ("lag behind the virtual leader", "m", True),
    "energy": ("energy sum |tau|^2 dt", "N^2 s", True),
    "work": ("work sum |tau.nu| dt", "J", True),
    "chattering": ("chattering", "N/s", True),
    "saturation": ("saturated fraction", "-", True),
    "completion": ("fraction of the horizon run", "-", False),
    "collision_steps": ("collision steps", "-", True),
    "collided": ("collided", "-", True),
    "return": ("return", "-", False),
    "wall_time_per_step": ("wall time / step", "ms", True),
}


# ---------------------------------------------------------------------------------------------------
# convergence and tracking error


def _as_2d(err: np.ndarray) -> tuple[np.ndarray, bool]:
    e = np.asarray(err, dtype=float)
    if e.ndim == 1:
        return e[:, None], True
    if e.ndim != 2:
        raise ValueError(f"error series must be (T,) or (T, N), got shape {e.shape}")
    return e, False


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float = DEFAULT_TOL) -> np.ndarray | float:
    """Spec §6.2 t_conv per AUV: first sample time after which every sample is <= tol; ``inf`` if none.

    ``t`` (T,), ``err`` (T,) or (T, N). Returns a float for (T,) input, else an (N,) array.
    """
    t = np.asarray(t, dtype=float)
    e, scalar = _as_2d(err)
    if t.shape != (e.shape[0],):
        raise ValueError(f"t must have shape ({e.shape[0]},), got {t.shape}")
    out = np.full(e.shape[1], np.inf)
    if e.shape[0]:
        above = ~(e <= tol)  # NaN counts as above
        for i in range(e.shape[1]):
            idx = np.nonzero(above[:, i])[0]
            if idx.size == 0:
                out[i] = t[0]
            elif idx[-1] < e.shape[0] - 1:
                out[i] = t[idx[-1] + 1]
    return float(out[0]) if scalar else out


def evaluation_window(t: np.ndarray, t_conv: np.ndarray) -> np.ndarray:
    """(T, N) bool: samples with t >= t_conv (converged AUVs), else the last half of the samples."""
    t = np.asarray(t, dtype=float)
    tc = np.atleast_1d(np.asarray(t_conv, dtype=float))
    n_t = t.shape[0]
    last_half = np.arange(n_t) >= n_t // 2
    conv = t[:, None] >= tc[None, :]
    return np.where(np.isfinite(tc)[None, :], conv, last_half[:, None])


def rms_error(err: np.ndarray, window: np.ndarray) -> np.ndarray:
    """(N,) RMS of the error over each AUV's window samples (NaN for an empty window)."""
    e, _ = _as_2d(err)
    w = np.asarray(window, dtype=bool).reshape(e.shape)
    n = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(w, e * e, 0.0).sum(axis=0) / n)


def rms_metric(t: np.ndarray, err: np.ndarray, terminated: bool = False, tol: float = DEFAULT_TOL) -> np.ndarray:
    """(N,) the leaderboard's ``rms_error`` per AUV of one episode: the RMS slot error after each AUV's
    convergence time, over the last half of the samples for one that never converged; a terminated episode
    counts as never converged (as :func:`episode_metrics`). ``t`` (T,), ``err`` (T, N)."""
    e = np.asarray(err, dtype=float)
    tc = np.full(e.shape[1], np.inf) if terminated else convergence_time(t, e, tol)
    return rms_error(e, evaluation_window(t, tc))


def iae(err: np.ndarray, window: np.ndarray, dt: float) -> np.ndarray:
    """(N,) integral of |error| over each AUV's window, rectangle rule ``sum |e| dt`` (m s)."""
    e, _ = _as_2d(err)
    w = np.asarray(window, dtype=bool).reshape(e.shape)
    return np.where(w, np.abs(e), 0.0).sum(axis=0) * float(dt)


def formation_error_mean(formation_error: np.ndarray) -> float:
    """Time and fleet mean of the formation error (m)."""
    return float(np.mean(np.asarray(formation_error, dtype=float)))


def consensus_error_mean(xi: np.ndarray) -> float:
    """Time and fleet mean of |xi|."""
    return float(np.mean(np.abs(np.asarray(xi, dtype=float))))


def leader_lag(theta: np.ndarray, theta_leader: np.ndarray, leader_theta_dot: np.ndarray, speed: float) -> float:
    """Time and fleet mean of ``|theta_0 - theta_i| * speed / theta_dot_0`` (m); ``theta`` (T, N), the leader
    series (T,) or (T, N) (every agent's copy of the same value); samples with theta_dot_0 <= 0 count 0."""
    th = np.asarray(theta, dtype=float)
    th0 = np.asarray(theta_leader, dtype=float).reshape(th.shape[0], -1)[:, :1]
    rate = np.asarray(leader_theta_dot, dtype=float).reshape(th.shape[0], -1)[:, :1]
    with np.errstate(divide="ignore", invalid="ignore"):
        metres_per_theta = np.where(rate > 0.0, float(speed) / rate, 0.0)
    return float(np.mean(np.abs(th0 - th) * metres_per_theta)) if th.size else 0.0


# ---------------------------------------------------------------------------------------------------
# control effort


def control_energy(tau: np.ndarray, dt: float) -> np.ndarray:
    """(N,) ``sum_k |tau_k|^2 dt`` for tau (K, N, 3)."""
    tau = np.asarray(tau, dtype=float)
    return np.sum(tau * tau, axis=(0, 2)) * float(dt)


def control_work(tau: np.ndarray, nu: np.ndarray, dt: float) -> np.ndarray:
    """(N,) ``sum_k |tau_k . nu_k| dt`` (J) for tau, nu (K, N, 3)."""
    p = np.einsum("knj,knj->kn", np.asarray(tau, dtype=float), np.asarray(nu, dtype=float))
    return np.abs(p).sum(axis=0) * float(dt)


def chattering_index(tau: np.ndarray, dt: float) -> np.ndarray:
    """(N,) spec §6.3 chattering: mean of ``|tau_{k+1} - tau_k| / dt`` over the second half of the steps.

    tau (K, N, 3); the second half is ``tau[K // 2:]``; ``|.|`` is the L1 norm over X, Y, N (the sum of the
    per-axis indices, as ``scripts/reproduce_paper.py`` reports it). Fewer than 2 samples there give 0.
    """
    tau = np.asarray(tau, dtype=float)
    second = tau[tau.shape[0] // 2:]
    if second.shape[0] < 2:
        return np.zeros(tau.shape[1] if tau.ndim > 1 else 1)
    return np.abs(np.diff(second, axis=0)).sum(axis=-1).mean(axis=0) / float(dt)


def saturation_fraction(action: np.ndarray, level: float = SATURATION_LEVEL) -> float:
    """Fraction of (step, AUV) samples with any axis of |action| >= level; action (K, N, A)."""
    a = np.asarray(action, dtype=float)
    if a.size == 0:
        return 0.0
    return float(np.mean(np.any(np.abs(a) >= level, axis=-1)))


def collision_count(collision: np.ndarray) -> int:
    """Number of steps with any AUV's collision flag set; collision (K, N) bool."""
    c = np.asarray(collision, dtype=bool)
    if c.size == 0:
        return 0
    return int(np.sum(np.any(c.reshape(c.shape[0], -1), axis=1)))


def episode_return(rewards: np.ndarray) -> float:
    """Sum over steps of the env reward, mean over agents; rewards (K, N)."""
    r = np.asarray(rewards, dtype=float)
    return float(r.sum(axis=0).mean()) if r.size else 0.0


# ---------------------------------------------------------------------------------------------------
# one episode


def episode_metrics(
    series: Mapping[str, np.ndarray],
    dt: float,
    terminated: bool = False,
    tol: float = DEFAULT_TOL,
) -> dict:
    """All metrics of one episode from its stacked ``infos`` series (see the module docstring).

    ``series`` keys: ``t`` (T,), ``pos_error``, ``formation_error``, ``consensus_error`` (T, N);
    ``tau``, ``action``, ``nu`` (K, N, 3); ``collision``, ``reward`` (K, N); optional ``horizon_s`` and
    ``horizon_steps`` (default: the episode's own length); for ``leader_lag`` ``theta``,
    ``truth_theta_leader``, ``leader_theta_dot`` (T, N) and ``leader_speed`` (m/s), else it is None.
    Returns JSON-friendly values: scalars for the fleet, lists per AUV (``t_conv_per_auv`` with None for never).
    """
    t = np.asarray(series["t"], dtype=float)
    err = np.asarray(series["pos_error"], dtype=float)
    n = err.shape[1]
    tc = convergence_time(t, err, tol)
    if terminated:
        tc = np.full(n, np.inf)
    window = evaluation_window(t, tc)
    rms = rms_error(err, window)
    ia = iae(err, window, dt)
    t_end = float(t[-1]) if t.size else 0.0
    horizon = float(series.get("horizon_s", t_end))
    censored = np.where(np.isfinite(tc), tc, horizon)
    tau = np.asarray(series["tau"], dtype=float)
    steps = int(tau.shape[0])
    coll = collision_count(series["collision"])
    return {
        "steps": steps,
        "t_end": t_end,
        "terminated": bool(terminated),
        "completion": _completion(steps, series.get("horizon_steps"), t_end, horizon),
        "t_conv": float(np.mean(censored)),
        "t_conv_max": float(np.max(tc)) if np.all(np.isfinite(tc)) else None,
        "t_conv_per_auv": [float(x) if np.isfinite(x) else None for x in tc],
        "conv_frac": float(np.mean(np.isfinite(tc))),
        "rms_error": _finite_mean(rms),
        "rms_error_per_auv": [_finite_or_none(x) for x in rms],
        "iae": float(np.mean(ia)),
        "final_error": float(np.mean(err[-1])) if err.size else float("nan"),
        "formation_error": formation_error_mean(series["formation_error"]),
        "consensus_error": consensus_error_mean(series["consensus_error"]),
        "leader_lag": _leader_lag_of(series),
        "energy": float(np.mean(control_energy(tau, dt))) if steps else 0.0,
        "work": float(np.mean(control_work(tau, series["nu"], dt))) if steps else 0.0,
        "chattering": float(np.mean(chattering_index(tau, dt))) if steps else 0.0,
        "saturation": saturation_fraction(series["action"]),
        "collision_steps": coll,
        "collided": bool(coll > 0),
        "return": episode_return(series["reward"]),
    }


def _leader_lag_of(series: Mapping[str, np.ndarray]) -> float | None:
    keys = ("theta", "truth_theta_leader", "leader_theta_dot", "leader_speed")
    if any(k not in series for k in keys):
        return None
    return leader_lag(*(series[k] for k in keys))


def _completion(steps: int, horizon_steps: int | None, t_end: float, horizon_s: float) -> float:
    if horizon_steps:
        return float(min(1.0, steps / horizon_steps))
    return float(min(1.0, round(t_end / horizon_s, 6))) if horizon_s > 0 else 1.0


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _finite_mean(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=float)
    return float(np.mean(x)) if np.all(np.isfinite(x)) else None


# ---------------------------------------------------------------------------------------------------
# aggregates over seeds and policies


def bootstrap_ci(
    values: Sequence[float], n_boot: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """(mean, low, high): percentile bootstrap CI of the mean, fixed rng seed (deterministic).

    Non-finite / None values are dropped; an empty input gives NaNs, a single value a zero-width CI.
    """
    x = np.array([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if x.size == 1:
        return m, m, m
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    means = x[idx].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return m, float(lo), float(hi)


def aggregate(records: Sequence[Mapping], metrics: Sequence[str] | None = None) -> dict[str, dict]:
    """Mean and 95 % bootstrap CI over the records (episodes of one policy x scenario) per metric.

    Returns ``{metric: {"mean", "low", "high", "n"}}`` where n counts the finite values used.
    """
    names = list(metrics) if metrics is not None else list(METRICS)
    out = {}
    for name in names:
        vals = [r.get("metrics", r).get(name) for r in records]
        vals = [float(v) for v in vals if v is not None and np.isfinite(float(v))]
        m, lo, hi = bootstrap_ci(vals)
        out[name] = {"mean": m, "low": lo, "high": hi, "n": len(vals)}
    return out


def rank_table(scores: Mapping[str, Mapping[str, float | None]], lower_is_better: bool = True) -> dict:
    """Ranks per scenario: ``scores[scenario][policy]`` -> ``{scenario: {policy: rank}}``.

    Rank 1 is best; ties share the average rank; a policy with no score (skipped, failed, NaN) in a
    scenario ranks below every scored policy (tied last among the unscored).
    """
    policies = sorted({p for s in scores.values() for p in s})
    out: dict[str, dict[str, float]] = {}
    for scen, row in scores.items():
        vals = []
        for p in policies:
            v = row.get(p)
            v = float(v) if v is not None and np.isfinite(float(v)) else None
            if v is None:
                vals.append(np.inf)
            else:
                vals.append(v if lower_is_better else -v)
        vals = np.array(vals)
        order = np.argsort(vals, kind="stable")
        ranks = np.empty(len(vals))
        ranks[order] = np.arange(1, len(vals) + 1, dtype=float)
        for v in np.unique(vals):  # average ties (inf included)
            tie = vals == v
            ranks[tie] = ranks[tie].mean()
        out[scen] = dict(zip(policies, ranks.tolist(), strict=True))
    return out


def mean_rank(ranks: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Mean rank of each policy over the scenarios of :func:`rank_table`."""
    policies = sorted({p for r in ranks.values() for p in r})
    return {p: float(np.mean([r[p] for r in ranks.values() if p in r])) for p in policies}


def _average_ranks(vals: np.ndarray) -> np.ndarray:
    """Ranks along the last axis (1 = smallest), ties (inf included) sharing their average rank."""
    less = (vals[..., None, :] < vals[..., :, None]).sum(axis=-1)
    equal = (vals[..., None, :] == vals[..., :, None]).sum(axis=-1)
    return 1.0 + less + 0.5 * (equal - 1)


def _cell_values(values: Sequence[float | None]) -> np.ndarray:
    x = np.array([v for v in values if v is not None], dtype=float)
    return x[np.isfinite(x)]


def mean_rank_ci(
    values: Mapping[str, Mapping[str, Sequence[float | None]]],
    lower_is_better: bool = True,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, tuple[float, float]]:
    """95 % stratified-bootstrap CI of each policy's mean rank across scenarios: ``values[scenario][policy]``
    are the per-seed primary values of a cell (empty: skipped / failed, ranked last as in
    :func:`rank_table`). Each replicate resamples the seeds of every (scenario, policy) cell with
    replacement (the strata; the scenario set stays fixed, as in rliable's stratified bootstrap), recomputes
    the cell means, the per-scenario ranks and the mean ranks. Returns ``{policy: (low, high)}``."""
    policies = sorted({p for row in values.values() for p in row})
    rng = np.random.default_rng(seed)
    total = np.zeros((n_boot, len(policies)))
    for row in values.values():
        means = np.full((n_boot, len(policies)), np.inf)
        for j, p in enumerate(policies):
            x = _cell_values(row.get(p, ()))
            if x.size:
                means[:, j] = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
        total += _average_ranks(means if lower_is_better else np.where(np.isinf(means), np.inf, -means))
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(total / max(len(values), 1), [alpha, 1.0 - alpha], axis=0)
    return {p: (float(lo[j]), float(hi[j])) for j, p in enumerate(policies)}


def paired_difference_ci(
    a: Mapping[int, float | None], b: Mapping[int, float | None], n_boot: int = 2000, seed: int = 0
) -> dict:
    """Mean and 95 % bootstrap CI of ``a - b`` from per-seed values ``{seed: value}``: paired by seed when
    the two share seeds (the mean of the per-seed differences), else unpaired (difference of the means,
    each resampled on its own). Returns ``{"mean", "low", "high", "n", "paired"}`` (NaNs without data)."""
    fa = {k: float(v) for k, v in a.items() if v is not None and np.isfinite(float(v))}
    fb = {k: float(v) for k, v in b.items() if v is not None and np.isfinite(float(v))}
    common = sorted(set(fa) & set(fb))
    if common:
        m, lo, hi = bootstrap_ci([fa[k] - fb[k] for k in common], n_boot=n_boot, seed=seed)
        return {"mean": m, "low": lo, "high": hi, "n": len(common), "paired": True}
    if not fa or not fb:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0, "paired": False}
    rng = np.random.default_rng(seed)
    xa, xb = np.array(list(fa.values())), np.array(list(fb.values()))
    diffs = (xa[rng.integers(0, xa.size, (n_boot, xa.size))].mean(axis=1)
             - xb[rng.integers(0, xb.size, (n_boot, xb.size))].mean(axis=1))
    lo, hi = np.quantile(diffs, [0.025, 0.975])
    return {"mean": float(xa.mean() - xb.mean()), "low": float(lo), "high": float(hi), "n": min(xa.size, xb.size),
            "paired": False}
