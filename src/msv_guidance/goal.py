"""Goals received at run time (``guidance/goal_pose``) and runtime waypoints (``guidance/waypoints_in``):
the checks a message must pass before it changes the reference, free of rclpy (the node hands over the fields).

A goal is a pose in ``map`` (ENU on the wire, REP-103), as RViz2's "2D Goal Pose" and Foxglove's publish panel
send it. It is refused, with the reason, when

- its frame is not ``map`` (no transforms here: the interface is ENU ``map`` everywhere);
- a coordinate or the quaternion is not finite;
- the quaternion is not of unit length (|‖q‖ - 1| > ``quaternion_tolerance``) or is not a rotation about the
  vertical (roll or pitch above ``quaternion_tolerance`` rad: a surface vessel's goal has a heading only);
- its stamp lies more than ``max_future`` s ahead of the node's clock (a stamp of 0 means "now": the publish
  panel's default);
- its position is farther than ``max_distance`` m from the current reference position eta* (a typo or a
  click in the wrong place must not send the vessel across the harbour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from msv_model.frames import geodetic_to_ned, pose_enu_to_ned, quaternion_to_yaw


class GoalRefused(ValueError):
    """A goal or path that fails a check; the message is the reason."""


@dataclass(frozen=True)
class GoalLimits:
    """Checks of a goal (see the module docstring)."""

    max_distance: float = 100.0
    max_future: float = 0.5
    quaternion_tolerance: float = 1e-3
    frame_id: str = "map"


def check_goal(frame_id: str, stamp: float, position: tuple[float, float, float],
               orientation: tuple[float, float, float, float], now: float, eta_ref: np.ndarray,
               limits: GoalLimits) -> np.ndarray:
    """The goal as a NED pose [x_n, y_e, psi] (psi wrapped to (-pi, pi]), or :class:`GoalRefused`.

    Parameters
    ----------
    frame_id, stamp : the header (stamp in s).
    position : (x, y, z) ENU, m.
    orientation : quaternion (x, y, z, w) ENU.
    now : the node's clock [s].
    eta_ref : current reference pose (3,) NED, for the distance check.
    """
    if frame_id != limits.frame_id:
        raise GoalRefused(f"frame_id '{frame_id}' is not '{limits.frame_id}' (goals are poses in "
                          f"{limits.frame_id}, ENU)")
    vals = [*position, *orientation, stamp]
    if not all(math.isfinite(v) for v in vals):
        raise GoalRefused(f"non-finite value in position {list(position)} / orientation {list(orientation)}")
    qx, qy, qz, qw = orientation
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if abs(norm - 1.0) > limits.quaternion_tolerance:
        raise GoalRefused(f"quaternion {list(orientation)} is not of unit length (norm {norm:.6g})")
    # roll and pitch of the rotation: sin of the tilt of the body z axis
    tilt = math.asin(min(1.0, 2.0 * math.sqrt((qw * qx + qy * qz) ** 2 + (qw * qy - qx * qz) ** 2)))
    if tilt > limits.quaternion_tolerance:
        raise GoalRefused(f"quaternion {list(orientation)} tilts the vessel by {math.degrees(tilt):.3g} deg "
                          "(a goal has a heading only: a rotation about the vertical)")
    if stamp > now + limits.max_future:
        raise GoalRefused(f"stamp {stamp:.3f} s is {stamp - now:.3f} s ahead of the clock ({now:.3f} s; at most "
                          f"{limits.max_future} s; a stamp of 0 means now)")
    eta = pose_enu_to_ned(np.array([position[0], position[1], quaternion_to_yaw(qx, qy, qz, qw)]))
    d = float(np.hypot(*(eta[:2] - np.asarray(eta_ref, dtype=float)[:2])))
    if d > limits.max_distance:
        raise GoalRefused(f"goal {np.round(eta[:2], 3).tolist()} (NED) is {d:.1f} m from the reference position "
                          f"{np.round(np.asarray(eta_ref)[:2], 3).tolist()} (at most max_distance "
                          f"{limits.max_distance} m)")
    return eta


def check_path_frame(frame_id: str, expected: str = "map") -> None:
    """A runtime path must be in ``map``."""
    if frame_id != expected:
        raise GoalRefused(f"frame_id '{frame_id}' is not '{expected}' (paths are in {expected}, ENU)")


def waypoints_from_geodetic(flat: list[float] | tuple[float, ...],
                            origin: list[float] | tuple[float, ...]) -> np.ndarray:
    """(M, 2) NED waypoints [m] of a flat list ``[lat1, lon1, lat2, lon2, ...]`` (deg) about ``origin`` = [lat0,
    lon0] (deg), converted once through :func:`msv_model.frames.geodetic_to_ned` (WGS-84, height 0).

    Raises
    ------
    ValueError
        Not in pairs, no origin, non-finite, or latitudes/longitudes out of range.
    """
    a = np.asarray(list(flat), dtype=float)
    o = np.asarray(list(origin), dtype=float)
    if a.size % 2:
        raise ValueError(f"waypoints_geodetic: need pairs [lat1, lon1, ...] (deg), got {a.size} values")
    if o.shape != (2,) or not np.all(np.isfinite(o)):
        raise ValueError(f"geodetic_origin: need [lat0, lon0] (deg), got {o.tolist()}")
    if not np.all(np.isfinite(a)):
        raise ValueError("waypoints_geodetic: non-finite value")
    ll = a.reshape(-1, 2)
    if np.any(np.abs(ll[:, 0]) > 90) or np.any(np.abs(ll[:, 1]) > 180) or abs(o[0]) > 90 or abs(o[1]) > 180:
        raise ValueError("waypoints_geodetic / geodetic_origin: latitude in [-90, 90], longitude in [-180, 180]")
    ne = geodetic_to_ned(ll[:, 0], ll[:, 1], (float(o[0]), float(o[1])))
    return np.asarray(ne, dtype=float).reshape(2, -1).T.copy()
