"""The bridge on real-world feeds: what a receiver's log or a live feed does that our generated traffic does not.

One test (or a few) per kind of feed problem: an exhausted log, UDP reception times, bytes outside the AIS
alphabet, an absurd time stamp, wrong or over-strict rejection reasons, two talkers' fragments, track lifetime,
moored targets without heading, ship types and long-range reports, comment lines.
"""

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
from msv_ais_bridge.sources import CsvSource, NmeaLogSource, UdpSource
from msv_ais_bridge.tracks import Tracker, TrackerConfig
from msv_model.frames import ned_to_geodetic
from msv_model.obstacles import predict
from msv_ros.convert import from_obstacles as obstacles_from_marker_array

ORIGIN = (54.36658, 10.13914)
EPOCH = 1560938400
POS = {"type": 1, "mmsi": 211000001, "lat": 54.367, "lon": 10.139, "speed": 10.0, "course": 270.0,
       "heading": 271}
STATIC5 = {"type": 5, "mmsi": 211000001, "shipname": "FIRST", "to_bow": 100, "to_stern": 20,
           "to_port": 5, "to_starboard": 5, "ship_type": 70}


def vdm(data: dict, talker: str = "AI", channel: str = "A", seq_id: int | None = None) -> list[str]:
    return encode_dict(data, talker_id=talker, sentence_type="VDM", radio_channel=channel, seq_id=seq_id)


def tag(s: str, fields: str) -> str:
    return f"\\{fields}*{xor_checksum(fields.encode()):02X}\\{s}"


def nmea(body: str) -> str:
    """``!<body>*hh`` with a correct checksum."""
    return f"!{body}*{xor_checksum(body.encode()):02X}"


def write(tmp_path: Path, lines: list[str], name: str = "log.nmea") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


# ---------------------------------------------------------------------------- an exhausted log source
def test_exhausted_log_is_a_normal_state(tmp_path: Path) -> None:
    """A one-line log: the second step used to raise ValueError (I/O on the closed file) for good."""
    p = write(tmp_path, [tag(vdm(POS)[0], f"c:{EPOCH}")])
    bridge = AisBridge(SourceConfig(path=str(p)), TrackerConfig(stale_timeout=30.0))
    assert len(bridge.step(0.0).obstacles) == 1
    for t in range(1, 31):
        snap = bridge.step(float(t))  # keeps ticking after the end of the log
        assert [o.mmsi for o in snap.obstacles] == [211000001]
    diag = bridge.diagnostics(30.0, snap)
    assert diag["source_exhausted"] == 1 and diag["source_errors"] == 0
    snap = bridge.step(31.0)  # and keeps expiring its tracks
    assert snap.obstacles == [] and snap.deleted == [211000001]
    assert bridge.step(32.0).deleted == []


def test_exhausted_log_loops_when_asked(tmp_path: Path) -> None:
    lines = [tag(vdm(dict(POS, lat=54.367 + 1e-4 * k))[0], f"c:{EPOCH + 10 * k}") for k in range(3)]
    p = write(tmp_path, lines)
    bridge = AisBridge(SourceConfig(path=str(p), loop=True), TrackerConfig())
    times = []
    for t in range(0, 75):
        bridge.step(float(t))
        times.append(bridge.tracker.tracks[211000001].t)
    # one pass lasts 20 s, the next starts 1 s after its last line: 0, 10, 20 | 21, 31, 41 | 42, 52, 62 | 63, ...
    assert sorted(set(times)) == [0.0, 10.0, 20.0, 21.0, 31.0, 41.0, 42.0, 52.0, 62.0, 63.0, 73.0]
    assert bridge.tracker.drops[DropReason.TIME_BACKWARDS] == 0
    assert bridge.diagnostics(74.0)["source_exhausted"] == 0
    assert bridge.source.passes == 4  # type: ignore[attr-defined]


def test_source_errors_do_not_stop_the_snapshots(tmp_path: Path) -> None:
    class Broken:
        exhausted = False

        def poll(self, t_now: float) -> list:
            raise OSError("device went away")

        def close(self) -> None:
            pass

    bridge = AisBridge(SourceConfig(), TrackerConfig(stale_timeout=10.0), source=Broken())
    bridge.tracker.update(PositionReport(1, 0.0, ORIGIN[0], ORIGIN[1], 0.0, 0.0, 0.0))
    assert len(bridge.step(5.0).obstacles) == 1
    assert bridge.step(11.0).deleted == [1]  # stale targets still go
    diag = bridge.diagnostics(11.0)
    assert diag["source_errors"] == 2 and "device went away" in str(diag["source_error"])


# ----------------------------------------------------------------------------------- UDP reception time
def test_udp_reports_are_stamped_with_their_reception_time() -> None:
    """Reports read between ticks must keep the time they were read at, not the tick's floored t_k."""
    now = [10.3]
    dec = NmeaDecoder()
    src = UdpSource(dec, "127.0.0.1", 0, clock=lambda: now[0])
    bridge = AisBridge(SourceConfig(), TrackerConfig(), source=src)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        def send_and_wait(line: str, n_before: int) -> None:
            tx.sendto((line + "\r\n").encode(), src.address)
            deadline = time.monotonic() + 2.0
            while bridge.reports == n_before and time.monotonic() < deadline:
                bridge.ingest(99.0)  # the argument is not the reception time when a clock is given
                time.sleep(0.005)

        send_and_wait(vdm(POS)[0], 0)  # read by the 50 ms poll at 10.3 s
        now[0] = 10.35
        tx.sendto((vdm(dict(POS, lat=54.3671))[0] + "\r\n").encode(), src.address)
        time.sleep(0.05)
        bridge.step(10.0)  # the 1 Hz tick at t_k = floor(10.35)
    finally:
        tx.close()
        src.close()
    tr = bridge.tracker.tracks[211000001]
    assert bridge.tracker.drops[DropReason.TIME_BACKWARDS] == 0
    assert tr.t == 10.35 and tr.lat == pytest.approx(54.3671)


# ------------------------------------------------------------------------------- the AIS 6-bit alphabet
@pytest.mark.parametrize("bad", ["\x00", "X", "}", "\x7f", " "])
def test_bytes_outside_the_payload_alphabet_are_garbage(bad: str) -> None:
    payload = vdm(POS)[0].split(",")[5]
    body = f"AIVDM,1,1,,A,{payload[:10]}{bad}{payload[11:]},0"
    dec = NmeaDecoder()
    assert dec.feed(nmea(body).encode(), 0.0) == ()  # checksum is right (NUL does not even change it)
    assert dec.drops == Counter({DropReason.GARBAGE: 1})
    assert dec.feed(nmea(f"AIVDM,1,1,,A,{payload},0").encode(), 0.0)  # the clean sentence decodes


def test_control_bytes_anywhere_are_garbage() -> None:
    good = vdm(POS)[0]
    dec = NmeaDecoder()
    for k in (3, 8, 10):  # in the talker, a count field, the channel
        line = (good[:k] + "\x00" + good[k:]).encode()
        assert dec.feed(line, 0.0) == ()
    assert dec.drops == Counter({DropReason.GARBAGE: 3})


# --------------------------------------------------------------------------------- absurd time stamps
def test_one_absurd_tag_block_time_does_not_stall_the_replay(tmp_path: Path) -> None:
    s = [vdm(dict(POS, lat=54.367 + 1e-4 * k))[0] for k in range(5)]
    lines = [tag(s[0], f"c:{EPOCH}"), tag(s[1], f"c:{EPOCH + 1}"), tag(s[2], "c:99999999999"),
             tag(s[3], f"c:{EPOCH + 2}"), tag(s[4], f"c:{EPOCH + 3}")]
    bridge = AisBridge(SourceConfig(path=str(write(tmp_path, lines))), TrackerConfig())
    bridge.step(3.0)
    tr = bridge.tracker.tracks[211000001]
    assert tr.t == 3.0 and tr.lat == pytest.approx(54.3674)  # the lines after it were not held back
    assert bridge.drops()[DropReason.TIME_JUMP] == 1
    assert bridge.source.exhausted


@pytest.mark.parametrize("bogus", ["c:99999999999", "c:0", "c:1000000000"])
def test_absurd_first_time_stamp_is_not_the_time_base(tmp_path: Path, bogus: str) -> None:
    s = [vdm(dict(POS, lat=54.367 + 1e-4 * k))[0] for k in range(4)]
    lines = [tag(s[0], bogus)] + [tag(s[k], f"c:{EPOCH + 10 * k}") for k in range(1, 4)]
    src = NmeaLogSource(write(tmp_path, lines), NmeaDecoder())
    assert src.epoch == EPOCH + 10
    got = src.poll(20.0)
    assert [r.t for r in got] == [0.0, 10.0, 20.0]
    assert src.decoder.drops[DropReason.TIME_JUMP] == 1


def test_sparse_logs_and_real_gaps_are_kept(tmp_path: Path) -> None:
    """A stamp far from its predecessor is kept when its successor confirms it (a receiver was off) or
    when the stamps just are sparse (one moored ship every 3 minutes)."""
    s = vdm(POS)[0]
    sparse = [tag(s, f"c:{EPOCH + 180 * k}") for k in range(4)]
    src = NmeaLogSource(write(tmp_path, sparse, "sparse.nmea"), NmeaDecoder())
    assert [r.t for r in src.poll(math.inf)] == [0.0, 180.0, 360.0, 540.0]
    gap = [tag(s, f"c:{EPOCH}"), tag(s, f"c:{EPOCH + 1}"), tag(s, f"c:{EPOCH + 7200}"),
           tag(s, f"c:{EPOCH + 7201}")]
    src = NmeaLogSource(write(tmp_path, gap, "gap.nmea"), NmeaDecoder())
    assert [r.t for r in src.poll(math.inf)] == [0.0, 1.0, 7200.0, 7201.0]
    assert sum(src.decoder.drops.values()) == 0


def test_csv_row_with_an_absurd_time_is_dropped(tmp_path: Path) -> None:
    header = "MMSI,BaseDateTime,LAT,LON,SOG,COG,Heading\n"
    rows = ["367000001,1970-01-01T00:00:05,29.4,-94.9,1.0,1.0,1",
            "367000001,2023-01-01T00:00:00,29.4,-94.9,1.0,1.0,1",
            "367000001,2023-01-01T00:00:10,29.4,-94.9,1.0,1.0,1",
            "367000001,2099-01-01T00:00:10,29.4,-94.9,1.0,1.0,1"]
    p = tmp_path / "ais.csv"
    p.write_text(header + "\n".join(rows) + "\n")
    src = CsvSource(p)
    assert [r.t for r in src.poll(math.inf)] == [0.0, 10.0]
    assert src.drops == Counter({DropReason.TIME_JUMP: 2})


# ----------------------------------------------------------------------- reasons and acceptance
def test_type24_with_an_invalid_part_number_is_invalid() -> None:
    a = vdm({"type": 24, "mmsi": 211000010, "partno": 0, "shipname": "YACHT"})[0]
    payload = a.split(",")[5]
    # part number: bits 38-39 of the payload = bits 2 and 3 (weights 8 and 4) of the 7th 6-bit character
    v = ord(payload[6]) - 48
    v = (v - 8 if v > 40 else v) | 12  # part number 3
    armoured = payload[:6] + chr(v + 48 if v < 40 else v + 56) + payload[7:]
    dec = NmeaDecoder()
    assert dec.feed(nmea(f"AIVDM,1,1,,A,{armoured},0").encode(), 0.0) == ()
    assert dec.drops == Counter({DropReason.INVALID: 1})


@pytest.mark.parametrize("trailer", ["\\x0d\\x0a", "\\r\\n", " ", "<EOL>"])
def test_text_after_a_correct_checksum_is_ignored(trailer: str) -> None:
    dec = NmeaDecoder()
    from msv_ais_bridge.decode import split_time

    t, sentence, problem = split_time((vdm(POS)[0] + trailer).encode())
    assert problem is None and t is None
    (r,) = dec.feed(sentence, 0.0)
    assert r.mmsi == 211000001 and sum(dec.drops.values()) == 0


@pytest.mark.parametrize("fill", ["", "x", "1.5", "6", "-1", "00"])
def test_bad_fill_bits_are_refused(fill: str) -> None:
    payload = vdm(POS)[0].split(",")[5]
    dec = NmeaDecoder()
    assert dec.feed(nmea(f"AIVDM,1,1,,A,{payload},{fill}").encode(), 0.0) == ()
    assert dec.drops == Counter({DropReason.INVALID: 1})


# -------------------------------------------------------------------------------------- two talkers
def test_fragments_of_two_talkers_are_not_mixed() -> None:
    a1, a2 = vdm(STATIC5, talker="AI", channel="A", seq_id=3)
    other = dict(STATIC5, mmsi=211000002, shipname="SECOND", to_bow=10, to_stern=10, to_port=2, to_starboard=3)
    b1, b2 = vdm(other, talker="AB", channel="A", seq_id=3)  # same channel and sequence id, other talker
    dec = NmeaDecoder()
    out = []
    for s in (a1, b1, a2, b2):
        out.extend(dec.feed(s.encode(), 0.0))
    assert {r.mmsi: (r.name, r.dims) for r in out} == {
        211000001: ("FIRST", (100.0, 20.0, 5.0, 5.0)),
        211000002: ("SECOND", (10.0, 10.0, 2.0, 3.0)),
    }
    assert sum(dec.drops.values()) == 0 and dec.pending == 0


# ---------------------------------------------------------------------------------------- track lifetime
def pos(mmsi: int, t: float, north: float, east: float, sog: float = 0.0, cog_deg: float | None = 0.0,
        hdg_deg: float | None = 0.0) -> PositionReport:
    lat, lon = ned_to_geodetic(north, east, ORIGIN)
    return PositionReport(mmsi, t, float(lat), float(lon), sog,
                          math.nan if cog_deg is None else math.radians(cog_deg),
                          math.nan if hdg_deg is None else math.radians(hdg_deg))


def test_static_only_targets_do_not_live_for_ever() -> None:
    tr = Tracker(TrackerConfig(stale_timeout=30.0, static_timeout=100.0, max_targets=10))
    for k in range(10):
        tr.update(StaticReport(500 + k, 0.0, f"S{k}", (10.0, 5.0, 2.0, 2.0)))
    tr.update(pos(1, 0.0, 0.0, 0.0))
    tr.snapshot(31.0)
    assert list(tr.tracks) == [] and len(tr.static) == 10  # no track without a position; static data kept
    tr.snapshot(101.0)
    assert len(tr.static) == 0  # static data expire too (bounded)


def test_static_data_survive_a_stale_drop() -> None:
    tr = Tracker(TrackerConfig(stale_timeout=30.0))
    tr.update(StaticReport(7, 0.0, "BACK AGAIN", (20.0, 10.0, 3.0, 3.0), 52))
    tr.update(pos(7, 0.0, 0.0, 0.0))
    assert [o.name for o in tr.snapshot(0.0).obstacles] == ["BACK AGAIN"]
    assert tr.snapshot(31.0).deleted == [7] and 7 not in tr.tracks  # stale
    tr.update(pos(7, 100.0, 10.0, 0.0))  # comes back without a new static message
    (ob,) = tr.snapshot(100.0).obstacles
    assert ob.name == "BACK AGAIN" and ob.ship_type == 52 and ob.polygon[:, 0].max() == 20.0


def test_static_store_is_bounded() -> None:
    tr = Tracker(TrackerConfig(max_targets=100))
    for k in range(1000):
        tr.update(StaticReport(1000 + k, float(k), "X", None))
    assert len(tr.static) == 100 and min(tr.static) == 1900


# --------------------------------------------------------------------------------- moored targets
def test_moored_target_without_heading_does_not_point_north() -> None:
    tr = Tracker(TrackerConfig(cog_min_sog=0.5))
    tr.update(StaticReport(8, 0.0, "MOORED", (60.0, 20.0, 5.0, 5.0)))
    tr.update(pos(8, 0.0, 100.0, 0.0, sog=0.0, cog_deg=0.0, hdg_deg=None))  # 511, SOG 0, COG 0.0
    (ob,) = tr.snapshot(0.0).obstacles
    assert not ob.heading_known
    r = math.hypot(60.0, 5.0)  # farthest hull point from the reference point, at any heading
    assert ob.polygon[:, 0].min() == pytest.approx(-r) and ob.polygon[:, 0].max() == pytest.approx(r)
    assert ob.polygon[:, 1].min() == pytest.approx(-r) and ob.polygon[:, 1].max() == pytest.approx(r)
    assert len(ob.polygon) == 4 and ob.heading == 0.0  # the square is axis-aligned in NED
    # the marker says so, and the MPC's reading of the marker keeps it
    from msv_ais_bridge.msg import marker_array

    msg = marker_array([ob], [], 0.0)
    (back,), _ = obstacles_from_marker_array(msg)
    assert not back.heading_known and back.name == "MOORED"
    assert back.polygon == pytest.approx(ob.polygon)


def test_slow_target_keeps_its_last_valid_heading() -> None:
    tr = Tracker(TrackerConfig(cog_min_sog=0.5))
    tr.update(pos(9, 0.0, 0.0, 0.0, sog=3.0, cog_deg=120.0, hdg_deg=None))  # under way: COG is the heading
    tr.update(pos(9, 10.0, 0.0, 0.0, sog=0.1, cog_deg=0.0, hdg_deg=None))  # stopped: COG means nothing
    (ob,) = tr.snapshot(10.0).obstacles
    assert ob.heading_known and ob.heading == pytest.approx(math.radians(120.0))
    tr.update(pos(10, 0.0, 0.0, 0.0, sog=0.0, cog_deg=0.0, hdg_deg=45.0))
    tr.update(pos(10, 10.0, 0.0, 0.0, sog=0.0, cog_deg=0.0, hdg_deg=None))
    ob = next(o for o in tr.snapshot(10.0).obstacles if o.mmsi == 10)
    assert ob.heading_known and ob.heading == pytest.approx(math.radians(45.0))


def test_heading_unknown_target_is_predicted_along_its_course() -> None:
    tr = Tracker(TrackerConfig(cog_min_sog=0.5))
    tr.update(pos(11, 0.0, 0.0, 0.0, sog=0.3, cog_deg=90.0, hdg_deg=None))
    (ob,) = tr.snapshot(0.0).obstacles
    assert not ob.heading_known
    p, _ = predict(ob, [10.0])
    assert p[0] == pytest.approx([0.0, 3.0], abs=1e-6)  # east, not north along the placeholder heading


# ------------------------------------------------------------------------------ ship type and type 27
def test_ship_type_kept_in_track_markers_and_diagnostics(tmp_path: Path) -> None:
    t19 = {"type": 19, "mmsi": 211000019, "lat": 54.367, "lon": 10.139, "speed": 3.0, "course": 90.0,
           "heading": 91, "shipname": "BEE", "to_bow": 6, "to_stern": 4, "to_port": 1, "to_starboard": 2,
           "ship_type": 37}
    t24b = {"type": 24, "mmsi": 211000024, "partno": 1, "ship_type": 36, "to_bow": 5, "to_stern": 3,
            "to_port": 1, "to_starboard": 1}
    t18 = {"type": 18, "mmsi": 211000024, "lat": 54.3671, "lon": 10.139, "speed": 4.0, "course": 45.0,
           "heading": 44}
    lines = [*vdm(STATIC5, seq_id=1), vdm(POS)[0], vdm(t19)[0], vdm(t24b)[0], vdm(t18)[0]]
    bridge = AisBridge(SourceConfig(path=str(write(tmp_path, lines))), TrackerConfig())
    snap = bridge.step(10.0)
    by = {o.mmsi: o for o in snap.obstacles}
    assert {m: o.ship_type for m, o in by.items()} == {211000001: 70, 211000019: 37, 211000024: 36}
    assert bridge.tracker.tracks[211000001].ship_type == 70
    from msv_ais_bridge.msg import marker_array

    msg = marker_array(snap.obstacles, [], 10.0)
    text = next(m.text for m in msg.markers if m.ns == "name" and m.id == 211000001)
    assert text.splitlines() == ["FIRST", "type 70 Cargo"]
    back, _ = obstacles_from_marker_array(msg)
    assert {o.mmsi: (o.name, o.ship_type) for o in back} == {211000001: ("FIRST", 70), 211000019: ("BEE", 37),
                                                            211000024: ("", 36)}
    diag = bridge.diagnostics(10.0, snap)
    assert (diag["ship_type_70"], diag["ship_type_37"], diag["ship_type_36"]) == (1, 1, 1)


def test_type27_long_range_position_is_used() -> None:
    t27 = {"type": 27, "mmsi": 211000027, "lat": 54.3667, "lon": 10.1391, "speed": 12, "course": 181,
           "status": 0}
    dec = NmeaDecoder()
    (r,) = dec.feed(vdm(t27)[0].encode(), 5.0)
    assert isinstance(r, PositionReport) and r.mmsi == 211000027
    assert (r.lat, r.lon) == pytest.approx((54.3667, 10.1391), abs=1.0 / 600.0)  # 1/10 min resolution
    assert r.sog == pytest.approx(12 * KNOT) and r.cog == pytest.approx(math.radians(181.0))
    assert math.isnan(r.heading)
    na = dec.feed(vdm(dict(t27, speed=63, course=511))[0].encode(), 6.0)[0]
    assert math.isnan(na.sog) and math.isnan(na.cog)
    assert dec.decoded_by_type == Counter({27: 2}) and sum(dec.drops.values()) == 0


# -------------------------------------------------------------------------------------- diagnostics
def test_comment_lines_are_not_drops(tmp_path: Path) -> None:
    lines = ["# receiver: harbour mast, 2019-06-19", tag(vdm(POS)[0], f"c:{EPOCH}"), "#", "  # indented",
             tag(vdm(POS)[0], f"c:{EPOCH + 1}")]
    bridge = AisBridge(SourceConfig(path=str(write(tmp_path, lines))), TrackerConfig())
    bridge.step(1.0)
    diag = bridge.diagnostics(1.0)
    assert diag["comments"] == 3 and diag["dropped_total"] == 0 and diag["dropped_garbage"] == 0
    assert diag["sentences"] == 2 and diag["reports"] == 2


def test_unusable_times_are_counted_as_no_time(tmp_path: Path) -> None:
    s = vdm(POS)[0]
    lines = [tag(s, f"c:{EPOCH}"), f"{s},yesterday", tag(s, "c:soon"), tag(s, f"c:{EPOCH + 1}")]
    bridge = AisBridge(SourceConfig(path=str(write(tmp_path, lines))), TrackerConfig())
    bridge.step(1.0)
    diag = bridge.diagnostics(1.0)
    assert diag["dropped_no_time"] == 2 and diag["reports"] == 2 and diag["dropped_tag_block"] == 0
    assert diag["dropped_total"] == 2


def test_marker_array_of_many_targets_round_trips() -> None:
    """1000 targets through the marker layout (names, types, flags) and back."""
    rng = np.random.default_rng(5)
    tr = Tracker(TrackerConfig(radar_range=1e6))
    for k in range(1000):
        n, e = rng.uniform(-1000, 1000, 2)
        tr.update(StaticReport(300000000 + k, 0.0, f"T{k}", (10.0, 10.0, 2.0, 2.0), int(k % 100)))
        tr.update(pos(300000000 + k, 0.0, n, e, sog=float(k % 5), cog_deg=10.0, hdg_deg=None))
    snap = tr.snapshot(0.0)
    from msv_ais_bridge.msg import marker_array

    back, _ = obstacles_from_marker_array(marker_array(snap.obstacles, [], 0.0))
    assert len(back) == 1000
    for a, b in zip(snap.obstacles, back, strict=True):
        assert (a.mmsi, a.name, a.ship_type, a.heading_known) == (b.mmsi, b.name, b.ship_type, b.heading_known)
