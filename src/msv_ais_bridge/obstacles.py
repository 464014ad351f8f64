"""AIS obstacles on the wire: the ``ais/obstacles`` marker layout and its reader. Pure: numpy only.

The obstacle type and its prediction are :mod:`msv_model.obstacles` (a vessel-world type, re-exported here
for the bridge's users).

:func:`obstacles_from_marker_array` is the inverse of the bridge's ``ais/obstacles`` publisher
(``msv_ais_bridge.msg.marker_array``). It reads the message duck-typed (attribute access only), so this
module imports no message package. Marker layout (see docs/AIS.md):

- ns ``footprint``, LINE_STRIP, id = MMSI, ``header.stamp`` = report time: ``pose`` = target pose in ``map``
  (ENU position of the reference point, yaw = ENU heading), ``points`` = closed polygon in the marker's own
  frame, i.e. body FLU (x forward, y left);
- ns ``velocity``, ARROW, identity pose, ``points`` = [p, p + v·1 s] in ``map`` (ENU), v = averaged speed
  along the course over ground;
- ns ``name``, TEXT_VIEW_FACING, ``text`` = lines: the vessel name (empty when unknown), then
  ``type <n> <description>`` when the ship type is known, then ``heading unknown`` when the footprint is
  orientation-free (:func:`label_lines` / :func:`parse_label`).
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from msv_model.frames import pose_enu_to_ned, quaternion_to_yaw
from msv_model.obstacles import Obstacle, PredictionDirection, polygon_world, predict, predict_polygons, rotation

__all__ = [
    "FOOTPRINT_NS",
    "HEADING_UNKNOWN_LINE",
    "NAME_NS",
    "VELOCITY_NS",
    "Obstacle",
    "PredictionDirection",
    "label_lines",
    "obstacles_from_marker_array",
    "parse_label",
    "polygon_world",
    "predict",
    "predict_polygons",
    "rotation",
]

FOOTPRINT_NS = "footprint"
VELOCITY_NS = "velocity"
NAME_NS = "name"

# visualization_msgs/Marker constants (kept here so that this module needs no message import)
MARKER_ARROW = 0
MARKER_LINE_STRIP = 4
MARKER_TEXT_VIEW_FACING = 9
MARKER_ADD = 0
MARKER_DELETE = 2


_TYPE_LINE = re.compile(r"type (\d{1,2})\b")


HEADING_UNKNOWN_LINE = "heading unknown"


def label_lines(ob: Obstacle, type_text: str = "") -> list[str]:
    """Lines of the ``name`` marker's text: the name, then ``type <n> <type_text>`` if the type is known,
    then ``heading unknown`` for an orientation-free footprint.

    AIS names are 6-bit text (no line breaks), so the first line is always the whole name."""
    lines = [ob.name]
    if ob.ship_type:
        lines.append(f"type {ob.ship_type} {type_text}".rstrip())
    if not ob.heading_known:
        lines.append(HEADING_UNKNOWN_LINE)
    return lines


def parse_label(text: str) -> tuple[str, int, bool]:
    """(name, ship type, heading known) back from the ``name`` marker's text (inverse of :func:`label_lines`)."""
    lines = text.split("\n")
    ship_type = 0
    for line in lines[1:]:
        m = _TYPE_LINE.match(line)
        if m:
            ship_type = int(m.group(1))
    return lines[0], ship_type, HEADING_UNKNOWN_LINE not in lines[1:]


def _stamp_seconds(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def obstacles_from_marker_array(msg: Any) -> tuple[list[Obstacle], list[int]]:
    """Inverse of the bridge's ``ais/obstacles`` MarkerArray.

    Parameters
    ----------
    msg : visualization_msgs.msg.MarkerArray
        Read duck-typed (no message import here).

    Returns
    -------
    obstacles : list of Obstacle
        One per ``footprint`` marker with action ADD, in message order.
    deleted : list of int
        MMSIs of the targets the bridge dropped (DELETE markers of ns ``footprint``).

    Notes
    -----
    Velocity and name markers are matched to footprints by id (MMSI); a footprint without a velocity
    marker gets speed 0 and course = heading.
    """
    footprints: dict[int, Any] = {}
    arrows: dict[int, Any] = {}
    labels: dict[int, tuple[str, int, bool]] = {}
    deleted: list[int] = []
    for m in msg.markers:
        if m.action == MARKER_DELETE:
            if m.ns == FOOTPRINT_NS:
                deleted.append(int(m.id))
            continue
        if m.ns == FOOTPRINT_NS:
            footprints[int(m.id)] = m
        elif m.ns == VELOCITY_NS and len(m.points) >= 2:
            arrows[int(m.id)] = m
        elif m.ns == NAME_NS:
            labels[int(m.id)] = parse_label(str(m.text))
    out: list[Obstacle] = []
    for mmsi, m in footprints.items():
        q = m.pose.orientation
        yaw_enu = quaternion_to_yaw(q.x, q.y, q.z, q.w)
        ned = pose_enu_to_ned(np.array([m.pose.position.x, m.pose.position.y, yaw_enu]))
        pts = np.array([[p.x, p.y] for p in m.points], dtype=float)
        if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        polygon_frd = np.column_stack([pts[:, 0], -pts[:, 1]])  # FLU -> FRD
        sog, course = 0.0, float(ned[2])
        a = arrows.get(mmsi)
        if a is not None:
            v_e = a.points[1].x - a.points[0].x  # velocity·1 s in ENU
            v_n = a.points[1].y - a.points[0].y
            sog = math.hypot(v_e, v_n)
            if sog > 0.0:
                course = math.atan2(v_e, v_n) % (2.0 * math.pi)
        name, ship_type, heading_known = labels.get(mmsi, ("", 0, True))
        out.append(Obstacle(mmsi=mmsi, t_report=_stamp_seconds(m.header.stamp), position=ned[:2].copy(),
                            heading=float(ned[2]) % (2.0 * math.pi), sog=sog, course=course,
                            polygon=polygon_frd, name=name, ship_type=ship_type, heading_known=heading_known))
    return out, deleted
