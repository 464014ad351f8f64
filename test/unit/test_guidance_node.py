"""msv_guidance node: the latched waypoint path of path following (Sec. 10.1.2) and the DP reference switch."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_guidance.node import GuidanceNode
from msv_ros import convert, qos

# Tab. 10.2 waypoints in NED about the start position (msv_model.frames.geodetic_to_ned), m
WAYPOINTS_NED = np.array([[-30.054, 72.799], [21.15, -104.647], [185.9, -289.881], [210.436, -718.198],
                          [236.084, -972.974]])


def _collect(context, overrides, wait=1.5):
    """Start the node, then subscribe late (latched topics must still arrive), spin ``wait`` s."""
    node = GuidanceNode(context=context, namespace="/msv", parameter_overrides=overrides)
    peer = Node("peer", context=context, namespace="/msv")
    paths: list[Path] = []
    refs: list[MultiDOFJointTrajectory] = []
    peer.create_subscription(Path, "guidance/path", paths.append, qos.LATCHED)
    peer.create_subscription(MultiDOFJointTrajectory, "guidance/reference", refs.append, qos.LATCHED)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    ex.add_node(peer)
    end = time.monotonic() + wait
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    return node, peer, ex, paths, refs


def test_path_published_latched_in_enu_and_reads_back_to_the_ned_waypoints(rclpy_context) -> None:
    node, peer, ex, paths, refs = _collect(rclpy_context, [
        Parameter("waypoints", value=WAYPOINTS_NED.ravel().tolist()), Parameter("publish_reference", value=False)])
    try:
        assert len(paths) == 1 and refs == []
        msg = paths[0]
        assert msg.header.frame_id == "map" and len(msg.poses) == 5
        # ENU on the wire (REP-103): x = east, y = north
        assert msg.poses[1].pose.position.x == pytest.approx(WAYPOINTS_NED[1, 1])
        assert msg.poses[1].pose.position.y == pytest.approx(WAYPOINTS_NED[1, 0])
        t, eta, _ = convert.from_path(msg)
        assert t == 0.0
        np.testing.assert_allclose(eta[:, :2], WAYPOINTS_NED, atol=1e-9)
        # a parameter change republishes the path
        node.set_parameters([Parameter("waypoints", value=[0.0, 0.0, 100.0, 0.0])])
        end = time.monotonic() + 1.5
        while len(paths) < 2 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        np.testing.assert_allclose(convert.from_path(paths[-1])[1][:, :2], [[0.0, 0.0], [100.0, 0.0]])
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_no_waypoints_no_path_but_the_dp_reference(rclpy_context) -> None:
    node, peer, ex, paths, refs = _collect(rclpy_context, [])
    try:
        assert paths == [] and len(refs) == 1
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()


@pytest.mark.parametrize(("wps", "match"), [([0.0, 0.0, 100.0], "pairs"), ([5.0, 5.0, 5.0, 5.0], "2 distinct"),
                                             ([0.0, 0.0, float("nan"), 1.0], "non-finite")])
def test_bad_waypoints_rejected(rclpy_context, wps, match) -> None:
    with pytest.raises(ValueError, match=match):
        GuidanceNode(context=rclpy_context, parameter_overrides=[Parameter("waypoints", value=wps)])


# ------------------------------------------------------------------------------------ goals and runtime paths
def _sim_graph(context, overrides):
    """The node on simulated time, a peer that plays the clock, sends goals/paths and reads outputs."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock

    node = GuidanceNode(context=context, namespace="/msv",
                        parameter_overrides=[Parameter("use_sim_time", value=True), *overrides])
    peer = Node("peer", context=context, namespace="/msv")
    g = {"refs": [], "paths": [], "diag": [], "node": node, "peer": peer}
    peer.create_subscription(MultiDOFJointTrajectory, "guidance/reference", g["refs"].append, qos.LATCHED)
    peer.create_subscription(Path, "guidance/path", g["paths"].append, qos.LATCHED)
    peer.create_subscription(DiagnosticArray, "msv_guidance/diagnostics", g["diag"].append, qos.COMMAND)
    g["clock"] = peer.create_publisher(Clock, "/clock", qos.CLOCK)
    g["goal"] = peer.create_publisher(PoseStamped, "guidance/goal_pose", qos.COMMAND)
    g["wp"] = peer.create_publisher(Path, "guidance/waypoints_in", qos.COMMAND)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    ex.add_node(peer)
    g["ex"] = ex
    return g


def _spin(g, until, timeout=5.0):
    end = time.monotonic() + timeout
    while not until() and time.monotonic() < end:
        g["ex"].spin_once(timeout_sec=0.02)
    return until()


def _clock_to(g, t):
    g["clock"].publish(convert.clock_msg(t))
    _spin(g, lambda: abs(g["node"].now() - t) < 1e-9, 2.0)


def _goal_msg(x_e, y_n, yaw_enu, stamp=0.0, frame="map", q=None):
    from geometry_msgs.msg import PoseStamped

    from msv_model.frames import yaw_to_quaternion

    m = PoseStamped()
    m.header.frame_id = frame
    m.header.stamp = convert.to_stamp(stamp)
    m.pose.position.x, m.pose.position.y = x_e, y_n
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = q if q is not None else yaw_to_quaternion(yaw_enu)
    return m


def _diag_value(g, key):
    for arr in reversed(g["diag"]):
        for st in arr.status:
            for kv in st.values:
                if kv.key == key:
                    return kv.value
    return None


def test_goal_from_rclpy_becomes_the_setpoint_and_bad_goals_are_refused(rclpy_context) -> None:
    g = _sim_graph(rclpy_context, [Parameter("goal_max_distance", value=20.0)])
    try:
        assert _spin(g, lambda: len(g["refs"]) >= 1)
        first = convert.from_reference(g["refs"][-1])
        assert first.t[0] == 0.0 and first.t[-1] == pytest.approx(10.0) and first.t.size == 201  # a window
        for t in np.arange(0.01, 4.01, 0.5):
            _clock_to(g, float(t))
        n = len(g["refs"])
        assert n >= 2  # republished every republish_period = 2 s of simulated time
        # bad goals: each refused with its reason, nothing republished
        bad = [(_goal_msg(1.0, 1.0, 0.0, frame="odom"), "frame_id 'odom'"),
               (_goal_msg(float("nan"), 1.0, 0.0), "non-finite"),
               (_goal_msg(1.0, 1.0, 0.0, q=(0.0, 0.0, 0.0, 0.5)), "unit length"),
               (_goal_msg(1.0, 1.0, 0.0, stamp=60.0), "ahead of the clock"),
               (_goal_msg(100.0, 0.0, 0.0), "max_distance")]
        for k, (msg, reason) in enumerate(bad, start=1):
            g["goal"].publish(msg)
            assert _spin(g, lambda k=k: _diag_value(g, "goals_refused") == str(k)), reason
            assert reason in _diag_value(g, "last_refusal")
        assert len(g["refs"]) == n
        # a good goal at t = 3.51 (east 4 m, north 2 m, facing north = psi 0): a new window at once
        g["goal"].publish(_goal_msg(4.0, 2.0, math.pi / 2, stamp=3.5))
        assert _spin(g, lambda: len(g["refs"]) > n)
        ref = convert.from_reference(g["refs"][-1])
        assert ref.t[0] <= 3.51 - 1.0 + 1e-9 and ref.t[-1] >= 13.5
        assert 3.51 in np.round(ref.t, 9).tolist()  # the goal's own sample: the filter state at that moment
        np.testing.assert_allclose(ref.eta[ref.t <= 3.51], 0.0, atol=1e-12)  # unchanged before the goal
        # from rest towards (x_n, y_e) = (2, 4): the triple pole's step response 1 - e^-wt (1 + wt + (wt)^2 / 2)
        wt = 0.1 * (ref.t[-1] - 3.51)
        np.testing.assert_allclose(ref.eta[-1, :2], np.array([2.0, 4.0]) * (1 - math.exp(-wt) * (1 + wt + wt**2 / 2)),
                                   rtol=1e-9)
        # later windows converge to the goal (NED)
        for t in np.arange(4.0, 200.0, 1.9):
            _clock_to(g, float(t))
        last = convert.from_reference(g["refs"][-1])
        np.testing.assert_allclose(last.eta[-1], [2.0, 4.0, 0.0], atol=1e-4)
        assert last.t.size <= 222  # the message stays small (window + window_back at sample_period)
        assert _diag_value(g, "goals_accepted") == "1"
    finally:
        g["ex"].shutdown()
        g["node"].destroy_node()
        g["peer"].destroy_node()


def test_runtime_waypoints_replace_the_path_bad_ones_are_refused(rclpy_context) -> None:
    g = _sim_graph(rclpy_context, [Parameter("waypoints", value=WAYPOINTS_NED.ravel().tolist()),
                                   Parameter("publish_reference", value=False)])
    try:
        assert _spin(g, lambda: len(g["paths"]) == 1)
        new = np.array([[0.0, 0.0], [50.0, 10.0], [120.0, 0.0]])  # NED
        g["wp"].publish(convert.path_msg(0.0, new))
        assert _spin(g, lambda: len(g["paths"]) == 2)
        np.testing.assert_allclose(convert.from_path(g["paths"][-1])[1][:, :2], new, atol=1e-9)
        bad = convert.path_msg(0.0, new)
        bad.header.frame_id = "odom"
        g["wp"].publish(bad)
        one = convert.path_msg(0.0, np.array([[1.0, 1.0], [1.0, 1.0]]))
        g["wp"].publish(one)
        assert _spin(g, lambda: _diag_value(g, "paths_refused") == "2")
        assert len(g["paths"]) == 2
        # a goal in path following is refused (no DP reference)
        g["goal"].publish(_goal_msg(1.0, 1.0, 0.0))
        assert _spin(g, lambda: _diag_value(g, "goals_refused") == "1")
        assert "path following" in _diag_value(g, "last_refusal")
    finally:
        g["ex"].shutdown()
        g["node"].destroy_node()
        g["peer"].destroy_node()


def test_geodetic_waypoints_are_converted_once(rclpy_context) -> None:
    geo = [54.36631, 10.14026, 54.36677, 10.13753, 54.36825, 10.13468, 54.36847, 10.12809, 54.36870, 10.12417]
    node, peer, ex, paths, refs = _collect(rclpy_context, [
        Parameter("waypoints_geodetic", value=geo), Parameter("geodetic_origin", value=[54.36658, 10.13914]),
        Parameter("publish_reference", value=False)])
    try:
        assert len(paths) == 1
        np.testing.assert_allclose(convert.from_path(paths[0])[1][:, :2], WAYPOINTS_NED, atol=0.5)
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()
