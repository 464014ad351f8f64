"""AIS obstacles as the MPC sees them, and their linear prediction (Sec. 10.2). Pure: numpy only.

An :class:`Obstacle` is one AIS target at its report time: position in the thesis's NED frame about the
scenario origin, heading, averaged speed over ground, course, and its footprint as a convex polygon in its
body frame (FRD: x forward, y starboard, origin at the AIS position reference point).

Polygon vertex order: counter-clockwise as drawn on a chart (north up, east right), which is positive
shoelace area in ENU (east, north) and in FLU (forward, left) coordinates, and negative shoelace area in
NED (north, east) and FRD (forward, starboard) coordinates.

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

import enum
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from msv_model.frames import pose_enu_to_ned, quaternion_to_yaw

FOOTPRINT_NS = "footprint"
VELOCITY_NS = "velocity"
NAME_NS = "name"

# visualization_msgs/Marker constants (kept here so that this module needs no message import)
MARKER_ARROW = 0
MARKER_LINE_STRIP = 4
MARKER_TEXT_VIEW_FACING = 9
MARKER_ADD = 0
MARKER_DELETE = 2


class PredictionDirection(enum.Enum):
    """Direction of the linear prediction of an obstacle's position."""

    HEADING = "heading"  # Sec. 10.2: along the currently observed heading angle (thesis)
    COURSE = "course"  # along the course over ground (drift and current included)


@dataclass(frozen=True)
class Obstacle:
    """One AIS target at its report time.

    Attributes
    ----------
    mmsi : int
    t_report : float
        Report time, s (simulated time).
    position : numpy.ndarray, shape (2,)
        NED position [north, east] of the position reference point about the scenario origin, m.
    heading : float
        Heading ψ, rad, clockwise from north (where AIS has no heading: the COG under way, else the last
        valid heading; 0 when the orientation is unknown, see ``heading_known``).
    sog : float
        Speed over ground averaged over the last minute (Sec. 10.2), m/s.
    course : float
        Course over ground χ, rad, clockwise from north.
    polygon : numpy.ndarray, shape (n, 2)
        Convex footprint in body FRD [forward, starboard], m, chart-counter-clockwise (see module doc).
    name : str
        Vessel name ("" when unknown).
    ship_type : int
        ITU-R M.1371-5 type of ship and cargo (1-99: 70 cargo, 80 tanker, 37 pleasure craft, ...; 0 unknown).
    heading_known : bool
        False when AIS gives no heading and the target is too slow for its COG to mean anything (moored) with
        no valid heading before: ``heading`` is then 0 and ``polygon`` an orientation-free square that holds
        the hull at every heading; the prediction moves it along ``course`` (:func:`predict`).
    """

    mmsi: int
    t_report: float
    position: np.ndarray
    heading: float
    sog: float
    course: float
    polygon: np.ndarray
    name: str = ""
    ship_type: int = 0
    heading_known: bool = True

    @property
    def velocity(self) -> np.ndarray:
        """NED ground velocity [v_n, v_e] = sog·[cos χ, sin χ], m/s."""
        return self.sog * np.array([math.cos(self.course), math.sin(self.course)])


def rotation(psi: float) -> np.ndarray:
    """Planar rotation R(ψ) from body FRD to NED (the upper-left 2×2 block of R_z,ψ (5.4), as in (5.41a))."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def polygon_world(position: np.ndarray, heading: float, polygon: np.ndarray) -> np.ndarray:
    """Footprint vertices in NED: p + R(ψ) v for each body vertex v, shape (n, 2), m."""
    return np.asarray(position, float)[None, :] + np.asarray(polygon, float) @ rotation(heading).T


def predict(obstacle: Obstacle, times: np.ndarray | Iterable[float],
            direction: PredictionDirection = PredictionDirection.HEADING) -> tuple[np.ndarray, np.ndarray]:
    """Linear prediction of an obstacle along its track (Sec. 10.2).

    The obstacle keeps its currently observed heading and moves at its averaged speed over ground:
    p(t) = p(t_r) + sog·(t − t_r)·[cos φ, sin φ] with φ = ψ (``HEADING``, as in the thesis) or φ = χ
    (``COURSE``, and always where ``heading_known`` is False: the held heading 0 is no direction), ψ(t) = ψ(t_r).

    Parameters
    ----------
    obstacle : Obstacle
    times : array_like, shape (k,)
        Absolute times, s (same time base as ``t_report``).
    direction : PredictionDirection

    Returns
    -------
    positions : numpy.ndarray, shape (k, 2)
        NED positions, m.
    headings : numpy.ndarray, shape (k,)
        Headings, rad.
    """
    t = np.asarray(list(times) if not isinstance(times, np.ndarray) else times, dtype=float)
    use_heading = direction is PredictionDirection.HEADING and obstacle.heading_known
    phi = obstacle.heading if use_heading else obstacle.course
    dt = t - obstacle.t_report
    pos = obstacle.position[None, :] + (obstacle.sog * dt)[:, None] * np.array([math.cos(phi), math.sin(phi)])
    return pos, np.full(t.shape, obstacle.heading)


def predict_polygons(obstacle: Obstacle, times: np.ndarray | Iterable[float],
                     direction: PredictionDirection = PredictionDirection.HEADING) -> np.ndarray:
    """Predicted footprints in NED at ``times``, shape (k, n, 2), m (see :func:`predict`)."""
    pos, _ = predict(obstacle, times, direction)
    world = obstacle.polygon @ rotation(obstacle.heading).T  # (n, 2), heading is held
    return pos[:, None, :] + world[None, :, :]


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
