"""The engine-free part of campaigns: file checks, grid expansion, keys, one run against the in-process runner
called directly, and the statistics against scipy's own."""

from __future__ import annotations

import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from msv_tools import campaign_core as core
from msv_tools import scenario as scenarios
from msv_tools.inprocess import run_inprocess

REPO = Path(__file__).resolve().parents[2]


def test_smallest_file_and_examples_load() -> None:
    c = core.load_campaign({"scenario": "dp_lumped", "runner": "inprocess", "seeds": [1, 2]})
    assert (c.scenarios, c.runner, c.seeds, c.duration) == (["dp_lumped"], "inprocess", [1, 2], None)
    runs = core.expand(c, "v")
    assert [r.seed for r in runs] == [1, 2] and all(r.overrides == () for r in runs)
    for f in sorted((REPO / "config" / "campaigns").glob("*.yaml")):
        camp = core.load_campaign(f)
        specs = core.expand(camp, "v")  # every override of every cell accepted by its scenario
        assert len(specs) == len(camp.seeds) * len(core.cells(camp)) * len(camp.scenarios), f


def test_bad_files_say_what_is_wrong_one_line_each() -> None:
    with pytest.raises(core.CampaignError) as e:
        core.load_campaign({"scenario": "dp_lumped", "runner": "ros", "seeds": "3-x", "grid": {"wind": [1]},
                            "colour": 1, "duration": -1})
    lines = str(e.value).splitlines()
    assert len(lines) == 5, lines
    for needle in ("unknown keys ['colour']", "runner 'ros'", "seeds", "duration", "grid.wind"):
        assert any(needle in ln for ln in lines), needle
    with pytest.raises(core.CampaignError, match="repeats a seed"):
        core.parse_seeds([1, 1])
    assert core.parse_seeds("1-3,7") == [1, 2, 3, 7]
    # an override the scenario refuses is reported before anything runs, with the scenario's reason
    c = core.load_campaign({"scenario": "dp_lumped", "seeds": [1], "grid": {"msv_sim.no_such_param": [1]}})
    with pytest.raises(core.CampaignError, match=r"dp_lumped \[msv_sim.no_such_param=1\]: .*no_such_param"):
        core.expand(c, "v")


def test_grid_expansion_cells_overrides_and_keys() -> None:
    c = core.load_campaign({"scenario": "dp_lumped", "seeds": [1, 2], "set": ["msv_sim.wind_speed=1.5"],
                            "variants": {"a": [], "b": ["msv_controller.disturbance_feedforward=false"]},
                            "grid": {"msv_sim.wind_direction": [0.0, -1.5], "msv_sim.pose_std": [[0.1, 0.1, 0.1]]}})
    cells = core.cells(c)
    assert [label for label, _ in cells] == [
        "a, msv_sim.wind_direction=0.0, msv_sim.pose_std=[0.1, 0.1, 0.1]",
        "a, msv_sim.wind_direction=-1.5, msv_sim.pose_std=[0.1, 0.1, 0.1]",
        "b, msv_sim.wind_direction=0.0, msv_sim.pose_std=[0.1, 0.1, 0.1]",
        "b, msv_sim.wind_direction=-1.5, msv_sim.pose_std=[0.1, 0.1, 0.1]"]
    # the --set form reads back to the grid's values
    ov = scenarios.parse_set(cells[3][1])
    assert ov["msv_sim"] == {"wind_speed": 1.5, "wind_direction": -1.5, "pose_std": [0.1, 0.1, 0.1]}
    assert ov["msv_controller"] == {"disturbance_feedforward": False}
    runs = core.expand(c, "v1")
    assert len(runs) == 8 and len({r.key for r in runs}) == 8
    again = core.expand(c, "v1")
    assert [r.key for r in runs] == [r.key for r in again]  # stable
    assert runs[0].key != core.expand(c, "v2")[0].key  # the version is part of the key
    # the estimator gets its own stream seed + 1000 unless the overrides set it
    assert core.run_overrides([], 7)["msv_estimator"] == {"seed": 1007}
    assert core.run_overrides(["msv_estimator.seed=3"], 7)["msv_estimator"] == {"seed": 3}
    sc = core.load_run_scenario(runs[7])  # cell b, wind_direction -1.5, seed 2
    assert sc.resolved["msv_sim"]["seed"] == runs[7].seed
    assert sc.resolved["msv_estimator"]["seed"] == runs[7].seed + 1000
    assert sc.resolved["msv_sim"]["wind_direction"] == -1.5


def test_run_row_equals_the_direct_inprocess_run_bit_for_bit() -> None:
    spec = core.RunSpec(campaign="t", scenario="dp_lumped", runner="inprocess", seed=4, cell="-",
                        overrides=("msv_sim.wind_speed=3.0",), duration=1.0, version="t")
    row = core.execute_run(spec)
    assert row["status"] == "ok", row["error"]
    direct = run_inprocess(scenarios.load_scenario(
        "dp_lumped", {"msv_sim": {"wind_speed": 3.0}, "msv_estimator": {"seed": 1004}}, duration=1.0, seed=4))
    assert (row["final_x"], row["final_y"], row["final_psi"]) == tuple(float(v) for v in direct.x[-1, :3])
    assert row["final_position_error"] == float(np.hypot(*direct.x[-1, :2]))  # eta* = 0 in dp_lumped
    assert row["sim_time"] == pytest.approx(1.0)
    # the command that repeats it alone prints the same row
    argv = shlex.split(spec.command())
    assert argv[:3] == ["python", "-m", "msv_tools.campaign"]
    out = subprocess.run([sys.executable, *argv[1:]], capture_output=True, text=True, timeout=300, check=True).stdout
    printed = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert printed["status"] == "ok" and printed["final_x"] == repr(row["final_x"])
    # another seed gives another run (the seed reaches the simulator)
    other = core.execute_run(core.RunSpec(**{**spec.__dict__, "seed": 5}))
    assert other["final_x"] != row["final_x"]


def test_a_failing_run_is_a_row_with_its_error() -> None:
    spec = core.RunSpec(campaign="t", scenario="no_such_scenario", runner="inprocess", seed=1, cell="-",
                        overrides=(), duration=1.0, version="t")
    row = core.execute_run(spec)
    assert row["status"] == "failed"
    assert row["error"].startswith("ScenarioError: ") and "no_such_scenario" in row["error"]
    assert row["key"] == spec.key and row["seed"] == 1


def test_core_imports_neither_dask_nor_rclpy() -> None:
    code = ("import sys, msv_tools.campaign_core, msv_tools.campaign; "
            "print(sorted(m for m in ('dask', 'distributed', 'rclpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _rows(values: list[float], cell: str = "c", status: str = "ok") -> list[dict[str, object]]:
    return [{"scenario": "s", "cell": cell, "family": "dp", "status": status, "seed": i + 1,
             "final_position_error": v} for i, v in enumerate(values)]


def test_statistics_match_scipy() -> None:
    vals = [0.3, 0.1, 0.7, 0.2, 0.45]
    rows = _rows(vals) + _rows([math.nan], cell="c") + _rows([9.0], status="failed")
    rows[-2]["seed"] = 99
    (s,) = core.cell_stats(rows, ["final_position_error"])
    a = np.array(vals)
    lo, hi = stats.t.interval(0.95, len(a) - 1, loc=a.mean(), scale=stats.sem(a))
    assert (s.n, s.n_runs) == (5, 6)  # the nan run counts as a run, not as a value; the failed run as neither
    assert s.mean == pytest.approx(a.mean()) and s.std == pytest.approx(a.std(ddof=1))
    assert (s.min, s.max) == (0.1, 0.7)
    assert (s.ci_low, s.ci_high) == (pytest.approx(lo), pytest.approx(hi))
    assert s.worst_seed == 3
    (one,) = core.cell_stats(_rows([0.5]), ["final_position_error"])
    assert one.n == 1 and math.isnan(one.std) and math.isnan(one.ci_low)
    text = "\n".join(core.summary_lines(rows, ["final_position_error"]))
    assert "7 runs: 6 ok, 1 failed" in text and "| s | c | final_position_error | 5 (6) | 0.35 |" in text


def test_pf_row_equals_the_runner_s_own_figures() -> None:
    """A 5 s PF run: the KPIs from pf_analysis on the run's series equal what run_pf_inprocess computes itself
    (RMS cross-track error, closest pass), and the final state is the direct run's, bit for bit."""
    from msv_tools.inprocess_pf import run_pf_inprocess

    spec = core.RunSpec(campaign="t", scenario="pf_kiel_short", runner="inprocess", seed=2, cell="-",
                        overrides=(), duration=5.0, version="t")
    row = core.execute_run(spec)
    assert row["status"] == "ok", row["error"]
    assert row["family"] == "pf"
    direct = run_pf_inprocess(scenarios.load_scenario("pf_kiel_short", {"msv_estimator": {"seed": 1002}},
                                                      duration=5.0, seed=2))
    assert row["rms_cross_track"] == pytest.approx(direct.rms_cross_track, rel=1e-12)
    d, t_d, who = direct.closest
    assert (row["min_signed_distance"], row["closest_t"], row["closest_target"]) == (d, t_d, who)
    assert row["collision"] is (d <= 0.0)
    assert row["solves"] == len(direct.statuses)
    assert row["fallbacks"] == sum(s.startswith("fallback") for s in direct.statuses)
    # the NLP solve times of the run (timings: not equal between runs, but of as many solves and in order)
    assert len(direct.solve_times) == len(direct.statuses)
    assert 0.0 < row["solve_time_median_ms"] <= row["solve_time_p95_ms"] < math.inf
    # median and 95th percentile (linear between order statistics: 3 + 0.85 (10 - 3)), nan left out, ms in ms out
    st = core.solve_time_columns([3.0, 1.0, 2.0, 10.0, float("nan")])
    assert st == {"solve_time_median_ms": 2.5, "solve_time_p95_ms": pytest.approx(8.95, rel=1e-12)}
    assert (row["final_x"], row["final_y"]) == (float(direct.x[-1, 0]), float(direct.x[-1, 1]))


def test_repeat_command_of_a_row_runs_the_same_run() -> None:
    spec = core.RunSpec(campaign="t", scenario="dp_lumped", runner="inprocess", seed=3, cell="c",
                        overrides=("msv_sim.pose_std=[0.1, 0.1, 0.1]", "shared.pose_period=0.05"), duration=2.0,
                        version="t")
    row = core.base_row(spec)
    cmd = core.repeat_command(row)
    assert cmd == spec.command()
    argv = shlex.split(cmd)
    assert argv[:4] == ["python", "-m", "msv_tools.campaign", "--one"]
    assert argv[argv.index("--set") + 1] == "msv_sim.pose_std=[0.1, 0.1, 0.1]"
    assert argv[argv.index("--duration") + 1] == "2"


def test_dp_row_carries_the_consistency_figures_of_the_same_run() -> None:
    """NEES / NIS in a DP row come from the run itself (the in-process loop's observer) and equal
    msv_tools.consistency.run_consistency's for the same seed and overrides; the loop's results do not change."""
    from msv_tools.consistency import run_consistency

    spec = core.RunSpec(campaign="t", scenario="dp_lumped", runner="inprocess", seed=3, cell="-",
                        overrides=("msv_sim.wind_speed=2.5",), duration=6.0, version="t")
    row = core.execute_run(spec)
    assert row["status"] == "ok", row["error"]
    ref = run_consistency("dp_lumped", {"msv_sim": {"wind_speed": 2.5}}, seed=3, duration=6.0).row()
    assert set(ref) == set(core.CONSISTENCY_KPIS)  # lumped model: nees_ext too
    for k, v in ref.items():
        assert np.isfinite(v), k  # 6 s > T_MIN: every figure has samples
        assert row[k] == v, (k, row[k], v)
    other = core.execute_run(core.RunSpec(**{**spec.__dict__, "seed": 4}))
    assert other["nis_mean"] != row["nis_mean"]  # the seed reaches the figures
    direct = run_inprocess(scenarios.load_scenario(
        "dp_lumped", {"msv_sim": {"wind_speed": 2.5}, "msv_estimator": {"seed": 1003}}, duration=6.0, seed=3))
    assert row["final_x"] == float(direct.x[-1, 0])  # sampling does not disturb the run


def test_graph_runner_refuses_a_network_wide_dds_and_a_bad_domain_range(monkeypatch: pytest.MonkeyPatch) -> None:
    """A domain id leased on one host is unique only while DDS stays on that host."""
    monkeypatch.setenv("MSV_DDS_NETWORK", "1")
    spec = core.RunSpec(campaign="t", scenario="dp_lumped", runner="graph", seed=1, cell="-", overrides=(),
                        duration=1.0, version="t")
    row = core.execute_run(spec)
    assert row["status"] == "failed" and "MSV_DDS_NETWORK=1" in row["error"] and row["domain_id"] == -1
    with pytest.raises(core.CampaignError, match="domain_ids: domain id range '90-80'"):
        core.load_campaign({"scenario": "dp_lumped", "runner": "graph", "seeds": [1], "domain_ids": "90-80"})
    c = core.load_campaign({"scenario": "dp_lumped", "runner": "graph", "seeds": [1], "domain_ids": "60-69"})
    (run,) = core.expand(c, "v")
    assert run.domain_ids == (60, 69) and run.runner == "graph" and "--runner graph" in run.command()
