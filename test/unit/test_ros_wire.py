"""msv_ros.wire: the serialized fast path means exactly what msv_ros.convert means.

Both directions against rclpy's own CDR (``serialize_message`` / ``deserialize_message``) on random values:
``decode_X(serialize(convert.X_msg(...)))`` equals ``convert.from_X(convert.X_msg(...))`` bit for bit, and
``deserialize(encode_X(...))`` equals ``convert.X_msg(...)``; the same errors for bad values; malformed bytes
(truncated, lengths past the end, not CDR) are a MessageError, never another exception; big-endian CDR and
message objects take rclpy's path.
"""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_ros import convert as cv
from msv_ros import wire
from msv_ros.convert import CYBERSHIP2_ACTUATORS, MARINER_ACTUATORS, Frame, MessageError

N_RANDOM = 40


def _rng(k: int) -> np.random.Generator:
    return np.random.default_rng(20261217 + k)


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _same(a, b) -> None:
    """Equal tuples of floats / arrays / enums, bit for bit."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and np.array_equal(x, y), (x, y)
        else:
            assert x == y, (x, y)


def _t(rng: np.random.Generator) -> float:
    return float(rng.choice([0.0, 0.01 * rng.integers(0, 40000), rng.uniform(0, 1e5)]))


# --------------------------------------------------------------------------------- decode == convert


@pytest.mark.parametrize("k", range(N_RANDOM))
def test_decode_equals_convert_on_random_messages(k):
    rng = _rng(k)
    t = _t(rng)
    eta = rng.normal(scale=50, size=3)
    nu = rng.normal(size=3)
    P = _spd(rng, 6)
    m = cv.odometry_msg(t, eta, nu, P)
    _same(wire.decode_odometry(serialize_message(m)), cv.from_odometry(m))
    m = cv.pose_measurement_msg(t, eta, _spd(rng, 3))
    _same(wire.decode_pose_measurement(serialize_message(m)), cv.from_pose_measurement(m))
    frame = Frame.BODY if k % 2 else Frame.WORLD
    m = cv.wrench_msg(t, rng.normal(size=3), frame)
    _same(wire.decode_wrench(serialize_message(m), frame), cv.from_wrench(m, frame))
    m = cv.vector3_stamped_msg(t, rng.normal(size=3), frame)
    _same(wire.decode_vector3_stamped(serialize_message(m)), cv.from_vector3_stamped(m))
    m = cv.actuators_msg(t, rng.normal(size=5))
    _same(wire.decode_actuators(serialize_message(m)), cv.from_actuators(m))
    m = cv.clock_msg(t)
    assert wire.decode_clock(serialize_message(m)) == cv.from_clock(m)
    for msg in (cv.odometry_msg(t, eta, nu), cv.wrench_msg(t, eta, frame), cv.actuators_msg(t, nu[[0, 1, 2, 0, 1]])):
        raw = serialize_message(msg)
        assert wire.stamp_ns(raw) == cv.stamp_ns(msg.header.stamp)
        assert wire.stamp_s(raw) == cv.from_stamp(msg.header.stamp)


def test_decode_reads_fields_convert_ignores_and_foreign_layouts():
    """Whatever another publisher puts in the fields the loop does not use (frame ids, z, roll, effort, joint
    order, odd string lengths that shift the alignment) is read past exactly as rclpy does."""
    rng = _rng(100)
    m = cv.odometry_msg(3.5, rng.normal(size=3), rng.normal(size=3), _spd(rng, 6))
    m.header.frame_id, m.child_frame_id = "odom_frame_x", "b"  # lengths 13 and 2: other paddings
    m.pose.pose.position.z = 7.0
    m.twist.twist.linear.z = -2.0
    m.twist.twist.angular.x = 0.5
    _same(wire.decode_odometry(serialize_message(m)), cv.from_odometry(m))
    j = cv.actuators_msg(1.0, rng.normal(size=5))
    order = [3, 0, 4, 1, 2]
    j.name = [j.name[i] for i in order]
    j.position = [j.position[i] for i in order]
    j.velocity = [j.velocity[i] for i in order]
    j.effort = [1.0, 2.0, 3.0]
    j.header.frame_id = "xyz"
    _same(wire.decode_actuators(serialize_message(j)), cv.from_actuators(j))
    r = JointState(name=["rudder"], position=[0.1], velocity=[0.0])
    _same(wire.decode_actuators(serialize_message(r), MARINER_ACTUATORS), cv.from_actuators(r, MARINER_ACTUATORS))


# --------------------------------------------------------------------------------- encode == convert


def _msg_equal(a, b) -> None:
    """Messages equal field by field (numpy covariance arrays included)."""
    assert type(a) is type(b)
    for name in a.get_fields_and_field_types():
        x, y = getattr(a, name), getattr(b, name)
        if hasattr(x, "get_fields_and_field_types"):
            _msg_equal(x, y)
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert np.array_equal(np.asarray(x), np.asarray(y)), name
        else:
            assert list(x) == list(y) if isinstance(x, (list, tuple)) or hasattr(x, "tolist") else x == y, name


@pytest.mark.parametrize("k", range(N_RANDOM))
def test_encode_deserializes_to_the_convert_message(k):
    rng = _rng(1000 + k)
    t = _t(rng)
    eta, nu, P = rng.normal(scale=50, size=3), rng.normal(size=3), _spd(rng, 6)
    frame = Frame.BODY if k % 2 else Frame.WORLD
    cases = [
        (wire.encode_odometry(t, eta, nu, P), cv.odometry_msg(t, eta, nu, P)),
        (wire.encode_odometry(t, eta, nu), cv.odometry_msg(t, eta, nu)),
        (wire.encode_pose_measurement(t, eta, P[:3, :3]), cv.pose_measurement_msg(t, eta, P[:3, :3])),
        (wire.encode_wrench(t, nu, frame), cv.wrench_msg(t, nu, frame)),
        (wire.encode_vector3_stamped(t, nu[:2], frame), cv.vector3_stamped_msg(t, nu[:2], frame)),
        (wire.encode_actuators(t, rng.normal(size=5)), None),
        (wire.encode_actuators(t, rng.normal(size=1), MARINER_ACTUATORS), None),
        (wire.encode_clock(t), cv.clock_msg(t)),
    ]
    u5 = rng.normal(size=5)
    cases[5] = (wire.encode_actuators(t, u5), cv.actuators_msg(t, u5))
    u1 = rng.normal(size=1)
    cases[6] = (wire.encode_actuators(t, u1, MARINER_ACTUATORS), cv.actuators_msg(t, u1, MARINER_ACTUATORS))
    for raw, expected in cases:
        assert raw[:4] == wire.ENCAPSULATION_LE
        _msg_equal(deserialize_message(raw, type(expected)), expected)


def test_encode_with_an_exact_stamp():
    ns = 12 * 1_000_000_000 + 340_000_001  # not the rounding of any t it is sent with
    for raw in (wire.encode_actuators(0.0, np.zeros(5), stamp_ns=ns), wire.encode_wrench(0.0, np.ones(3), Frame.BODY,
                                                                                         stamp_ns=ns),
                wire.encode_odometry(0.0, np.zeros(3), np.zeros(3), stamp_ns=ns), wire.encode_clock(0.0, ns)):
        assert wire.stamp_ns(raw) == ns
    with pytest.raises(MessageError, match="does not fit"):
        wire.encode_clock(0.0, 2**31 * 1_000_000_000)


def test_odometry_decoded_again_gives_each_caller_its_own_arrays():
    """decode_odometry keeps the last bytes' values (the nodes of a container receive the same odometry): a
    second decode of those bytes returns the same values in new arrays, whatever the first caller did to its."""
    rng = _rng(101)
    m = cv.odometry_msg(2.25, rng.normal(size=3), rng.normal(size=3), _spd(rng, 6))
    raw = serialize_message(m)
    first = wire.decode_odometry(raw)
    for a in first[1:]:
        a[...] = 12345.0  # the caller's own arrays
    second = wire.decode_odometry(bytes(bytearray(raw)))  # equal bytes, another object
    _same(second, cv.from_odometry(m))
    assert all(a is not b for a, b in zip(first[1:], second[1:], strict=True))
    other = cv.odometry_msg(2.26, rng.normal(size=3), rng.normal(size=3))
    _same(wire.decode_odometry(serialize_message(other)), cv.from_odometry(other))
    bad = cv.odometry_msg(2.25, np.zeros(3), np.zeros(3))
    bad.twist.twist.angular.z = float("nan")
    for _ in range(2):  # an error is never kept: the same bytes raise again
        with pytest.raises(MessageError, match="non-finite twist"):
            wire.decode_odometry(serialize_message(bad))


def test_actuators_decoded_again_give_each_caller_its_own_array(monkeypatch):
    """decode_actuators keeps the last bytes' values too (the simulator and the estimator of a container get the
    same command), per layout: the same bytes read with another layout are decoded with it."""
    reads: list[str] = []
    reader = wire._reader
    monkeypatch.setattr(wire, "_reader", lambda data, name: reads.append(name) or reader(data, name))
    u = np.array([12.0, 0.1, -3.0, -0.2, 40.0])
    raw = wire.encode_actuators(1.5, u, stamp_ns=1_500_000_000)
    t, first = wire.decode_actuators(raw)
    first[...] = 0.0  # the caller's own array
    t2, second = wire.decode_actuators(bytes(bytearray(raw)))
    assert t2 == t == 1.5 and second is not first and len(reads) == 1  # the second: the kept values
    np.testing.assert_array_equal(second, u)
    with pytest.raises(MessageError, match="joints"):  # not the kept answer: decoded with this layout
        wire.decode_actuators(raw, MARINER_ACTUATORS)
    assert len(reads) == 2
    bad = wire.encode_actuators(1.6, u, stamp_ns=1_600_000_000).replace(
        np.float64(u[0]).tobytes(), np.float64(np.nan).tobytes())
    for _ in range(2):  # an error is never kept
        with pytest.raises(MessageError, match="non-finite"):
            wire.decode_actuators(bad)


# ----------------------------------------------------------------------------------------- errors


def test_bad_values_raise_the_convert_errors():
    bad = cv.odometry_msg(1.0, np.zeros(3), np.zeros(3))
    bad.twist.twist.angular.z = float("nan")
    with pytest.raises(MessageError, match="non-finite twist"):
        wire.decode_odometry(serialize_message(bad))
    bad = cv.odometry_msg(1.0, np.zeros(3), np.zeros(3))
    bad.pose.pose.orientation.w = 2.0
    with pytest.raises(MessageError, match="quaternion norm"):
        wire.decode_odometry(serialize_message(bad))
    bad = cv.odometry_msg(1.0, np.zeros(3), np.zeros(3))
    bad.pose.covariance[7] = float("inf")
    with pytest.raises(MessageError, match="covariance"):
        wire.decode_odometry(serialize_message(bad))
    w = cv.wrench_msg(1.0, np.ones(3), Frame.WORLD)
    with pytest.raises(MessageError, match="frame_id 'map', expected 'base_link'"):
        wire.decode_wrench(serialize_message(w), Frame.BODY)
    w.header.frame_id = "odom"
    with pytest.raises(MessageError, match="unknown frame_id"):
        wire.decode_wrench(serialize_message(w))
    j = cv.actuators_msg(1.0, np.ones(5))
    j.name = [*j.name[:4], "rudder_bow"]
    with pytest.raises(MessageError, match="joints"):
        wire.decode_actuators(serialize_message(j))
    j = cv.actuators_msg(1.0, np.ones(5))
    j.velocity = [1.0, 2.0]
    with pytest.raises(MessageError, match="velocity has 2 values"):
        wire.decode_actuators(serialize_message(j))
    for call in (lambda: wire.encode_odometry(1.0, [np.nan, 0, 0], np.zeros(3)),
                 lambda: wire.encode_wrench(float("inf"), np.zeros(3), Frame.BODY),
                 lambda: wire.encode_actuators(1.0, np.zeros(4))):
        with pytest.raises(MessageError):
            call()


@pytest.mark.parametrize("decode", [wire.decode_odometry, wire.decode_pose_measurement, wire.decode_wrench,
                                    wire.decode_vector3_stamped, wire.decode_actuators, wire.decode_clock,
                                    wire.stamp_ns])
def test_malformed_bytes_are_message_errors(decode):
    """Every truncation of a valid message, garbage, lengths past the end: MessageError and nothing else."""
    samples = {
        wire.decode_odometry: cv.odometry_msg(1.0, np.ones(3), np.ones(3)),
        wire.decode_pose_measurement: cv.pose_measurement_msg(1.0, np.ones(3), np.eye(3)),
        wire.decode_wrench: cv.wrench_msg(1.0, np.ones(3), Frame.BODY),
        wire.decode_vector3_stamped: cv.vector3_stamped_msg(1.0, np.ones(3), Frame.BODY),
        wire.decode_actuators: cv.actuators_msg(1.0, np.ones(5)),
        wire.decode_clock: cv.clock_msg(1.0),
        wire.stamp_ns: cv.wrench_msg(1.0, np.ones(3), Frame.BODY),
    }
    raw = serialize_message(samples[decode])
    decode(raw)  # the whole message is fine
    if decode is wire.decode_clock:  # a Clock is only its stamp: any cut is short
        cuts = range(len(raw) - 1)
    elif decode is wire.stamp_ns:
        cuts = range(12)
    else:
        cuts = range(len(raw) - 8)  # (serialize_message pads the end to 8 bytes: those may go)
    for n in cuts:
        with pytest.raises(MessageError):
            decode(raw[:n])
    rng = _rng(7)
    for _ in range(200):  # random bytes after a valid encapsulation header: error or a value, no crash
        junk = wire.ENCAPSULATION_LE + rng.integers(0, 256, size=int(rng.integers(0, 120)), dtype=np.uint8).tobytes()
        try:
            decode(junk)
        except MessageError:
            pass
    with pytest.raises(MessageError, match="not a CDR"):
        decode(b"\x07\x01\x00\x00" + raw[4:])


def test_length_fields_past_the_end():
    raw = bytearray(serialize_message(cv.actuators_msg(1.0, np.ones(5))))
    raw[20:24] = (10**6).to_bytes(4, "little")  # the count of names
    with pytest.raises(MessageError, match="past the end"):
        wire.decode_actuators(bytes(raw))
    raw = bytearray(serialize_message(cv.wrench_msg(1.0, np.ones(3), Frame.BODY)))
    raw[12:16] = (10**6).to_bytes(4, "little")  # the length of frame_id
    with pytest.raises(MessageError, match="bad string"):
        wire.decode_wrench(bytes(raw))


# ---------------------------------------------------------------------------- the other paths


def test_message_objects_and_big_endian_take_rclpys_path():
    rng = _rng(9)
    m = cv.odometry_msg(2.0, rng.normal(size=3), rng.normal(size=3), _spd(rng, 6))
    _same(wire.decode_odometry(m), cv.from_odometry(m))
    j = cv.actuators_msg(2.0, rng.normal(size=5))
    _same(wire.decode_actuators(j), cv.from_actuators(j))
    assert wire.stamp_ns(j) == 2 * 1_000_000_000
    assert not wire.is_serialized(j) and wire.is_serialized(serialize_message(j))
    # a big-endian Clock (another machine's publisher): 00 00 header, fields big endian
    be = b"\x00\x00\x00\x00" + (5).to_bytes(4, "big", signed=True) + (250_000_000).to_bytes(4, "big")
    assert deserialize_message(be, Clock).clock.sec == 5  # rclpy reads it ...
    assert wire.decode_clock(be) == 5.25  # ... and so does wire, through rclpy
    assert wire.stamp_ns(be) == 5_250_000_000
    cdr2_le = b"\x00\x07\x00\x00" + (5).to_bytes(4, "little", signed=True) + (250_000_000).to_bytes(4, "little")
    assert wire.stamp_ns(cdr2_le) == 5_250_000_000  # a CDR2 publisher: the stamp is still the first field
    with pytest.raises(MessageError, match="unsupported CDR encapsulation"):
        wire.stamp_ns(b"\x00\x03\x00\x00" + bytes(8))  # parameter-list CDR: no fixed offset


@pytest.mark.parametrize("cls, raw", [
    (Odometry, lambda: wire.encode_odometry(1.0, np.ones(3), np.ones(3))),
    (PoseWithCovarianceStamped, lambda: wire.encode_pose_measurement(1.0, np.ones(3), np.eye(3))),
    (WrenchStamped, lambda: wire.encode_wrench(1.0, np.ones(3), Frame.WORLD)),
    (Vector3Stamped, lambda: wire.encode_vector3_stamped(1.0, np.ones(3), Frame.WORLD)),
    (JointState, lambda: wire.encode_actuators(1.0, np.ones(5), CYBERSHIP2_ACTUATORS)),
])
def test_encoded_bytes_round_trip_through_rclpy(cls, raw):
    """rclpy re-serializes what it read from our bytes into bytes that decode to the same values."""
    b = raw()
    again = serialize_message(deserialize_message(b, cls))
    dec = {Odometry: wire.decode_odometry, PoseWithCovarianceStamped: wire.decode_pose_measurement,
           WrenchStamped: wire.decode_wrench, Vector3Stamped: wire.decode_vector3_stamped,
           JointState: wire.decode_actuators}[cls]
    _same(dec(b), dec(again))


def test_pose_measurement_in_another_frame_is_refused_on_both_paths():
    R = np.eye(3) * 0.01
    for frame in ("odom", "base_link", ""):
        raw = wire.encode_pose_measurement(1.0, np.ones(3), R, frame_id=frame)
        with pytest.raises(MessageError, match=f"frame_id '{frame}', expected 'map'"):
            wire.decode_pose_measurement(raw)
        with pytest.raises(MessageError, match=f"frame_id '{frame}', expected 'map'"):
            wire.decode_pose_measurement(cv.pose_measurement_msg(1.0, np.ones(3), R, frame_id=frame))
        t, eta, _ = wire.decode_pose_measurement(raw, frame_id=frame)  # a user that expects that frame
        assert t == 1.0 and np.allclose(eta, 1.0)
    t, eta, R2 = wire.decode_pose_measurement(wire.encode_pose_measurement(1.0, np.ones(3), R))
    assert np.allclose(R2, R)


def test_the_kept_message_is_one_value_bytes_and_values_never_mix():
    """The kept message is read once per decode and replaced whole: a keep of another message in the middle of
    a lookup (another node's thread) never hands out that message's values for these bytes. The interleaving
    is forced deterministically: the compared bytes' __eq__ keeps another message, as a second thread could."""
    kept = wire._LastDecoded()
    a, b = b"a" * 64, b"b" * 64
    kept.keep(a, (1.0, np.full(3, 1.0)))

    class Racing(bytes):
        def __eq__(self, other: object) -> bool:
            kept.keep(b, (2.0, np.full(3, 2.0)))  # replaced while this lookup runs
            return bytes.__eq__(self, other)

        __hash__ = bytes.__hash__

    got = kept.get(Racing(a))
    assert got is not None and got[0] == 1.0 and (got[1] == 1.0).all()
    assert kept.get(a) is None and kept.get(b)[0] == 2.0  # b is the last kept now
