"""Serialized messages <-> numpy for the topics of the control loop: the fast path of :mod:`msv_ros.convert`.

rclpy turns every received message into Python objects (one ``__init__`` per nested message, field by field)
and every published one back: on this machine taking a ``nav_msgs/Odometry`` costs ~110-140 us, of which the
transport is ~7 us (a *raw* take, ``create_subscription(..., raw=True)``), and publishing one ~50 us plus the
~25 us of building it, against ~10 us for publishing its serialized bytes (``Publisher.publish(bytes)``).
A lockstep step of the DP graph moves about a dozen such messages, so this conversion, not DDS, was most of
the graph's cost (docs/BENCHMARKS.md, DP node graph). The nodes therefore subscribe to the loop's topics raw
and publish bytes, and this module reads and writes those bytes directly, the way ``ros2 topic hz`` and
rosbag2 avoid deserializing.

The format is OMG CDR (XCDR1, "plain CDR"), which rmw_fastrtps uses for ROS 2 messages: a 4-byte
encapsulation header (``00 01`` = little endian, then 2 option bytes), then the fields in declaration order,
each primitive aligned to its size counted from the end of the header; a string is a uint32 length (with the
terminating NUL) and its bytes; a sequence a uint32 count and its elements. Only the standard types of the
loop are handled (``rosgraph_msgs/Clock``, ``nav_msgs/Odometry``, ``geometry_msgs/PoseWithCovarianceStamped``,
``WrenchStamped``, ``Vector3Stamped``, ``sensor_msgs/JointState``); other encodings (big endian from another
machine's publisher, CDR2 from one configured for it) and message objects go through rclpy's own
deserialization instead.

The meaning of every field (frames, covariance blocks, joint names, validation) is not repeated here: each
function places the values of the ``*_fields`` / ``*_values`` helpers of :mod:`msv_ros.convert` into the byte
layout, or hands the values it read to the ``*_from_fields`` / ``*_from_values`` readers there (Odometry: its 85
float64, which ``convert.from_odometry`` reads through the same function). So ``decode_X(serialize(msg))`` returns what
``convert.from_X(msg)`` returns, and ``deserialize(encode_X(...))`` is ``convert.X_msg(...)``
(test/unit/test_ros_wire.py checks both on random values, and the errors). Malformed bytes (truncated, a
length past the end) raise :class:`msv_ros.convert.MessageError` like any other bad message.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_ros import convert
from msv_ros.convert import BODY_FRAME, CYBERSHIP2_ACTUATORS, MAP_FRAME, ActuatorLayout, Frame, MessageError

#: CDR encapsulation header of little-endian plain CDR (what rmw_fastrtps writes on this machine)
ENCAPSULATION_LE = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_NS = 1_000_000_000
_RAW = (bytes, bytearray, memoryview)


def is_serialized(data: object) -> bool:
    """True for the bytes of a raw subscription, False for a message object."""
    return isinstance(data, _RAW)


# ------------------------------------------------------------------------------------------ writing


class _Writer:
    """Appends CDR fields to a buffer that starts with the little-endian encapsulation header."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION_LE)

    def _align(self, n: int) -> None:
        r = (len(self.buf) - 4) % n
        if r:
            self.buf += bytes(n - r)

    def time(self, ns: int) -> None:
        self._align(4)
        self.buf += _time_bytes(ns)

    def header(self, ns: int, frame_id: str) -> None:
        self.time(ns)
        self.string(frame_id)

    def string(self, s: str) -> None:
        b = s.encode()
        self._align(4)
        self.buf += _U32.pack(len(b) + 1)
        self.buf += b
        self.buf += b"\0"

    def doubles(self, values: np.ndarray) -> None:
        """A fixed-size array of float64 (or consecutive float64 fields)."""
        self._align(8)
        self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def double_seq(self, values: np.ndarray) -> None:
        self._align(4)
        self.buf += _U32.pack(len(values))
        if len(values):
            self.doubles(values)

    def string_seq(self, items: Sequence[str]) -> None:
        self._align(4)
        self.buf += _U32.pack(len(items))
        for s in items:
            self.string(s)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def _time_bytes(ns: int) -> bytes:
    """builtin_interfaces/Time of ``ns`` nanoseconds (sec, nanosec)."""
    sec, nanosec = divmod(ns, _NS)
    if not -(2**31) <= sec < 2**31:
        raise MessageError(f"stamp: {ns * 1e-9} s does not fit builtin_interfaces/Time")
    return _TIME.pack(sec, nanosec)


@functools.lru_cache(maxsize=32)
def _after_stamp(strings: tuple[str, ...]) -> bytes:
    """The CDR of ``strings`` right after a leading Header stamp, padded to the next float64 boundary: the
    bytes between the stamp and the first float64 of a message whose strings (frame ids) are these. Written
    once per frame pair; a reader that finds exactly them (:meth:`_Reader.match`) skips decoding them."""
    w = _Writer()
    w.time(0)
    for s in strings:
        w.string(s)
    w._align(8)
    return bytes(w.buf[4 + _TIME.size :])


def _stamped_values(ns: int, strings: tuple[str, ...], values: np.ndarray) -> bytes:
    """A message that is a Header stamp, the strings ``strings`` and then only float64 fields (``values``)."""
    return b"".join((ENCAPSULATION_LE, _time_bytes(ns), _after_stamp(strings),
                     np.ascontiguousarray(values, dtype="<f8").tobytes()))


def _stamp(t: float, stamp_ns: int | None) -> int:
    """Nanoseconds of the stamp: ``stamp_ns`` if given (an exact stamp passed on), else ``t`` rounded as
    :func:`msv_ros.convert.to_stamp` does."""
    if stamp_ns is not None:
        return int(stamp_ns)
    if not math.isfinite(t):
        raise MessageError(f"stamp: non-finite time {t}")
    return round(t * 1e9)


def encode_clock(t: float, stamp_ns: int | None = None) -> bytes:
    """Serialized :func:`msv_ros.convert.clock_msg`."""
    w = _Writer()
    w.time(_stamp(t, stamp_ns))
    return w.bytes()


def encode_odometry(
    t: float,
    eta: np.ndarray,
    nu: np.ndarray,
    P: np.ndarray | None = None,
    frame_id: str = MAP_FRAME,
    child_frame_id: str = BODY_FRAME,
    stamp_ns: int | None = None,
) -> bytes:
    """Serialized :func:`msv_ros.convert.odometry_msg` (same arguments; ``stamp_ns`` overrides ``t``'s stamp)."""
    values = convert.odometry_values(eta, nu, P)  # 7 + 36 + 6 + 36 float64, contiguous after child_frame_id
    return _stamped_values(_stamp(t, stamp_ns), (frame_id, child_frame_id), values)


def encode_pose_measurement(t: float, eta: np.ndarray, R: np.ndarray, frame_id: str = MAP_FRAME) -> bytes:
    """Serialized :func:`msv_ros.convert.pose_measurement_msg`."""
    pose, cov = convert.pose_measurement_fields(eta, R)
    return _stamped_values(_stamp(t, None), (frame_id,), np.concatenate((pose, cov)))


def encode_wrench(t: float, tau: np.ndarray, frame: Frame, stamp_ns: int | None = None) -> bytes:
    """Serialized :func:`msv_ros.convert.wrench_msg`."""
    return _stamped_values(_stamp(t, stamp_ns), (frame.value,), np.array(convert.wrench_fields(tau, frame)))


def encode_vector3_stamped(t: float, vec: np.ndarray, frame: Frame) -> bytes:
    """Serialized :func:`msv_ros.convert.vector3_stamped_msg`."""
    return _stamped_values(_stamp(t, None), (frame.value,), np.array(convert.vector3_fields(vec, frame)))


def encode_actuators(
    t: float, u: np.ndarray, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS, stamp_ns: int | None = None
) -> bytes:
    """Serialized :func:`msv_ros.convert.actuators_msg` (``effort`` empty, ``frame_id`` empty)."""
    pos, vel = convert.actuator_fields(u, layout)
    w = _Writer()
    w.buf += _time_bytes(_stamp(t, stamp_ns))
    w.buf += _frame_and_names(layout.names)  # the empty frame_id and the joint names, written once
    w.double_seq(pos)
    w.double_seq(vel)
    w.double_seq(_NO_VALUES)
    return w.bytes()


# ------------------------------------------------------------------------------------------ reading


class _OtherEncoding(Exception):
    """Not little-endian plain CDR (big endian, or CDR2 from a publisher that chose it): rclpy deserializes it."""


class _Reader:
    """Reads CDR fields of one little-endian message; any inconsistency raises MessageError."""

    __slots__ = ("data", "pos", "name")

    def __init__(self, data: bytes, name: str) -> None:
        self.name = name
        if len(data) < 4 or data[0] != 0:
            raise MessageError(f"{name}: not a CDR message ({len(data)} bytes)")
        if data[1] != 0x01:
            raise _OtherEncoding
        self.data = data
        self.pos = 4

    def fail(self, why: str) -> MessageError:
        return MessageError(f"{self.name}: malformed CDR ({len(self.data)} bytes): {why}")

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def _u32(self) -> int:
        self._align(4)
        if self.pos + 4 > len(self.data):
            raise self.fail("truncated")
        (n,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return n

    def time_ns(self) -> tuple[int, float]:
        """``(ns, seconds)``: the stamp exactly and as :func:`msv_ros.convert.from_stamp` gives it."""
        self._align(4)
        if self.pos + 8 > len(self.data):
            raise self.fail("truncated stamp")
        sec, nanosec = _TIME.unpack_from(self.data, self.pos)
        self.pos += 8
        return sec * _NS + nanosec, sec + 1e-9 * nanosec  # as convert.from_stamp

    def string(self) -> str:
        n = self._u32()
        end = self.pos + n
        if n == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise self.fail("bad string")
        try:
            s = bytes(self.data[self.pos : end - 1]).decode()
        except UnicodeDecodeError:
            raise self.fail("string is not UTF-8") from None
        self.pos = end
        return s

    def doubles(self, n: int) -> np.ndarray:
        self._align(8)
        end = self.pos + 8 * n
        if end > len(self.data):
            raise self.fail("truncated")
        a = np.frombuffer(self.data, dtype="<f8", count=n, offset=self.pos)
        self.pos = end
        return a

    def double_seq(self) -> np.ndarray:
        n = self._u32()
        if 8 * n > len(self.data) - self.pos:
            raise self.fail(f"sequence of {n} values past the end")
        return self.doubles(n) if n else np.empty(0)

    def match(self, blob: bytes) -> bool:
        """Skip ``blob`` (4-aligned, e.g. :func:`_names_blob`) if the data continue with exactly it."""
        self._align(4)
        end = self.pos + len(blob)
        if self.data[self.pos : end] != blob:
            return False
        self.pos = end
        return True

    def string_seq(self) -> list[str]:
        n = self._u32()
        if 4 * n > len(self.data) - self.pos:
            raise self.fail(f"sequence of {n} strings past the end")
        return [self.string() for _ in range(n)]


_NO_VALUES = np.empty(0)


@functools.lru_cache(maxsize=16)
def _frame_and_names(names: tuple[str, ...]) -> bytes:
    """What follows the stamp of a JointState as :func:`encode_actuators` writes it: the empty frame_id and the
    string sequence ``names``."""
    w = _Writer()
    w.time(0)
    w.string("")
    w.string_seq(names)
    return bytes(w.buf[4 + _TIME.size :])


@functools.lru_cache(maxsize=16)
def _names_blob(names: tuple[str, ...]) -> bytes:
    """The CDR of the string sequence ``names`` as :class:`_Writer` writes it (from a 4-aligned offset)."""
    w = _Writer()
    w.string_seq(names)
    return bytes(w.buf[4:])


def _reader(data: object, name: str) -> _Reader | None:
    """A reader of little-endian plain CDR bytes; None for a message object or another encoding, which take
    rclpy's path (:func:`_message` and the ``convert.from_*`` reader)."""
    if not is_serialized(data):
        return None
    try:
        return _Reader(data, name)  # type: ignore[arg-type]
    except _OtherEncoding:
        return None


def _message(data: object, cls: type, name: str):
    """``data`` as a message of ``cls``: itself if it is one, else deserialized by rclpy."""
    if not isinstance(data, _RAW):  # a message object (is_serialized, spelt out for the type checker)
        return data
    try:
        return deserialize_message(bytes(data), cls)
    except Exception as e:  # noqa: BLE001 - rclpy raises several types for bad bytes
        raise MessageError(f"{name}: cannot deserialize: {e}") from None


def _stamped_doubles(r: _Reader, n: int, likely: str = MAP_FRAME) -> tuple[float, str, np.ndarray]:
    """``(t, frame_id, n float64)``: a Header followed by ``n`` consecutive float64 fields. A frame_id equal
    to ``likely`` is recognised by its bytes (:func:`_after_stamp`) instead of being decoded."""
    _, t = r.time_ns()
    frame_id = likely if r.match(_after_stamp((likely,))) else r.string()
    return t, frame_id, r.doubles(n)


def stamp_ns(data: object) -> int:
    """Exact header stamp (ns) of a serialized message whose first field is a Header (or of a message)."""
    if not is_serialized(data):
        return convert.stamp_ns(data.header.stamp)  # type: ignore[attr-defined]
    try:
        return _Reader(data, "stamp").time_ns()[0]  # type: ignore[arg-type]
    except _OtherEncoding:  # plain CDR / CDR2 big endian (00 00, 00 06) or CDR2 little endian (00 07)
        if data[1] not in (0x00, 0x06, 0x07):  # type: ignore[index]
            raise MessageError(f"stamp: unsupported CDR encapsulation {bytes(data[:2]).hex()}") from None  # type: ignore[index]
        if len(data) < 12:  # type: ignore[arg-type]
            raise MessageError(f"stamp: truncated message ({len(data)} bytes)") from None  # type: ignore[arg-type]
        sec, nanosec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)  # type: ignore[arg-type,index]
        return sec * _NS + nanosec


def stamp_s(data: object) -> float:
    """Header stamp in seconds, as :func:`msv_ros.convert.from_stamp` gives it, of serialized bytes (or of a
    message); for a reply that must carry the stamp even when the rest of the message is rejected."""
    if not is_serialized(data):
        return convert.from_stamp(data.header.stamp)  # type: ignore[attr-defined]
    return convert.from_stamp_ns(stamp_ns(data))


def decode_clock(data: object) -> float:
    """:func:`msv_ros.convert.from_clock` of serialized bytes (or of a message)."""
    r = _reader(data, "clock")
    if r is None:
        return convert.from_clock(_message(data, Clock, "clock"))
    return r.time_ns()[1]


class _LastDecoded:
    """The last serialized message one decoder read and its values, kept as one value.

    The nodes of one process (a container) receive the same message (odometry: controller, allocation, AIS
    bridge; actuators: simulator, estimator); each after the first gets copies of the values instead of decoding
    it again (a bytes comparison, ~2.5 us against ~35 us for decoding an odometry; the arrays returned are
    always the caller's own). So this is shared by the nodes of a process on purpose: per node it would never
    hit. The bytes, what they were decoded with (``extra``, e.g. a layout) and the values are one tuple,
    read once and replaced whole, so a node of another thread never gets the values of one message for the
    bytes of another. A decode that fails is never kept."""

    __slots__ = ("kept",)

    def __init__(self) -> None:
        self.kept: tuple[bytes, object, tuple[Any, ...]] | None = None

    def get(self, data: object, extra: object = None) -> tuple[Any, ...] | None:
        """Copies of the values of ``data`` (decoded with ``extra``, e.g. a layout) if they are the last kept."""
        kept = self.kept  # one read: the bytes, extra and values below belong together
        if kept is not None and kept[1] is extra and isinstance(data, bytes) and data == kept[0]:
            return _copies(kept[2])
        return None

    def keep(self, data: object, values: tuple[Any, ...], extra: object = None) -> None:
        if isinstance(data, bytes):
            self.kept = (data, extra, _copies(values))


def _copies(values: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(v.copy() if isinstance(v, np.ndarray) else v for v in values)


_last_odometry = _LastDecoded()


def decode_odometry(data: object) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`msv_ros.convert.from_odometry` of serialized bytes (or of a message): ``(t, eta, nu, P)``.

    The last bytes decoded and their values are kept (:class:`_LastDecoded`).
    """
    kept = _last_odometry.get(data)
    if kept is not None:
        return kept
    r = _reader(data, "odometry")
    if r is None:
        return convert.from_odometry(_message(data, Odometry, "odometry"))
    _, t = r.time_ns()
    if not r.match(_after_stamp((MAP_FRAME, BODY_FRAME))):  # frame ids: not checked (as convert.from_odometry)
        r.string()
        r.string()
    eta, nu, P = convert.odometry_from_values(r.doubles(convert.ODOMETRY_VALUES))
    _last_odometry.keep(data, (t, eta, nu, P))
    return t, eta, nu, P


def decode_pose_measurement(data: object, frame_id: str = MAP_FRAME) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`msv_ros.convert.from_pose_measurement` of serialized bytes (or of a message): ``(t, eta, R)``.

    The header's frame_id must be ``frame_id`` (default ``map``, the world frame the pose is given in); a pose
    in another frame (``base_link``, ``odom``, a typo, empty) cannot be fused and is a :class:`MessageError`
    naming both. The covariance is returned as it is (its checks belong to the user of R).
    """
    r = _reader(data, "pose_measurement")
    if r is None:
        msg = _message(data, PoseWithCovarianceStamped, "pose_measurement")
        _check_frame("pose_measurement", msg.header.frame_id, frame_id)
        return convert.from_pose_measurement(msg)
    t, got, v = _stamped_doubles(r, 43, frame_id)
    _check_frame("pose_measurement", got, frame_id)
    eta, R = convert.pose_with_cov_from_fields("pose_measurement", v[0:7].tolist(), v[7:43])
    return t, eta, R


def _check_frame(name: str, got: str, expected: str) -> None:
    if got != expected:
        raise MessageError(f"{name}: frame_id {got!r}, expected {expected!r}")


def decode_wrench(data: object, expected: Frame | None = None) -> tuple[float, np.ndarray, Frame]:
    """:func:`msv_ros.convert.from_wrench` of serialized bytes (or of a message): ``(t, tau, frame)``."""
    r = _reader(data, "wrench")
    if r is None:
        return convert.from_wrench(_message(data, WrenchStamped, "wrench"), expected)
    t, frame_id, v = _stamped_doubles(r, 6, (expected or Frame.BODY).value)
    tau, frame = convert.wrench_from_fields(frame_id, v.tolist(), expected)
    return t, tau, frame


def decode_vector3_stamped(data: object, expected: Frame | None = None) -> tuple[float, np.ndarray, Frame]:
    """:func:`msv_ros.convert.from_vector3_stamped` of serialized bytes (or of a message)."""
    r = _reader(data, "vector3")
    if r is None:
        return convert.from_vector3_stamped(_message(data, Vector3Stamped, "vector3"), expected)
    t, frame_id, v = _stamped_doubles(r, 3, (expected or Frame.BODY).value)
    vec, frame = convert.vector3_from_fields(frame_id, v.tolist(), expected)
    return t, vec, frame


_last_actuators = _LastDecoded()  # the simulator and the estimator of a container read the same command


def decode_actuators(data: object, layout: ActuatorLayout = CYBERSHIP2_ACTUATORS) -> tuple[float, np.ndarray]:
    """:func:`msv_ros.convert.from_actuators` of serialized bytes (or of a message): ``(t, u)``. The last bytes
    decoded with ``layout`` and their values are kept (:class:`_LastDecoded`)."""
    kept = _last_actuators.get(data, layout)
    if kept is not None:
        return kept
    r = _reader(data, "actuators")
    if r is None:
        return convert.from_actuators(_message(data, JointState, "actuators"), layout)
    _, t = r.time_ns()
    # the frame and joints as our nodes write them (zero padding): no string to decode; else one by one
    names: Sequence[str]
    if r.match(_frame_and_names(layout.names)):
        names = layout.names
    else:
        r.string()
        names = layout.names if r.match(_names_blob(layout.names)) else r.string_seq()
    position = r.double_seq()
    velocity = r.double_seq()
    u = convert.actuators_from_fields(names, position, velocity, layout)
    _last_actuators.keep(data, (t, u), layout)
    return t, u
