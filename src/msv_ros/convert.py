"""Messages <-> numpy: the one place where ROS messages are turned into arrays and back.

Every node converts each message once, here, at its boundary; the cores only see NED/FRD numpy arrays
(thesis convention, docs/INTERFACES.md "Frames and units"). The frame maps themselves live in
:mod:`msv_model.frames`; this module only places their results into message fields.

Conventions
-----------
- Builders take the sample time ``t`` in seconds (simulated time) and NED/FRD arrays and return a message
  stamped with ``t`` (the sample time of the data, not the time of publishing).
- Readers (``from_*``) return ``(t, arrays...)`` in NED/FRD and validate what they read: a wrong length,
  a NaN/Inf, an unknown frame or joint name raises :class:`MessageError` (a ``ValueError``) with a message
  that says what was expected. Nodes catch it, count it in their diagnostics and drop the message.
- Pose η = [x, y, ψ] (NED, ψ clockwise from north), velocity ν = [u, v, r] (FRD), generalized force
  τ = [X, Y, N]. Covariances transform with the Jacobians of the same maps, P_enu = T P_ned Tᵀ.
- Actuator vectors u are in thesis order and thesis units; joint values are not frame-converted.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    PoseStamped,
    PoseWithCovarianceStamped,
    Transform,
    Twist,
    Vector3Stamped,
    WrenchStamped,
)
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from msv_model import cybership2, frames, mariner
from msv_model.layout import ActuatorKind, ActuatorLayout
from msv_model.obstacles import Obstacle
from msv_numeric.fastcall import all_finite

MAP_FRAME = "map"
BODY_FRAME = "base_link"

# Indices of (x, y, yaw) in the 6x6 ROS pose covariance (x, y, z, roll, pitch, yaw), row major,
# and of (vx, vy, wz) in the 6x6 twist covariance (vx, vy, vz, wx, wy, wz).
_POSE_IDX = np.array([0, 1, 5])
_TWIST_IDX = np.array([0, 1, 5])


def _cov_map(T: np.ndarray, idx6: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index maps for ``T P T^T`` written into (or read from) the (idx6, idx6) block of a flat 6x6 ROS covariance.

    ``T`` (frames.T_WORLD, frames.T_BODY) is a signed permutation and its own inverse, so the block is
    ``(T P T^T)[a, b] = s_a s_b P[p_a, p_b]``: one gather and one multiply instead of two matrix products and
    a fancy-indexed assignment per message (the odometry conversions run on every step of every node).
    Returns ``(src, sign, dst)``: ``flat6[dst] = P.ravel()[src] * sign`` writes, ``P.ravel()[src] =
    flat6[dst] * sign`` reads.
    """
    perm = np.abs(T).argmax(axis=1)
    sign = T[np.arange(3), perm]
    if not (np.array_equal(np.abs(T), np.eye(3)[perm]) and np.allclose(T @ T, np.eye(3))):
        raise ValueError("frame transform is not a signed permutation that is its own inverse")
    pairs = [(a, b) for a in range(3) for b in range(3)]
    src = np.array([3 * perm[a] + perm[b] for a, b in pairs])
    sgn = np.array([sign[a] * sign[b] for a, b in pairs], dtype=float)
    dst = np.array([6 * idx6[a] + idx6[b] for a, b in pairs])
    return src, sgn, dst


_POSE_COV = _cov_map(frames.T_WORLD, _POSE_IDX)
_TWIST_COV = _cov_map(frames.T_BODY, _TWIST_IDX)


def _cov_to_ros(P3: np.ndarray, cmap: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Flat (36,) ROS covariance holding T P3 T^T in its block (the rest zero)."""
    src, sgn, dst = cmap
    out = np.zeros(36)
    out[dst] = np.ravel(P3)[src] * sgn
    return out


def _cov_from_ros(flat: np.ndarray, cmap: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """The 3x3 block of a flat ROS covariance, transformed back (T^T C T = T C T^T)."""
    src, sgn, dst = cmap
    out = np.empty(9)
    out[src] = flat[dst] * sgn
    return out.reshape(3, 3)


class MessageError(ValueError):
    """A message that cannot be converted: wrong length, non-finite value, unknown frame or joint."""


class Frame(enum.Enum):
    """Frame of a vector-valued message: the world frame ``map`` or the body frame ``base_link``."""

    WORLD = MAP_FRAME
    BODY = BODY_FRAME


# --------------------------------------------------------------------------------------------- helpers


def _vec(name: str, value: object, n: int) -> np.ndarray:
    """``value`` as a finite float array of shape (n,), else MessageError."""
    a = np.asarray(value, dtype=float)
    if a.shape != (n,):
        raise MessageError(f"{name}: expected shape ({n},), got {a.shape}")
    if not all_finite(a):
        raise MessageError(f"{name}: non-finite value in {a.tolist()}")
    return a


def _mat(name: str, value: object, n: int) -> np.ndarray:
    """``value`` as a finite float array of shape (n, n), else MessageError."""
    a = np.asarray(value, dtype=float)
    if a.shape != (n, n):
        raise MessageError(f"{name}: expected shape ({n}, {n}), got {a.shape}")
    if not np.isfinite(a).all():
        raise MessageError(f"{name}: non-finite value")
    return a


def _frame_of(name: str, frame_id: str, expected: Frame | None) -> Frame:
    try:
        frame = Frame(frame_id)
    except ValueError:
        raise MessageError(
            f"{name}: unknown frame_id {frame_id!r}, expected {MAP_FRAME!r} or {BODY_FRAME!r}"
        ) from None
    if expected is not None and frame is not expected:
        raise MessageError(f"{name}: frame_id {frame_id!r}, expected {expected.value!r}")
    return frame


def _to_ros_vec(v: np.ndarray, frame: Frame) -> np.ndarray:
    return np.asarray(frames.body_frd_to_flu(v) if frame is Frame.BODY else frames.world_ned_to_enu(v), float)


def _from_ros_vec(v: np.ndarray, frame: Frame) -> np.ndarray:
    return np.asarray(frames.body_flu_to_frd(v) if frame is Frame.BODY else frames.world_enu_to_ned(v), float)


_yaw_quaternion = frames.yaw_to_quaternion


def _quaternion_yaw(name: str, q) -> float:
    """Yaw of a quaternion message; validates finiteness and unit norm (to 1e-3)."""
    return _yaw_of(name, q.x, q.y, q.z, q.w)


def _yaw_of(name: str, x: float, y: float, z: float, w: float) -> float:
    """Yaw of the quaternion (x, y, z, w); validates finiteness and unit norm (to 1e-3)."""
    if not all(math.isfinite(c) for c in (x, y, z, w)):
        raise MessageError(f"{name}: non-finite quaternion ({x}, {y}, {z}, {w})")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(norm - 1.0) > 1e-3:
        raise MessageError(f"{name}: quaternion norm {norm:.6g}, expected 1")
    return frames.quaternion_to_yaw(x, y, z, w)


def _pose_to_ros(eta: np.ndarray) -> tuple[float, float, float]:
    x, y, yaw = frames.pose_ned_to_enu(eta)
    return float(x), float(y), float(yaw)


def _pose_from_ros(name: str, position, orientation) -> np.ndarray:
    o = orientation
    return _pose_from_fields(name, (position.x, position.y, position.z, o.x, o.y, o.z, o.w))


def _pose_fields(eta: np.ndarray) -> tuple[float, ...]:
    """geometry_msgs/Pose of a NED pose as its 7 values (position x, y, z, orientation x, y, z, w) in ENU."""
    x, y, yaw = _pose_to_ros(eta)
    return (x, y, 0.0, *_yaw_quaternion(yaw))


def _pose_from_fields(name: str, values: Sequence[float]) -> np.ndarray:
    """Inverse of :func:`_pose_fields` (validated): NED η from the 7 values of a Pose."""
    px, py, pz, qx, qy, qz, qw = values
    if not all(math.isfinite(c) for c in (px, py, pz)):
        raise MessageError(f"{name}: non-finite position")
    yaw = _yaw_of(name, qx, qy, qz, qw)
    return np.asarray(frames.pose_enu_to_ned(np.array([px, py, yaw])), dtype=float)


def _covariance(name: str, cov: object, field: str = "covariance") -> np.ndarray:
    """A ROS covariance field as 36 finite floats, else MessageError."""
    a = np.asarray(cov, dtype=float)
    if a.shape != (36,) or not np.isfinite(a).all():
        raise MessageError(f"{name}: {field} must be 36 finite values")
    return a


# ----------------------------------------------------------------------------------------------- time


def to_stamp(t: float) -> Time:
    """builtin_interfaces/Time of ``t`` seconds (rounded to the nanosecond)."""
    if not math.isfinite(t):
        raise MessageError(f"stamp: non-finite time {t}")
    sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nanosec))


def from_stamp(stamp: Time) -> float:
    """Seconds of a builtin_interfaces/Time."""
    return stamp.sec + 1e-9 * stamp.nanosec


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time (exact)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def from_stamp_ns(ns: int) -> float:
    """Seconds of a stamp given in integer nanoseconds, exactly as :func:`from_stamp` of its Time."""
    sec, nanosec = divmod(ns, 1_000_000_000)
    return sec + 1e-9 * nanosec


def to_duration(dt: float) -> Duration:
    """builtin_interfaces/Duration of ``dt`` seconds."""
    if not math.isfinite(dt):
        raise MessageError(f"duration: non-finite {dt}")
    sec, nanosec = divmod(round(dt * 1e9), 1_000_000_000)
    return Duration(sec=int(sec), nanosec=int(nanosec))


def from_duration(d: Duration) -> float:
    """Seconds of a builtin_interfaces/Duration."""
    return d.sec + 1e-9 * d.nanosec


def clock_msg(t: float) -> Clock:
    """rosgraph_msgs/Clock at ``t`` seconds."""
    return Clock(clock=to_stamp(t))


def from_clock(msg: Clock) -> float:
    """Seconds of a rosgraph_msgs/Clock."""
    return from_stamp(msg.clock)


# ----------------------------------------------------------------------------------------------- pose


def pose_measurement_msg(t: float, eta: np.ndarray, R: np.ndarray, frame_id: str = MAP_FRAME):
    """PoseWithCovarianceStamped of a pose measurement y = η + noise (9.4d).

    Parameters
    ----------
    t : float
        Sample time [s].
    eta : ndarray, shape (3,)
        Measured pose [x_n m, y_e m, ψ rad] (NED).
    R : ndarray, shape (3, 3)
        Measurement covariance of η (NED) [m², m², rad²]; placed, in ENU, at the (x, y, yaw) entries of
        the 6x6 covariance; z, roll, pitch rows are 0.
    """
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = to_stamp(t)
    msg.header.frame_id = frame_id
    _fill_pose_with_cov(msg.pose, *pose_measurement_fields(eta, R))
    return msg


def pose_measurement_fields(eta: np.ndarray, R: np.ndarray) -> tuple[tuple[float, ...], np.ndarray]:
    """The values of :func:`pose_measurement_msg`'s PoseWithCovariance: ``(pose (7,), covariance (36,))``
    (validated; shared with the serialized path, :mod:`msv_ros.wire`)."""
    eta = _vec("pose_measurement eta", eta, 3)
    R = _mat("pose_measurement R", R, 3)
    return _pose_fields(eta), _cov_to_ros(R, _POSE_COV)


def _fill_pose_with_cov(pwc, pose: Sequence[float], cov: np.ndarray) -> None:
    p, o = pwc.pose.position, pwc.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose
    pwc.covariance = cov


def _read_pose_with_cov(name: str, pwc) -> tuple[np.ndarray, np.ndarray]:
    eta = _pose_from_ros(name, pwc.pose.position, pwc.pose.orientation)
    return eta, _cov_from_ros(_covariance(name, pwc.covariance), _POSE_COV)


def pose_with_cov_from_fields(name: str, pose: Sequence[float], cov: object) -> tuple[np.ndarray, np.ndarray]:
    """η (3,) and its 3x3 covariance (NED) from the 7 pose values and 36 covariance values of a
    PoseWithCovariance (validated, as :func:`from_pose_measurement`)."""
    return _pose_from_fields(name, pose), _cov_from_ros(_covariance(name, cov), _POSE_COV)


def from_pose_measurement(msg: PoseWithCovarianceStamped) -> tuple[float, np.ndarray, np.ndarray]:
    """Inverse of :func:`pose_measurement_msg`: ``(t, eta_ned (3,), R_ned (3, 3))``."""
    eta, R = _read_pose_with_cov("pose_measurement", msg.pose)
    return from_stamp(msg.header.stamp), eta, R


# ------------------------------------------------------------------------------------------- odometry


def odometry_msg(
    t: float,
    eta: np.ndarray,
    nu: np.ndarray,
    P: np.ndarray | None = None,
    frame_id: str = MAP_FRAME,
    child_frame_id: str = BODY_FRAME,
) -> Odometry:
    """nav_msgs/Odometry of the 3-DOF state x = [η, ν].

    Parameters
    ----------
    t : float
        Sample time [s].
    eta : ndarray, shape (3,)
        Pose [m, m, rad] (NED), written to ``pose`` in ``map`` (ENU).
    nu : ndarray, shape (3,)
        Body velocity [u m/s, v m/s, r rad/s] (FRD), written to ``twist`` in ``base_link`` (FLU).
    P : ndarray, shape (6, 6), optional
        Covariance of [η, ν] (NED/FRD). Odometry has no field for the pose-twist cross-covariance: only
        the two 3x3 diagonal blocks are kept. Zero if omitted.
    """
    pose, pose_cov, twist, twist_cov = odometry_fields(eta, nu, P)
    msg = Odometry()
    msg.header.stamp = to_stamp(t)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    _fill_pose_with_cov(msg.pose, pose, pose_cov)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = twist
    msg.twist.covariance = twist_cov
    return msg


def odometry_fields(
    eta: np.ndarray, nu: np.ndarray, P: np.ndarray | None = None
) -> tuple[tuple[float, ...], np.ndarray, tuple[float, ...], np.ndarray]:
    """The values of :func:`odometry_msg`'s pose and twist (validated):
    ``(pose (7,), pose covariance (36,), twist (6,) = linear x, y, z, angular x, y, z, twist covariance (36,))``."""
    v = odometry_values(eta, nu, P)
    return tuple(v[0:7].tolist()), v[7:43], tuple(v[43:49].tolist()), v[49:85]


# the 85 float64 that follow child_frame_id in an Odometry, in field order: pose (7), pose covariance (36), twist
# (6), twist covariance (36); the (3, 3) blocks of the NED/FRD P (6, 6) are a signed gather of P's entries
ODOMETRY_VALUES = 85
_ODOM_TWIST = np.array([43, 44, 48])  # linear x, linear y, angular z of the twist
# 3x3 index 3 a + b -> 6x6 index 6 a + b (pose block) and 6 (3 + a) + 3 + b (twist block) of P (6, 6).ravel()
_ODOM_COV_SRC = np.r_[_POSE_COV[0] + 3 * (_POSE_COV[0] // 3), 21 + _TWIST_COV[0] + 3 * (_TWIST_COV[0] // 3)]
_ODOM_COV_SGN = np.r_[_POSE_COV[1], _TWIST_COV[1]]
_ODOM_COV_DST = np.r_[7 + _POSE_COV[2], 49 + _TWIST_COV[2]]
# what the reader validates (as the message path): all but the twist components a 3-DOF state does not use
_ODOM_CHECKED = np.setdiff1d(np.arange(ODOMETRY_VALUES), [45, 46, 47])


def odometry_values(eta: np.ndarray, nu: np.ndarray, P: np.ndarray | None = None) -> np.ndarray:
    """:func:`odometry_msg`'s pose, twist and covariances as the (85,) float64 of its field order (validated;
    the serialized path, :mod:`msv_ros.wire`, writes them as they are)."""
    eta = _vec("odometry eta", eta, 3)
    nu = _vec("odometry nu", nu, 3)
    out = np.zeros(ODOMETRY_VALUES)
    x, y, yaw = _pose_to_ros(eta)
    out[0], out[1] = x, y
    out[3:7] = _yaw_quaternion(yaw)
    out[_ODOM_TWIST] = _to_ros_vec(nu, Frame.BODY)
    if P is not None:
        out[_ODOM_COV_DST] = np.ravel(_mat("odometry P", P, 6))[_ODOM_COV_SRC] * _ODOM_COV_SGN
    return out


def from_odometry(msg: Odometry) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`odometry_msg`: ``(t, eta (3,), nu (3,), P (6, 6))`` in NED/FRD.

    The cross-covariance blocks of ``P`` are zero (Odometry cannot carry them).
    """
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    v = np.concatenate(((p.x, p.y, p.z, o.x, o.y, o.z, o.w), msg.pose.covariance,
                        (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z),
                        msg.twist.covariance))  # the field order of the serialized message (odometry_values)
    eta, nu, P = odometry_from_values(v)
    return from_stamp(msg.header.stamp), eta, nu, P


def odometry_from_values(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`odometry_values`: ``(eta, nu, P)`` from the (85,) float64 of an Odometry, validated:
    finite pose, unit quaternion, finite covariances and linear x, y / angular z of the twist (the twist
    components a 3-DOF state does not use are not read)."""
    v = np.asarray(v, dtype=float)
    if v.shape != (ODOMETRY_VALUES,) or not np.isfinite(v[_ODOM_CHECKED]).all():
        _odometry_error(v)
    x, y, _, qx, qy, qz, qw = v[0:7].tolist()
    eta = np.asarray(frames.pose_enu_to_ned(np.array([x, y, _yaw_of("odometry", qx, qy, qz, qw)])), dtype=float)
    nu = _from_ros_vec(v[_ODOM_TWIST], Frame.BODY)
    P = np.zeros(36)
    P[_ODOM_COV_SRC] = v[_ODOM_COV_DST] * _ODOM_COV_SGN
    return eta, nu, P.reshape(6, 6)


def _odometry_error(v: np.ndarray) -> NoReturn:
    """The MessageError that says what is wrong with the Odometry values ``v`` (field by field, in order)."""
    if v.shape != (ODOMETRY_VALUES,):
        raise MessageError(f"odometry: expected {ODOMETRY_VALUES} pose, twist and covariance values, got {v.size}")
    _pose_from_fields("odometry", v[0:7].tolist())
    _covariance("odometry", v[7:43])
    if not np.isfinite(v[_ODOM_TWIST]).all():
        raise MessageError("odometry: non-finite twist")
    _covariance("odometry", v[49:85], "twist covariance")
    raise MessageError("odometry: non-finite value")  # not reached: the checks above cover _ODOM_CHECKED


# ------------------------------------------------------------------------------------ wrench / vector3


def wrench_msg(t: float, tau: np.ndarray, frame: Frame) -> WrenchStamped:
    """geometry_msgs/WrenchStamped of a 3-DOF generalized force τ = [X N, Y N, N Nm].

    ``frame=Frame.BODY``: τ in FRD, written in ``base_link`` (FLU): force (X, −Y, 0), torque (0, 0, −N).
    ``frame=Frame.WORLD``: τ in NED [north, east, moment about down], written in ``map`` (ENU).
    """
    msg = WrenchStamped()
    msg.header.stamp = to_stamp(t)
    msg.header.frame_id = frame.value
    f, m = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, m.x, m.y, m.z = wrench_fields(tau, frame)
    return msg


def wrench_fields(tau: np.ndarray, frame: Frame) -> tuple[float, ...]:
    """The 6 values (force x, y, z, torque x, y, z) of :func:`wrench_msg`'s wrench (validated)."""
    fx, fy, mz = _to_ros_vec(_vec("wrench tau", tau, 3), frame)
    return float(fx), float(fy), 0.0, 0.0, 0.0, float(mz)


def from_wrench(msg: WrenchStamped, expected: Frame | None = None) -> tuple[float, np.ndarray, Frame]:
    """Inverse of :func:`wrench_msg`: ``(t, tau (3,) NED/FRD, frame)``.

    The frame is read from ``header.frame_id``; with ``expected`` given, another frame is an error.
    """
    f, m = msg.wrench.force, msg.wrench.torque
    tau, frame = wrench_from_fields(msg.header.frame_id, (f.x, f.y, f.z, m.x, m.y, m.z), expected)
    return from_stamp(msg.header.stamp), tau, frame


def wrench_from_fields(
    frame_id: str, values: Sequence[float], expected: Frame | None = None
) -> tuple[np.ndarray, Frame]:
    """Inverse of :func:`wrench_fields` (validated, as :func:`from_wrench`): ``(tau, frame)``."""
    frame = _frame_of("wrench", frame_id, expected)
    v = _vec("wrench", (values[0], values[1], values[5]), 3)
    return _from_ros_vec(v, frame), frame


def vector3_stamped_msg(t: float, vec: np.ndarray, frame: Frame) -> Vector3Stamped:
    """geometry_msgs/Vector3Stamped of a NED (``Frame.WORLD``) or FRD (``Frame.BODY``) vector.

    ``vec`` has shape (3,) or (2,) (horizontal vector, third component 0).
    """
    msg = Vector3Stamped()
    msg.header.stamp = to_stamp(t)
    msg.header.frame_id = frame.value
    msg.vector.x, msg.vector.y, msg.vector.z = vector3_fields(vec, frame)
    return msg


def vector3_fields(vec: np.ndarray, frame: Frame) -> tuple[float, float, float]:
    """The 3 values of :func:`vector3_stamped_msg`'s vector (validated)."""
    a = np.asarray(vec, dtype=float)
    if a.shape == (2,):
        a = np.array([a[0], a[1], 0.0])
    x, y, z = _to_ros_vec(_vec("vector3", a, 3), frame)
    return float(x), float(y), float(z)


def from_vector3_stamped(
    msg: Vector3Stamped, expected: Frame | None = None
) -> tuple[float, np.ndarray, Frame]:
    """Inverse of :func:`vector3_stamped_msg`: ``(t, vec (3,) NED/FRD, frame)``."""
    v = msg.vector
    vec, frame = vector3_from_fields(msg.header.frame_id, (v.x, v.y, v.z), expected)
    return from_stamp(msg.header.stamp), vec, frame


def vector3_from_fields(
    frame_id: str, values: Sequence[float], expected: Frame | None = None
) -> tuple[np.ndarray, Frame]:
    """Inverse of :func:`vector3_fields` (validated, as :func:`from_vector3_stamped`): ``(vec, frame)``."""
    frame = _frame_of("vector3", frame_id, expected)
    return _from_ros_vec(_vec("vector3", values, 3), frame), frame


# ----------------------------------------------------------------------------------------- actuators


# The layouts are the vessel models' (msv_model.layout: every model carries its own as ``model.actuators``); a
# node passes its model's. A speed (ActuatorKind.SPEED, rad/s) goes to a joint's ``velocity``, an angle
# (ActuatorKind.ANGLE, rad) to its ``position``; the other field of the joint is 0.

#: the bundled CyberShip II's layout, u = [omega_pr,l, delta_pr,l, omega_pr,r, delta_pr,r, omega_tt]
CYBERSHIP2_ACTUATORS = cybership2.actuator_layout()
#: the bundled Mariner's layout, u = [delta]
MARINER_ACTUATORS = mariner.actuator_layout()


def actuators_msg(t: float, u: np.ndarray, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS) -> JointState:
    """sensor_msgs/JointState of an actuator vector u (thesis order and units).

    Joint names from ``layout`` (the vessel model's, ``model.actuators``); speeds go to ``velocity``, angles to
    ``position``; the other field of a joint is 0.
    """
    pos, vel = actuator_fields(u, layout)
    msg = JointState()
    msg.header.stamp = to_stamp(t)
    msg.name = list(layout.names)
    msg.position = pos.tolist()
    msg.velocity = vel.tolist()
    return msg


def actuator_fields(u: np.ndarray, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS) -> tuple[np.ndarray, np.ndarray]:
    """``(position, velocity)`` of :func:`actuators_msg`'s joints, in ``layout.names`` order (validated)."""
    u = _vec("actuators u", u, layout.size)
    mask = layout.speed_mask
    return np.where(mask, 0.0, u), np.where(mask, u, 0.0)


def from_actuators(
    msg: JointState, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS
) -> tuple[float, np.ndarray]:
    """Inverse of :func:`actuators_msg`: ``(t, u)`` in thesis order (joints may come in any order)."""
    return from_stamp(msg.header.stamp), actuators_from_fields(msg.name, msg.position, msg.velocity, layout)


def actuators_from_fields(
    names: Sequence[str], position: object, velocity: object, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS
) -> np.ndarray:
    """Inverse of :func:`actuator_fields` (validated, as :func:`from_actuators`): u in thesis order, the joints
    in any order."""
    names = tuple(names)
    in_order = names == layout.names  # what our nodes send: no reordering needed
    if not in_order and sorted(names) != sorted(layout.names):
        raise MessageError(f"actuators: joints {list(names)}, expected {list(layout.names)}")
    n = len(names)
    pos = np.asarray(position, dtype=float)
    vel = np.asarray(velocity, dtype=float)
    for field, arr in (("position", pos), ("velocity", vel)):
        if arr.shape != (n,):
            raise MessageError(f"actuators: {field} has {arr.size} values for {n} joints")
    if in_order:
        u = np.where(layout.speed_mask, vel, pos)
    else:
        index = {name: i for i, name in enumerate(names)}
        u = np.empty(layout.size)
        for k, (name, kind) in enumerate(zip(layout.names, layout.kinds, strict=True)):
            u[k] = (vel if kind is ActuatorKind.SPEED else pos)[index[name]]
    if not all_finite(u):
        raise MessageError(f"actuators: non-finite value in {u.tolist()}")
    return u


# ------------------------------------------------------------------------------------------ reference


@dataclass(frozen=True)
class ReferenceSamples:
    """Samples of a reference trajectory (NED): times and η*, η̇*, η̈*.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Absolute sample times [s] (header stamp + time_from_start), strictly increasing.
    eta, eta_dot, eta_ddot : ndarray, shape (N, 3)
        η* [m, m, rad], η̇* [m/s, m/s, rad/s], η̈* [m/s², m/s², rad/s²] in NED (world-frame derivatives
        of η, not body velocities). ψ* is unwrapped along the samples.
    """

    t: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray


def reference_msg(
    t0: float,
    times: np.ndarray,
    eta: np.ndarray,
    eta_dot: np.ndarray | None = None,
    eta_ddot: np.ndarray | None = None,
    frame_id: str = MAP_FRAME,
    joint: str = BODY_FRAME,
) -> MultiDOFJointTrajectory:
    """trajectory_msgs/MultiDOFJointTrajectory of reference samples (ENU in ``map``), joint ``base_link``.

    Parameters
    ----------
    t0 : float
        Header stamp [s]; point k is at ``t0 + times[k]`` (``time_from_start``).
    times : ndarray, shape (N,)
        Offsets from ``t0`` [s], strictly increasing, ≥ 0.
    eta, eta_dot, eta_ddot : ndarray, shape (N, 3)
        η*, η̇*, η̈* (NED). Derivatives default to 0 (set-points). In the message the pose goes to
        ``transforms``, η̇* to ``velocities`` and η̈* to ``accelerations`` (linear x/y, angular z; ENU).
    """
    times = np.asarray(times, dtype=float)
    n = times.size
    if times.shape != (n,) or n == 0:
        raise MessageError("reference: times must be a non-empty 1-D array")
    if not np.isfinite(times).all() or np.any(times < 0) or np.any(np.diff(times) <= 0):
        raise MessageError("reference: times must be finite, >= 0 and strictly increasing")

    def block(name: str, a: np.ndarray | None) -> np.ndarray:
        b = np.zeros((n, 3)) if a is None else np.asarray(a, dtype=float)
        if b.shape != (n, 3) or not np.isfinite(b).all():
            raise MessageError(f"reference: {name} must be finite with shape ({n}, 3), got {b.shape}")
        return b

    eta, eta_dot, eta_ddot = block("eta", eta), block("eta_dot", eta_dot), block("eta_ddot", eta_ddot)
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = to_stamp(t0)
    msg.header.frame_id = frame_id
    msg.joint_names = [joint]
    points = []
    for k in range(n):
        p = MultiDOFJointTrajectoryPoint()
        tf = Transform()
        x, y, yaw = _pose_to_ros(eta[k])
        tf.translation.x, tf.translation.y = x, y
        r = tf.rotation
        r.x, r.y, r.z, r.w = _yaw_quaternion(yaw)
        vel, acc = Twist(), Twist()
        for tw, a in ((vel, eta_dot[k]), (acc, eta_ddot[k])):
            ax, ay, az = _to_ros_vec(a, Frame.WORLD)
            tw.linear.x, tw.linear.y, tw.angular.z = float(ax), float(ay), float(az)
        p.transforms = [tf]
        p.velocities = [vel]
        p.accelerations = [acc]
        p.time_from_start = to_duration(float(times[k]))
        points.append(p)
    msg.points = points
    return msg


def from_reference(msg: MultiDOFJointTrajectory) -> ReferenceSamples:
    """Inverse of :func:`reference_msg`. Missing velocities/accelerations of a point read as 0."""
    if len(msg.joint_names) != 1:
        raise MessageError(f"reference: expected one joint, got {list(msg.joint_names)}")
    n = len(msg.points)
    if n == 0:
        raise MessageError("reference: no points")
    t0 = from_stamp(msg.header.stamp)
    t = np.empty(n)
    eta = np.empty((n, 3))
    eta_dot = np.zeros((n, 3))
    eta_ddot = np.zeros((n, 3))
    for k, p in enumerate(msg.points):
        if len(p.transforms) != 1:
            raise MessageError(f"reference: point {k} has {len(p.transforms)} transforms, expected 1")
        tf = p.transforms[0]
        eta[k] = _pose_from_ros(f"reference point {k}", tf.translation, tf.rotation)
        derivs = (("velocities", p.velocities, eta_dot), ("accelerations", p.accelerations, eta_ddot))
        for name, seq, out in derivs:
            if len(seq) > 1:
                raise MessageError(f"reference: point {k} has {len(seq)} {name}, expected 0 or 1")
            if seq:
                tw = seq[0]
                out[k] = _from_ros_vec(_vec(f"reference point {k} {name}",
                                            (tw.linear.x, tw.linear.y, tw.angular.z), 3), Frame.WORLD)
        t[k] = t0 + from_duration(p.time_from_start)
    if np.any(np.diff(t) <= 0):
        raise MessageError("reference: point times must be strictly increasing")
    eta[:, 2] = np.unwrap(eta[:, 2])
    return ReferenceSamples(t=t, eta=eta, eta_dot=eta_dot, eta_ddot=eta_ddot)


# --------------------------------------------------------------------------------------------- marker


def marker(ns: str, marker_id: int, kind: int, stamp: Time, frame_id: str = MAP_FRAME,
           action: int = Marker.ADD) -> Marker:
    """A visualization_msgs/Marker with its header, namespace, id, type and action set and an identity pose
    (the markers of ``ais/obstacles`` and ``controller/culling`` start from it)."""
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = int(marker_id)
    m.type = kind
    m.action = action
    m.pose.orientation.w = 1.0
    m.frame_locked = False
    return m


def points_msg(ned: np.ndarray) -> list[Point]:
    """geometry_msgs/Points in ``map`` (ENU, z = 0) of world points given as rows [north, east]."""
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in frames.points_ned_to_enu(ned)]


def body_points_msg(frd: np.ndarray) -> list[Point]:
    """geometry_msgs/Points in a body frame (FLU, z = 0) of body points given as rows [forward, starboard]."""
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in frames.points_frd_to_flu(frd)]


def points_from_msg(points: Iterable[Any]) -> np.ndarray:
    """Inverse of :func:`points_msg`: rows [north, east], shape (N, 2) (read duck-typed: ``.x``, ``.y``)."""
    return frames.points_enu_to_ned(np.array([[p.x, p.y] for p in points], dtype=float))


def body_points_from_msg(points: Iterable[Any]) -> np.ndarray:
    """Inverse of :func:`body_points_msg`: rows [forward, starboard], shape (N, 2) (read duck-typed)."""
    return frames.points_flu_to_frd(np.array([[p.x, p.y] for p in points], dtype=float))


# -------------------------------------------------------------------------------------- ais/obstacles
# ``ais/obstacles`` (visualization_msgs/MarkerArray, docs/AIS.md), per target with marker id = MMSI and
# ``header.stamp`` = report time, all in ``map`` (ENU):
# - ns ``footprint``, LINE_STRIP: ``pose`` = target pose (ENU position of the reference point, yaw = ENU heading),
#   ``points`` = closed polygon in the marker's own frame, i.e. body FLU (x forward, y left);
# - ns ``velocity``, ARROW, identity pose, ``points`` = [p, p + v·1 s] in ``map``, v = averaged speed along the
#   course over ground;
# - ns ``name``, TEXT_VIEW_FACING: ``text`` = lines: the vessel name (empty when unknown), then
#   ``type <n> <description>`` when the ship type is known, then ``heading unknown`` for an orientation-free
#   footprint (:func:`obstacle_label_lines` / :func:`parse_obstacle_label`).
# A dropped target gets one DELETE marker per namespace. The reader is duck-typed (rclpy's messages and those
# of a bag reader alike).

FOOTPRINT_NS = "footprint"
VELOCITY_NS = "velocity"
NAME_NS = "name"
HEADING_UNKNOWN_LINE = "heading unknown"
FOOTPRINT_COLOR = (0.6, 0.05, 0.05)  # dark red, as the obstacles of Fig. 10.2
VELOCITY_COLOR = (0.3, 0.6, 1.0)
NAME_COLOR = (1.0, 1.0, 1.0)
OBSTACLE_LINE_WIDTH = 1.0  # m
OBSTACLE_TEXT_HEIGHT = 8.0  # m
_TYPE_LINE = re.compile(r"type (\d{1,2})\b")


def obstacle_label_lines(ob: Obstacle, type_text: str = "") -> list[str]:
    """Lines of the ``name`` marker's text: the name, then ``type <n> <type_text>`` if the type is known,
    then ``heading unknown`` for an orientation-free footprint.

    AIS names are 6-bit text (no line breaks), so the first line is always the whole name."""
    lines = [ob.name]
    if ob.ship_type:
        lines.append(f"type {ob.ship_type} {type_text}".rstrip())
    if not ob.heading_known:
        lines.append(HEADING_UNKNOWN_LINE)
    return lines


def parse_obstacle_label(text: str) -> tuple[str, int, bool]:
    """(name, ship type, heading known) from the ``name`` marker's text (inverse of :func:`obstacle_label_lines`)."""
    lines = text.split("\n")
    ship_type = 0
    for line in lines[1:]:
        m = _TYPE_LINE.match(line)
        if m:
            ship_type = int(m.group(1))
    return lines[0], ship_type, HEADING_UNKNOWN_LINE not in lines[1:]


def _rgba(rgb: tuple[float, float, float]) -> ColorRGBA:
    return ColorRGBA(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)


def obstacle_markers(ob: Obstacle, type_text: str = "", frame_id: str = MAP_FRAME) -> list[Marker]:
    """The three markers of one obstacle (footprint, velocity, name); ``type_text`` describes its ship type."""
    stamp = to_stamp(ob.t_report)
    x_e, y_n, yaw = frames.pose_ned_to_enu(np.array([ob.position[0], ob.position[1], ob.heading]))
    qx, qy, qz, qw = frames.yaw_to_quaternion(float(yaw))

    fp = marker(FOOTPRINT_NS, ob.mmsi, Marker.LINE_STRIP, stamp, frame_id)
    fp.pose.position.x, fp.pose.position.y = float(x_e), float(y_n)
    fp.pose.orientation.x, fp.pose.orientation.y = qx, qy
    fp.pose.orientation.z, fp.pose.orientation.w = qz, qw
    pts = body_points_msg(ob.polygon)
    fp.points = pts + [pts[0]]
    fp.scale.x = OBSTACLE_LINE_WIDTH
    fp.color = _rgba(FOOTPRINT_COLOR)

    p = np.array([ob.position[0], ob.position[1]], dtype=float)
    arrow = marker(VELOCITY_NS, ob.mmsi, Marker.ARROW, stamp, frame_id)
    arrow.points = points_msg(np.array([p, p + ob.velocity]))  # velocity (NED, m/s) · 1 s
    arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.5, 1.5, 1.5  # shaft / head diameter, head length
    arrow.color = _rgba(VELOCITY_COLOR)

    text = marker(NAME_NS, ob.mmsi, Marker.TEXT_VIEW_FACING, stamp, frame_id)
    text.pose.position.x, text.pose.position.y, text.pose.position.z = float(x_e), float(y_n), 10.0
    text.text = "\n".join(obstacle_label_lines(ob, type_text))
    text.scale.z = OBSTACLE_TEXT_HEIGHT
    text.color = _rgba(NAME_COLOR)
    return [fp, arrow, text]


def obstacle_delete_markers(mmsis: Iterable[int], t: float, frame_id: str = MAP_FRAME) -> list[Marker]:
    """DELETE markers (one per namespace) for dropped targets, stamped ``t``."""
    stamp = to_stamp(t)
    return [marker(ns, mmsi, Marker.LINE_STRIP, stamp, frame_id, action=Marker.DELETE)
            for mmsi in mmsis for ns in (FOOTPRINT_NS, VELOCITY_NS, NAME_NS)]


def obstacles_msg(obstacles: Iterable[Obstacle], deleted: Iterable[int], t: float,
                  type_text: Callable[[int], str] = lambda _: "", frame_id: str = MAP_FRAME) -> MarkerArray:
    """The ``ais/obstacles`` message: DELETE markers first (stamped ``t``), then three markers per obstacle;
    ``type_text(ship_type)`` describes a ship type. An obstacle with a non-finite pose is left out."""
    msg = MarkerArray()
    markers = obstacle_delete_markers(deleted, t, frame_id)
    for ob in obstacles:
        if not (math.isfinite(ob.position[0]) and math.isfinite(ob.position[1]) and math.isfinite(ob.heading)):
            continue  # never publish a non-finite pose (cannot happen for decoded reports; guard anyway)
        markers.extend(obstacle_markers(ob, type_text(ob.ship_type), frame_id))
    msg.markers = markers
    return msg


def from_obstacles(msg: Any) -> tuple[list[Obstacle], list[int]]:
    """Inverse of :func:`obstacles_msg`: ``(obstacles, deleted)``.

    ``obstacles`` has one :class:`~msv_model.obstacles.Obstacle` per ``footprint`` marker with action ADD, in
    message order; ``deleted`` the MMSIs of the targets dropped (DELETE markers of ns ``footprint``). Velocity
    and name markers are matched to footprints by id (MMSI); a footprint without a velocity marker gets speed 0
    and course = heading. Read duck-typed (attribute access only).
    """
    footprints: dict[int, Any] = {}
    arrows: dict[int, Any] = {}
    labels: dict[int, tuple[str, int, bool]] = {}
    deleted: list[int] = []
    for m in msg.markers:
        if m.action == Marker.DELETE:
            if m.ns == FOOTPRINT_NS:
                deleted.append(int(m.id))
            continue
        if m.ns == FOOTPRINT_NS:
            footprints[int(m.id)] = m
        elif m.ns == VELOCITY_NS and len(m.points) >= 2:
            arrows[int(m.id)] = m
        elif m.ns == NAME_NS:
            labels[int(m.id)] = parse_obstacle_label(str(m.text))
    out: list[Obstacle] = []
    for mmsi, m in footprints.items():
        q = m.pose.orientation
        yaw_enu = frames.quaternion_to_yaw(q.x, q.y, q.z, q.w)
        ned = frames.pose_enu_to_ned(np.array([m.pose.position.x, m.pose.position.y, yaw_enu]))
        polygon_frd = body_points_from_msg(m.points)
        if len(polygon_frd) > 1 and np.allclose(polygon_frd[0], polygon_frd[-1]):
            polygon_frd = polygon_frd[:-1]  # the closing point
        sog, course = 0.0, float(ned[2])
        a = arrows.get(mmsi)
        if a is not None:
            ends = points_from_msg(a.points[:2])
            v_n, v_e = ends[1] - ends[0]  # velocity·1 s, NED
            sog = math.hypot(v_e, v_n)
            if sog > 0.0:
                course = math.atan2(v_e, v_n) % (2.0 * math.pi)
        name, ship_type, heading_known = labels.get(mmsi, ("", 0, True))
        out.append(Obstacle(mmsi=mmsi, t_report=from_stamp(m.header.stamp), position=ned[:2].copy(),
                            heading=float(ned[2]) % (2.0 * math.pi), sog=sog, course=course,
                            polygon=polygon_frd, name=name, ship_type=ship_type, heading_known=heading_known))
    return out, deleted


# ----------------------------------------------------------------------------------------------- path


def path_msg(
    t: float, eta: np.ndarray, times: np.ndarray | None = None, frame_id: str = MAP_FRAME
) -> Path:
    """nav_msgs/Path of poses or waypoints (NED).

    Parameters
    ----------
    t : float
        Header stamp [s].
    eta : ndarray, shape (N, 3) or (N, 2)
        Poses [x_n, y_e, ψ] or waypoints [x_n, y_e] (heading 0 = north).
    times : ndarray, shape (N,), optional
        Stamp of each pose [s] (e.g. an MPC prediction); default ``t`` for all.
    """
    a = np.asarray(eta, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise MessageError(f"path: expected shape (N, 2) or (N, 3), got {a.shape}")
    if a.shape[1] == 2:
        a = np.column_stack([a, np.zeros(len(a))])
    if not np.isfinite(a).all():
        raise MessageError("path: non-finite pose")
    n = len(a)
    ts = np.full(n, float(t)) if times is None else np.asarray(times, dtype=float)
    if ts.shape != (n,):
        raise MessageError(f"path: {ts.size} times for {n} poses")
    msg = Path()
    msg.header.stamp = to_stamp(t)
    msg.header.frame_id = frame_id
    poses = []
    for k in range(n):
        ps = PoseStamped()
        ps.header.stamp = to_stamp(float(ts[k]))
        ps.header.frame_id = frame_id
        x, y, yaw = _pose_to_ros(a[k])
        ps.pose.position.x, ps.pose.position.y = x, y
        o = ps.pose.orientation
        o.x, o.y, o.z, o.w = _yaw_quaternion(yaw)
        poses.append(ps)
    msg.poses = poses
    return msg


def from_path(msg: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """Inverse of :func:`path_msg`: ``(t, eta (N, 3) NED, times (N,))``."""
    n = len(msg.poses)
    eta = np.empty((n, 3))
    times = np.empty(n)
    for k, ps in enumerate(msg.poses):
        eta[k] = _pose_from_ros(f"path pose {k}", ps.pose.position, ps.pose.orientation)
        times[k] = from_stamp(ps.header.stamp)
    return from_stamp(msg.header.stamp), eta, times


# ---------------------------------------------------------------------------------------- diagnostics


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


def format_value(value: object) -> str:
    """KeyValue text of a value: floats with 9 significant digits (round trip to ~1e-9 relative)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float | np.floating):
        return f"{float(value):.9g}"
    if isinstance(value, np.ndarray | list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


def diagnostics_msg(
    t: float,
    name: str,
    values: Mapping[str, object],
    level: Level = Level.OK,
    message: str = "",
    hardware_id: str = "msv",
) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one status ``name`` holding ``values`` as KeyValue strings."""
    status = DiagnosticStatus()
    status.level = bytes([int(level)])
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=format_value(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = to_stamp(t)
    msg.status = [status]
    return msg


def parse_value(text: str) -> float | str | list[float]:
    """Inverse of :func:`format_value` for numbers and lists of numbers; other text stays a string."""
    s = text.strip()
    if s in ("true", "false"):
        return 1.0 if s == "true" else 0.0
    if s.startswith("[") and s.endswith("]"):
        try:
            return [float(v) for v in s[1:-1].split(",") if v.strip()]
        except ValueError:
            return text
    try:
        return float(s)
    except ValueError:
        return text


@dataclass(frozen=True)
class DiagnosticsReading:
    """One status of a DiagnosticArray, values parsed with :func:`parse_value`."""

    t: float
    name: str
    level: Level
    message: str
    values: dict[str, float | str | list[float]]


def from_diagnostics(msg: DiagnosticArray) -> list[DiagnosticsReading]:
    """Statuses of a DiagnosticArray with numeric values parsed."""
    t = from_stamp(msg.header.stamp)
    out = []
    for s in msg.status:
        raw_level = s.level
        lvl = raw_level[0] if isinstance(raw_level, bytes | bytearray) else int(raw_level)
        try:
            level = Level(lvl)
        except ValueError:
            raise MessageError(f"diagnostics: unknown level {lvl}") from None
        out.append(DiagnosticsReading(t=t, name=s.name, level=level, message=s.message,
                                      values={kv.key: parse_value(kv.value) for kv in s.values}))
    return out


__all__: Sequence[str] = [
    "BODY_FRAME",
    "CYBERSHIP2_ACTUATORS",
    "MAP_FRAME",
    "MARINER_ACTUATORS",
    "ActuatorLayout",
    "DiagnosticsReading",
    "Frame",
    "Level",
    "MessageError",
    "ReferenceSamples",
    "actuators_msg",
    "clock_msg",
    "diagnostics_msg",
    "format_value",
    "from_actuators",
    "from_clock",
    "from_diagnostics",
    "from_duration",
    "from_odometry",
    "from_path",
    "from_pose_measurement",
    "from_reference",
    "from_stamp",
    "from_vector3_stamped",
    "from_wrench",
    "odometry_msg",
    "parse_value",
    "path_msg",
    "pose_measurement_msg",
    "reference_msg",
    "stamp_ns",
    "to_duration",
    "to_stamp",
    "vector3_stamped_msg",
    "wrench_msg",
]
