"""msv_tools.pf_analysis: the true-hull clearance against hand-made geometry (exact distances of rectangles), and
the culling table (Tab. 10.3) from per-solve diagnostics."""

from __future__ import annotations

import numpy as np
import pytest

from msv_ais_bridge.traffic import TruthTrack
from msv_tools.dp_analysis import Series
from msv_tools.pf_analysis import TAB_10_3, _reduction, culling_means, min_signed_distances

# own hull: a 100 m x 20 m rectangle about the body origin (FRD), counter-clockwise as drawn in NED
OWN = np.array([[50.0, -10.0], [50.0, 10.0], [-50.0, 10.0], [-50.0, -10.0]])
BOX = np.array([[5.0, -5.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, -5.0]])  # a 10 m x 10 m target


def _track(north: float, east: float, mmsi: int = 1) -> TruthTrack:
    t = np.array([0.0, 100.0])
    return TruthTrack(mmsi=mmsi, name="box", role="moored", t=t, position=np.array([[north, east]] * 2),
                      heading=np.zeros(2), polygon=BOX)


def _own_sailing_north(speed: float = 5.0) -> Series:
    t = np.arange(0.0, 40.0, 0.05)
    x = np.zeros((t.size, 6))
    x[:, 0] = speed * t  # north, heading 0
    return Series(t, x)


def test_clearance_abeam_is_the_gap_between_the_sides() -> None:
    # box centre 40 m east of the track: gap = 40 - 5 - 10 = 25 m while abeam (t = 20 s: north = 100 m)
    d, t = min_signed_distances(_own_sailing_north(), {1: _track(100.0, 40.0)}, OWN)[1]
    assert d == pytest.approx(25.0, abs=1e-9)
    assert 9.0 - 1e-9 <= t <= 31.0 + 1e-9  # abeam: bow at the box (north 95 m, t = 9 s) to stern past it (t = 31 s)


def test_overlap_gives_the_negative_penetration_depth() -> None:
    # box centre 12 m east: it overlaps the own side by 3 m (10 + 5 - 12) while abeam
    d, _ = min_signed_distances(_own_sailing_north(), {1: _track(100.0, 12.0)}, OWN)[1]
    assert d == pytest.approx(-3.0, abs=1e-9)


def test_far_targets_are_skipped_and_reported_as_never_close() -> None:
    res = min_signed_distances(_own_sailing_north(), {1: _track(100.0, 40.0), 2: _track(0.0, 5000.0, 2)}, OWN,
                               reach=150.0)
    assert res[2][0] == np.inf and np.isnan(res[2][1])
    assert res[1][0] == pytest.approx(25.0, abs=1e-9)


def test_culling_table_averages_over_the_solves_with_obstacles_only() -> None:
    # three solves: the first without obstacles (its zeros must not pull the means down)
    diag = {"obstacles_before": np.array([0, 2, 4]), "obstacles_after": np.array([0, 1, 1]),
            "dual_before": np.array([0, 100, 300]), "dual_after": np.array([0, 20, 40]),
            "dual_lambda_before": np.array([0, 50, 150]), "dual_lambda_after": np.array([0, 5, 15]),
            "dual_mu_before": np.array([0, 50, 150]), "dual_mu_after": np.array([0, 15, 25])}
    t = culling_means(diag)
    assert t == {"n_w_lambda": (100.0, 10.0), "n_w_mu": (100.0, 20.0), "n_w_lambda + n_w_mu": (200.0, 30.0),
                 "K": (3.0, 1.0)}
    # a bag without the lambda / mu split: only the rows it has
    partial = {k: v for k, v in diag.items() if "lambda" not in k and "mu" not in k}
    assert set(culling_means(partial)) == {"n_w_lambda + n_w_mu", "K"}
    # without obstacles_before (older bags) the solves with duals count
    no_k = {k: v for k, v in diag.items() if not k.startswith("obstacles")}
    assert culling_means(no_k) == {"n_w_lambda": (100.0, 10.0), "n_w_mu": (100.0, 20.0),
                                   "n_w_lambda + n_w_mu": (200.0, 30.0)}
    # a row with a value missing in one solve is left out rather than misaligned
    assert "n_w_mu" not in culling_means({**diag, "dual_mu_after": np.array([15, 25])})
    assert culling_means({"obstacles_before": np.zeros(3), "dual_before": np.zeros(3)}) == {}


def test_culling_table_reductions_are_the_thesis_columns() -> None:
    # Tab. 10.3's "Reduction in %" column follows from its two others
    for row, expected in (("n_w_lambda", 55.09), ("n_w_mu", 71.06), ("n_w_lambda + n_w_mu", 63.08), ("K", 19.44)):
        assert _reduction(*TAB_10_3[row]) == pytest.approx(expected, abs=0.01)
    assert np.isnan(_reduction(0.0, 0.0))


def _pf_run_with_solves(rows: list[dict]) -> object:
    """A PFRun on a straight 100 m path north with one MPC diagnostics reading per row (t = 10 s apart)."""
    from msv_guidance.path import WaypointPath
    from msv_ros.convert import DiagnosticsReading, Level
    from msv_tools.pf_analysis import MPC_NODE, PFRun

    own = _own_sailing_north()
    diag = [DiagnosticsReading(10.0 * i, MPC_NODE, Level.OK, "", {"status": "optimal", **r})
            for i, r in enumerate(rows)]
    return PFRun(bag=None, truth=own, estimate=own, rudder_cmd=Series(own.t, np.zeros((own.t.size, 1))),
                 rudder_applied=Series(own.t, np.zeros((own.t.size, 1))),
                 path=WaypointPath.from_waypoints(np.array([[0.0, 0.0], [100.0, 0.0]])), targets={},
                 diagnostics={MPC_NODE: diag})


def test_encounter_phase_culling_shares_and_the_path_end() -> None:
    from msv_tools.pf_analysis import compute_kpis

    def solve(theta, k_before, k_after, frustum, back_v, duals_after):
        return {"theta": theta, "path_length_m": 100.0, "obstacles_before": k_before, "obstacles_after": k_after,
                "dual_before": 100.0 * k_before, "dual_after": duals_after, "culled_frustum": frustum,
                "culled_backface_vessel": back_v, "culled_backface_obstacle": 0.0, "culled_occlusion": 0.0}

    # two encounter solves (an obstacle left in the NLP), then two with every target culled away by the frustum
    k = compute_kpis(_pf_run_with_solves([solve(10, 2, 1, 20, 20, 40), solve(60, 2, 2, 0, 40, 60),
                                          solve(120, 3, 0, 300, 0, 0), solve(180, 3, 0, 300, 0, 0)]))
    assert k.solves_with_obstacles == 4 and k.solves_encounter == 2
    assert k.encounter_span == (0.0, 10.0)
    assert k.culling_table["n_w_lambda + n_w_mu"] == pytest.approx((250.0, 25.0))
    assert k.culling_table_encounter["n_w_lambda + n_w_mu"] == pytest.approx((200.0, 50.0))
    assert k.culling_table_encounter["K"] == pytest.approx((2.0, 1.5))
    assert k.culled_share["frustum"] == pytest.approx(620 / 680)
    assert k.culled_share_encounter["frustum"] == pytest.approx(20 / 80)
    # theta passes the 100 m path at the third solve (t = 20 s): RMS on the path over t <= 20 s
    assert k.path_end_time == 20.0 and k.path_length == 100.0 and k.theta_final == 180.0
    assert np.isfinite(k.rms_cross_track_path)
    assert any("runs on past the last waypoint" in line for line in k.lines())
