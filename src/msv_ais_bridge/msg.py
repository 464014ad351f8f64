"""Obstacles -> ``ais/obstacles`` visualization_msgs/MarkerArray (message building; no rclpy).

Layout (DESIGN.md, docs/AIS.md), per target with marker id = MMSI and ``header.stamp`` = report time, all in
``map`` (ENU): a LINE_STRIP footprint (ns ``footprint``; pose = target pose, points = closed polygon in body
FLU), an ARROW from the position to position + velocity·1 s (ns ``velocity``; identity pose, points in
``map``), a TEXT_VIEW_FACING label (ns ``name``: the name, then ``type <n> <pyais ShipType name>``).
Dropped targets get one DELETE marker per namespace.
The inverse is :func:`msv_ais_bridge.obstacles.obstacles_from_marker_array`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from geometry_msgs.msg import Point
from pyais.constants import ShipType
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msv_ais_bridge.obstacles import FOOTPRINT_NS, NAME_NS, VELOCITY_NS, Obstacle, label_lines
from msv_model.frames import pose_ned_to_enu, yaw_to_quaternion
from msv_ros.convert import MAP_FRAME, marker, to_stamp

FOOTPRINT_COLOR = ColorRGBA(r=0.6, g=0.05, b=0.05, a=1.0)  # dark red, as the obstacles of Fig. 10.2
VELOCITY_COLOR = ColorRGBA(r=0.3, g=0.6, b=1.0, a=1.0)
NAME_COLOR = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
LINE_WIDTH = 1.0  # m
TEXT_HEIGHT = 8.0  # m


def ship_type_text(ship_type: int) -> str:
    """pyais's name of an ITU ship type (``Cargo``, ``Tanker``, ``PleasureCraft``; "" for 0 or unknown)."""
    if not 1 <= ship_type <= 99:
        return ""
    try:
        return ShipType(ship_type).name
    except ValueError:
        return ""


def obstacle_markers(ob: Obstacle, frame_id: str = MAP_FRAME) -> list[Marker]:
    """The three markers of one obstacle (footprint, velocity, name)."""
    stamp = to_stamp(ob.t_report)
    x_e, y_n, yaw = pose_ned_to_enu(np.array([ob.position[0], ob.position[1], ob.heading]))
    qx, qy, qz, qw = yaw_to_quaternion(float(yaw))

    fp = marker(FOOTPRINT_NS, ob.mmsi, Marker.LINE_STRIP, stamp, frame_id)
    fp.pose.position.x, fp.pose.position.y = float(x_e), float(y_n)
    fp.pose.orientation.x, fp.pose.orientation.y = qx, qy
    fp.pose.orientation.z, fp.pose.orientation.w = qz, qw
    poly = np.asarray(ob.polygon, dtype=float)
    pts = [Point(x=float(v[0]), y=float(-v[1]), z=0.0) for v in poly]  # FRD -> FLU
    fp.points = pts + [pts[0]]
    fp.scale.x = LINE_WIDTH
    fp.color = FOOTPRINT_COLOR

    v = ob.velocity  # NED, m/s
    arrow = marker(VELOCITY_NS, ob.mmsi, Marker.ARROW, stamp, frame_id)
    arrow.points = [Point(x=float(x_e), y=float(y_n), z=0.0),
                    Point(x=float(x_e + v[1]), y=float(y_n + v[0]), z=0.0)]  # velocity·1 s in ENU
    arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.5, 1.5, 1.5  # shaft / head diameter, head length
    arrow.color = VELOCITY_COLOR

    text = marker(NAME_NS, ob.mmsi, Marker.TEXT_VIEW_FACING, stamp, frame_id)
    text.pose.position.x, text.pose.position.y, text.pose.position.z = float(x_e), float(y_n), 10.0
    text.text = "\n".join(label_lines(ob, ship_type_text(ob.ship_type)))
    text.scale.z = TEXT_HEIGHT
    text.color = NAME_COLOR
    return [fp, arrow, text]


def delete_markers(mmsis: Iterable[int], t: float, frame_id: str = MAP_FRAME) -> list[Marker]:
    """DELETE markers (one per namespace) for dropped targets, stamped ``t``."""
    stamp = to_stamp(t)
    out = []
    for mmsi in mmsis:
        for ns in (FOOTPRINT_NS, VELOCITY_NS, NAME_NS):
            m = marker(ns, mmsi, Marker.LINE_STRIP, stamp, frame_id)
            m.action = Marker.DELETE
            out.append(m)
    return out


def marker_array(obstacles: Iterable[Obstacle], deleted: Iterable[int], t: float,
                 frame_id: str = MAP_FRAME) -> MarkerArray:
    """The ``ais/obstacles`` message: DELETE markers first, then three markers per obstacle."""
    msg = MarkerArray()
    markers = delete_markers(deleted, t, frame_id)
    for ob in obstacles:
        if not (math.isfinite(ob.position[0]) and math.isfinite(ob.position[1]) and math.isfinite(ob.heading)):
            continue  # never publish a non-finite pose (cannot happen for decoded reports; guard anyway)
        markers.extend(obstacle_markers(ob, frame_id))
    msg.markers = markers
    return msg
