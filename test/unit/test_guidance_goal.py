"""Goals at run time and the on-line reference windows (msv_guidance.reference.ReferenceGenerator, .goal)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from msv_guidance.goal import GoalLimits, GoalRefused, check_goal, waypoints_from_geodetic
from msv_guidance.reference import (
    ReferenceFilterConfig,
    ReferenceGenerator,
    parse_setpoints,
    sample_reference,
    stitch,
)
from msv_model.frames import yaw_to_quaternion

CFG = ReferenceFilterConfig()
SCHEDULE = [0.0, 0.0, 0.0, 0.0, 3.02, 5.0, 2.0, 170.0, 10.0, 1.0, 1.0, -170.0]


def _windows(gen: ReferenceGenerator, until: float, every: float = 2.0, ahead: float = 10.0, back: float = 1.0):
    out = []
    for now in np.arange(0.0, until, every):
        lo = max(now - back, gen.t_first)
        w = gen.window(lo, now + ahead)
        out.append((w.t, w.eta, w.eta_dot, w.eta_ddot))
        gen.forget_before(lo)
    return out


def test_windows_are_bit_for_bit_the_whole_reference() -> None:
    """Without goals, the windows stitched are exactly sample_reference's samples (same filter steps): the DP
    scenarios' references do not change with the message design."""
    sp = parse_setpoints(SCHEDULE)
    whole = sample_reference(sp, CFG, 35.0, 0.05)
    st = stitch(_windows(ReferenceGenerator(sp, CFG, 0.05), 35.0))
    n = whole.t.size
    assert st.t.size >= n
    for a, b in ((st.t, whole.t), (st.eta, whole.eta), (st.eta_dot, whole.eta_dot), (st.eta_ddot, whole.eta_ddot)):
        assert np.array_equal(a[:n], b)


def test_window_size_is_bounded_whatever_the_run_length() -> None:
    gen = ReferenceGenerator(parse_setpoints([0.0, 0.0, 0.0, 0.0]), CFG, 0.05)
    sizes = [w[0].size for w in _windows(gen, 2000.0)]
    assert max(sizes) == min(sizes[1:]) <= int((10.0 + 1.0) / 0.05) + 2
    assert len(gen._t) <= int((10.0 + 1.0) / 0.05) + 2  # memory bounded too


def _ode_reference(eta_start: np.ndarray, goal: np.ndarray, t_span: float) -> np.ndarray:
    """Third-order filter (Fossen 2021, Sec. 12.1.1) by an ODE solver from a settled state: (3,) at t_span."""
    w = np.asarray(CFG.omega_n)
    z = np.asarray(CFG.zeta)

    def f(_t, s):
        s = s.reshape(3, 3)
        d = np.empty_like(s)
        d[:, 0], d[:, 1] = s[:, 1], s[:, 2]
        d[:, 2] = w**3 * (goal - s[:, 0]) - (2 * z + 1) * w**2 * s[:, 1] - (2 * z + 1) * w * s[:, 2]
        return d.ravel()

    s0 = np.column_stack([eta_start, np.zeros(3), np.zeros(3)]).ravel()
    return solve_ivp(f, (0, t_span), s0, rtol=1e-10, atol=1e-12).y[:, -1].reshape(3, 3)[:, 0]


def test_goal_starts_from_the_filter_state_and_follows_the_filter() -> None:
    """A goal mid-transition: eta*, eta_dot*, eta_ddot* are continuous at the goal time, and after it the
    reference is the filter's exact solution towards the goal (checked against an ODE solver from a settled
    start, with the goal given at t = 0 of a constant schedule)."""
    sp = parse_setpoints([0.0, 0.0, 0.0, 0.0, 2.0, 4.0, -3.0, 60.0])
    gen = ReferenceGenerator(sp, CFG, 0.05)
    gen.advance(30.0)
    before = gen.state_at(7.013)
    t_g = gen.set_goal(7.013, np.array([10.0, 5.0, math.radians(-30.0)]))
    assert t_g == 7.013
    after = gen.state_at(7.013)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    w = gen.window(0.0, 200.0)
    assert 7.013 in w.t.tolist()
    i = w.t.tolist().index(7.013)
    # the samples before the goal are unchanged, after it they move on towards the goal: final value reached
    np.testing.assert_allclose(w.eta[-1], [10.0, 5.0, math.radians(-30.0)], atol=1e-4)
    assert np.all(np.abs(np.diff(w.eta[i - 2 : i + 3], axis=0)) < 0.05)  # no jump at the goal
    # a goal from a settled state equals the ODE solution
    gen2 = ReferenceGenerator(parse_setpoints([0.0, 1.0, 2.0, 0.0]), CFG, 0.05)
    goal = np.array([6.0, -4.0, 1.0])
    gen2.set_goal(3.0, goal)
    w2 = gen2.window(0.0, 43.0)
    np.testing.assert_allclose(w2.evaluate(43.0 - 1e-9)[0], _ode_reference(np.array([1.0, 2.0, 0.0]), goal, 40.0),
                               atol=1e-6)


def test_later_timed_setpoint_still_takes_over_after_a_goal() -> None:
    sp = parse_setpoints([0.0, 0.0, 0.0, 0.0, 50.0, -2.0, -2.0, 0.0])
    gen = ReferenceGenerator(sp, CFG, 0.05)
    gen.set_goal(5.0, np.array([3.0, 3.0, 0.0]))
    # 44 s after the goal the triple pole at 0.1 rad/s has done 1 - e^-4.4 (1 + 4.4 + 4.4^2 / 2) = 81.5 %
    np.testing.assert_allclose(gen.state_at(49.0)[0][:2], [3.0 * 0.815, 3.0 * 0.815], atol=0.01)
    np.testing.assert_allclose(gen.state_at(200.0)[0][:2], [-2.0, -2.0], atol=1e-3)
    np.testing.assert_array_equal(gen.active_setpoint(20.0), [3.0, 3.0, 0.0])


def test_goal_near_a_grid_time_is_snapped_to_it() -> None:
    gen = ReferenceGenerator(parse_setpoints([0.0, 0.0, 0.0, 0.0]), CFG, 0.05)
    t = gen.set_goal(1.0000000004, np.array([1.0, 0.0, 0.0]))
    assert t == 20 * 0.05
    w = gen.window(0.0, 3.0)
    assert np.all(np.diff(w.t) > 1e-6)


def _q(yaw_enu: float) -> tuple[float, float, float, float]:
    return yaw_to_quaternion(yaw_enu)


LIM = GoalLimits(max_distance=50.0, max_future=0.5, quaternion_tolerance=1e-3)


def test_check_goal_converts_enu_to_ned() -> None:
    eta = check_goal("map", 0.0, (3.0, 4.0, 0.0), _q(0.0), 10.0, np.zeros(3), LIM)  # facing east
    np.testing.assert_allclose(eta, [4.0, 3.0, math.pi / 2])


@pytest.mark.parametrize(("kw", "reason"), [
    ({"frame_id": "odom"}, "frame_id 'odom'"),
    ({"position": (float("nan"), 0.0, 0.0)}, "non-finite"),
    ({"orientation": (0.0, 0.0, float("inf"), 1.0)}, "non-finite"),
    ({"orientation": (0.0, 0.0, 0.0, 2.0)}, "unit length"),
    ({"orientation": (0.3826834, 0.0, 0.0, 0.9238795)}, "tilts"),
    ({"stamp": 12.0}, "ahead of the clock"),
    ({"position": (60.0, 0.0, 0.0)}, "max_distance"),
])
def test_bad_goals_are_refused_with_their_reason(kw: dict, reason: str) -> None:
    args = {"frame_id": "map", "stamp": 10.2, "position": (1.0, 1.0, 0.0), "orientation": _q(0.3)} | kw
    with pytest.raises(GoalRefused, match=reason):
        check_goal(args["frame_id"], args["stamp"], args["position"], args["orientation"], 10.0,
                   np.zeros(3), LIM)


def test_distance_is_measured_from_the_reference_position() -> None:
    eta_ref = np.array([100.0, 100.0, 0.0])  # NED
    check_goal("map", 0.0, (120.0, 110.0, 0.0), _q(0.0), 0.0, eta_ref, LIM)  # 22 m away
    with pytest.raises(GoalRefused, match="max_distance"):
        check_goal("map", 0.0, (0.0, 0.0, 0.0), _q(0.0), 0.0, eta_ref, LIM)


def test_tab_10_2_waypoints_in_latitude_longitude() -> None:
    """Tab. 10.2's waypoints (lat/lon) about the initial position give the NED waypoints of pf_kiel's scenario
    file (0.5 m: the table's 5 decimals of a degree are ~1 m)."""
    geo = [54.36631, 10.14026, 54.36677, 10.13753, 54.36825, 10.13468, 54.36847, 10.12809, 54.36870, 10.12417]
    ned = waypoints_from_geodetic(geo, [54.36658, 10.13914])
    expected = np.array([[-30.054, 72.799], [21.15, -104.647], [185.9, -289.881], [210.436, -718.198],
                         [236.084, -972.974]])
    assert ned.shape == (5, 2)
    np.testing.assert_allclose(ned, expected, atol=0.5)
    with pytest.raises(ValueError, match="pairs"):
        waypoints_from_geodetic([54.0], [54.0, 10.0])
    with pytest.raises(ValueError, match="latitude"):
        waypoints_from_geodetic([95.0, 10.0, 54.0, 10.0], [54.0, 10.0])
    with pytest.raises(ValueError, match="geodetic_origin"):
        waypoints_from_geodetic([54.0, 10.0, 54.1, 10.0], [])
