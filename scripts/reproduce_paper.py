"""Reproduce Das, Subudhi & Pati (Table 7 and the qualitative claims) with the classical baselines.

``python scripts/reproduce_paper.py --out outputs/reproduction`` runs every controller (passivity,
SMC-sgn, SMC-sat, adaptive SMC; plus the PD/LOS reference) x path (``paper_circle``, ``paper_sinusoid``,
``paper_sinusoid_sin``) x gain preset (``paper``, ``tuned``) with the paper's initial conditions over
the 1800 s horizon (spec §5.4-5.5, §6.3). SMC and ASMC run as in the paper without designation vectors
(``formation="none"``) and also with the paper's offsets (``formation="paper"``); the passivity
controller always uses the paper's offsets. Payload events are applied in the ASMC runs only.

Each run is written atomically as ``runs/<id>.json`` (metrics) + ``runs/<id>.npz`` (time series), so
an interrupted reproduction resumes where it stopped. Then ``report.md`` (spec §6.3 table per AUV beside
the paper's Table 7, and a claim-by-claim verdict), ``verdicts.json``, ``results.csv``, ``results.json``
and the figures are written. Each verdict is computed from the numbers by a stated criterion (printed
beside it; see :func:`all_verdicts`), so it flips when the numbers do. The script reads
the privileged ``infos[agent]["truth_*"]`` fields (its envs are built with ``privileged_info=True``) *for
reporting only* (payload truth, leader theta); the controllers never read them.

``main(argv)`` is the entry point of the CLI ``auv-formation reproduce``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from auv_formation_env.errors import ArgumentParser, UserError, check_writable_dir, run_cli  # noqa: E402

PATHS = ("paper_circle", "paper_sinusoid", "paper_sinusoid_sin")
PATH_LABEL = {
    "paper_circle": "circle",
    "paper_sinusoid": "sinusoid (cos, printed)",
    "paper_sinusoid_sin": "sinusoid (sin)",
}
PRESETS = ("paper", "tuned")
# paper Table 7 (s); None: not reported
TABLE7 = {
    ("passivity", "circle"): ("≈ 370", "≈ 500", "≫ 800"),
    ("passivity", "sinusoid"): ("> 1800", "≈ 10", "≫ 1800"),
    ("smc", "circle"): ("≈ 230", "≈ 100", "≈ 430"),
    ("smc", "sinusoid"): ("≈ 900", "≈ 5", "≈ 820"),
}
FIGURES_FOR_DOCS = ("trajectories_circle.png", "tracking_errors.png", "control_chattering.png", "payload_estimate.png")


@dataclass(frozen=True)
class RunSpec:
    """One simulation: controller family, switch, path scenario, gain preset, formation."""

    controller: str  # "passivity", "smc_sgn", "smc_sat", "asmc", "pd"
    scenario: str
    preset: str
    formation: str
    horizon: float = 1800.0
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def run_id(self) -> str:
        h = "" if self.horizon == 1800.0 else f"__T{int(self.horizon)}"
        return f"{self.controller}__{self.scenario}__{self.preset}__{self.formation}{h}"


def all_specs(horizon: float = 1800.0, include_pd: bool = True) -> list[RunSpec]:
    specs = []
    for scen in PATHS:
        for preset in PRESETS:
            specs.append(RunSpec("passivity", scen, preset, "paper", horizon))
            for ctrl in ("smc_sgn", "smc_sat", "asmc"):
                for form in ("none", "paper"):
                    specs.append(RunSpec(ctrl, scen, preset, form, horizon))
        if include_pd:
            specs.append(RunSpec("pd", scen, "tuned", "paper", horizon))
    return specs


# -------------------------------------------------------------------------------------------------- running
def _build(spec: RunSpec):
    from auv_formation_env.baselines import make_controller

    from auv_formation_env import auv_formation_v0

    kw = {"scenario": spec.scenario, "formation": spec.formation, "privileged_info": True}
    if spec.controller != "asmc":
        kw["payload_events"] = ()
    env = auv_formation_v0.parallel_env(**kw)
    steps = int(round(spec.horizon / env.config.dt))
    env = auv_formation_v0.parallel_env(**kw, max_cycles=steps)
    family = {"smc_sgn": "smc", "smc_sat": "smc"}.get(spec.controller, spec.controller)
    ckw = {}
    if spec.controller == "smc_sgn":
        ckw["switch"] = "sgn"
    elif spec.controller == "smc_sat":
        ckw["switch"] = "sat"
    ctrl = make_controller(family, env.config, preset=spec.preset, **ckw)
    return env, ctrl, steps


def simulate(spec: RunSpec) -> dict[str, np.ndarray]:
    """Run one episode; returns full-rate arrays (K+1 samples incl. t = 0)."""
    env, ctrl, steps = _build(spec)
    agents = env.possible_agents
    n = len(agents)
    obs, infos = env.reset(seed=0)
    ctrl.reset(seed=0)
    k1 = steps + 1
    rec = {
        "t": np.zeros(k1),
        "eta": np.zeros((k1, n, 3)),
        "eta_d": np.zeros((k1, n, 3)),
        "pos_error": np.zeros((k1, n)),
        "heading_error": np.zeros((k1, n)),
        "theta": np.zeros((k1, n)),
        "theta_leader": np.zeros(k1),
        "tau": np.zeros((k1, n, 3)),
        "estimate": np.full((k1, n), np.nan),
        "payload": np.zeros((k1, n)),
    }
    has_est = hasattr(ctrl, "estimate")

    def store(k: int, infos: dict) -> None:
        rec["t"][k] = infos[agents[0]]["t"]
        for i, a in enumerate(agents):
            inf = infos[a]
            rec["eta"][k, i] = inf["eta"]
            rec["eta_d"][k, i] = inf["eta_d"]
            rec["pos_error"][k, i] = inf["pos_error"]
            rec["heading_error"][k, i] = inf["heading_error"]
            rec["theta"][k, i] = inf["theta"]
            rec["payload"][k, i] = inf["truth_payload_mass"]  # reporting only
        rec["theta_leader"][k] = infos[agents[0]]["truth_theta_leader"]  # reporting only

    store(0, infos)
    for k in range(steps):
        actions = ctrl(obs, infos)
        if has_est:
            rec["estimate"][k] = ctrl.estimate  # estimate in use at t_k (before the update)
        obs, _, term, trunc, infos = env.step(actions)
        for i, a in enumerate(agents):
            rec["tau"][k, i] = infos[a]["tau"]  # applied over [t_k, t_k+1]
        store(k + 1, infos)
        if not env.agents:
            last = k + 1
            for key in rec:
                rec[key] = rec[key][: last + 1]
            break
    if has_est:
        rec["estimate"][-1] = ctrl.estimate
    rec["tau"][-1] = rec["tau"][-2]
    env.close()
    return rec


def t_conv(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First sample time t* with err <= tol at every sample in [t*, T_end] (spec §6.2); inf if none."""
    above = np.nonzero(err > tol)[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == err.size - 1:
        return math.inf
    return float(t[above[-1] + 1])


def metrics(spec: RunSpec, rec: dict[str, np.ndarray], dt: float) -> dict:
    t, err = rec["t"], rec["pos_error"]
    n = err.shape[1]
    tau = rec["tau"][:-1]
    half = tau.shape[0] // 2
    chat = np.mean(np.abs(np.diff(tau[half:], axis=0)), axis=0) / dt  # (n, 3)
    per = []
    for i in range(n):
        e0 = float(err[0, i])
        row = {
            "auv": i + 1,
            "e0": e0,
            "t_conv_1m": t_conv(t, err[:, i], 1.0),
            "t_conv_5pct": t_conv(t, err[:, i], 0.05 * e0) if e0 >= 20.0 else None,
            "e_final": float(err[-1, i]),
            "peak_X": float(np.max(np.abs(tau[:, i, 0]))),
            "peak_Y": float(np.max(np.abs(tau[:, i, 1]))),
            "peak_N": float(np.max(np.abs(tau[:, i, 2]))),
            "chat_X": float(chat[i, 0]),
            "chat_Y": float(chat[i, 1]),
            "chat_N": float(chat[i, 2]),
            "chattering": float(np.sum(chat[i])),
            "theta_lag_final": float(rec["theta_leader"][-1] - rec["theta"][-1, i]),
        }
        if np.isfinite(rec["estimate"][-1, i]):
            row["estimate_final"] = float(rec["estimate"][-1, i])
            row["payload_true"] = float(rec["payload"][-1, i])
            row["estimate_error_pct"] = (
                100.0 * abs(row["estimate_final"] - row["payload_true"]) / abs(row["payload_true"])
                if row["payload_true"] != 0
                else None
            )
        per.append(row)
    th = rec["theta"]
    spread = th.max(axis=1) - th.min(axis=1)
    return {
        "run_id": spec.run_id,
        "controller": spec.controller,
        "scenario": spec.scenario,
        "preset": spec.preset,
        "formation": spec.formation,
        "horizon": float(t[-1]),
        "per_auv": per,
        "theta_spread_final": float(spread[-1]),
        "theta_spread_max_2nd_half": float(spread[spread.size // 2 :].max()),
        "finite": bool(np.all(np.isfinite(rec["eta"]))),
    }


def _atomic_write(path: Path, writer) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    writer(tmp)
    os.replace(tmp, path)


def run_one(args: tuple[RunSpec, str]) -> dict:
    spec, out = args
    runs = Path(out) / "runs"
    t0 = time.perf_counter()
    rec = simulate(spec)
    dt = float(rec["t"][1] - rec["t"][0])
    m = metrics(spec, rec, dt)
    m["wall_s"] = time.perf_counter() - t0
    dec = slice(None, None, max(1, int(round(1.0 / dt))))  # 1 s resolution for the figures

    def write_npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez_compressed(
                f,
                t=rec["t"][dec], eta=rec["eta"][dec], eta_d=rec["eta_d"][dec], pos_error=rec["pos_error"][dec],
                heading_error=rec["heading_error"][dec], estimate=rec["estimate"][dec], payload=rec["payload"][dec],
                theta=rec["theta"][dec], theta_leader=rec["theta_leader"][dec],
                tau=rec["tau"].astype(np.float32), t_full=rec["t"].astype(np.float32),
            )

    _atomic_write(runs / f"{spec.run_id}.npz", write_npz)
    _atomic_write(runs / f"{spec.run_id}.json", lambda p: p.write_text(json.dumps(m, indent=1, default=_json_default)))
    return m


def _json_default(o):
    if isinstance(o, float) and math.isinf(o):
        return "inf"
    raise TypeError(type(o))


def _clean_json(obj):
    if isinstance(obj, float) and math.isinf(obj):
        return "inf"
    if isinstance(obj, dict):
        return {k: _clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean_json(v) for v in obj]
    return obj


def _load(p: Path) -> dict:
    m = json.loads(p.read_text())
    for row in m["per_auv"]:
        for k in ("t_conv_1m", "t_conv_5pct"):
            if row.get(k) == "inf":
                row[k] = math.inf
    return m


# -------------------------------------------------------------------------------------------------- report
def _fmt_t(x, horizon: float) -> str:
    if x is None:
        return "–"
    return f"> {horizon:.0f}" if math.isinf(x) else f"{x:.0f}"


def _label(m: dict) -> str:
    name = {"passivity": "passivity", "smc_sgn": "SMC-sgn", "smc_sat": "SMC-sat", "asmc": "ASMC", "pd": "PD/LOS"}[
        m["controller"]
    ]
    return name


def _get(results: dict, ctrl: str, scen: str, preset: str, form: str) -> dict | None:
    for m in results.values():
        if (m["controller"], m["scenario"], m["preset"], m["formation"]) == (ctrl, scen, preset, form):
            return m
    return None


def build_report(results: dict[str, dict], out: Path, wall: float, horizon: float) -> str:
    lines = [
        "# Reproduction of Das, Subudhi & Pati: Table 7 and the paper's claims",
        "",
        "Generated by `scripts/reproduce_paper.py` (classical controllers of `baselines/`, model and corrections of",
        "`shared/spec/formation-control-spec.md`). Paper initial conditions (spec §5.4), dt = 0.1 s, RK4 with",
        f"zero-order hold, horizon {horizon:.0f} s, perfect comms, no actuator limits, U_0 = 1 m/s. Payload events",
        "(circle +20/+30/+50 kg at 450 s, sinusoids +50/+30/+20 kg at 1200 s) in the ASMC runs only.",
        f"{len(results)} runs, wall time {wall:.0f} s.",
        "",
        "Metrics (spec §6.2-6.3): t_conv(1 m) / t_conv(5 % e0) = first time after which the position error to the",
        "controller's own target stays below the tolerance until the end (\"> T\": still above at the end; 5 % only",
        "when e0 >= 20 m); e(T) final error (m); peak |X|, |Y| (N), |N| (N m); chattering = mean",
        "|tau_k+1 - tau_k| / dt summed over X, Y, N over the second half (N/s); for ASMC the payload estimate vs the",
        "truth at the end; theta lag = theta_0 - theta_i at the end (consensus).",
        "",
        "## Table 7 side by side (t_conv at 1 m, s; AUV1 / AUV2 / AUV3)",
        "",
        "| controller | path | paper Table 7 | printed gains | tuned gains |",
        "|---|---|---|---|---|",
    ]
    for ctrl, form, t7 in (("passivity", "paper", "passivity"), ("smc_sgn", "none", "smc")):
        for scen in PATHS:
            key = "circle" if scen == "paper_circle" else "sinusoid"
            cells = []
            for preset in PRESETS:
                m = _get(results, ctrl, scen, preset, form)
                cells.append(" / ".join(_fmt_t(r["t_conv_1m"], m["horizon"]) for r in m["per_auv"]) if m else "n/a")
            lab = "passivity (offsets)" if ctrl == "passivity" else "SMC (sgn, no offsets)"
            lines.append(f"| {lab} | {PATH_LABEL[scen]} | {' / '.join(TABLE7[(t7, key)])} | {cells[0]} | {cells[1]} |")
    lines += ["", "## Full table per AUV", ""]
    head = (
        "| controller | path | preset | offsets | AUV | e0 (m) | t_conv 1 m | t_conv 5 % | e(T) (m) |"
        " peak abs X / Y / N | chattering (N/s) | payload est. / true (kg) | theta lag (end) |"
    )
    lines += [head, "|" + "---|" * 13]
    order = {c: i for i, c in enumerate(("passivity", "smc_sgn", "smc_sat", "asmc", "pd"))}
    for m in sorted(results.values(), key=lambda m: (PATHS.index(m["scenario"]), order[m["controller"]],
                                                      m["formation"], m["preset"])):
        for r in m["per_auv"]:
            est = (
                f"{r['estimate_final']:.2f} / {r['payload_true']:.0f}" if "estimate_final" in r else "–"
            )
            lines.append(
                f"| {_label(m)} | {PATH_LABEL[m['scenario']]} | {m['preset']}"
                f" | {'yes' if m['formation'] == 'paper' else 'no'}"
                f" | {r['auv']} | {r['e0']:.1f} | {_fmt_t(r['t_conv_1m'], m['horizon'])} |"
                f" {_fmt_t(r['t_conv_5pct'], m['horizon'])} | {r['e_final']:.3g} |"
                f" {r['peak_X']:.3g} / {r['peak_Y']:.3g} / {r['peak_N']:.3g} | {r['chattering']:.3g} | {est} |"
                f" {r['theta_lag_final']:.4f} |"
            )
    lines += ["", "## Claims", ""] + verdicts(results, horizon)
    lines += ["", "## Figures", ""]
    for f in ("trajectories_circle.png", "trajectories_sinusoid_sin.png", "tracking_errors.png", "heading_errors.png",
              "control_chattering.png", "control_forces.png", "payload_estimate.png"):
        if (out / f).exists():
            lines.append(f"![{f}]({f})")
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------------------- verdicts
# Each claim's verdict is a function of the numbers with a stated criterion (printed beside the verdict).
SMC_FASTER_PATH_FRACTION = 2 / 3  # SMC must be faster on at least this fraction of the paths (2 of 3)
PAYLOAD_TOLERANCE = 0.10  # |estimate - truth| <= 10 % of |truth| for every AUV
CHATTERING_MIN_RATIO = 100.0  # chattering(sgn) / chattering(sat or ASMC) in every case
CONSENSUS_LAG_SPEC = 0.2655  # steady lag xi* on the circle (spec §3.4, U_0 = 1)
CONSENSUS_LAG_TOLERANCE = 0.05  # relative
CONSENSUS_SPREAD_MAX = 1e-3  # final max - min of the followers' theta_i
GAINS_LABEL = {"paper": "printed gains", "tuned": "tuned gains"}


@dataclass(frozen=True)
class Verdict:
    """One claim judged by a stated criterion on computed numbers."""

    claim: str
    criterion: str
    reproduced: bool | None  # None: no runs to judge it on
    measured: str  # the numbers the criterion was applied to, in one sentence
    details: tuple[str, ...] = ()
    context: str = ""  # discussion that does not decide the verdict

    @property
    def word(self) -> str:
        return {True: "reproduced", False: "not reproduced", None: "not evaluated (no runs)"}[self.reproduced]

    def to_json(self) -> dict:
        return {"claim": self.claim, "criterion": self.criterion, "reproduced": self.reproduced,
                "verdict": self.word, "measured": self.measured}


def format_verdict(number: int, v: Verdict) -> list[str]:
    """Markdown: the claim, the verdict word, its criterion, what was measured, then the detail rows."""
    lines = [f"{number}. **{v.claim}**: **{v.word}**. Criterion: {v.criterion}. Measured: {v.measured}"
             + (f" {v.context}" if v.context else "")]
    return lines + [f"  - {d}" for d in v.details]


def _median(values: Sequence[float]) -> float:
    return float(np.median(np.asarray(values, dtype=float))) if len(values) else math.nan


def verdict_smc_faster(times: Mapping[str, tuple[Sequence[float], Sequence[float]]], gains: str,
                       horizon: float = 1800.0) -> Verdict:
    """``times``: path label -> (passivity t_conv(1 m) per AUV, SMC-sgn t_conv per AUV), inf = never."""
    n = len(times)
    need = math.ceil(SMC_FASTER_PATH_FRACTION * n - 1e-9)
    faster, details = [], []
    for path, (t_pass, t_smc) in times.items():
        mp, ms = _median(t_pass), _median(t_smc)
        faster.append(ms < mp)
        details.append(f"{path}: median t_conv passivity {_fmt_t(mp, horizon)} s, SMC {_fmt_t(ms, horizon)} s"
                       f" -> {'SMC faster' if ms < mp else 'SMC not faster'}")
    return Verdict(
        claim=f"SMC converges faster than passivity ({GAINS_LABEL.get(gains, gains)})",
        criterion=(f"reproduced iff the median over the AUVs of t_conv(1 m) of SMC-sgn (no offsets) is below "
                   f"passivity's on >= {need} of {n} paths"),
        reproduced=(sum(faster) >= need) if n else None,
        measured=f"SMC faster on {sum(faster)} of {n} paths.",
        details=tuple(details),
    )


def _within(estimate: float, truth: float, tol: float) -> bool:
    return bool(np.isfinite(estimate)) and abs(estimate - truth) <= tol * abs(truth)


def verdict_payload(estimates: Mapping[str, Sequence[tuple[float, float]]], gains: str,
                    extra: Mapping[str, Sequence[tuple[float, float]]] | None = None) -> Verdict:
    """``estimates``: run label -> (final estimate, true payload) per AUV (kg), the runs judged;
    ``extra``: runs reported beside them (the offsets variant) that do not decide the verdict."""
    pct = f"{PAYLOAD_TOLERANCE:.0%}".replace("%", " %")

    def row(label: str, pairs: Sequence[tuple[float, float]], judged: bool) -> str:
        ok = all(_within(e, t, PAYLOAD_TOLERANCE) for e, t in pairs)
        ests = ", ".join(f"{e:.1f}/{t:.0f}" for e, t in pairs)
        tag = "" if judged else " (not part of the criterion)"
        return f"{label}: estimate/true kg = {ests} -> {'within' if ok else 'NOT within'} {pct}{tag}"

    pairs = [p for ps in estimates.values() for p in ps]
    hits = sum(_within(e, t, PAYLOAD_TOLERANCE) for e, t in pairs)
    details = [row(k, v, True) for k, v in estimates.items()] + [row(k, v, False) for k, v in (extra or {}).items()]
    return Verdict(
        claim=f"ASMC estimates the payload ({GAINS_LABEL.get(gains, gains)})",
        criterion=f"reproduced iff every AUV's final estimate is within {pct} of the true payload in the paper's "
                  "setup (ASMC without offsets, every path)",
        reproduced=(hits == len(pairs)) if pairs else None,
        measured=f"{hits} of {len(pairs)} final estimates within {pct}.",
        details=tuple(details),
        context="(The excitation u r is weak, so the estimate needs the sliding variable to be small, spec §5.3 "
                "caveat: where tracking has not converged the estimate follows the tracking error.)",
    )


def verdict_chattering(cases: Mapping[str, tuple[float, float, float]]) -> Verdict:
    """``cases``: run label -> mean chattering index (N/s) of (SMC-sgn, SMC-sat, ASMC)."""
    ratios, details = [], []
    for label, (sgn, sat, asmc) in cases.items():
        r_sat, r_asmc = sgn / max(sat, 1e-300), sgn / max(asmc, 1e-300)
        ratios += [r_sat, r_asmc]
        details.append(f"{label}: chattering sgn {sgn:.3g}, sat {sat:.3g}, ASMC {asmc:.3g} N/s "
                       f"(sgn/sat = {r_sat:.3g}, sgn/ASMC = {r_asmc:.3g})")
    measured = (f"sgn/sat and sgn/ASMC ratios between {min(ratios):.3g} and {max(ratios):.3g} over {len(cases)} "
                "cases." if ratios else "no cases.")
    return Verdict(
        claim="sat (and ASMC) removes the chattering of sgn",
        criterion=f"reproduced iff chattering(sgn) / chattering(sat) and chattering(sgn) / chattering(ASMC) are "
                  f">= {CHATTERING_MIN_RATIO:g} in every path x gains x offsets case",
        reproduced=(min(ratios) >= CHATTERING_MIN_RATIO) if ratios else None,
        measured=measured,
        details=tuple(details),
        context="(Once s reaches zero the sgn law switches +-K M every step; SMC-sat has no adaptation, so "
                "comparing its column with ASMC's shows whether the boundary layer or the adaptation smooths tau.)",
    )


def verdict_consensus(circle_lags: Sequence[float], spreads: Sequence[float]) -> Verdict:
    """``circle_lags``: final theta_0 - theta_i of every AUV of every circle run; ``spreads``: final
    max - min of the followers' theta_i of every run."""
    tol = CONSENSUS_LAG_TOLERANCE * CONSENSUS_LAG_SPEC
    lag_ok = bool(len(circle_lags)) and all(abs(x - CONSENSUS_LAG_SPEC) <= tol for x in circle_lags)
    spread_ok = bool(len(spreads)) and max(spreads) <= CONSENSUS_SPREAD_MAX
    measured = (f"circle lags in [{min(circle_lags):.4f}, {max(circle_lags):.4f}] over {len(circle_lags)} AUV-runs, "
                f"max final spread {max(spreads):.2e}." if len(circle_lags) and len(spreads) else "no circle runs.")
    return Verdict(
        claim="Followers reach consensus (with the tanh boundary layer's steady lag)",
        criterion=(f"reproduced iff on the circle every final lag theta_0 - theta_i is within "
                   f"{CONSENSUS_LAG_TOLERANCE:.0%} of the spec's xi* = {CONSENSUS_LAG_SPEC} (spec §3.4) and in every "
                   f"run the followers' final spread is <= {CONSENSUS_SPREAD_MAX:g}").replace("%", " %"),
        reproduced=(lag_ok and spread_ok) if len(circle_lags) and len(spreads) else None,
        measured=measured,
        context="(The ideal sgn consensus law would give zero lag; consensus does not depend on the controller: "
                "the env integrates it.)",
    )


def _t_conv_1m(m: dict) -> list[float]:
    return [r["t_conv_1m"] for r in m["per_auv"]]


def _chattering_mean(m: dict) -> float:
    return float(np.mean([r["chattering"] for r in m["per_auv"]]))


def _estimates(m: dict) -> list[tuple[float, float]]:
    return [(r["estimate_final"], r["payload_true"]) for r in m["per_auv"] if "estimate_final" in r]


def smc_passivity_times(results: dict[str, dict], preset: str) -> dict[str, tuple[list[float], list[float]]]:
    """Path label -> (passivity, SMC-sgn without offsets) t_conv(1 m) per AUV, for one gain preset."""
    out = {}
    for scen in PATHS:
        p, s = _get(results, "passivity", scen, preset, "paper"), _get(results, "smc_sgn", scen, preset, "none")
        if p and s:
            out[PATH_LABEL[scen]] = (_t_conv_1m(p), _t_conv_1m(s))
    return out


def payload_estimates(results: dict[str, dict], preset: str, form: str) -> dict[str, list[tuple[float, float]]]:
    """Run label -> (final estimate, truth) per AUV of the ASMC runs of one preset and formation."""
    out = {}
    for scen in PATHS:
        m = _get(results, "asmc", scen, preset, form)
        if m and _estimates(m):
            out[f"{PATH_LABEL[scen]}, offsets {form}"] = _estimates(m)
    return out


def chattering_cases(results: dict[str, dict]) -> dict[str, tuple[float, float, float]]:
    """Run label -> mean chattering of (SMC-sgn, SMC-sat, ASMC) for every path x preset x formation."""
    out = {}
    for scen in PATHS:
        for preset in PRESETS:
            for form in ("none", "paper"):
                runs = [_get(results, c, scen, preset, form) for c in ("smc_sgn", "smc_sat", "asmc")]
                if all(runs):
                    out[f"{PATH_LABEL[scen]}, {preset}, offsets {form}"] = tuple(_chattering_mean(m) for m in runs)
    return out


def all_verdicts(results: dict[str, dict], horizon: float = 1800.0) -> list[Verdict]:
    """The claims, in report order, judged on the runs in ``results``."""
    out = [verdict_smc_faster(smc_passivity_times(results, p), p, horizon) for p in PRESETS]
    out += [verdict_payload(payload_estimates(results, p, "none"), p, payload_estimates(results, p, "paper"))
            for p in PRESETS]
    out.append(verdict_chattering(chattering_cases(results)))
    lags = [r["theta_lag_final"] for m in results.values() if m["scenario"] == "paper_circle" for r in m["per_auv"]]
    out.append(verdict_consensus(lags, [m["theta_spread_final"] for m in results.values()]))
    return out


def verdicts(results: dict[str, dict], horizon: float = 1800.0) -> list[str]:
    """The report's claims section: numbered verdicts with their criteria, then the fixed context."""
    lines = []
    for i, v in enumerate(all_verdicts(results, horizon), start=1):
        lines += format_verdict(i, v)
    lines += [
        "",
        "Context (not part of any criterion): with the printed gains the SMC reaching time from a 100 m error is "
        "(1/w) ln(1 + w|s0|/k) ≈ 2650 s > 1800 s (spec §5.2). The paper's comparison is also uneven: passivity "
        "must reach 100-150 m offsets (circle radii 200/250 m, speeds 2-2.5 m/s) while SMC tracks the path point "
        "itself.",
    ]
    return lines


# -------------------------------------------------------------------------------------------------- figures
def _npz(out: Path, spec: RunSpec):
    p = out / "runs" / f"{spec.run_id}.npz"
    return np.load(p) if p.exists() else None


def make_figures(out: Path, horizon: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
    # trajectories
    for scen, fname in (
        ("paper_circle", "trajectories_circle.png"),
        ("paper_sinusoid_sin", "trajectories_sinusoid_sin.png"),
    ):
        cases = [("passivity", "paper", "paper"), ("passivity", "tuned", "paper"), ("smc_sgn", "tuned", "none"),
                 ("asmc", "tuned", "paper")]
        fig, axes = plt.subplots(1, 4, figsize=(14, 3.8))
        for ax, (ctrl, preset, form) in zip(axes, cases, strict=True):
            d = _npz(out, RunSpec(ctrl, scen, preset, form, horizon))
            if d is None:
                continue
            for i in range(d["eta"].shape[1]):
                ax.plot(d["eta"][:, i, 0], d["eta"][:, i, 1], color=colors[i], lw=1, label=f"AUV{i + 1}")
                ax.plot(d["eta_d"][:, i, 0], d["eta_d"][:, i, 1], color=colors[i], lw=0.6, ls="--")
                ax.plot(d["eta"][0, i, 0], d["eta"][0, i, 1], "o", color=colors[i], ms=4)
            ax.set_title(f"{ctrl} {preset}, offsets {form}", fontsize=9)
            ax.set_aspect("equal", "datalim")
            ax.set_xlabel("x (m)")
        axes[0].set_ylabel("y (m)")
        axes[0].legend(fontsize=7)
        _save_figure(fig, out / fname, f"Formation trajectories, {PATH_LABEL[scen]} (solid: AUV, dashed: its target)")
    # tracking errors
    cases = [("passivity", "paper"), ("smc_sgn", "none"), ("smc_sat", "none"), ("asmc", "none")]
    fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
    for row, preset in enumerate(PRESETS):
        for col, (ctrl, form) in enumerate(cases):
            ax = axes[row, col]
            d = _npz(out, RunSpec(ctrl, "paper_circle", preset, form, horizon))
            if d is None:
                continue
            for i in range(d["pos_error"].shape[1]):
                ax.semilogy(d["t"], np.maximum(d["pos_error"][:, i], 1e-4), color=colors[i], lw=1, label=f"AUV{i + 1}")
            ax.axhline(1.0, color="k", lw=0.5, ls=":")
            ax.set_title(f"{ctrl}, {preset} gains", fontsize=9)
            ax.set_ylim(1e-4, 1e3)
            if row == 1:
                ax.set_xlabel("t (s)")
        axes[row, 0].set_ylabel("position error (m)")
    axes[0, 0].legend(fontsize=7)
    _save_figure(fig, out / "tracking_errors.png", "Tracking error on the circle (dotted: 1 m tolerance)")
    # heading errors
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.2), sharey=True)
    for ax, (ctrl, form) in zip(axes, cases, strict=True):
        d = _npz(out, RunSpec(ctrl, "paper_circle", "tuned", form, horizon))
        if d is None:
            continue
        for i in range(d["heading_error"].shape[1]):
            ax.plot(d["t"], np.degrees(d["heading_error"][:, i]), color=colors[i], lw=1, label=f"AUV{i + 1}")
        ax.set_title(f"{ctrl}, tuned", fontsize=9)
        ax.set_xlabel("t (s)")
    axes[0].set_ylabel("heading error (deg)")
    axes[0].legend(fontsize=7)
    _save_figure(fig, out / "heading_errors.png", "Heading error on the circle, tuned gains")
    # control chattering zoom: yaw moment of AUV1, circle, tuned, no offsets, 1000-1010 s
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
    for ax, axis_i, lab in zip(axes, range(3), ("X (N)", "Y (N)", "N (N m)"), strict=True):
        for ctrl, col in (("smc_sgn", "tab:red"), ("smc_sat", "tab:blue"), ("asmc", "tab:green")):
            d = _npz(out, RunSpec(ctrl, "paper_circle", "paper", "none", horizon))
            if d is None:
                continue
            t = d["t_full"]
            w = (t >= 1000) & (t <= 1010)
            ax.step(t[w], d["tau"][w, 0, axis_i], where="post", color=col, lw=1, label=ctrl)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(lab)
    axes[0].legend(fontsize=7)
    _save_figure(
        fig, out / "control_chattering.png",
        "Control force of AUV1, circle, printed gains, 1000-1010 s: sgn chatters every step, sat does not",
    )
    # control forces over the whole run
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
    d = _npz(out, RunSpec("asmc", "paper_circle", "tuned", "none", horizon))
    if d is not None:
        t = d["t_full"]
        for ax, axis_i, lab in zip(axes, range(3), ("X (N)", "Y (N)", "N (N m)"), strict=True):
            for i in range(d["tau"].shape[1]):
                ax.plot(t, d["tau"][:, i, axis_i], color=colors[i], lw=0.8, label=f"AUV{i + 1}")
            ax.set_xlabel("t (s)")
            ax.set_ylabel(lab)
            ax.set_yscale("symlog", linthresh=10)
        axes[0].legend(fontsize=7)
        _save_figure(fig, out / "control_forces.png", "ASMC (tuned, circle) control forces")
    else:
        plt.close(fig)
    # payload estimate
    fig, axes = plt.subplots(2, 3, figsize=(13, 5.5), sharex=True)
    for row, preset in enumerate(PRESETS):
        for col, scen in enumerate(PATHS):
            ax = axes[row, col]
            d = _npz(out, RunSpec("asmc", scen, preset, "none", horizon))
            if d is None:
                continue
            for i in range(d["estimate"].shape[1]):
                ax.plot(d["t"], d["estimate"][:, i], color=colors[i], lw=1, label=f"AUV{i + 1} estimate")
                ax.plot(d["t"], d["payload"][:, i], color=colors[i], lw=0.8, ls="--")
            ax.set_title(f"{PATH_LABEL[scen]}, {preset} gains", fontsize=9)
            ax.set_ylim(-210, 210)
            if row == 1:
                ax.set_xlabel("t (s)")
        axes[row, 0].set_ylabel("payload (kg)")
    axes[0, 0].legend(fontsize=7)
    _save_figure(
        fig, out / "payload_estimate.png",
        "ASMC payload estimate (solid) vs truth (dashed), no offsets; projection [-200, 200] kg",
    )



def _save_figure(fig, path: Path, title: str) -> None:
    """Title, lay out, write (80 dpi) and release a figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_tables(results: dict[str, dict], out: Path) -> None:
    rows = []
    for m in results.values():
        for r in m["per_auv"]:
            rows.append({"run_id": m["run_id"], "controller": m["controller"], "scenario": m["scenario"],
                         "preset": m["preset"], "formation": m["formation"], **r})
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in rows[0], k))
    keys = list(rows[0].keys()) + [k for k in keys if k not in rows[0]]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    (out / "results.json").write_text(json.dumps(_clean_json(list(results.values())), indent=1))


# -------------------------------------------------------------------------------------------------- main
PROG = "auv-formation reproduce"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The flags, checked (``UserError``: one line, exit 2) before any run starts."""
    ap = ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="outputs/reproduction", help="output folder (default outputs/reproduction)")
    ap.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--horizon", type=float, default=1800.0, help="simulated seconds (default 1800, the paper's)")
    ap.add_argument("--quick", action="store_true", help="short 120 s horizon, circle only (smoke test)")
    ap.add_argument("--no-pd", action="store_true", help="skip the PD/LOS reference runs")
    ap.add_argument("--force", action="store_true", help="rerun even if a run's JSON already exists")
    ap.add_argument("--docs", default=None, help="also copy report.md and a few figures to this folder")
    args = ap.parse_args(argv)
    if args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    if not (math.isfinite(args.horizon) and args.horizon > 0):
        raise UserError(f"--horizon must be a positive number of seconds, got {args.horizon}")
    check_writable_dir("--out", args.out)
    if args.docs:
        check_writable_dir("--docs", args.docs)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auv-formation reproduce``: 0, or 2 with one line on stderr for a user error."""
    return run_cli(PROG, _main, argv)


def _main(argv: list[str]) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    horizon = 120.0 if args.quick else args.horizon
    specs = all_specs(horizon, include_pd=not args.no_pd)
    if args.quick:
        specs = [s for s in specs if s.scenario == "paper_circle"]
    todo = [s for s in specs if args.force or not (out / "runs" / f"{s.run_id}.json").exists()]
    t0 = time.perf_counter()
    print(f"{len(specs)} runs, {len(specs) - len(todo)} already done, {len(todo)} to run on {args.workers} workers")
    if todo:
        from tqdm import tqdm

        jobs = [(s, str(out)) for s in todo]
        if args.workers > 1:
            with Pool(args.workers) as pool:
                for _ in tqdm(pool.imap_unordered(run_one, jobs), total=len(jobs), desc="reproduce"):
                    pass
        else:
            for job in tqdm(jobs, desc="reproduce"):
                run_one(job)
    results = {s.run_id: _load(out / "runs" / f"{s.run_id}.json") for s in specs}
    wall = time.perf_counter() - t0
    sim_wall = sum(m.get("wall_s", 0.0) for m in results.values())
    make_figures(out, horizon)
    write_tables(results, out)
    report = build_report(results, out, wall, horizon)
    report += f"\nSimulation CPU time summed over runs: {sim_wall:.0f} s; this invocation's wall time: {wall:.0f} s.\n"
    (out / "report.md").write_text(report)
    (out / "verdicts.json").write_text(json.dumps([v.to_json() for v in all_verdicts(results, horizon)], indent=1))
    if args.docs:
        docs = Path(args.docs)
        docs.mkdir(parents=True, exist_ok=True)
        shutil.copy(out / "report.md", docs / "report.md")
        for f in FIGURES_FOR_DOCS:
            if (out / f).exists():
                shutil.copy(out / f, docs / f)
    print(f"report: {out / 'report.md'} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
