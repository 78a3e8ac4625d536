"""Smoke tests of the benchmark scripts (``auv-formation benchmark [--train]``), run in-process at tiny sizes.

No timing assertions: every row must either carry finite positive measurements or say why it is missing,
and a peer that cannot be imported must give a loud ``missing`` row and a stderr line, never silence.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import re
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from auv_formation_env.scripts import _bench, benchmark, benchmark_train

QUICK_BATCHES = (64, 128)  # the quick scale table has these B too, at N = 3 and 10
QUICK_AGENTS = (3, 10)
THROUGHPUT_FIELDS = ("steps_per_s", "agent_steps_per_s", "us_per_agent_step")
MPE2_MODULES = ("mpe2", "mpe2.simple_spread_v4", "mpe2.simple_spread_v3")


def _run(main: Any, argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _block_imports(monkeypatch: pytest.MonkeyPatch, *modules: str) -> None:
    """Make ``import <module>`` raise ImportError (as if the package were not installed)."""
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)


def _positive_finite(row: dict[str, Any], keys: tuple[str, ...]) -> None:
    for key in keys:
        value = row[key]
        assert isinstance(value, float | int) and math.isfinite(value) and value > 0, (row["case"], key, value)


def _check_row(row: dict[str, Any], keys: tuple[str, ...]) -> None:
    """Either a non-empty ``missing`` reason and no measurements, or finite positive ``keys``."""
    if "missing" in row:
        assert isinstance(row["missing"], str) and row["missing"].strip(), row
        assert not any(k in row for k in keys), row
    else:
        _positive_finite(row, keys)


def _rows(result: dict[str, Any], group: str) -> list[dict[str, Any]]:
    return [r for r in result["rows"] if r["group"] == group]


@pytest.fixture(scope="module")
def env_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str, str, Path]:
    out = tmp_path_factory.mktemp("bench") / "nested" / "benchmark.json"
    with pytest.MonkeyPatch.context() as mp:  # the start-up probes run the core uncompiled: no 30 s cold compile
        mp.setitem(benchmark.PROBE_ENV, "NUMBA_DISABLE_JIT", "1")
        code, stdout, stderr = _run(benchmark.main, ["--quick", "--repeats", "1", "--steps", "3", "--out", str(out)])
    assert code == 0
    return json.loads(out.read_text()), stdout, stderr, out


@pytest.fixture(scope="module")
def train_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str]:
    out = tmp_path_factory.mktemp("bench_train") / "train.json"
    code, stdout, _ = _run(benchmark.main, ["--train", "--quick", "--out", str(out)])
    assert code == 0
    return json.loads(out.read_text()), stdout


# ------------------------------------------------------------------------------------------ env benchmark


def test_env_benchmark_has_every_row(env_run) -> None:
    result, _, _, _ = env_run
    threads = result["plan"]["threads"]
    assert threads == [t for t in benchmark.THREAD_COUNTS if t <= benchmark.available_threads()[-1]]
    parallel = {(r["side"], r["n_agents"]) for r in _rows(result, "parallel")}
    assert parallel == {("ours", 3), ("mpe2", 3), ("ours", 10), ("mpe2", 10)}
    batched = {(r["side"], r.get("scenario"), r["batch"], r["threads_requested"]) for r in _rows(result, "batched")}
    expected = {(side, scenario, b, t) for b in QUICK_BATCHES for t in threads
                for side, scenario in (("ours", None), ("core", None), ("floor", None), ("vmas", "simple_spread"),
                                       ("vmas", "navigation"))}
    assert batched == expected
    assert [r["n_agents"] for r in _rows(result, "split")] == [3]
    single = {(r["side"], r["n_agents"]) for r in _rows(result, "single")}
    assert single == {(side, n) for side in ("ours", "floor") for n in QUICK_AGENTS}
    scale = {(r["side"], r["batch"], r["n_agents"]) for r in _rows(result, "scale")}
    assert scale == {(side, b, n) for side in ("ours", "floor") for b in QUICK_BATCHES for n in QUICK_AGENTS}
    startup = _rows(result, "startup")
    assert [r["case"].split(" (")[0] for r in startup][0] == "import auv_formation_env"
    assert sorted(r["start"] for r in startup[1:]) == ["cold", "warm"]
    sparse = {(r["batch"], r.get("copy"), r["n_agents"]) for r in _rows(result, "sparse_fleet")}
    assert sparse == {(b, c, n) for b, c in ((1, None), (benchmark.SPARSE_FLEET_BATCH, True),
                                             (benchmark.SPARSE_FLEET_BATCH, False)) for n in QUICK_AGENTS}
    assert len(result["rows"]) == 4 + 5 * len(QUICK_BATCHES) * len(threads) + 1 + 2 * len(QUICK_AGENTS) \
        + 2 * len(QUICK_BATCHES) * len(QUICK_AGENTS) + 3 * len(QUICK_AGENTS) + 3


def test_env_benchmark_rows_are_finite_positive_or_missing(env_run) -> None:
    result, _, _, _ = env_run
    for row in _rows(result, "parallel") + _rows(result, "batched") + _rows(result, "single") + _rows(result, "scale") \
            + _rows(result, "sparse_fleet"):
        _check_row(row, THROUGHPUT_FIELDS)
        if "missing" not in row:
            agents = row["n_agents"] * row.get("batch", 1)
            assert row["agent_steps_per_s"] == pytest.approx(agents * row["steps_per_s"])
            assert row["us_per_agent_step"] == pytest.approx(1e6 / row["agent_steps_per_s"])
            repeats = result["plan"]["scale_repeats" if row["group"] in ("single", "scale", "sparse_fleet")
                                     else "repeats"]
            assert len(row["repeats_us_per_agent_step"]) == repeats
            assert row["steps_per_loop"] == 3 and result["plan"]["window_s"] == 0  # --steps 3 alone: exact
    for row in _rows(result, "split"):
        _check_row(row, ("core_us_per_step", "full_us_per_step", "least_env_us_per_step", *THROUGHPUT_FIELDS))
        if "missing" not in row:
            assert row["layer_us_per_step"] == pytest.approx(row["full_us_per_step"] - row["core_us_per_step"])
            assert row["dicts_us_per_step"] > 0
            assert row["dicts_share"] == pytest.approx(row["dicts_us_per_step"] / row["full_us_per_step"])
            assert row["layer_over_floor"] == pytest.approx(row["layer_us_per_step"] / row["floor_us_per_step"])
            assert row["dicts_over_floor"] == pytest.approx(row["dicts_us_per_step"] / row["floor_us_per_step"])
            assert row["layer_over_five_dicts"] == pytest.approx(row["layer_us_per_step"]
                                                                 / row["five_dicts_us_per_step"])
            # the floor is the least env's step minus the core's, as the layer is env.step's minus the core's (over
            # 3 steps a difference of any sign)
            assert row["floor_us_per_step"] == pytest.approx(row["least_env_us_per_step"] - row["core_us_per_step"])
            for part in ("core", "actions", "dicts", "infos", "least_env", "five_dicts", "full"):
                assert row[f"{part}_us_per_step"] > 0
            assert row["rounds"] == result["plan"]["split_rounds"] == 3  # --quick
            for part in ("core", "actions", "dicts", "infos", "least_env", "five_dicts", "full"):
                assert row[f"median_round_{part}_us_per_step"] >= row[f"{part}_us_per_step"]  # a round's fastest
                assert row["steps_per_round"][part] == 3  # --steps 3 alone: exact
            assert row["actions_us_per_step"] > 0
            assert row["rest_us_per_step"] == pytest.approx(row["layer_us_per_step"] - row["actions_us_per_step"]
                                                            - row["dicts_us_per_step"])
    for row in _rows(result, "startup"):
        _check_row(row, ("seconds",))
    for row in _rows(result, "startup")[1:]:
        assert row["seconds"] >= row["first_step_s"] > 0 and row["import_s"] > 0
        assert row["compiler"] in ("numba JIT disabled", "numba not loaded")  # PROBE_ENV reached the subprocess
        assert len(row["repeats_s"]) == (1 if row["start"] == "cold" else result["plan"]["startup_repeats"])


def test_every_row_ran_on_the_threads_it_says(env_run) -> None:
    """Each batched comparison runs both sides on the same count, read back after its loops; the single env
    and its plant floor on one thread; the scale table on all of the plan's threads."""
    result, stdout, _, _ = env_run
    for row in _rows(result, "batched"):
        if "missing" in row:
            continue
        pool = "torch" if row["side"] == "vmas" else "numba"
        assert row["threads"][pool] == row["threads_requested"], row
        assert f"| {pool} {row['threads_requested']} |" in stdout
    for row in _rows(result, "single"):
        assert row["threads"]["numba"] == row["threads_requested"] == 1, row
    for row in _rows(result, "scale"):
        assert row["threads"]["numba"] == row["threads_requested"] == max(result["plan"]["threads"]), row
    for row in _rows(result, "sparse_fleet"):  # the single env on one thread, the vector env on all
        assert row["threads"]["numba"] == row["threads_requested"] == (
            1 if row["batch"] == 1 else max(result["plan"]["threads"])), row
    for row in _rows(result, "parallel"):
        if row["side"] == "ours":
            assert row["threads"]["numba"] == 1
    assert "| numpy, single-threaded |" in stdout or all("missing" in r for r in _rows(result, "parallel")
                                                         if r["side"] == "mpe2")


def test_env_benchmark_records_which_peer_versions_ran(env_run) -> None:
    result, stdout, _, _ = env_run
    for row in _rows(result, "parallel"):
        if row["side"] == "mpe2" and "missing" not in row:
            assert re.search(r"mpe2 \S+ simple_spread_v[34]$", row["impl"]), row["impl"]
            assert row["impl"] in stdout
    for row in _rows(result, "batched"):
        if row["side"] == "vmas" and "missing" not in row:
            assert row["impl"].startswith("vmas ")
    assert set(result["peers"]) == {"mpe2", "vmas"}


def test_env_benchmark_ratios_and_markdown(env_run) -> None:
    result, stdout, _, out = env_run
    threads = result["plan"]["threads"]
    # parallel N=3, 10; per B and thread count: 2 VMAS scenarios, the core without infos against simple_spread
    # and the plant floor (no 5M target at the quick sizes); no N=256 at the quick sizes, but the sparse fleet's
    # N=10 / N=3 (single, batched with and without copy; no target); the layer over its floor
    assert len(result["ratios"]) == 2 + 4 * len(QUICK_BATCHES) * len(threads) + 3 + 1
    sparse = [e for e in result["ratios"] if e["comparison"].startswith("ring, consensus_substeps=degree")]
    assert [e["target"] for e in sparse] == [None] * 3 and all(e["at_most"] for e in sparse)
    for entry in result["ratios"][:-1]:  # the last, the layer over its floor, is a difference over 3 steps: any sign
        if "missing" not in entry:
            _positive_finite({"case": entry["comparison"], **entry}, ("ratio",))
    ours3 = benchmark._find(result["rows"], group="parallel", side="ours", n_agents=3)
    mpe3 = benchmark._find(result["rows"], group="parallel", side="mpe2", n_agents=3)
    if "missing" not in mpe3:
        assert result["ratios"][0]["ratio"] == pytest.approx(ours3["agent_steps_per_s"] / mpe3["agent_steps_per_s"])
        assert result["ratios"][0]["target"] == 20.0
    for row in result["rows"]:  # the scale table's cells are B x N, the single env's floor a column of its line
        if row["group"] != "scale" and (row["group"], row["side"]) != ("single", "floor"):
            assert row["case"] in stdout
    split = _rows(result, "split")[0]
    verdict = "no" if split["dicts_share"] >= benchmark.DICTS_SHARE_LIMIT else "yes"
    assert f"per-agent dicts (`env._agent_dicts`), N=3 | {split['dicts_us_per_step']:,.2f} |" in stdout
    assert f"issue 9: under 50 % of the step: {verdict} |" in stdout
    met = "yes" if split["layer_over_floor"] <= 1.5 else "no"
    assert f"{split['layer_over_floor']:.2f}x its floor; issue 24: at most 1.5x: {met} |" in stdout
    layer = result["ratios"][-1]
    assert layer["at_most"] and layer["ratio"] == split["layer_over_floor"] and layer["meets_target"] == (met == "yes")
    for when in ("start", "end"):
        load = result["load"][when]
        assert len(load["loadavg"]) == 3 and load["cpus"] == result["machine"]["cpus"]
        assert f"machine load at {when}: {_bench.format_load(load)}" in stdout
    # throughput, split, scale, single env, sparse fleet, start-up, ratio tables
    assert len(re.findall(r"^\| --- \|", stdout, flags=re.M)) == 7
    assert [p.name for p in out.parent.iterdir()] == ["benchmark.json"]  # no temporary file left behind


def test_scale_table_cells_and_their_plant_floor(env_run) -> None:
    result, stdout, _, _ = env_run
    cells = _rows(result, "scale")
    header = next(line for line in stdout.splitlines() if line.startswith("| agent-steps/s (step / plant floor)"))
    assert header.endswith(" | ".join(f"B={b}" for b in QUICK_BATCHES) + " |")
    for n in QUICK_AGENTS:
        line = next(x for x in stdout.splitlines() if x.startswith(f"| N={n} |"))
        for b in QUICK_BATCHES:
            ours = benchmark._find(cells, side="ours", batch=b, n_agents=n)
            floor = benchmark._find(cells, side="floor", batch=b, n_agents=n)
            distance = ours["us_per_agent_step"] / floor["us_per_agent_step"]
            assert f"{_bench.fmt(ours['agent_steps_per_s'])} ({distance:.1f}x)" in line
            assert ours["interleaved_with"] == [ours["case"], floor["case"]]
    for n in QUICK_AGENTS:
        ours = benchmark._find(_rows(result, "single"), side="ours", n_agents=n)
        assert f"| single env (parallel API) N={n} | {_bench.fmt(ours['us_per_agent_step'] * n, 1)} |" in stdout


def _fake_rows(plan: benchmark.Plan, rate: float) -> list[dict[str, Any]]:
    """Rows of the cases of ``plan`` with known ratios: ours at ``rate`` agent-steps/s, the peers at 1, the plant
    floor at twice our rate; per agent-step N = 256 costs 3x N = 10 (the cell B=256 N=256 skipped); the split's
    layer costs 3x its floor."""
    rows: list[dict[str, Any]] = []
    for n in plan.parallel_agents:
        rows += [{"case": f"o{n}", "group": "parallel", "side": "ours", "n_agents": n, "agent_steps_per_s": rate},
                 {"case": f"m{n}", "group": "parallel", "side": "mpe2", "n_agents": n, "agent_steps_per_s": 1.0}]
    for b in plan.batches:
        for t in plan.threads:
            meta = {"group": "batched", "batch": b, "threads_requested": t}
            rows += [{"case": f"o{b}/{t}", **meta, "side": "ours", "agent_steps_per_s": rate,
                      "us_per_agent_step": 1e6 / rate},
                     {"case": f"k{b}/{t}", **meta, "side": "core", "agent_steps_per_s": 4 * rate},
                     {"case": f"f{b}/{t}", **meta, "side": "floor", "us_per_agent_step": 0.5e6 / rate}]
            rows += [{"case": f"v{s}{b}/{t}", **meta, "side": "vmas", "scenario": s, "agent_steps_per_s": 1.0}
                     for s in benchmark.VMAS_SCENARIOS]
    for n, us in ((10, 1.0), (256, 3.0)):
        rows.append({"case": f"s{n}", "group": "single", "side": "ours", "n_agents": n, "us_per_agent_step": us})
        rows += [{"case": f"c{b}/{n}", "group": "scale", "side": "ours", "batch": b, "n_agents": n,
                  **({"skipped": "too big"} if (b, n) == (256, 256) else {"us_per_agent_step": us / 2})}
                 for b in (64, 256)]
        rows += [{"case": f"r{b}/{n}/{c}", "group": "sparse_fleet", "side": "ours", "batch": b, "n_agents": n,
                  **({} if c is None else {"copy": c}), "us_per_agent_step": us / 3 if n == 10 else us / 4}
                 for b, c in ((1, None), (benchmark.SPARSE_FLEET_BATCH, True), (benchmark.SPARSE_FLEET_BATCH, False))]
    rows.append({"case": "split", "group": "split", "n_agents": 3, "layer_over_floor": 3.0})
    return rows


def test_ratios_carry_issue_24s_targets_on_equal_threads() -> None:
    """The target lines of a full plan, from rows whose ratios are known (no timing)."""
    plan = dataclasses.replace(benchmark.make_plan(None, None, False), threads=(1, 2))
    entries = {e["comparison"]: e for e in benchmark.ratios(_fake_rows(plan, 1e7), plan)}
    mpe3 = entries["parallel N=3: ours / mpe2 simple_spread (numpy, 1 thread)"]
    assert (mpe3["target"], mpe3["ratio"], mpe3["meets_target"]) == (20.0, 1e7, True)
    for b in (1024, 4096):
        for label in ("1 thread", "2 threads"):
            vmas = entries[f"batched B={b} N=3, {label} each side: ours / vmas simple_spread"]
            assert (vmas["target"], vmas["meets_target"]) == (2.0, True)
            assert entries[f"batched B={b} N=3, {label} each side: ours / vmas navigation"]["target"] is None
            floor = entries[f"batched B={b} N=3, {label}: whole step / plant floor (distance to the hardware)"]
            assert floor["ratio"] == pytest.approx(2.0) and floor["target"] is None
            core = entries[f"batched B={b} N=3, {label} each side: ours without infos / vmas simple_spread"]
            assert (core["target"], core["ratio"]) == (2.0, 4e7)  # its own row, not the vector env's
            assert f"batched B={b} N=3, {label} each side: ours without infos / vmas navigation" not in entries
        assert entries[f"batched B={b} N=3, 2 threads: ours / 5M agent-steps/s"]["meets_target"] is True
        assert entries[f"batched B={b} N=3, 2 threads: ours without infos / 5M agent-steps/s"]["ratio"] == 8.0
        assert f"batched B={b} N=3, 1 thread: ours / 5M agent-steps/s" not in entries  # all the threads only
    single = entries["single env N=256 / N=10, cost per agent-step"]
    assert (single["ratio"], single["target"], single["at_most"], single["meets_target"]) == (3.0, 2.0, True, False)
    batched = entries["batched B=64 N=256 / N=10, cost per agent-step"]  # B=256 N=256 skipped: the largest B of both
    assert batched["ratio"] == pytest.approx(3.0) and batched["meets_target"] is False
    for what in ("single env", "batched B=64, copy=True", "batched B=64, copy=False"):  # 3/4 / (1/3) = 2.25x
        ring = entries[f"ring, consensus_substeps=degree: {what} N=256 / N=10, cost per agent-step"]
        assert (ring["ratio"], ring["target"], ring["meets_target"]) == (pytest.approx(2.25), 2.0, False)
    layer = entries["PettingZoo layer (`env.step` - core) / its floor (`layer_floor_loop`), N=3"]
    assert (layer["ratio"], layer["target"], layer["meets_target"]) == (3.0, 1.5, False)
    lines = {e["comparison"]: benchmark._ratio_line(e) for e in entries.values()}
    assert lines[layer["comparison"]][1:] == ["3.00x", "<= 1.5x", "no"]
    assert lines[mpe3["comparison"]][2:] == [">= 20x", "yes"]
    slow = {e["comparison"]: e for e in benchmark.ratios(_fake_rows(plan, 1.5), plan)}
    assert slow["batched B=1024 N=3, 1 thread each side: ours / vmas simple_spread"]["meets_target"] is False
    assert slow["batched B=4096 N=3, 2 threads: ours / 5M agent-steps/s"]["meets_target"] is False
    assert slow["batched B=1024 N=3, 1 thread each side: ours without infos / vmas simple_spread"]["meets_target"]


def test_a_skipped_cell_says_why_in_its_ratio() -> None:
    plan = benchmark.make_plan(None, None, False)
    rows = [r for r in _fake_rows(plan, 1e7) if not (r["group"] == "scale" and r["batch"] == 64)]
    entry = benchmark._fleet_ratios(rows)[1]
    assert entry["comparison"] == "batched B=256 N=256 / N=10, cost per agent-step" and "ratio" not in entry
    assert entry["skipped"] == "c256/256: too big"
    assert benchmark._ratio_line(entry) == [entry["comparison"], "-", "<= 2x", "skipped: c256/256: too big"]


def test_scale_cells_over_the_caps_are_skipped_with_their_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    from auv_formation_env.config import make_config
    from auv_formation_env.vector import simulator_bytes

    plan = dataclasses.replace(benchmark.make_plan(1, 2, True), scale_batches=(64, 128, 4096), scale_agents=(3,))
    cap = simulator_bytes(make_config(n_agents=3, **benchmark.THROUGHPUT_KW), 100)
    monkeypatch.setattr(benchmark, "SCALE_MAX_BYTES", cap)
    single = [{"case": "s3", "group": "single", "side": "ours", "n_agents": 3, "us_per_agent_step": 1.0}]
    monkeypatch.setattr(benchmark, "SCALE_MAX_STEP_S", 1e-9)  # every cell after a measured one: too slow
    rows = benchmark.scale_rows(plan, single)
    assert [(r["batch"], r["side"]) for r in rows] == [(b, s) for b in (64, 128, 4096) for s in ("ours", "floor")]
    assert all("skipped" in r and "a step would take" in r["skipped"] for r in rows[:2])  # from the single env
    assert all("GiB (cap" in r["skipped"] for r in rows[2:])
    monkeypatch.setattr(benchmark, "SCALE_MAX_STEP_S", 10.0)
    rows = benchmark.scale_rows(plan, single)
    _positive_finite(rows[0], THROUGHPUT_FIELDS)
    _positive_finite(rows[1], THROUGHPUT_FIELDS)
    assert "skipped" in rows[2] and "skipped" in rows[5]
    table = benchmark._scale_table(rows)
    assert table.splitlines()[-1].endswith("| skipped | skipped |")
    assert benchmark._scale_notes(rows)[0].startswith("- auv_formation_v0 batched B=128 N=3: skipped: its simulator")


def test_the_plant_floor_integrates_the_simulators_plant() -> None:
    """The floor's chunks hold the simulator's plant state, and one period of them is the plant's RK4
    (``core.vehicle.rk4_step``) of that state: the floor times the physics the step runs, not a toy."""
    from auv_formation_env.scripts import _plant_floor

    from auv_formation_env.config import make_config
    from auv_formation_env.core import vehicle
    from auv_formation_env.core.sim import FormationSim

    cfg = make_config(n_agents=3, current="constant", payload_random_mass=20.0)
    sim = FormationSim(cfg, 40)  # 40 copies: chunks of 16, the last one short
    sim.reset(seeds=np.arange(40, dtype=np.uint64))
    sim.step(np.random.default_rng(0).uniform(-1, 1, (40, 3, 3)))
    k = _plant_floor.plant_chunks(sim)
    assert k.vehicles.tolist() == [48, 48, 24] and k.has_current and k.substeps == cfg.substeps
    s = sim.state
    tau = s.tau.transpose(2, 0, 1)
    dyn = vehicle.DynamicsCoefficients(cfg.vehicle, s.dm)
    current = (s.cur_mean + s.cur_w).T[:, :, None]
    expected = vehicle.rk4_step(sim.x, tau, dyn, current, cfg.dt / cfg.substeps)
    _plant_floor.plant_steps(k.x, k.tau, k.minv, k.dm, k.current, k.vehicles, k.rk, k.hc, k.has_current, k.h,
                             1, 1)
    got = np.concatenate([k.x[c, :6 * v].reshape(6, v // 3, 3) for c, v in enumerate(k.vehicles)], axis=1)
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-13)
    assert not np.allclose(got, sim.x)  # the state moved


def test_the_dicts_floor_needs_one_value_per_agent() -> None:
    agents = ["a", "b"]
    benchmark.dicts_floor_loop(agents, [[np.zeros(2), np.ones(2)], [0.5, 1.5], [False, False], [True, True],
                                        [{}, {"x": 1}]])(3)
    with pytest.raises(ValueError, match="one value per agent"):
        benchmark.dicts_floor_loop(agents, [[1], [2], [3], [4], [5]])(1)


def test_missing_peers_are_loud_rows(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _block_imports(monkeypatch, *MPE2_MODULES, "vmas")
    # the start-up rows (a cold numba compile in a subprocess) are the env_run fixture's; not needed here
    monkeypatch.setattr(benchmark, "bench_startup", lambda plan: [])
    monkeypatch.setattr(benchmark, "single_rows", lambda plan: [])  # ours alone: the env_run fixture's
    monkeypatch.setattr(benchmark, "scale_rows", lambda plan, single: [])
    out = tmp_path / "b.json"
    code, stdout, stderr = _run(benchmark.main, ["--quick", "--steps", "2", "--out", str(out)])
    assert code == 0
    result = json.loads(out.read_text())
    peers = [r for r in result["rows"] if r["side"] in ("mpe2", "vmas")]
    assert len(peers) == 2 + 2 * len(QUICK_BATCHES) * len(result["plan"]["threads"])
    for row in peers:
        if row["side"] == "mpe2":  # both versions were tried, and the reason says how to get one
            assert "import mpe2.simple_spread_v4 failed" in row["missing"] and "simple_spread_v3" in row["missing"]
        else:
            assert "import vmas failed" in row["missing"]
        assert f"MISSING {row['case']}: {row['missing']}" in stderr
        assert f"**missing: {row['missing']}**" in stdout
        assert not any(k in row for k in THROUGHPUT_FIELDS)
    assert stderr.count("MISSING") == len(peers)
    assert result["peers"]["mpe2"].startswith("missing: ") and result["peers"]["vmas"].startswith("missing: ")
    against_peers = [e for e in result["ratios"] if " / mpe2 " in e["comparison"] or " / vmas " in e["comparison"]]
    spread = [r for r in peers if r["side"] == "vmas" and r.get("scenario") == "simple_spread"]  # and vs the core
    assert len(against_peers) == len(peers) + len(spread)
    assert all("missing" in e and "ratio" not in e for e in against_peers)
    assert all("ratio" in e for e in result["ratios"] if e not in against_peers)  # the plant floor, the layer
    for row in result["rows"]:
        if row["side"] in ("ours", "core") and row["group"] in ("parallel", "batched"):
            _positive_finite(row, THROUGHPUT_FIELDS)  # our rows still run


def test_mpe2_1_1_falls_back_to_simple_spread_v3(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mpe2", reason="mpe2 is not installed (the core suite's venv has no peers)")
    v4 = _bench.load_mpe2_spread().module
    _block_imports(monkeypatch, "mpe2.simple_spread_v4")
    monkeypatch.setitem(sys.modules, "mpe2.simple_spread_v3", v4)  # stands in for mpe2 1.1's module
    peer = _bench.load_mpe2_spread()
    assert peer.module is v4 and peer.label.endswith(" simple_spread_v3")


def test_broken_peers_are_missing_rows_and_the_group_still_runs(capsys: pytest.CaptureFixture[str]) -> None:
    """A peer that fails to build, or fails while timed, gives a loud missing row; the others are timed,
    interleaved (each row names the cases it was timed with)."""
    calls: list[str] = []

    def loop(name: str, fail_at: int | None = None) -> benchmark.Loop:
        def run(n: int) -> None:
            calls.append(name)
            if fail_at is not None and len([c for c in calls if c == name]) >= fail_at:
                raise RuntimeError("torch went away")

        return run

    def cannot_build() -> benchmark.Loop:
        raise TypeError("parallel_env() got an unexpected keyword argument 'N'")

    meta = {"group": "parallel", "n_agents": 3}
    rows = benchmark.timed_group([
        benchmark.Case({"case": "ours", **meta, "side": "ours"}, 3, lambda: loop("ours")),
        benchmark.Case({"case": "demo", **meta, "side": "mpe2", "impl": "demo 1.0"}, 3, cannot_build),
        benchmark.Case({"case": "late", **meta, "side": "vmas", "impl": "late 2.0"}, 3, lambda: loop("late", 3)),
    ], n_steps=2, repeats=3)
    assert [r["case"] for r in rows] == ["ours", "demo", "late"]
    assert rows[1]["missing"] == "demo 1.0 failed (TypeError: parallel_env() got an unexpected keyword argument 'N')"
    assert rows[2]["missing"] == "late 2.0 failed while running (RuntimeError: torch went away)"
    assert rows[0]["interleaved_with"] == ["ours", "late"] and len(rows[0]["repeats_us_per_agent_step"]) == 3
    assert calls[:4] == ["ours", "late", "ours", "late"]  # warm-ups, then repeat by repeat
    assert calls.count("late") == 3 and calls.count("ours") == 4  # the failed loop is not run again
    err = capsys.readouterr().err
    assert "MISSING demo: demo 1.0 failed" in err and "MISSING late: late 2.0 failed while running" in err


def test_a_window_gives_every_loop_the_steps_that_fill_it() -> None:
    """With a window, each loop runs as many steps as fill it (from one untimed run), so a slow peer and a fast
    env are timed over windows of the same length; without one, exactly ``n_steps``."""
    runs: dict[str, list[int]] = {"fast": [], "slow": []}

    def loop(name: str, seconds_per_step: float) -> benchmark.Loop:
        def run(n: int) -> None:
            runs[name].append(n)
            time.sleep(n * seconds_per_step)

        return run

    fast, slow = _bench.time_loops([loop("fast", 1e-4), loop("slow", 1e-3)], n_steps=4, repeats=2, window_s=0.04)
    assert runs["fast"][:2] == [4, 4] and runs["slow"][:2] == [4, 4]  # warm-up, calibration
    assert runs["fast"][2:] == [fast.steps] * 2 and runs["slow"][2:] == [slow.steps] * 2
    assert 4 <= slow.steps <= 40 and slow.steps < fast.steps <= 400  # sleep() may overshoot, never undershoot
    assert all(t >= 1e-4 for t in fast.seconds_per_step) and all(t >= 1e-3 for t in slow.seconds_per_step)
    assert benchmark.make_plan(None, None, False).window_s == benchmark.DEFAULT_WINDOW_S > 0
    assert benchmark.make_plan(None, 7, False).window_s == benchmark.make_plan(None, None, True).window_s == 0
    exact = _bench.time_loops([loop("fast", 0.0)], n_steps=3, repeats=2)[0]
    assert exact.steps == 3 and runs["fast"][-2:] == [3, 3]


def test_rounds_interleave_every_loop_and_keep_each_ones_fastest_round() -> None:
    """The split's timer: loops alternate round by round; a loop's cost is its fastest round, its median beside it."""
    calls: list[tuple[str, int]] = []
    slow_rounds = iter([5e-3, 1e-4, 1e-4])  # the first timed round of "b" is slowed down, as by a preemption

    def loop(name: str) -> benchmark.Loop:
        def run(n: int) -> None:
            calls.append((name, n))
            if name == "b" and len(calls) > 2:
                time.sleep(next(slow_rounds))

        return run

    a, b = _bench.time_rounds([loop("a"), loop("b")], n_steps=4, rounds=3)
    assert calls == [("a", 4), ("b", 4)] + [("a", 4), ("b", 4)] * 3  # warm-ups, then round by round
    assert (a.rounds, a.steps, b.steps) == (3, 4, 4)
    assert a.seconds_per_step <= a.median_seconds_per_step
    assert 1e-4 / 4 <= b.seconds_per_step < 5e-3 / 4  # sleep() may overshoot, never undershoot; not the slow round
    plan = benchmark.make_plan(None, None, False)
    assert (plan.split_rounds, plan.split_round_s) == (benchmark.SPLIT_ROUNDS, benchmark.SPLIT_ROUND_S)
    assert benchmark.make_plan(None, 7, False).split_round_s == benchmark.make_plan(None, None, True).split_round_s == 0


# ------------------------------------------------------------------------------------------ train benchmark


def test_train_benchmark_rows_and_breakdown(train_run) -> None:
    result, stdout = train_run
    rows = {r["case"]: r for r in result["rows"]}
    assert set(rows) == {benchmark_train.OURS_CASE, benchmark_train.PEER_CASE}
    plan = result["plan"]
    for row in rows.values():
        _check_row(row, ("timesteps_per_s", "wall_s", "env_s", "train_s", "env_timesteps_per_s"))
        if "missing" in row:
            continue
        assert row["agent_envs"] == 3 * plan["copies"] and row["timesteps"] >= plan["steps"]
        assert row["policy_s"] > 0 and row["other_s"] >= 0
        assert sum(row[k] for k in benchmark_train.PHASES) == pytest.approx(row["wall_s"])
        assert row["case"] in stdout and row["impl"] in stdout
    peer = rows[benchmark_train.PEER_CASE]
    if "missing" not in peer:
        assert re.search(r"simple_spread_v[34] \+ SuperSuit ", peer["impl"])
        ratio = rows[benchmark_train.OURS_CASE]["timesteps_per_s"] / peer["timesteps_per_s"]
        assert result["ratios"][0]["ratio"] == pytest.approx(ratio)
    assert "machine load at start" in stdout and "machine load at end" in stdout
    floor = result["torch_floor"]
    _positive_finite({"case": "torch_floor", **floor}, ("forward_us_per_timestep", "gradient_us_per_timestep"))
    forward, gradient = floor["forward_us_per_timestep"], floor["gradient_us_per_timestep"]
    assert f"forward {forward:.1f} and gradient {gradient:.1f} µs per timestep" in stdout


def test_train_benchmark_missing_mpe2_is_loud(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _block_imports(monkeypatch, *MPE2_MODULES)
    out = tmp_path / "t.json"
    code, stdout, stderr = _run(benchmark_train.main, ["--quick", "--steps", "192", "--out", str(out)])
    assert code == 0
    rows = {r["case"]: r for r in json.loads(out.read_text())["rows"]}
    missing = rows[benchmark_train.PEER_CASE]["missing"]
    assert "import mpe2.simple_spread_v4 failed" in missing and "install mpe2" in missing
    assert f"MISSING {benchmark_train.PEER_CASE}: {missing}" in stderr
    assert f"**missing: {missing}**" in stdout
    _positive_finite(rows[benchmark_train.OURS_CASE], ("timesteps_per_s",))
    assert "missing" in json.loads(out.read_text())["ratios"][0]


def test_train_defaults_follow_the_recommended_ppo_settings() -> None:
    from auv_formation_env.agents.train import TrainConfig

    cfg = {f.name: f.default for f in fields(TrainConfig)}
    plan = benchmark_train.make_plan(None, None, None, 0, quick=False)
    assert (plan.ppo.n_steps, plan.ppo.batch_size, plan.ppo.n_epochs) == (cfg["n_steps"], cfg["batch_size"],
                                                                          cfg["n_epochs"])
    assert plan.copies == 16 and plan.steps == 8 * cfg["n_steps"] * 3 * 16


# ------------------------------------------------------------------------------------------ CLI


@pytest.mark.parametrize(("argv", "prog"), [(["--help"], "auv-formation benchmark"),
                                            (["--train", "--help"], "auv-formation benchmark --train")])
def test_help_shows_the_cli_program_name(argv: list[str], prog: str) -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        benchmark.main(argv)
    assert exc.value.code == 0
    assert out.getvalue().startswith(f"usage: {prog} [-h]")


@pytest.mark.parametrize(("argv", "needle"), [
    (["--repeats", "0"], "argument --repeats: must be an integer >= 1, got '0'"),
    (["--steps", "ten"], "argument --steps: must be an integer >= 1, got 'ten'"),
    (["--window", "-0.5"], "argument --window: must be a number >= 0, got '-0.5'"),
    (["--window", "nan"], "argument --window: must be a number >= 0, got 'nan'"),
    (["--repets", "3"], "did you mean --repeats (not --repets)?"),
    (["--train", "--copies", "-2"], "argument --copies: must be an integer >= 1, got '-2'"),
    (["--train", "--seed", "x"], "argument --seed: must be an integer >= 0, got 'x'"),
    (["--train", "--quik"], "did you mean --quick (not --quik)?"),
])
def test_bad_flags_exit_2_with_one_line(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        benchmark.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    prog = "auv-formation benchmark --train" if "--train" in argv else "auv-formation benchmark"
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: ") and needle in err


def test_profile_core_names_the_units_and_sums_their_shares():
    """``scripts/profile_core.py``: a numba symbol becomes ``module.function``, and the report's table keeps the
    core's units (and libm's atan2) as shares of the core's samples, leaving Python and unmapped code out."""
    from auv_formation_env.scripts import profile_core

    mangled = "_ZN17auv_formation_env4core7physics23physics_chunk_3cunit_3eB3v86B66c8tJTIeF"
    assert profile_core.short_name(mangled) == "physics.physics_chunk"
    assert profile_core.short_name("_ZN17auv_formation_env4core3rk48make_rk412_3clocals_3e18rk4_step_3cunit_3eB3v9") \
        == "rk4.make_rk4.<locals>.rk4_step"
    report = """# comment
    30.00%  [.] task.task_chunk
    10.00%  [.] consensus.consensus_rhs
     5.00%  [.] __ieee754_atan2_fma
    40.00%  [.] _PyEval_EvalFrameDefault
     5.00%  [.] 0x00007f25abf8155c
     5.00%  [.] task.task_chunk
"""
    shares = dict(profile_core.shares(report))
    assert set(shares) == {"task.task_chunk", "consensus.consensus_rhs", "libm ieee754_atan2_fma"}
    assert shares["task.task_chunk"] == pytest.approx(70.0) and shares["consensus.consensus_rhs"] == pytest.approx(20.0)
    assert sum(shares.values()) == pytest.approx(100.0)
    assert [name for name, _ in profile_core.shares(report)][0] == "task.task_chunk"  # largest first


def test_profile_core_units_apart_reaches_the_profiled_child(monkeypatch, capsys):
    """``--units-apart`` is passed to the child that ``perf`` records (it compiles the inlined units as functions
    of their own), and the table's title says so; without it the child gets the shipped build."""
    from auv_formation_env.scripts import profile_core

    calls: list[list[str]] = []

    def fake_run(cmd, **kw):
        calls.append(list(cmd))
        return subprocess.CompletedProcess(cmd, 0, stdout="    60.00%  [.] task.task_chunk\n", stderr="")

    monkeypatch.setattr(profile_core.shutil, "which", lambda name: "/usr/bin/perf")
    monkeypatch.setattr(profile_core.subprocess, "run", fake_run)
    for flag, want in (([], False), (["--units-apart"], True)):
        calls.clear()
        assert profile_core.main(["--report", "--seconds", "1", *flag]) == 0
        child = calls[0][calls[0].index("--"):]
        assert ("--units-apart" in child) is want
        title = capsys.readouterr().out.splitlines()[0]
        assert ("units apart" in title) is want and "task.task_chunk" not in title


def test_graph_scaling_prints_a_row_per_graph_and_copies():
    """``scripts/graph_scaling.py`` at small fleets: a header, then the complete graph and the ring, single and
    batched, each with a cost per N and the ratio."""
    from auv_formation_env.scripts import graph_scaling

    rows = graph_scaling.table([3, 6], repeats=1)
    assert rows[0].startswith("| graph | copies | N = 3 (us) | N = 6 (us) | N = 6 / N = 3 |")
    body = [r.split(" | ") for r in rows[2:]]
    assert [(r[0], r[1]) for r in body] == [("| complete", "single (B = 1)"), ("| complete", "batched"),
                                             ("| ring", "single (B = 1)"), ("| ring", "batched")]
    for r in body:
        assert r[-1].endswith("x |") and float(r[-1][:-3]) > 0
    assert graph_scaling.batch_for(10) == 64 and graph_scaling.batch_for(256) == 8


def test_ablate_core_finds_each_call_site_once_and_removes_only_it(tmp_path):
    """``scripts/ablate_core.py``: every unit's call site starts one line of its module (an edit of the core that
    moves one fails here, not after an hour of compiling), its removal leaves valid Python with only that
    statement turned into ``pass``, and a renamed copy of the package holds no reference to the original name."""
    from auv_formation_env.scripts import ablate_core

    core = Path(ablate_core.__file__).resolve().parents[1] / "auv_formation_env" / "core"
    for module, call in ablate_core.UNITS.values():
        source = (core / f"{module}.py").read_text()
        out = ablate_core.without_call(source, call)
        compile(out, f"{module}.py", "exec")
        assert out.count("pass  # ablated") == 1 and call not in out
        kept = [line for line in source.split("\n") if not line.startswith(call)]
        assert all(line in out for line in kept[:20])  # the lines before and around it are untouched
    with pytest.raises(ValueError, match="starts 0 lines, not one: update ablate_core.UNITS"):
        ablate_core.without_call("x = 1\n", "    nowhere(")
    ablate_core.copy_package(core.parent, tmp_path, "auv_copy", ["errors (task.errors)"])
    copied = (tmp_path / "auv_copy" / "core" / "task.py").read_text()
    assert "auv_formation_env" not in copied and "pass  # ablated" in copied
    together = [u for u in ablate_core.UNITS if u.split()[0] in ("broadcast", "delivery", "sums", "feed-forward")]
    ablate_core.copy_package(core.parent, tmp_path, "auv_four", together)  # --together: one copy without all four
    assert (tmp_path / "auv_four" / "core" / "physics.py").read_text().count("pass  # ablated") == 4
    assert "pass  # ablated" not in (tmp_path / "auv_four" / "core" / "task.py").read_text()
    assert ablate_core.shares([1.02, 0.98], [1.02 / 0.8, 0.98]) == pytest.approx([0.2, 0.0])
    assert ablate_core.parse_case("3x4096") == (3, 4096)
    with pytest.raises(Exception, match="a case is NxB"):
        ablate_core.parse_case("3-4096")
