"""AIS decoding: agreement with pyais on a real log, and every kind of bad input counted by reason."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pyais.encode import encode_dict
from pyais.exceptions import MissingPayloadException
from pyais.stream import FileReaderStream
from pyais.util import checksum as xor_checksum

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import KNOT, DropReason, NmeaDecoder, PositionReport, StaticReport, split_time
from msv_ais_bridge.tracks import TrackerConfig

AEGEAN = Path(__file__).resolve().parents[1] / "data" / "aegean_sample.nmea"  # MIT, from pyais's tests
needs_aegean = pytest.mark.skipif(not AEGEAN.exists(), reason="aegean_sample.nmea not available")


def vdm(data: dict, channel: str = "A", seq_id: int | None = None) -> list[bytes]:
    return [s.encode() for s in encode_dict(data, talker_id="AI", sentence_type="VDM", radio_channel=channel,
                                            seq_id=seq_id)]


def with_checksum(body: str) -> bytes:
    """``!<body>*hh`` with a correct NMEA checksum."""
    return f"!{body}*{xor_checksum(body.encode()):02X}".encode()


POS = {"type": 1, "mmsi": 211000001, "lat": 54.367, "lon": 10.131, "speed": 12.3, "course": 271.4,
       "heading": 270}
STATIC5 = {"type": 5, "mmsi": 211000001, "shipname": "TEST SHIP", "to_bow": 100, "to_stern": 20,
           "to_port": 5, "to_starboard": 5}


# ------------------------------------------------------------------------------------ real log vs pyais
@needs_aegean
def test_aegean_message_counts_agree_with_pyais() -> None:
    by_type: Counter[int] = Counter()
    empty = 0
    for msg in FileReaderStream(str(AEGEAN)):
        try:
            by_type[msg.decode().msg_type] += 1
        except MissingPayloadException:
            empty += 1
    dec = NmeaDecoder()
    for line in AEGEAN.read_bytes().splitlines():
        t, sentence, problem = split_time(line)
        assert problem is None and t is None  # the sample has no time stamps
        dec.feed(sentence, 0.0)
    dec.expire(math.inf)
    assert dict(dec.decoded_by_type) == dict(by_type)
    assert dec.drops[DropReason.EMPTY_PAYLOAD] == empty == 100
    # the sample holds 20 first halves of type-5 messages whose second halves are missing
    assert dec.drops[DropReason.FRAGMENT_MISSING] == 20
    assert dec.drops[DropReason.CHECKSUM] == 0


@needs_aegean
def test_aegean_positions_land_in_the_right_place_in_map() -> None:
    origin = (37.94, 23.64)  # Piraeus, where the sample has many targets
    bridge = AisBridge(SourceConfig(path=str(AEGEAN)),
                       TrackerConfig(origin_lat=origin[0], origin_lon=origin[1], radar_range=1e7))
    snap = bridge.step(90.0)  # the untimed log at 10 lines/s lasts 89.8 s
    assert len(snap.obstacles) == bridge.tracker.n_targets > 100
    # last position report per MMSI, decoded by pyais alone
    last: dict[int, tuple[float, float]] = {}
    for msg in FileReaderStream(str(AEGEAN)):
        try:
            m = msg.decode()
        except MissingPayloadException:
            continue
        if m.msg_type in (1, 2, 3, 18, 19) and abs(m.lat) <= 90 and abs(m.lon) <= 180:
            last[m.mmsi] = (m.lat, m.lon)
    from msv_ais_bridge.msg import marker_array

    markers = {mk.id: mk for mk in marker_array(snap.obstacles, [], 90.0).markers if mk.ns == "footprint"}
    near = 0
    for ob in snap.obstacles:
        lat, lon = last[ob.mmsi]
        n, e, d = pymap3d.geodetic2ned(lat, lon, 0.0, *origin, 0.0)
        mk = markers[ob.mmsi]  # map is ENU: x east, y north
        assert (mk.pose.position.x, mk.pose.position.y) == pytest.approx((e, n), abs=1e-6)
        assert tuple(ob.position) == pytest.approx((n, e), abs=1e-6)
        if math.hypot(n, e) < 10e3:  # tangent plane: dropping "down" shifts < 2 cm within 10 km
            lat_b, lon_b, _ = pymap3d.enu2geodetic(mk.pose.position.x, mk.pose.position.y, 0.0, *origin, 0.0)
            assert (lat_b, lon_b) == pytest.approx((lat, lon), abs=2e-7)
            near += 1
    assert near >= 5


# --------------------------------------------------------------------------------------- good input
def test_position_report_units_and_angles() -> None:
    dec = NmeaDecoder()
    (r,) = dec.feed(vdm(POS)[0], 12.5)
    assert isinstance(r, PositionReport)
    assert (r.mmsi, r.t) == (211000001, 12.5)
    assert (r.lat, r.lon) == pytest.approx((54.367, 10.131), abs=1e-6)
    assert r.sog == pytest.approx(12.3 * KNOT)
    assert r.cog == pytest.approx(math.radians(271.4))
    assert r.heading == pytest.approx(math.radians(270.0))


def test_two_part_type5_assembled_per_channel_and_sequence_id() -> None:
    a1, a2 = vdm(STATIC5, channel="A", seq_id=3)
    other = dict(STATIC5, mmsi=211000002, shipname="OTHER", to_bow=10, to_stern=10, to_port=2, to_starboard=3)
    b1, b2 = vdm(other, channel="B", seq_id=3)  # same sequence id, other channel
    c1, c2 = vdm(dict(other, mmsi=211000003), channel="A", seq_id=4)  # same channel, other sequence id
    dec = NmeaDecoder()
    out = []
    for s in (a1, b1, c1, b2, c2, a2):
        out.extend(dec.feed(s, 0.0))
    assert {r.mmsi: (r.name, r.dims) for r in out} == {
        211000001: ("TEST SHIP", (100.0, 20.0, 5.0, 5.0)),
        211000002: ("OTHER", (10.0, 10.0, 2.0, 3.0)),
        211000003: ("OTHER", (10.0, 10.0, 2.0, 3.0)),
    }
    assert sum(dec.drops.values()) == 0 and dec.pending == 0


def test_type19_gives_position_and_static_and_type24_parts() -> None:
    dec = NmeaDecoder()
    t19 = {"type": 19, "mmsi": 211000009, "lat": 54.0, "lon": 10.0, "speed": 3.0, "course": 90.0,
           "heading": 91, "shipname": "BEE", "to_bow": 6, "to_stern": 4, "to_port": 1, "to_starboard": 2}
    pos, static = dec.feed(vdm(t19)[0], 1.0)
    assert isinstance(pos, PositionReport) and isinstance(static, StaticReport)
    assert static.name == "BEE" and static.dims == (6.0, 4.0, 1.0, 2.0)
    (a,) = dec.feed(vdm({"type": 24, "mmsi": 211000010, "partno": 0, "shipname": "YACHT"})[0], 1.0)
    (b,) = dec.feed(vdm({"type": 24, "mmsi": 211000010, "partno": 1, "to_bow": 5, "to_stern": 3,
                         "to_port": 1, "to_starboard": 1})[0], 1.0)
    assert (a.name, a.dims) == ("YACHT", None)
    assert (b.name, b.dims) == (None, (5.0, 3.0, 1.0, 1.0))
    (c,) = dec.feed(vdm({"type": 18, "mmsi": 211000010, "lat": 54.1, "lon": 10.2, "speed": 4.0,
                         "course": 45.0, "heading": 511})[0], 2.0)
    assert math.isnan(c.heading) and c.cog == pytest.approx(math.radians(45.0))


# ---------------------------------------------------------------------------------------- time column
@pytest.mark.parametrize(("line", "t"), [
    (b"\\s:X,c:1560938400*hh\\!AIVDM,1,1,,A,x,0*00", 1560938400.0),
    (b"\\c:1560938400123*hh\\!AIVDM,1,1,,A,x,0*00", 1560938400.123),  # milliseconds
    (b"1560938400.5 !AIVDM,1,1,,A,x,0*00", 1560938400.5),
    (b"1560938400.5;!AIVDM,1,1,,A,x,0*00", 1560938400.5),
    (b"!AIVDM,1,1,,A,x,0*00,1560938400", 1560938400.0),
    (b"!AIVDM,1,1,,A,x,0*00", None),
])
def test_split_time_layouts(line: bytes, t: float | None) -> None:
    if b"*hh\\" in line:  # fill in the tag block checksum
        start, end = 1, line.index(b"*hh\\")
        line = line[:end] + f"*{xor_checksum(line[start:end]):02X}".encode() + line[end + 3:]
    got, sentence, problem = split_time(line)
    assert problem is None
    assert sentence == b"!AIVDM,1,1,,A,x,0*00"
    assert got == (None if t is None else pytest.approx(t))


def test_tag_block_with_bad_checksum_is_rejected() -> None:
    t, _, problem = split_time(b"\\s:X,c:1560938400*00\\!AIVDM,1,1,,A,x,0*00")
    assert t is None and problem is DropReason.TAG_BLOCK
    t, _, problem = split_time(b"\\c:1560938400\\!AIVDM,1,1,,A,x,0*00")  # no checksum at all
    assert problem is DropReason.TAG_BLOCK


# ------------------------------------------------------------------------------------------ bad input
def test_checksum_failure_counted_and_dropped() -> None:
    good = vdm(POS)[0]
    bad = good[:-2] + (b"00" if good[-2:] != b"00" else b"11")
    dec = NmeaDecoder()
    assert dec.feed(bad, 0.0) == ()
    assert dec.drops == Counter({DropReason.CHECKSUM: 1})
    assert len(dec.feed(good, 0.0)) == 1


@pytest.mark.parametrize(("line", "reason"), [
    (b"\xff\xfe\x00garbage", DropReason.GARBAGE),
    (b"hello world", DropReason.GARBAGE),
    (b"!AIVDM,x,1,,A,13Rl,0*00", DropReason.GARBAGE),
    (b"!AIVDM,1,1,,A,13RlIW?04F1be", DropReason.TRUNCATED),  # cut before the checksum
    (b"!AIVDM,1,1", DropReason.TRUNCATED),
    (with_checksum("AIVDM,1,1,,A,13RlIW?04F1be,0"), DropReason.TRUNCATED),  # payload too short, valid *hh
    (with_checksum("AIVDM,1,1,,B,,0"), DropReason.EMPTY_PAYLOAD),
    (b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47", DropReason.NOT_AIS),
])
def test_malformed_sentences_counted_by_reason(line: bytes, reason: DropReason) -> None:
    dec = NmeaDecoder()
    assert dec.feed(line, 0.0) == ()
    assert dec.drops == Counter({reason: 1})


def test_own_vessel_vdo_is_not_an_obstacle() -> None:
    vdo = encode_dict(POS, talker_id="AI", sentence_type="VDO")[0].encode()
    dec = NmeaDecoder()
    assert dec.feed(vdo, 0.0) == ()
    assert dec.drops == Counter({DropReason.OWN_VESSEL: 1}) and dec.decoded_by_type == Counter({1: 1})
    assert len(NmeaDecoder(ignore_vdo=False).feed(vdo, 0.0)) == 1


def test_unsupported_type_is_counted_not_used() -> None:
    dec = NmeaDecoder()
    t4 = {"type": 4, "mmsi": 2190000, "lat": 54.0, "lon": 10.0, "year": 2019, "month": 6, "day": 19}
    assert dec.feed(vdm(t4)[0], 0.0) == ()
    assert dec.drops == Counter({DropReason.UNSUPPORTED_TYPE: 1})
    assert dec.decoded_by_type == Counter({4: 1})


def test_missing_fragment() -> None:
    p1, _ = vdm(STATIC5, seq_id=1)
    q1, q2 = vdm(dict(STATIC5, mmsi=211000002), seq_id=1)
    dec = NmeaDecoder()
    assert dec.feed(p1, 0.0) == ()  # its second part never comes
    out = dec.feed(q1, 1.0) + dec.feed(q2, 1.0)  # a new message on the same slot abandons the first
    assert [r.mmsi for r in out] == [211000002]
    assert dec.drops == Counter({DropReason.FRAGMENT_MISSING: 1})


def test_missing_fragment_by_timeout() -> None:
    p1, p2 = vdm(STATIC5, seq_id=2)
    dec = NmeaDecoder(fragment_timeout=5.0)
    dec.feed(p1, 0.0)
    dec.expire(4.0)
    assert dec.pending == 1
    dec.expire(6.0)
    assert dec.pending == 0 and dec.drops == Counter({DropReason.FRAGMENT_MISSING: 1})
    assert dec.feed(p2, 6.0) == ()  # the late second half is an orphan
    assert dec.drops[DropReason.FRAGMENT_OUT_OF_ORDER] == 1


def test_out_of_order_fragments() -> None:
    p1, p2 = vdm(STATIC5, seq_id=5)
    dec = NmeaDecoder()
    assert dec.feed(p2, 0.0) == ()  # second half first: dropped
    assert dec.feed(p1, 0.0) == ()  # first half waits for a second half that already went
    assert dec.drops == Counter({DropReason.FRAGMENT_OUT_OF_ORDER: 1})
    dec.expire(math.inf)
    assert dec.drops[DropReason.FRAGMENT_MISSING] == 1
    # a fragment number that does not follow (3 of 3 after 1 of 3) abandons the message
    body = "AIVDM,3,{},7,A,{},0"
    dec = NmeaDecoder()
    dec.feed(with_checksum(body.format(1, "5" * 60)), 0.0)
    dec.feed(with_checksum(body.format(3, "0" * 10)), 0.0)
    assert dec.drops == Counter({DropReason.FRAGMENT_OUT_OF_ORDER: 1, DropReason.FRAGMENT_MISSING: 1})
    assert dec.pending == 0


def test_garbage_cannot_grow_the_assembly_buffer() -> None:
    dec = NmeaDecoder(max_slots=8)
    for k in range(100):
        dec.feed(with_checksum(f"AIVDM,2,1,{k % 10},{chr(65 + k // 10)},{'5' * 20},0"), 0.0)
    assert dec.pending <= 8


@pytest.mark.parametrize(("field", "value"), [("lat", 91.0), ("lon", 181.0)])
def test_position_not_available_is_dropped(field: str, value: float) -> None:
    dec = NmeaDecoder()
    assert dec.feed(vdm(dict(POS, **{field: value}))[0], 0.0) == ()
    assert dec.drops == Counter({DropReason.POSITION_NOT_AVAILABLE: 1})


def test_not_available_speed_course_heading_become_nan() -> None:
    dec = NmeaDecoder()
    (r,) = dec.feed(vdm(dict(POS, speed=102.3, course=360.0, heading=511))[0], 0.0)
    assert math.isnan(r.sog) and math.isnan(r.cog) and math.isnan(r.heading)
    assert (r.lat, r.lon) == pytest.approx((54.367, 10.131), abs=1e-6)


def test_decoder_never_raises_on_random_bytes() -> None:
    rng = np.random.default_rng(7)
    dec = NmeaDecoder()
    good = vdm(POS)[0]
    for _ in range(2000):
        kind = rng.integers(3)
        if kind == 0:
            line = bytes(rng.integers(0, 256, rng.integers(1, 90)).astype(np.uint8))
        elif kind == 1:  # a good sentence with one byte changed
            b = bytearray(good)
            b[rng.integers(len(b))] = int(rng.integers(32, 127))
            line = bytes(b)
        else:  # a good sentence cut anywhere
            line = good[: rng.integers(1, len(good))]
        dec.feed(line, 0.0)
    assert dec.sentences == 2000
    assert sum(dec.drops.values()) >= 1500
