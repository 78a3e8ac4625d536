"""The paper reproduction's verdicts are computed from the numbers by their stated criteria.

Synthetic numbers go into the verdict functions of ``scripts/reproduce_paper.py`` (no simulation): each
verdict is shown to flip when its numbers cross the criterion, and the report prints the criterion beside
the verdict.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_reproduce():
    name = "reproduce_paper_under_test"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / "reproduce_paper.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up while the class is created
        spec.loader.exec_module(module)
    return sys.modules[name]


rp = _load_reproduce()
INF = math.inf


# --------------------------------------------------------------------------------------- claim 1


def smc_times(smc_circle: float) -> dict:
    """Three paths; SMC is faster on the two sinusoids; the circle's SMC time is the knob."""
    return {
        "circle": ([250.0, 260.0, 255.0], [smc_circle] * 3),
        "sinusoid (cos, printed)": ([300.0, 300.0, 300.0], [200.0, 210.0, 190.0]),
        "sinusoid (sin)": ([300.0, 300.0, 300.0], [INF, 150.0, 100.0]),  # median 150 s
    }


def test_smc_faster_needs_two_of_three_paths():
    times = smc_times(400.0)
    assert rp.verdict_smc_faster(times, "tuned").reproduced is True  # 2 of 3
    times["sinusoid (cos, printed)"] = ([300.0] * 3, [INF, INF, 100.0])  # median inf: not faster
    v = rp.verdict_smc_faster(times, "tuned")
    assert v.reproduced is False and v.word == "not reproduced"
    assert ">= 2 of 3 paths" in v.criterion and "1 of 3" in v.measured
    times = smc_times(100.0)
    times["sinusoid (cos, printed)"] = ([300.0] * 3, [INF, INF, 100.0])
    assert rp.verdict_smc_faster(times, "tuned").reproduced is True  # the circle now counts


def test_smc_faster_never_converging_is_not_faster():
    times = {p: ([INF] * 3, [INF] * 3) for p in ("circle", "sinusoid (cos, printed)", "sinusoid (sin)")}
    v = rp.verdict_smc_faster(times, "paper")
    assert v.reproduced is False
    assert "printed gains" in v.claim
    assert all("> 1800 s" in d for d in v.details)


# --------------------------------------------------------------------------------------- claim 2


def test_payload_within_ten_percent_flips():
    estimates = {"circle, offsets none": [(20.5, 20.0), (29.0, 30.0), (50.0, 50.0)]}
    assert rp.verdict_payload(estimates, "tuned").reproduced is True
    estimates["circle, offsets none"][1] = (26.9, 30.0)  # 10.3 % off
    v = rp.verdict_payload(estimates, "tuned")
    assert v.reproduced is False and "2 of 3" in v.measured and "10 %" in v.criterion
    estimates["circle, offsets none"][1] = (27.0, 30.0)  # exactly 10 %: within
    assert rp.verdict_payload(estimates, "tuned").reproduced is True


def test_payload_reported_runs_do_not_decide():
    judged = {"circle, offsets none": [(20.0, 20.0)]}
    extra = {"circle, offsets paper": [(-200.0, 20.0)]}
    v = rp.verdict_payload(judged, "tuned", extra)
    assert v.reproduced is True
    assert any("NOT within" in d and "not part of the criterion" in d for d in v.details)


def test_payload_nan_estimate_is_a_miss():
    assert rp.verdict_payload({"x": [(math.nan, 20.0)]}, "tuned").reproduced is False


# --------------------------------------------------------------------------------------- claim 3


def test_chattering_ratio_threshold_flips():
    cases = {"circle, paper, offsets none": (108.0, 0.5, 0.6), "circle, tuned, offsets none": (2000.0, 1e-5, 2e-5)}
    assert rp.verdict_chattering(cases).reproduced is True
    cases["circle, paper, offsets none"] = (108.0, 1.08, 0.6)  # sgn/sat = 100: still enough
    assert rp.verdict_chattering(cases).reproduced is True
    cases["circle, paper, offsets none"] = (108.0, 1.1, 0.6)  # sgn/sat = 98
    v = rp.verdict_chattering(cases)
    assert v.reproduced is False and ">= 100" in v.criterion and "98.2" in v.measured


# --------------------------------------------------------------------------------------- claim 4


def test_consensus_lag_and_spread_flip():
    lags = [0.2655] * 6
    assert rp.verdict_consensus(lags, [0.0, 1e-9]).reproduced is True
    assert rp.verdict_consensus([*lags, 0.2655 * 1.04], [0.0]).reproduced is True
    assert rp.verdict_consensus([*lags, 0.2655 * 1.06], [0.0]).reproduced is False
    v = rp.verdict_consensus(lags, [0.0, 2e-3])
    assert v.reproduced is False and "0.2655" in v.criterion and "5 %" in v.criterion


@pytest.mark.parametrize("verdict", [
    lambda: rp.verdict_smc_faster({}, "tuned"), lambda: rp.verdict_payload({}, "tuned"),
    lambda: rp.verdict_chattering({}), lambda: rp.verdict_consensus([], []),
])
def test_no_runs_is_not_evaluated(verdict):
    v = verdict()
    assert v.reproduced is None and v.word.startswith("not evaluated")


# --------------------------------------------------------------------------------------- the report


def _row(i: int, t_conv: float, chattering: float, lag: float, estimate: float | None, payload: float) -> dict:
    row = {"auv": i + 1, "e0": 50.0, "t_conv_1m": t_conv, "t_conv_5pct": None, "e_final": 0.1, "peak_X": 1.0,
           "peak_Y": 1.0, "peak_N": 1.0, "chat_X": chattering, "chat_Y": 0.0, "chat_N": 0.0,
           "chattering": chattering, "theta_lag_final": lag}
    if estimate is not None:
        row.update(estimate_final=estimate, payload_true=payload, estimate_error_pct=None)
    return row


def synthetic_results(smc_t: float = 100.0, sat_chattering: float = 0.1, lag: float = 0.2655,
                      estimate: float = 30.0) -> dict[str, dict]:
    """Metrics of every reproduction run, shaped as ``metrics()`` returns them, from a few knobs:
    passivity converges in 200 s; SMC-sgn in ``smc_t``; sgn chatters at 100 N/s; every AUV carries 30 kg."""
    out = {}
    for spec in rp.all_specs():
        t = smc_t if spec.controller.startswith("smc") else 200.0
        chat = {"smc_sgn": 100.0, "smc_sat": sat_chattering}.get(spec.controller, 0.1)
        est = estimate if spec.controller == "asmc" else None
        out[spec.run_id] = {
            "run_id": spec.run_id, "controller": spec.controller, "scenario": spec.scenario,
            "preset": spec.preset, "formation": spec.formation, "horizon": 1800.0,
            "per_auv": [_row(i, t, chat, lag, est, 30.0) for i in range(3)],
            "theta_spread_final": 0.0, "theta_spread_max_2nd_half": 0.0, "finite": True,
        }
    return out


def _claims(report: str) -> list[str]:
    section = report.split("## Claims", 1)[1].split("## Figures", 1)[0]
    return [line for line in section.splitlines() if line[:2].rstrip(".").isdigit()]


def test_report_prints_each_verdict_with_its_criterion(tmp_path):
    claims = _claims(rp.build_report(synthetic_results(), tmp_path, wall=1.0, horizon=1800.0))
    assert len(claims) == 6
    for line in claims:
        assert "**: **reproduced**. Criterion: reproduced iff" in line, line
        assert "Measured:" in line


@pytest.mark.parametrize(("knob", "flipped"), [
    ({"smc_t": 300.0}, ["SMC converges faster than passivity (printed gains)",
                        "SMC converges faster than passivity (tuned gains)"]),
    ({"estimate": 34.0}, ["ASMC estimates the payload (printed gains)", "ASMC estimates the payload (tuned gains)"]),
    ({"sat_chattering": 2.0}, ["sat (and ASMC) removes the chattering of sgn"]),
    ({"lag": 0.30}, ["Followers reach consensus"]),
])
def test_report_verdict_flips_with_its_numbers(tmp_path, knob, flipped):
    before = rp.all_verdicts(synthetic_results())
    after = rp.all_verdicts(synthetic_results(**knob))
    assert all(v.reproduced for v in before)
    changed = [a.claim for a, b in zip(after, before, strict=True) if a.reproduced != b.reproduced]
    assert changed == [v.claim for v in after if v.claim.startswith(tuple(flipped))]
    assert len(changed) == len(flipped) and all(not v.reproduced for v in after if v.claim in changed)
    report = rp.build_report(synthetic_results(**knob), tmp_path, wall=1.0, horizon=1800.0)
    flipped_lines = [line for line in _claims(report) if "**not reproduced**" in line]
    assert len(flipped_lines) == len(flipped)
    assert all("Criterion: reproduced iff" in line for line in flipped_lines)


def test_verdicts_json_shape():
    data = [v.to_json() for v in rp.all_verdicts(synthetic_results(smc_t=300.0))]
    assert {d["verdict"] for d in data} == {"reproduced", "not reproduced"}
    assert all(set(d) == {"claim", "criterion", "reproduced", "verdict", "measured"} for d in data)
