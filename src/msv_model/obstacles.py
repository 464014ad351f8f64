"""Obstacles as the vessel's controllers see them, and their linear prediction (Sec. 10.2). Pure: numpy only.

An :class:`Obstacle` is one other vessel at its report time (an AIS target, or any other source): position in
the thesis's NED frame about the scenario origin, heading, averaged speed over ground, course, and its footprint
as a convex polygon in its body frame (FRD: x forward, y starboard, origin at the position reference point).
It is a vessel-world type: the AIS bridge makes them, the NMPC and the reports use them.

Polygon vertex order: counter-clockwise as drawn on a chart (north up, east right), which is positive
shoelace area in ENU (east, north) and in FLU (forward, left) coordinates, and negative shoelace area in
NED (north, east) and FRD (forward, starboard) coordinates.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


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
