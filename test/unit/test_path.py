"""Tests of the waypoint path (10.6)-(10.9), (10.13)-(10.14)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from msv_guidance.path import SEG_PARAMS, WaypointPath, path_error_ca, path_point_ca, timing_law

WP = np.array([[0.0, 0.0], [300.0, 400.0], [300.0, 900.0], [-100.0, 1200.0]])  # NED, segment lengths 500, 500, 500


@pytest.fixture()
def path() -> WaypointPath:
    return WaypointPath.from_waypoints(WP)


def test_arc_length_and_point(path: WaypointPath) -> None:
    np.testing.assert_allclose(path.seg_len, [500.0, 500.0, 500.0])
    assert path.length == pytest.approx(1500.0)
    np.testing.assert_allclose(path.point(0.0), WP[0])
    np.testing.assert_allclose(path.point(500.0), WP[1])
    np.testing.assert_allclose(path.point(750.0), [300.0, 650.0])
    np.testing.assert_allclose(path.point(1500.0), WP[3])
    # extended beyond both ends along the first / last segment
    np.testing.assert_allclose(path.point(-100.0), [-60.0, -80.0])
    np.testing.assert_allclose(path.point(1600.0), [-180.0, 1260.0])


def test_smooth_map_matches_polyline_away_from_corners(path: WaypointPath) -> None:
    eps = 2.0
    theta = np.linspace(-200, 1700, 381)
    err = np.linalg.norm(path.point_smooth(theta, eps) - path.point(theta), axis=-1)
    away = np.min(np.abs(theta[:, None] - np.array([500.0, 1000.0])[None, :]), axis=1) > 20 * eps
    assert np.max(err[away]) < 1e-6
    # corner rounding bounded by eps log 2 times the turn (|t_j - t_j+1| <= 2)
    assert np.max(err) < 2 * eps * np.log(2) + 1e-9


def test_casadi_map_equals_numpy_and_is_differentiable(path: WaypointPath) -> None:
    n_max, eps = 6, 3.0
    th = ca.SX.sym("th")
    p1 = ca.SX.sym("p1", 2)
    P = ca.SX.sym("P", n_max * SEG_PARAMS)
    expr = path_point_ca(th, p1, P, n_max, eps)
    f = ca.Function("p", [th, p1, P], [expr, ca.jacobian(expr, th)])
    params = path.parameters(n_max)
    rng = np.random.default_rng(3)
    for t in rng.uniform(-100, 1600, 25):
        val, jac = f(t, WP[0], params)
        np.testing.assert_allclose(np.asarray(val).ravel(), path.point_smooth(t, eps), atol=1e-9)
        # arc-length parameterisation: |dp/dtheta| = 1 away from corners, <= 1 near them
        assert np.linalg.norm(np.asarray(jac)) <= 1.0 + 1e-9
    _, jac = f(250.0, WP[0], params)
    np.testing.assert_allclose(np.asarray(jac).ravel(), [0.6, 0.8], atol=1e-9)
    # path error (10.6)
    pv = ca.SX.sym("pv", 2)
    fe = ca.Function("e", [pv, th, p1, P], [path_error_ca(pv, th, p1, P, n_max, eps)])
    np.testing.assert_allclose(np.asarray(fe([310.0, 650.0], 750.0, WP[0], params)).ravel(), [10.0, 0.0], atol=1e-9)


def test_parameters_too_many_segments(path: WaypointPath) -> None:
    with pytest.raises(ValueError, match="at most 2"):
        path.parameters(2)


def _zigzag(n_seg: int, seed: int) -> WaypointPath:
    """A long path with random turns (up to 60 deg) and segment lengths 80-400 m."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.uniform(-np.pi / 3, np.pi / 3, n_seg))
    steps = rng.uniform(80.0, 400.0, n_seg)[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    return WaypointPath.from_waypoints(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]))


def test_window_is_the_paths_map_on_its_interval() -> None:
    """The window's map (the NLP's, started at its first waypoint) equals the whole path's smooth map on the
    requested interval shrunk by a margin d, to the bound of the corners left out: eps e^(-d/eps) each."""
    path, eps, d = _zigzag(40, seed=5), 5.0, 50.0
    rng = np.random.default_rng(6)
    bound = path.n_seg * eps * np.exp(-d / eps)
    for _ in range(30):
        lo = float(rng.uniform(-100.0, path.length))
        hi = lo + float(rng.uniform(2 * d, 900.0))
        win = path.window(lo, hi, n_slots=40)
        assert win.covers and win.first_segment == path.segment_of(lo) and win.last_segment == path.segment_of(hi)
        k = win.last_segment - win.first_segment + 1  # segments touched: k slots suffice, k - 1 do not
        assert path.window(lo, hi, k).covers and (k == 1 or not path.window(lo, hi, k - 1).covers)
        theta = np.linspace(lo + d, hi - d, 200)
        err = np.max(np.abs(win.point(theta, eps) - path.point_smooth(theta, eps)))
        assert err <= bound + 1e-9, (lo, hi, err)
        # the casadi map of the NLP on the window's parameters is the same map
        n = win.params.size // SEG_PARAMS
        th, p1, P = ca.SX.sym("th"), ca.SX.sym("p1", 2), ca.SX.sym("P", win.params.size)
        f = ca.Function("p", [th, p1, P], [path_point_ca(th, p1, P, n, eps)])
        np.testing.assert_allclose(np.asarray(f(theta[7], win.p_first, win.params)).ravel(),
                                   win.point(theta[7], eps), atol=1e-9)
    # a few slots: the window ends early, still exact up to where its last segment ends
    lo = 300.0
    win = path.window(lo, lo + 2000.0, n_slots=3)
    assert not win.covers and win.last_segment == win.first_segment + 2
    assert win.theta_end == pytest.approx(path.seg_start[win.last_segment] + path.seg_len[win.last_segment])
    theta = np.linspace(lo + d, win.theta_end - d, 100)
    assert np.max(np.abs(win.point(theta, eps) - path.point_smooth(theta, eps))) <= bound + 1e-9
    with pytest.raises(ValueError):
        path.window(10.0, 0.0, 3)
    with pytest.raises(ValueError):
        path.window(0.0, 10.0, 0)


def test_cross_track_error_sign_and_value(path: WaypointPath) -> None:
    # segment index 1 runs due east (psi_wp = pi/2): starboard = south (x smaller), e_cte > 0
    assert path.seg_heading()[1] == pytest.approx(np.pi / 2)
    assert path.cross_track_error(np.array([290.0, 650.0])) == pytest.approx(10.0)
    assert path.cross_track_error(np.array([320.0, 650.0])) == pytest.approx(-20.0)
    # (10.13) on segment 0 (heading atan2(400, 300)): a point 10 m to the right of the line
    n = np.array([-0.8, 0.6])  # starboard normal of heading psi: (-sin psi, cos psi) in NED
    q = np.array([150.0, 200.0]) + 10.0 * n
    assert path.cross_track_error(q) == pytest.approx(10.0)
    assert path.rms_cross_track_error(np.array([[290.0, 650.0], [320.0, 650.0]])) == pytest.approx(
        np.sqrt((100 + 400) / 2)
    )


def test_project(path: WaypointPath) -> None:
    assert path.project(np.array([310.0, 650.0])) == pytest.approx(750.0)
    assert path.project(np.array([-60.0, -80.0])) == pytest.approx(-100.0)
    # window restricts the search: a point near segment 0 with theta_lo beyond it
    assert path.project(np.array([150.0, 200.0]), theta_lo=600.0) == pytest.approx(600.0)


def test_timing_law() -> None:
    u0, L = 7.7175, 160.93
    assert timing_law(np.zeros(2), u0, 1.0, L) == pytest.approx(u0)
    e = np.array([L, 0.0])
    assert timing_law(e, u0, 1.0, L) == pytest.approx(u0 * (1 - np.tanh(1.0)))
    es = ca.SX.sym("e", 2)
    f = ca.Function("q", [es], [timing_law(es, u0, 1.0, L)])
    assert float(f(e)) == pytest.approx(u0 * (1 - np.tanh(1.0)))
    # strictly positive for any finite error with sigma = 1
    assert timing_law(np.array([3 * L, 0.0]), u0, 1.0, L) > 0.0


@pytest.mark.parametrize(
    "bad, msg",
    [(np.zeros((3, 3)), "shape"), (np.array([[0, 0], [np.nan, 1]]), "non-finite"), (np.zeros((3, 2)), "distinct")],
)
def test_bad_waypoints(bad: np.ndarray, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        WaypointPath.from_waypoints(bad)


def test_duplicates_dropped() -> None:
    p = WaypointPath.from_waypoints([[0, 0], [0, 0], [100, 0]])
    assert p.n_seg == 1
