"""A path replaced at run time is followed (in-process PF loop of pf_kiel_short: simulator, EKF, NMPC, AIS).

At t = 5 s the Tab. 10.2 path is replaced by the same path moved 30 m south (what ``guidance/waypoints_in``
does in the graph: the NMPC gets the new path at its next step and projects theta onto it afresh). Followed
means: the vessel ends up doing what it does when given the new path from the start, and not what it does on
the old one (the Mariner's own way of following this path, corners and all, is the MPC's business and is the
same in both). The AIS radar range is cut to 1 m so that the canal's traffic does not steer the vessel (this
test is about the path, not collision avoidance).
"""

from __future__ import annotations

import numpy as np

from msv_guidance.path import WaypointPath
from msv_tools.inprocess_pf import run_pf_inprocess, scenario_with

WAYPOINTS_NED = np.array([[-30.054, 72.799], [21.15, -104.647], [185.9, -289.881], [210.436, -718.198],
                          [236.084, -972.974]])


def test_replaced_path_is_followed() -> None:
    old = WaypointPath.from_waypoints(WAYPOINTS_NED)
    new = WaypointPath.from_waypoints(WAYPOINTS_NED + [-30.0, 0.0])
    sc = scenario_with("pf_kiel_short", overrides={"msv_ais_bridge": {"radar_range": 1.0}})
    on_old = run_pf_inprocess(sc, duration=60.0, path_changes=[(0.0, old)])
    on_new = run_pf_inprocess(sc, duration=60.0, path_changes=[(0.0, new)])
    switched = run_pf_inprocess(sc, duration=60.0, path_changes=[(5.0, new)])
    early, late = switched.t <= 5.0, switched.t >= 58.0
    # before the switch it is the old path's run
    np.testing.assert_array_equal(switched.x[early], on_old.x[early])
    # at the end (measured: the two reference runs 35 m apart, the switched run 7 m from the new path's run and
    # 28 m from the old one's; it started turning 5 s later) it is with the new path's run
    sep = np.linalg.norm(on_new.x[late, :2] - on_old.x[late, :2], axis=1)
    d_new = np.linalg.norm(switched.x[late, :2] - on_new.x[late, :2], axis=1)
    d_old = np.linalg.norm(switched.x[late, :2] - on_old.x[late, :2], axis=1)
    assert np.min(sep) > 25.0
    assert np.all(d_new < 0.35 * sep), (d_new.max(), sep.min())
    assert np.all(d_old > 0.65 * sep), (d_old.min(), sep.min())
    assert all(s != "INVALID_INPUT" for s in switched.statuses)
