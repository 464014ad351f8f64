"""Predictive path following among AIS traffic (thesis Ch. 10) launched as the real node graph, checked on its bag.

``pf_kiel`` (Tab. 10.2, the full 400 s: the S-bend of waypoints 1-3, the crossing ferry, the yacht, the
oncoming ship, the blocker on the last segment, moored ships) runs once per module in lockstep (~50 s of wall
time) on its own (locked) ROS domain: msv_sim (Mariner, random wind, pose noise), msv_estimator (Mariner EKF),
msv_guidance (the waypoint path), msv_ais_bridge (the generated NMEA log replayed against simulated time),
msv_mpc (NMPC, signed distance (7.56), culling). Checked, with ``msv_tools.pf_analysis`` (the numbers are
printed with ``-s``):

- the bag is complete and every expected topic is there at its rate (simulated time);
- RMS cross-track error (10.13)-(10.14) <= 25 m (issue 3 item 7);
- no collision: the true own hull never overlaps a true target hull (truth CSV of the traffic), min signed
  distance > 0 and reported;
- theta strictly increasing over the solves (Fig. 10.3a);
- the rudder command within +-30 deg and 5 deg/s (10.2);
- culling removes >= 50 % of the dual variables on average (thesis Tab. 10.3: 63.08 %), and the recorded
  culling views (``controller/culling``) are each solve's culling;
- the scenario does include obstacle interactions (targets close to the own hull, obstacles kept after culling);
- a second, 30 s lockstep run with the same seeds repeats the first one exactly (truth, estimate, rudder);
- the in-process loop (``msv_tools.inprocess_pf``, the tool of the seed study) reproduces the graph's run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from msv_tools.launch import LaunchResult, Mode, StopReason, launch_scenario
from msv_tools.pf_analysis import PFKpis, PFRun, compute_kpis, load_pf_run

pytestmark = pytest.mark.integration

SCENARIO = "pf_kiel"
FINAL_TIME = 400.0


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[LaunchResult | None, PFRun, PFKpis]:
    from conftest import acquire_domain_id

    keep = os.environ.get("MSV_PF_BAG")  # re-check the bag of an earlier run (developer convenience)
    if keep and Path(keep).exists():
        run = load_pf_run(keep)
        res = None
    else:
        bag = tmp_path_factory.mktemp("pf_bags") / f"{SCENARIO}.mcap"
        domain, fd = acquire_domain_id()
        try:
            res = launch_scenario(SCENARIO, mode=Mode.LOCKSTEP, domain_id=domain, bag_path=bag, quiet=True,
                                  timeout=900.0)
        finally:
            os.close(fd)
        assert res.returncode == 0, f"{SCENARIO} failed: {res.reason}, died {res.died}, logs in {res.log_dir}"
        assert res.reason in (StopReason.FINAL_TIME, StopReason.SIM_EXITED), res.reason
        run = load_pf_run(bag)
    kpis = compute_kpis(run)
    print(f"\n{SCENARIO}" + (f" ({res.wall_time:.1f} s wall)" if res else "") + "\n  " + "\n  ".join(kpis.lines()))
    return res, run, kpis


def _stamps(run: PFRun, topic: str) -> np.ndarray:
    return np.unique(run.bag.publish_times(topic))  # the simulator may re-send a lockstep step


def test_topics_complete_and_at_rate(run) -> None:
    _, r, k = run
    assert not r.bag.truncated, r.bag.error
    assert k.sim_time == pytest.approx(FINAL_TIME, abs=0.06)
    for topic in ("/clock", "sim/ground_truth", "sim/pose_measurement", "estimator/odometry",
                  "allocation/actuators", "sim/actuators_applied"):  # 20 Hz loop (dt = Delta t_ekf = 0.05 s)
        t = _stamps(r, topic)
        assert t.size >= 0.99 * 20.0 * FINAL_TIME, f"{topic}: {t.size} stamps"
        assert (t.size - 1) / (t[-1] - t[0]) == pytest.approx(20.0, rel=0.01), topic
    # every simulator step was answered by the MPC with its own stamp (lockstep); the run stops at the final
    # time, so the answers of the last step or two may miss the bag
    t_u, t_x = _stamps(r, "allocation/actuators"), _stamps(r, "sim/ground_truth")
    assert t_u.size >= t_x.size - 2 and np.array_equal(t_u, t_x[:t_u.size])
    n_solves = FINAL_TIME / (32.0 / 13.0)  # t_hor / N
    assert k.solves >= n_solves - 1 and len(r.predictions) >= n_solves - 1
    assert all(p.eta.shape == (14, 3) for p in r.predictions)  # N + 1 stages
    t_obs = _stamps(r, "ais/obstacles")
    assert t_obs.size >= 0.95 * FINAL_TIME  # 1 Hz
    assert r.bag.count("guidance/path") >= 1 and r.path is not None and len(r.path.waypoints) == 5
    ais = r.diagnostics["ais_bridge"][-1].values
    assert ais["targets"] == 7 and ais["dropped_total"] == 0


def test_launcher_prints_the_pf_kpis(run) -> None:
    """The launcher's summary of a PF run has the KPIs of Sec. 10.2 (msv_tools.summary.summarize_pf)."""
    res, _, k = run
    if res is None:
        pytest.skip("MSV_PF_BAG: re-checking an earlier bag, no launcher output")
    assert f"RMS cross-track error (10.13): {k.rms_cross_track:.2f} m" in res.summary
    assert "min signed distance own hull - targets" in res.summary and "culling (Tab. 10.3)" in res.summary


def test_rms_cross_track_error(run) -> None:
    """<= 25 m over the 400 s (measured 18.0 m; over 16 seeds 18.9 m on average, 20.7 m the worst: section
    pf_seeds of docs/BENCHMARKS.md). The first 100 s alone (the S-bend, ``pf_kiel_short``) give 28.1 m."""
    _, _, k = run
    assert k.rms_cross_track <= 25.0, f"RMS cross-track error {k.rms_cross_track:.2f} m"


def test_no_collision(run) -> None:
    _, _, k = run
    assert not k.collision and k.min_signed_distance > 0.0, k.min_signed_distance_by_target


def test_scenario_has_obstacle_interactions(run) -> None:
    _, r, k = run
    close = {n: d for n, (d, _) in k.min_signed_distance_by_target.items() if d < 20.0}
    assert close, k.min_signed_distance_by_target  # some target within 20 m of the own hull
    assert np.max(r.mpc_values("obstacles_after").v) >= 1  # and kept in the NLP after culling


def test_theta_strictly_increasing(run) -> None:
    _, _, k = run
    assert k.theta_n >= 30 and k.theta_increasing, f"min increment {k.theta_min_increment}"


def test_rudder_within_bounds_and_rate(run) -> None:
    _, r, k = run
    assert k.rudder_max_ratio <= 1.0 + 1e-6 and k.rudder_rate_ratio <= 1.0 + 1e-3, (k.rudder_max_ratio,
                                                                                    k.rudder_rate_ratio)
    # the plant applied the command of the previous step unchanged (it was inside the limits): the applied
    # rudder of step k+1 (published before the command of step k+1 comes) is the command of step k
    n = min(r.rudder_applied.t.size - 1, r.rudder_cmd.t.size)
    np.testing.assert_allclose(r.rudder_applied.v[1:n + 1], r.rudder_cmd.v[:n], atol=1e-9)


def test_culling_removes_half_of_the_duals(run) -> None:
    _, _, k = run
    assert k.solves_with_obstacles >= 30
    assert k.culling_reduction >= 0.5, f"{k.dual_before:.1f} -> {k.dual_after:.1f}"
    # Tab. 10.3's rows: the vessel's and the obstacles' duals add up to all duals, before and after; culling
    # never adds an obstacle
    t = k.culling_table
    for i in (0, 1):
        assert t["n_w_lambda"][i] + t["n_w_mu"][i] == pytest.approx(t["n_w_lambda + n_w_mu"][i])
    assert 0.0 < t["K"][1] <= t["K"][0]


def test_culling_views_are_the_solves_culling(run) -> None:
    """controller/culling (what the report's snapshots draw, Fig. 10.4): one view per solve, and per solve with
    obstacles its faces per rule are the culling counts of the same solve's diagnostics."""
    from msv_tools.pf_analysis import MPC_NODE
    from msv_tools.report import culling_views

    _, r, k = run
    views = culling_views(r.bag)
    assert len(views) >= k.solves - 1
    diag = {round(d.t * 1e9): d.values for d in r.diagnostics[MPC_NODE]}
    checked = 0
    for t_ns, v in views.items():
        d = diag.get(t_ns)
        if d is None or not d.get("obstacles_before"):
            continue
        c = v.counts()
        for rule in ("frustum", "occlusion", "backface_obstacle", "backface_vessel"):
            assert c[rule] == d[f"culled_{rule}"], (t_ns, rule)
        assert c["kept_obstacle_faces"] == d["dual_mu_after"] and c["kept_vessel_faces"] == d["dual_lambda_after"]
        assert v.reference_points.shape == (14, 2) and v.radar_range > 0.0
        checked += 1
    assert checked >= k.solves_with_obstacles - 1


def test_lockstep_run_repeats(run, tmp_path: Path) -> None:
    """Same scenario and seeds, 30 s, the nodes composed in one process this time (``--compose``):
    bit-identical to the process run (the MPC's CPU budget is raised so that solves end on their
    iterations; ``obstacle_delay`` makes the obstacle set independent of when the AIS snapshots arrive; the
    launcher starts time only when every node has matched every publisher it subscribes to: a late match once
    lost the estimator's first odometry, and the MPC answered t = 0 without it)."""
    from conftest import acquire_domain_id

    res0, r0, _ = run
    if res0 is None:
        pytest.skip("MSV_PF_BAG: no launched reference run")
    domain, fd = acquire_domain_id()
    try:
        res = launch_scenario(SCENARIO, mode=Mode.LOCKSTEP, domain_id=domain, bag_path=tmp_path / "again.mcap",
                              duration=30.0, quiet=True, timeout=600.0, compose=True)
    finally:
        os.close(fd)
    assert res.returncode == 0, f"{res.reason}, logs in {res.log_dir}"
    r1 = load_pf_run(tmp_path / "again.mcap")
    for name in ("truth", "estimate", "rudder_cmd"):
        a, b = getattr(r0, name), getattr(r1, name)
        n = int(np.searchsorted(b.t, 29.9))
        assert n > 500 and np.array_equal(a.t[:n], b.t[:n]), name
        np.testing.assert_allclose(b.v[:n], a.v[:n], rtol=0, atol=1e-9, err_msg=name)


def test_inprocess_loop_reproduces_the_graph(run) -> None:
    """The in-process PF loop follows the lockstep protocol of the graph: same cores, same order, same seeds,
    so the same run (it is what scripts/bench_pf_seeds.py studies the seeds with)."""
    from msv_tools.inprocess_pf import run_pf_inprocess

    res, r, k = run
    if res is None:
        pytest.skip("MSV_PF_BAG: re-checking an earlier bag, no graph run to compare with")
    ip = run_pf_inprocess(SCENARIO)
    assert r.truth.t[-1] <= ip.t[-1] + 1e-9  # the bag ends at the final time or a step before it
    idx = np.searchsorted(ip.t, r.truth.t - 1e-9)
    np.testing.assert_allclose(ip.t[idx], r.truth.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ip.x[idx, :3], r.truth.v[:, :3], rtol=0, atol=1e-6)
    assert r.path is not None
    assert r.path.rms_cross_track_error(ip.x[idx, :2]) == pytest.approx(k.rms_cross_track, abs=1e-6)
    assert len(ip.statuses) >= k.solves


def test_realtime_run_solves_in_the_background(tmp_path: Path) -> None:
    """``pf_kiel_short --realtime`` for 12 s: the scenario's ``realtime_parameters`` put the MPC's solves in a
    worker thread, every simulator step gets its command from the current plan, and every MPC time is solved
    (no overrun, no fallback). The latency this buys is a benchmark figure (docs/MPC.md), not asserted here."""
    from conftest import acquire_domain_id

    domain, fd = acquire_domain_id()
    try:
        res = launch_scenario("pf_kiel_short", mode=Mode.REALTIME, domain_id=domain, bag_path=tmp_path / "rt.mcap",
                              duration=12.0, quiet=True, timeout=300.0)
    finally:
        os.close(fd)
    assert res.returncode == 0, f"{res.reason}, logs in {res.log_dir}"
    assert "solves in the background" in (Path(res.log_dir) / "msv_mpc.log").read_text()
    r = load_pf_run(tmp_path / "rt.mcap")
    assert not r.bag.truncated
    t_x, t_u = _stamps(r, "sim/ground_truth"), _stamps(r, "allocation/actuators")
    assert t_x.size >= 0.99 * 20.0 * 12.0
    assert np.isin(t_x[:-2], t_u).all()  # every step answered with its own stamp (the last may miss the bag)
    solves = r.mpc_values("solve_time_ms")
    assert solves.t.size >= 4  # t_i = 0, 2.46, 4.92, 7.38 (9.85 too unless the run stopped first)
    statuses = {s for _, s in r.mpc_strings("status")}
    assert statuses <= {"optimal", "suboptimal"}, statuses
    assert not any("solve_overrun" in d.values or "mpc_exception" in d.values
                   for d in r.diagnostics.get("msv_mpc", [])), "a background solve overran or raised"
