"""The one place where the thesis's NED/FRD convention meets ROS's ENU/FLU (REP-103/REP-105).

Cores work in NED (x north, y east, psi clockwise from north) with body FRD (u forward, v starboard,
r clockwise seen from above). ROS messages use ``map`` = ENU (x east, y north, yaw counter-clockwise from
east) and ``base_link`` = FLU. All maps here are linear (up to the yaw offset) and their own inverses in
structure, so covariances transform as ``T P T^T``.
"""

from __future__ import annotations

import math

import numpy as np
import pymap3d

# Linear map of a world pose/rate vector [n, e, psi] -> [e, n, yaw]: swap and negate the rotation.
T_WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Linear map of a body vector [u, v, r] (FRD) -> FLU [u, -v, -r]; also forces [X, Y, N] -> [X, -Y, -N].
T_BODY = np.diag([1.0, -1.0, -1.0])
# the same maps applied as a signed permutation of a 3-vector: T v = v[perm] * sign (exactly; a 3x3 product
# costs about twice as much per call, and these run on every message of every node)
_WORLD_PERM, _WORLD_SIGN = np.abs(T_WORLD).argmax(axis=1), T_WORLD.sum(axis=1)
_BODY_SIGN = np.diag(T_BODY).copy()


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (rad) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi if isinstance(a, np.ndarray) else (
        (a + math.pi) % (2.0 * math.pi) - math.pi
    )


def pose_ned_to_enu(eta: np.ndarray) -> np.ndarray:
    """NED pose [x_n, y_e, psi] -> ENU pose [x_e, y_n, yaw] with yaw = pi/2 - psi (wrapped)."""
    eta = np.asarray(eta, dtype=float)
    return np.array([eta[1], eta[0], wrap_angle(math.pi / 2.0 - eta[2])])


def pose_enu_to_ned(pose: np.ndarray) -> np.ndarray:
    """ENU pose [x_e, y_n, yaw] -> NED pose [x_n, y_e, psi] with psi = pi/2 - yaw (wrapped)."""
    pose = np.asarray(pose, dtype=float)
    return np.array([pose[1], pose[0], wrap_angle(math.pi / 2.0 - pose[2])])


def world_ned_to_enu(vec: np.ndarray) -> np.ndarray:
    """World-frame rate/force 3-vector [n, e, rot_down] -> [e, n, rot_up] (e.g. eta_dot, disturbance d)."""
    return np.asarray(vec, dtype=float)[_WORLD_PERM] * _WORLD_SIGN  # = T_WORLD @ vec


def world_enu_to_ned(vec: np.ndarray) -> np.ndarray:
    """Inverse of :func:`world_ned_to_enu` (the map is an involution)."""
    return np.asarray(vec, dtype=float)[_WORLD_PERM] * _WORLD_SIGN


def body_frd_to_flu(vec: np.ndarray) -> np.ndarray:
    """Body 3-vector [u, v, r] or [X, Y, N] in FRD -> FLU."""
    return np.asarray(vec, dtype=float) * _BODY_SIGN  # = T_BODY @ vec


def body_flu_to_frd(vec: np.ndarray) -> np.ndarray:
    """Inverse of :func:`body_frd_to_flu` (an involution)."""
    return np.asarray(vec, dtype=float) * _BODY_SIGN


def points_ned_to_enu(points: np.ndarray) -> np.ndarray:
    """World points, rows [north, east] -> rows [east, north], shape (N, 2) (the horizontal part of T_WORLD)."""
    return np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2)[:, ::-1])


points_enu_to_ned = points_ned_to_enu  # an involution


def points_frd_to_flu(points: np.ndarray) -> np.ndarray:
    """Body points, rows [forward, starboard] -> rows [forward, port], shape (N, 2) (the horizontal T_BODY)."""
    return np.asarray(points, dtype=float).reshape(-1, 2) * _BODY_SIGN[:2]


points_flu_to_frd = points_frd_to_flu  # an involution


def cov_world_ned_to_enu(P: np.ndarray) -> np.ndarray:
    """Covariance of [n, e, psi] -> covariance of [e, n, yaw] (the yaw offset pi/2 does not matter)."""
    return T_WORLD @ np.asarray(P, dtype=float) @ T_WORLD.T


cov_world_enu_to_ned = cov_world_ned_to_enu


def cov_body_frd_to_flu(P: np.ndarray) -> np.ndarray:
    """Covariance of an FRD body vector -> FLU."""
    return T_BODY @ np.asarray(P, dtype=float) @ T_BODY.T


cov_body_flu_to_frd = cov_body_frd_to_flu


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` about the z axis (ENU/FLU)."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw of a quaternion (the z rotation of its ZYX Euler angles)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def geodetic_to_ned(lat: float | np.ndarray, lon: float | np.ndarray, origin: tuple[float, float]) -> np.ndarray:
    """Latitude/longitude (deg) -> local NED [north, east] (m) about ``origin`` = (lat0, lon0), height 0."""
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, origin[0], origin[1], 0.0)
    return np.array([n, e], dtype=float)


def ned_to_geodetic(north: float | np.ndarray, east: float | np.ndarray,
                    origin: tuple[float, float]) -> np.ndarray:
    """Local NED [north, east] (m) about ``origin`` -> [lat, lon] (deg), on the origin's height."""
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, origin[0], origin[1], 0.0)
    return np.array([lat, lon], dtype=float)
