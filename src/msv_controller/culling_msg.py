"""``controller/culling`` (visualization_msgs/MarkerArray): one MPC iteration's culling as markers (no rclpy).

Layout, all in ``map`` (ENU), ``header.stamp`` = the iteration time: a DELETEALL marker first (a viewer drops
the previous iteration's markers), then one LINE_LIST per outcome of :mod:`msv_controller.culling_view`
(namespaces ``obstacle_faces/<outcome>`` for ``kept``, ``frustum``, ``occlusion``, ``backface_obstacle``, and
``vessel_faces/<outcome>`` for ``kept``, ``backface_vessel``; two points per face), a POINTS marker of the
reference path points p(theta_k) (ns ``reference_points``) and a closed LINE_STRIP circle of the radar range
(ns ``radar_range``; its centre is the vessel position at the iteration time). Colours:
``culling_view.OBSTACLE_COLORS`` / ``VESSEL_COLORS`` (the rules as in Fig. 10.5b).
:func:`culling_view_from_markers` is the inverse (duck-typed).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msv_controller.culling_view import (
    OBSTACLE_COLORS,
    OBSTACLE_OUTCOMES,
    VESSEL_COLORS,
    VESSEL_OUTCOMES,
    CullingView,
)
from msv_ros.convert import MAP_FRAME, MessageError, from_stamp, marker, points_from_msg, points_msg, to_stamp

OBSTACLE_NS = "obstacle_faces/"
VESSEL_NS = "vessel_faces/"
REFERENCE_NS = "reference_points"
RADAR_NS = "radar_range"
RADAR_POINTS = 72  # vertices of the radar circle
LINE_WIDTH = 0.8  # m

_COLORS = {
    **{OBSTACLE_NS + k: c for k, c in OBSTACLE_COLORS.items()},
    **{VESSEL_NS + k: c for k, c in VESSEL_COLORS.items()},
    REFERENCE_NS: (0.0, 0.0, 0.0),
    RADAR_NS: (0.0, 0.0, 0.55),
}


def _marker(ns: str, kind: int, view: CullingView, frame_id: str) -> Marker:
    m = marker(ns, 0, kind, to_stamp(view.t), frame_id)
    r, g, b = _COLORS[ns]
    m.color = ColorRGBA(r=r, g=g, b=b, a=1.0)
    m.scale.x = LINE_WIDTH
    return m


def culling_markers(view: CullingView, frame_id: str = MAP_FRAME) -> MarkerArray:
    """The ``controller/culling`` message of ``view`` (module doc). Raises MessageError on non-finite geometry."""
    parts = [*view.obstacle_faces.values(), *view.vessel_faces.values(), view.reference_points,
             view.radar_center[None, :]]
    if not all(np.isfinite(a).all() for a in parts) or not math.isfinite(view.radar_range):
        raise MessageError("culling view: non-finite geometry")
    markers = [marker("", 0, Marker.ARROW, to_stamp(view.t), frame_id, action=Marker.DELETEALL)]
    for prefix, faces, outcomes in ((OBSTACLE_NS, view.obstacle_faces, OBSTACLE_OUTCOMES),
                                    (VESSEL_NS, view.vessel_faces, VESSEL_OUTCOMES)):
        for name in outcomes:
            m = _marker(prefix + name, Marker.LINE_LIST, view, frame_id)
            m.points = points_msg(faces.get(name, np.zeros((0, 2, 2))))
            markers.append(m)
    ref = _marker(REFERENCE_NS, Marker.POINTS, view, frame_id)
    ref.scale.x = ref.scale.y = 4.0
    ref.points = points_msg(view.reference_points)
    markers.append(ref)
    if view.radar_range > 0.0:
        radar = _marker(RADAR_NS, Marker.LINE_STRIP, view, frame_id)
        a = np.linspace(0.0, 2.0 * math.pi, RADAR_POINTS, endpoint=False)
        circle = view.radar_center + view.radar_range * np.column_stack([np.cos(a), np.sin(a)])
        radar.points = points_msg(np.vstack([circle, circle[:1]]))
        markers.append(radar)
    msg = MarkerArray()
    msg.markers = markers
    return msg


def culling_view_from_markers(msg: Any) -> CullingView:
    """Inverse of :func:`culling_markers` (the radar circle back to centre and radius)."""
    view = CullingView(t=0.0)
    view.obstacle_faces = {k: np.zeros((0, 2, 2)) for k in OBSTACLE_OUTCOMES}
    view.vessel_faces = {k: np.zeros((0, 2, 2)) for k in VESSEL_OUTCOMES}
    for m in msg.markers:
        if m.action != Marker.ADD:
            continue
        view.t = from_stamp(m.header.stamp)
        pts = points_from_msg(m.points)
        if m.ns.startswith(OBSTACLE_NS) or m.ns.startswith(VESSEL_NS):
            if pts.shape[0] % 2:
                raise MessageError(f"{m.ns}: odd number of LINE_LIST points ({pts.shape[0]})")
            target = view.obstacle_faces if m.ns.startswith(OBSTACLE_NS) else view.vessel_faces
            target[m.ns.split("/", 1)[1]] = pts.reshape(-1, 2, 2)
        elif m.ns == REFERENCE_NS:
            view.reference_points = pts
        elif m.ns == RADAR_NS and pts.shape[0] > 2:
            ring = pts[:-1]  # closed strip: the last point repeats the first
            view.radar_center = ring.mean(axis=0)
            view.radar_range = float(np.hypot(*(ring[0] - view.radar_center)))
    return view


__all__ = ["OBSTACLE_NS", "RADAR_NS", "REFERENCE_NS", "VESSEL_NS", "culling_markers", "culling_view_from_markers"]
