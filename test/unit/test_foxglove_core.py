"""The Foxglove bridge's bookkeeping (msv_tools.foxglove_core) and its messages, without a server."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msv_tools.foxglove_core import (
    P_DOUBLE,
    P_DOUBLE_ARRAY,
    P_INTEGER,
    P_STRING,
    PublishRefused,
    Subscriptions,
    check_client_channel,
    coerce_for_ros,
    excluded,
    hull_outline,
    resolve,
    split_parameter_name,
)


def test_client_may_publish_only_goal_and_path_in_cdr() -> None:
    assert check_client_channel("/msv/guidance/goal_pose", "cdr", "geometry_msgs/msg/PoseStamped", "/msv") == (
        "/msv/guidance/goal_pose", "geometry_msgs/msg/PoseStamped")
    assert check_client_channel("guidance/waypoints_in", "cdr", "nav_msgs/Path", "/msv")[0] == \
        "/msv/guidance/waypoints_in"
    with pytest.raises(PublishRefused, match="not allowed"):
        check_client_channel("/msv/controller/tau", "cdr", "geometry_msgs/msg/WrenchStamped", "/msv")
    with pytest.raises(PublishRefused, match="encoding 'json'"):
        check_client_channel("/msv/guidance/goal_pose", "json", "geometry_msgs/msg/PoseStamped", "/msv")
    with pytest.raises(PublishRefused, match="is not geometry_msgs/msg/PoseStamped"):
        check_client_channel("/msv/guidance/goal_pose", "cdr", "geometry_msgs/msg/Pose", "/msv")
    with pytest.raises(PublishRefused, match="not allowed"):  # another namespace's goal
        check_client_channel("/other/guidance/goal_pose", "cdr", "geometry_msgs/msg/PoseStamped", "/msv")


def test_resolve_and_exclude() -> None:
    assert resolve("sim/hull", "/msv") == "/msv/sim/hull" and resolve("/clock", "/msv") == "/clock"
    assert resolve("a", "/") == "/a"
    assert excluded("/msv/launcher/start") and not excluded("/msv/estimator/odometry")


def test_subscriptions_first_and_last() -> None:
    s = Subscriptions()
    assert s.subscribe(3, 1) is True  # first: create the ROS subscription
    assert s.subscribe(3, 2) is False
    assert s.unsubscribe(3, 1) is False and s.wanted(3)
    assert s.unsubscribe(3, 2) is True and not s.wanted(3)  # last: destroy it
    assert s.unsubscribe(3, 2) is False  # unknown: nothing to do
    assert s.channels == []


def test_parameter_names_and_types() -> None:
    assert split_parameter_name("/msv/msv_guidance.setpoints") == ("/msv/msv_guidance", "setpoints")
    assert split_parameter_name("/msv/msv_mpc.mpc.N") == ("/msv/msv_mpc", "mpc.N")
    for bad in ("setpoints", "/msv/msv_guidance", "/msv/msv_guidance."):
        with pytest.raises(ValueError, match="is not"):
            split_parameter_name(bad)
    assert coerce_for_ros(3, P_DOUBLE) == 3.0 and isinstance(coerce_for_ros(3, P_DOUBLE), float)
    assert coerce_for_ros(4.0, P_INTEGER) == 4 and isinstance(coerce_for_ros(4.0, P_INTEGER), int)
    assert coerce_for_ros([0, 1, 2.5], P_DOUBLE_ARRAY) == [0.0, 1.0, 2.5]
    for value, t in ((4.5, P_INTEGER), ("x", P_DOUBLE), (True, P_DOUBLE), (1, P_STRING), (["a"], P_DOUBLE_ARRAY)):
        with pytest.raises(ValueError, match="does not fit"):
            coerce_for_ros(value, t)


def test_hull_outline_and_markers() -> None:
    from msv_ros import convert
    from msv_tools.foxglove import hull_markers

    pts = np.asarray(hull_outline(1.2, 0.5))
    assert pts.shape == (6, 2) and np.array_equal(pts[0], pts[-1])
    assert pts[:, 0].max() == pytest.approx(0.6) and pts[:, 0].min() == pytest.approx(-0.6)
    assert np.abs(pts[:, 1]).max() == pytest.approx(0.25)
    with pytest.raises(ValueError):
        hull_outline(0.0, 1.0)
    # vessel at NED (2, 1), heading east (psi = 90 deg): in ENU at x = 1, y = 2, yaw 0
    ma = hull_markers(convert.to_stamp(3.0), np.array([2.0, 1.0, math.pi / 2]), list(map(tuple, pts)), 1.2)
    line, arrow = ma.markers
    assert line.header.frame_id == "map" and line.ns == "hull" and (line.id, arrow.id) == (0, 1)
    assert (line.pose.position.x, line.pose.position.y) == pytest.approx((1.0, 2.0))
    assert line.pose.orientation.w == pytest.approx(1.0)
    # body FRD -> FLU: the starboard shoulder (y > 0 in FRD) is at y < 0 in the marker
    assert line.points[1].y == pytest.approx(-0.25)
    assert arrow.scale.x == pytest.approx(1.2)
