"""Tracks: footprints, radar range, stale timeout, averaged speed (Sec. 10.2), bounds, backwards time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msv_ais_bridge.decode import KNOT, DropReason, PositionReport, StaticReport
from msv_ais_bridge.tracks import Tracker, TrackerConfig, footprint
from msv_model.frames import ned_to_geodetic
from msv_model.obstacles import Obstacle, PredictionDirection, polygon_world, predict, predict_polygons

ORIGIN = (54.36658, 10.13914)


def pos(mmsi: int, t: float, north: float, east: float, sog: float = 0.0, cog_deg: float = 0.0,
        hdg_deg: float | None = 0.0) -> PositionReport:
    lat, lon = ned_to_geodetic(north, east, ORIGIN)
    return PositionReport(mmsi, t, float(lat), float(lon), sog, math.radians(cog_deg),
                          math.nan if hdg_deg is None else math.radians(hdg_deg))


def shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# ------------------------------------------------------------------------------------------ footprint
def test_footprint_extents_heading_east() -> None:
    # A=100 (to bow), B=20 (to stern), C=5 (to port), D=5 (to starboard), heading 90 deg (east)
    body = footprint((100.0, 20.0, 5.0, 5.0), bow_fraction=0.1)
    world = polygon_world(np.array([10.0, 20.0]), math.radians(90.0), body)
    north, east = world[:, 0] - 10.0, world[:, 1] - 20.0
    assert (north.min(), north.max()) == pytest.approx((-5.0, 5.0))  # port side is north when heading east
    assert (east.min(), east.max()) == pytest.approx((-20.0, 100.0))
    bow = world[np.argmax(east)]
    assert bow - [10.0, 20.0] == pytest.approx([0.0, 100.0])  # bow point on the centre line (C = D)
    assert shoelace(body) < 0.0 and shoelace(world) < 0.0  # chart-counter-clockwise = negative in NED
    assert shoelace(world[:, ::-1]) == pytest.approx(120.0 * 10.0 - 0.5 * 12.0 * 10.0)  # ENU area > 0


def test_footprint_rectangle_and_asymmetric_antenna() -> None:
    body = footprint((30.0, 10.0, 2.0, 6.0), bow_fraction=0.0)
    assert body.shape == (4, 2)
    assert (body[:, 0].min(), body[:, 0].max(), body[:, 1].min(), body[:, 1].max()) == (-10.0, 30.0, -2.0, 6.0)
    assert abs(shoelace(body)) == pytest.approx(40.0 * 8.0)
    pointed = footprint((30.0, 10.0, 2.0, 6.0), bow_fraction=0.25)
    assert pointed[0] == pytest.approx([30.0, 2.0])  # bow point at the hull's centre line, y = (D - C)/2


def test_default_hull_where_dimensions_missing() -> None:
    tr = Tracker(TrackerConfig(default_length=40.0, default_beam=10.0, bow_fraction=0.0))
    tr.update(pos(1, 0.0, 0.0, 0.0))
    (ob,) = tr.snapshot(0.0).obstacles
    assert (ob.polygon[:, 0].min(), ob.polygon[:, 0].max()) == (-20.0, 20.0)
    assert (ob.polygon[:, 1].min(), ob.polygon[:, 1].max()) == (-5.0, 5.0)
    tr.update(StaticReport(1, 1.0, "NAMED", (10.0, 5.0, 1.0, 2.0)))
    (ob,) = tr.snapshot(1.0).obstacles
    assert ob.name == "NAMED" and ob.polygon[:, 0].max() == 10.0 and ob.polygon[:, 1].max() == 2.0


def test_heading_511_uses_course_over_ground() -> None:
    tr = Tracker(TrackerConfig(origin_lat=ORIGIN[0], origin_lon=ORIGIN[1]))
    tr.update(pos(7, 0.0, 100.0, 50.0, sog=3.0, cog_deg=135.0, hdg_deg=None))
    (ob,) = tr.snapshot(0.0).obstacles
    assert ob.heading == pytest.approx(math.radians(135.0))
    assert tr.stats["heading_not_available"] == 1
    assert ob.position == pytest.approx([100.0, 50.0], abs=1e-6)


def test_not_available_speed_and_course_fall_back() -> None:
    tr = Tracker()
    tr.update(pos(3, 0.0, 0.0, 0.0, sog=2.0, cog_deg=10.0, hdg_deg=20.0))
    tr.update(PositionReport(3, 5.0, *ned_to_geodetic(10.0, 0.0, ORIGIN), math.nan, math.nan, math.nan))
    (ob,) = tr.snapshot(5.0).obstacles
    assert ob.sog == 2.0  # last known speed
    assert ob.heading == pytest.approx(math.radians(20.0))  # last known heading (no COG either)
    assert ob.course == pytest.approx(ob.heading)
    assert tr.stats["sog_not_available"] == tr.stats["cog_not_available"] == 1


# ---------------------------------------------------------------------------------- range and time
def test_stale_timeout_drops_and_deletes() -> None:
    tr = Tracker(TrackerConfig(stale_timeout=30.0))
    tr.update(pos(11, 0.0, 0.0, 0.0))
    tr.update(pos(12, 20.0, 10.0, 0.0))
    assert {o.mmsi for o in tr.snapshot(29.0).obstacles} == {11, 12}
    snap = tr.snapshot(31.0)
    assert {o.mmsi for o in snap.obstacles} == {12} and snap.deleted == [11]
    assert tr.stats["stale_dropped"] == 1 and 11 not in tr.tracks
    snap = tr.snapshot(60.0)
    assert snap.obstacles == [] and snap.deleted == [12]
    assert tr.snapshot(61.0).deleted == []  # a DELETE is sent once


def test_radar_range_about_the_own_vessel() -> None:
    tr = Tracker(TrackerConfig(radar_range=500.0))
    tr.update(pos(21, 0.0, 0.0, 1000.0))
    tr.update(pos(22, 0.0, 0.0, 400.0))
    assert [o.mmsi for o in tr.snapshot(0.0).obstacles] == [22]  # own position unknown: about the origin
    snap = tr.snapshot(1.0, np.array([0.0, 800.0]))
    assert sorted(o.mmsi for o in snap.obstacles) == [21, 22]
    snap = tr.snapshot(2.0, np.array([0.0, 1400.0]))
    assert [o.mmsi for o in snap.obstacles] == [21] and snap.deleted == [22]
    assert tr.stats["out_of_range"] == 1 and 22 in tr.tracks  # kept, only not published


def test_speed_averaged_over_last_minute_once_in_range_for_a_minute() -> None:
    cfg = TrackerConfig(speed_window=60.0, radar_range=1000.0)
    tr = Tracker(cfg)
    speeds = [2.0 + 0.1 * k for k in range(13)]  # reports every 10 s, t = 0..120
    for k, v in enumerate(speeds):
        t = 10.0 * k
        tr.update(pos(31, t, 0.0, 0.0, sog=v, cog_deg=90.0, hdg_deg=90.0))
        (ob,) = tr.snapshot(t).obstacles
        if t < 60.0:  # in range for less than a minute: the most recent speed (Sec. 10.2)
            assert ob.sog == pytest.approx(v)
        else:  # mean of the reports of the last minute, [t - 60, t]
            assert ob.sog == pytest.approx(np.mean(speeds[k - 6: k + 1]))
    # leaving the range resets the averaging
    tr.snapshot(130.0, np.array([5000.0, 0.0]))
    tr.update(pos(31, 130.0, 0.0, 0.0, sog=9.0, cog_deg=90.0, hdg_deg=90.0))
    (ob,) = tr.snapshot(130.0).obstacles
    assert ob.sog == 9.0


def test_time_going_backwards_is_rejected() -> None:
    tr = Tracker()
    assert tr.update(pos(41, 10.0, 5.0, 0.0))
    assert not tr.update(pos(41, 9.0, 99.0, 0.0))
    assert tr.drops[DropReason.TIME_BACKWARDS] == 1
    (ob,) = tr.snapshot(10.0).obstacles
    assert ob.t_report == 10.0 and ob.position[0] == pytest.approx(5.0, abs=1e-6)
    assert tr.update(pos(41, 10.0, 6.0, 0.0))  # same time (second receiver): accepted, one sample
    assert len(tr.tracks[41].samples) == 1


def test_thousands_of_targets_are_bounded() -> None:
    rng = np.random.default_rng(3)
    cfg = TrackerConfig(max_targets=1000, radar_range=1e6, max_speed_samples=16)
    tr = Tracker(cfg)
    ne = rng.uniform(-20e3, 20e3, (5000, 2))
    for k in range(5000):
        tr.update(pos(100000 + k, float(k) * 1e-3, ne[k, 0], ne[k, 1], sog=1.0))
    assert len(tr.tracks) == 1000 and tr.stats["evicted"] == 4000
    assert min(tr.tracks) == 104000  # the least recently updated went first
    snap = tr.snapshot(5.0)
    assert len(snap.obstacles) == 1000
    for _ in range(100):  # speed samples per track are bounded too
        tr.update(pos(104999, 6.0 + _, 0.0, 0.0, sog=1.0))
    assert len(tr.tracks[104999].samples) == 16
    for k in range(1000):  # evicting a published target still deletes its markers
        tr.update(pos(200000 + k, 200.0, 0.0, 0.0))
    assert len(tr.snapshot(200.0).deleted) == 1000


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="radar_range must be > 0"):
        TrackerConfig(radar_range=0.0)
    with pytest.raises(ValueError, match="not a valid lat/lon"):
        TrackerConfig(origin_lat=91.0)
    with pytest.raises(ValueError, match="bow_fraction"):
        TrackerConfig(bow_fraction=1.0)


# ---------------------------------------------------------------------------------------- prediction
def test_linear_prediction_along_heading_and_course() -> None:
    ob = Obstacle(mmsi=1, t_report=10.0, position=np.array([100.0, -50.0]), heading=math.radians(90.0),
                  sog=2.0, course=math.radians(0.0), polygon=footprint((10.0, 10.0, 2.0, 2.0), bow_fraction=0.0))
    p, psi = predict(ob, [10.0, 15.0, 30.0])
    assert p == pytest.approx(np.array([[100.0, -50.0], [100.0, -40.0], [100.0, -10.0]]))  # east at 2 m/s
    assert psi == pytest.approx([math.pi / 2] * 3)
    p, _ = predict(ob, np.array([20.0]), PredictionDirection.COURSE)
    assert p == pytest.approx(np.array([[120.0, -50.0]]))  # north along the course
    polys = predict_polygons(ob, [10.0, 20.0])
    assert polys.shape == (2, 4, 2)
    assert polys[1] - polys[0] == pytest.approx(np.tile([0.0, 20.0], (4, 1)))
    assert polys[0][:, 1].max() == pytest.approx(-40.0)  # bow 10 m east of the reference point
    assert ob.velocity == pytest.approx([2.0, 0.0])


def test_sog_from_knots_constant() -> None:
    assert KNOT == pytest.approx(0.514444, rel=1e-6)
