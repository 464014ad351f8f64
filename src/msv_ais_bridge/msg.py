"""Obstacles -> ``ais/obstacles`` visualization_msgs/MarkerArray: the bridge's call of :mod:`msv_ros.convert`.

The marker layout (docs/AIS.md) and its reader are :func:`msv_ros.convert.obstacles_msg` /
:func:`msv_ros.convert.from_obstacles`, the one message boundary; this module adds the bridge's description of
a ship type (pyais's name of it) to the label.
"""

from __future__ import annotations

from collections.abc import Iterable

from pyais.constants import ShipType
from visualization_msgs.msg import MarkerArray

from msv_model.obstacles import Obstacle
from msv_ros.convert import MAP_FRAME, obstacles_msg


def ship_type_text(ship_type: int) -> str:
    """pyais's name of an ITU ship type (``Cargo``, ``Tanker``, ``PleasureCraft``; "" for 0 or unknown)."""
    if not 1 <= ship_type <= 99:
        return ""
    try:
        return ShipType(ship_type).name
    except ValueError:
        return ""


def marker_array(obstacles: Iterable[Obstacle], deleted: Iterable[int], t: float,
                 frame_id: str = MAP_FRAME) -> MarkerArray:
    """The ``ais/obstacles`` message: DELETE markers first, then three markers per obstacle."""
    return obstacles_msg(obstacles, deleted, t, ship_type_text, frame_id)
