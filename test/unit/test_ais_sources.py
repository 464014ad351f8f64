"""AIS sources (NMEA log time columns, UDP on loopback, MarineCadastre CSV) and the MarkerArray layout."""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pyais.encode import encode_dict
from pyais.util import checksum as xor_checksum

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import KNOT, DropReason, NmeaDecoder, PositionReport, StaticReport
from msv_ais_bridge.sources import CsvSource, NmeaLogSource, SourceType, TimeBase, UdpSource
from msv_ais_bridge.tracks import TrackerConfig, footprint
from msv_model.obstacles import Obstacle
from msv_ros.convert import from_obstacles as obstacles_from_marker_array

POS = {"type": 1, "mmsi": 211000001, "lat": 54.367, "lon": 10.131, "speed": 10.0, "course": 270.0,
       "heading": 271}


def sentence(**kw: object) -> str:
    return encode_dict({**POS, **kw}, talker_id="AI", sentence_type="VDM")[0]


def tag(s: str, fields: str) -> str:
    return f"\\{fields}*{xor_checksum(fields.encode()):02X}\\{s}"


def test_log_with_time_column_and_backwards_time(tmp_path: Path) -> None:
    lines = [
        f"1560938400 {sentence(lat=54.3670)}",
        f"1560938410 {sentence(lat=54.3671)}",
        f"1560938405 {sentence(lat=54.3999)}",  # backwards: due with its predecessor, rejected by the track
        f"1560938420 {sentence(lat=54.3672)}",
    ]
    p = tmp_path / "log.nmea"
    p.write_text("\n".join(lines) + "\n")
    bridge = AisBridge(SourceConfig(path=str(p)), TrackerConfig())
    bridge.step(10.0)
    assert bridge.tracker.drops[DropReason.TIME_BACKWARDS] == 1
    assert bridge.tracker.tracks[211000001].lat == pytest.approx(54.3671)
    bridge.step(20.0)
    assert bridge.tracker.tracks[211000001].lat == pytest.approx(54.3672)
    diag = bridge.diagnostics(20.0)
    assert diag["dropped_time_backwards"] == 1 and diag["sentences"] == 4


def test_log_bad_tag_block_counted(tmp_path: Path) -> None:
    good = tag(sentence(), "c:1560938400")
    bad = "\\c:1560938401*00\\" + sentence()
    p = tmp_path / "log.nmea"
    p.write_text(f"{good}\n{bad}\n\n")
    dec = NmeaDecoder()
    out = NmeaLogSource(p, dec).poll(math.inf)
    assert len(out) == 1 and dec.drops == Counter({DropReason.TAG_BLOCK: 1})


def test_untimed_log_replayed_at_rate(tmp_path: Path) -> None:
    p = tmp_path / "log.nmea"
    p.write_text("\n".join(sentence(lat=54.0 + 0.001 * k) for k in range(10)) + "\n")
    src = NmeaLogSource(p, NmeaDecoder(), TimeBase(untimed_rate=2.0))
    assert len(src.poll(0.0)) == 1 and len(src.poll(2.0)) == 4 and len(src.poll(100.0)) == 5


def test_missing_log_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        NmeaLogSource(tmp_path / "nope.nmea", NmeaDecoder())
    with pytest.raises(ValueError, match="untimed_rate"):
        TimeBase(untimed_rate=0.0)


def test_udp_source_on_loopback() -> None:
    dec = NmeaDecoder()
    src = UdpSource(dec, "127.0.0.1", 0)  # ephemeral port
    host, port = src.address
    assert host == "127.0.0.1"
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto((sentence() + "\r\n" + sentence(mmsi=211000002) + "\r\n").encode(), (host, port))
        tx.sendto(b"\xff\xfegarbage\r\n", (host, port))
        tx.sendto(tag(sentence(mmsi=211000003), "c:1").encode(), (host, port))
        deadline = time.monotonic() + 2.0
        out: list = []
        while len(out) < 3 and time.monotonic() < deadline:
            out += src.poll(42.0)
            time.sleep(0.01)
    finally:
        tx.close()
        src.close()
    assert sorted(r.mmsi for r in out) == [211000001, 211000002, 211000003]
    assert all(r.t == 42.0 for r in out)  # stamped with the time of reception, not the tag block
    assert dec.drops == Counter({DropReason.GARBAGE: 1})
    assert src.exhausted is False


CSV_HEADER = "MMSI,BaseDateTime,LAT,LON,SOG,COG,Heading,VesselName,IMO,CallSign,VesselType,Status,Length,Width\n"


def test_marinecadastre_csv(tmp_path: Path) -> None:
    rows = [
        "367000002,2023-01-01T00:00:10,29.5,-94.8,10.0,90.0,91.0,SECOND,,,70,0,100,20",
        "367000001,2023-01-01T00:00:00,29.4,-94.9,102.3,360.0,511,FIRST,,,70,0,,",
        "367000001,2023-01-01T00:00:05,91.0,181.0,1.0,1.0,1,FIRST,,,70,0,,",  # position n/a
        "367000001,not a date,29.4,-94.9,1.0,1.0,1,FIRST,,,70,0,,",
        "367000002,2023-01-01T00:00:20,29.5,-94.79,10.0,90.0,91.0,SECOND,,,70,0,100,20",
    ]
    p = tmp_path / "ais.csv"
    p.write_text(CSV_HEADER + "\n".join(rows) + "\n")
    src = CsvSource(p)
    assert src.drops == Counter({DropReason.BAD_ROW: 2})
    first = src.poll(0.0)  # sorted by time; epoch = first time
    assert [type(r) for r in first] == [PositionReport, StaticReport]
    pos, static = first
    assert pos.mmsi == 367000001 and pos.t == 0.0
    assert math.isnan(pos.sog) and math.isnan(pos.cog) and math.isnan(pos.heading)
    assert static.name == "FIRST" and static.dims is None
    second = src.poll(10.0)
    assert second[0].sog == pytest.approx(10.0 * KNOT) and second[0].heading == pytest.approx(math.radians(91))
    assert second[1].dims == (50.0, 50.0, 10.0, 10.0)  # reference point at the hull centre
    assert len(src.poll(20.0)) == 2 and src.exhausted
    bad = tmp_path / "bad.csv"
    bad.write_text("MMSI,LAT\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        CsvSource(bad)


def test_marker_array_layout_and_inverse() -> None:
    from visualization_msgs.msg import Marker

    from msv_ais_bridge.msg import marker_array

    obs = [Obstacle(mmsi=999999999, t_report=12.25, position=np.array([100.0, -200.0]),
                    heading=math.radians(300.0), sog=3.0, course=math.radians(290.0),
                    polygon=footprint((100.0, 20.0, 5.0, 5.0)), name="A SHIP"),
           Obstacle(mmsi=211000001, t_report=13.0, position=np.array([0.0, 0.0]), heading=0.0, sog=0.0,
                    course=0.0, polygon=footprint(None), name="")]
    msg = marker_array(obs, [211000099], 14.0)
    dels = [m for m in msg.markers if m.action == Marker.DELETE]
    assert sorted(m.ns for m in dels) == ["footprint", "name", "velocity"] and {m.id for m in dels} == {211000099}
    adds = [m for m in msg.markers if m.action == Marker.ADD]
    assert len(adds) == 6 and all(m.header.frame_id == "map" for m in adds)
    fp = next(m for m in adds if m.ns == "footprint" and m.id == 999999999)
    assert fp.type == Marker.LINE_STRIP and (fp.header.stamp.sec, fp.header.stamp.nanosec) == (12, 250000000)
    assert (fp.pose.position.x, fp.pose.position.y) == pytest.approx((-200.0, 100.0))  # ENU
    assert (fp.points[0].x, fp.points[0].y) == (fp.points[-1].x, fp.points[-1].y)  # closed
    arrow = next(m for m in adds if m.ns == "velocity" and m.id == 999999999)
    assert arrow.type == Marker.ARROW
    v_enu = np.array([arrow.points[1].x - arrow.points[0].x, arrow.points[1].y - arrow.points[0].y])
    assert v_enu == pytest.approx(3.0 * np.array([math.sin(math.radians(290)), math.cos(math.radians(290))]))
    text = next(m for m in adds if m.ns == "name" and m.id == 999999999)
    assert text.type == Marker.TEXT_VIEW_FACING and text.text == "A SHIP"
    # the world footprint from pose + points equals the NED polygon (swapped to ENU)
    yaw = 2.0 * math.atan2(fp.pose.orientation.z, fp.pose.orientation.w)
    c, s = math.cos(yaw), math.sin(yaw)
    world_enu = np.array([[fp.pose.position.x + c * p.x - s * p.y, fp.pose.position.y + s * p.x + c * p.y]
                          for p in fp.points[:-1]])
    from msv_model.obstacles import polygon_world

    assert world_enu == pytest.approx(polygon_world(obs[0].position, obs[0].heading, obs[0].polygon)[:, ::-1])
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    msg = deserialize_message(serialize_message(msg), MarkerArray)  # what a subscriber gets (CDR)
    back, deleted = obstacles_from_marker_array(msg)
    assert deleted == [211000099]
    for a, b in zip(obs, back, strict=True):
        assert (a.mmsi, a.t_report, a.name) == (b.mmsi, b.t_report, b.name)
        assert b.position == pytest.approx(a.position) and b.polygon == pytest.approx(a.polygon)
        assert math.cos(a.heading - b.heading) == pytest.approx(1.0)
        assert b.sog == pytest.approx(a.sog)
        if a.sog > 0:
            assert math.cos(a.course - b.course) == pytest.approx(1.0)


def test_source_type_names() -> None:
    assert {s.value for s in SourceType} == {"nmea_log", "udp", "csv"}
