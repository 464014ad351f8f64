"""Synthetic AIS traffic for scenario ``pf_kiel`` (Sec. 10.1-10.2, Tab. 10.2), encoded with pyais.

The thesis used real AIS data of the Kiel Canal, which this project does not have. This module generates a
deterministic (seeded) NMEA 0183 log with NMEA 4.10 tag-block ``c:`` time stamps whose targets force the
situations of Fig. 10.2-10.4, and the true tracks of those targets for evaluation.

Geometry: the own vessel (Mariner, u0 ≈ 7.7 m/s) starts at the Tab. 10.2 pose [54.36658° N, 10.13914° E,
−75°] and follows the five Tab. 10.2 waypoints westwards (≈ 1118 m). With its start projected on the path
at arc length s0 ≈ 79 m it is nominally at arc length s0 + u0·t. The targets are placed relative to that
nominal passage (all motions piecewise straight, constant speed):

===============  =======================================================================================
role             what it does
===============  =======================================================================================
``blocking``     "like Elvi Kull" (Fig. 10.4a): 80 m × 12 m, on the path centre line of the last segment,
                 moving along it at 0.8 m/s: the own vessel catches up at t ≈ 115 s and must leave the path
                 to pass it.
``crossing``     "like Adler I" (Fig. 10.4b), a ferry, 40 m × 10 m: waits at the starboard bank 105 m from
                 the path (seen from t = 0), crosses segment 3 (arc ≈ 734 m) to the port side at
                 3.5 m/s, on the crossing point at t = 60 s, 25 s before the own vessel's nominal arrival
                 (avoidable: its stern clears the own hull's corridor ≈ 20 m ahead of the bow; a ferry
                 arriving together with the own vessel leaves no collision-free plan to a ship that moves
                 at most 18 m sideways in 32 s); waits at the far bank and crosses back at 200 s.
``oncoming``     100 m × 16 m, follows the path in reverse 20 m to the port side of the own vessel's path
                 at 4 m/s: meets the own vessel near waypoint 4 at t ≈ 100 s, closer than the sum of the
                 half beams plus d_safe.
``moored``       three ships moored at the banks (nav. status 5, position every 180 s): one 75 m to
                 starboard of segment 3, one 45 m inside the turn at waypoint 2, and one without any static
                 message ("Noname": no name, no dimensions -> the bridge's default hull) 60 m to port of
                 segment 4.
``class_b``      a yacht (class B: messages 18 and 24, heading not available -> COG used), 12 m × 4 m,
                 eastwards 45 m to port of the path at 2.5 m/s.
===============  =======================================================================================

Reporting follows ITU-R M.1371-5 loosely: class A under way every 10 s (the ferry every 5 s), moored every
180 s, class B every 30 s, static data (message 5, two-part; 24 A/B) at the start and every 360 s.
Report times are whole seconds (``c:`` carries unix seconds); each target's first report has a seeded
offset. Names are obviously synthetic.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pyais.encode import encode_dict
from pyais.util import checksum as _xor_checksum

from msv_model.frames import geodetic_to_ned, ned_to_geodetic

DATA_DIR = Path(__file__).resolve().parent / "data"
KNOT = 1852.0 / 3600.0

# Tab. 10.2
PF_KIEL_START = (54.36658, 10.13914, -75.0)  # lat, lon (deg), heading (deg)
PF_KIEL_WAYPOINTS = ((54.36631, 10.14026), (54.36677, 10.13753), (54.36825, 10.13468),
                     (54.36847, 10.12809), (54.36870, 10.12417))

TRUTH_COLUMNS = ("kind", "t", "unix_time", "mmsi", "name", "role", "lat", "lon", "north", "east",
                 "heading_deg", "cog_deg", "sog_mps", "status", "a", "b", "c", "d")


@dataclass(frozen=True)
class TrafficConfig:
    """Numbers of the generated scenario (defaults: ``pf_kiel``)."""

    seed: int = 20190619
    duration: float = 400.0  # s, Tab. 10.2 final time
    epoch: int = 1560938400  # unix time of t = 0 (2019-06-19 10:00:00 UTC)
    origin: tuple[float, float] = (PF_KIEL_START[0], PF_KIEL_START[1])
    waypoints: tuple[tuple[float, float], ...] = PF_KIEL_WAYPOINTS
    own_speed: float = 7.7175  # m/s, Mariner service speed u0
    grid_step: float = 1.0  # s, time step of the truth grid
    station: str = "MSVSIM"


@dataclass(frozen=True)
class Target:
    """One synthetic target: identity, hull, reporting and a piecewise-linear track.

    ``track`` holds (t, north, east) knots (NED about the origin, m); the position is interpolated linearly
    between knots and held after the last. ``dims`` = AIS A/B/C/D in whole metres, ``None``: no static
    message at all.
    """

    mmsi: int
    name: str
    role: str
    track: tuple[tuple[float, float, float], ...]
    dims: tuple[int, int, int, int] | None
    ais_class: str = "A"
    status: int = 0  # navigational status (0 under way using engine, 5 moored)
    interval: float = 10.0
    heading_available: bool = True
    rest_heading: float | None = None  # deg; heading while not moving (default: last course)
    ship_type: int = 70
    callsign: str = ""
    static_interval: float = 360.0
    notes: str = field(default="", compare=False)

    def state(self, t: float) -> tuple[np.ndarray, float, float, float]:
        """True (position NED (2,), heading deg, COG deg, SOG m/s) at time ``t``."""
        knots = np.asarray(self.track, dtype=float)
        ts = knots[:, 0]
        course = self.rest_heading if self.rest_heading is not None else _first_course(knots)
        if t <= ts[0] or len(ts) == 1:
            return knots[0, 1:].copy(), course, course, 0.0
        k = int(np.searchsorted(ts, t, side="right")) - 1
        for j in range(min(k, len(ts) - 2) + 1):  # course of the last moving segment up to t
            d = knots[j + 1, 1:] - knots[j, 1:]
            if np.hypot(*d) > 1e-9:
                course = math.degrees(math.atan2(d[1], d[0])) % 360.0
        if k >= len(ts) - 1:
            return knots[-1, 1:].copy(), course, course, 0.0
        d = knots[k + 1, 1:] - knots[k, 1:]
        dt = ts[k + 1] - ts[k]
        pos = knots[k, 1:] + d * (t - ts[k]) / dt
        sog = float(np.hypot(*d) / dt)
        if sog == 0.0 and self.rest_heading is not None:
            course = self.rest_heading
        return pos, course, course, sog


def _first_course(knots: np.ndarray) -> float:
    for j in range(len(knots) - 1):
        d = knots[j + 1, 1:] - knots[j, 1:]
        if np.hypot(*d) > 1e-9:
            return math.degrees(math.atan2(d[1], d[0])) % 360.0
    return 0.0


class Polyline:
    """Arc-length parameterised polyline in NED (the reference path of (10.7)-(10.8)), extended linearly
    beyond both ends."""

    def __init__(self, points: np.ndarray) -> None:
        self.p = np.asarray(points, dtype=float)
        seg = np.diff(self.p, axis=0)
        self.len = np.hypot(seg[:, 0], seg[:, 1])
        self.dir = seg / self.len[:, None]
        self.s = np.concatenate([[0.0], np.cumsum(self.len)])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def _seg(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.len) - 1))

    def point(self, s: float, offset: float = 0.0) -> np.ndarray:
        """Point at arc length ``s`` shifted ``offset`` m to starboard of the path direction."""
        i = self._seg(s)
        d = self.dir[i]
        return self.p[i] + (s - self.s[i]) * d + offset * np.array([-d[1], d[0]])

    def project(self, q: np.ndarray) -> float:
        """Arc length of the closest point to ``q``."""
        best, s_best = math.inf, 0.0
        for i in range(len(self.len)):
            a = float(np.clip((q - self.p[i]) @ self.dir[i], 0.0, self.len[i]))
            dist = float(np.hypot(*(self.p[i] + a * self.dir[i] - q)))
            if dist < best:
                best, s_best = dist, self.s[i] + a
        return s_best

    def offset_vertex(self, i: int, offset: float) -> np.ndarray:
        """Vertex ``i`` shifted ``offset`` m to starboard along the mitred normal."""
        dirs = [self.dir[j] for j in (i - 1, i) if 0 <= j < len(self.dir)]
        n = np.sum([np.array([-d[1], d[0]]) for d in dirs], axis=0)
        n = n / float(np.linalg.norm(n))
        cos_half = float(n @ np.array([-dirs[0][1], dirs[0][0]]))
        return self.p[i] + offset / cos_half * n


def _timed(points: list[np.ndarray], speed: float, t0: float = 0.0) -> list[tuple[float, float, float]]:
    """Knots (t, n, e) along ``points`` at constant ``speed`` starting at ``t0``."""
    out = [(t0, float(points[0][0]), float(points[0][1]))]
    t = t0
    for a, b in zip(points[:-1], points[1:], strict=True):
        t += float(np.hypot(*(b - a))) / speed
        out.append((t, float(b[0]), float(b[1])))
    return out


def pf_kiel_targets(cfg: TrafficConfig | None = None) -> list[Target]:
    """The targets of ``pf_kiel`` (see the module docstring for their roles)."""
    cfg = cfg or TrafficConfig()
    wp = np.array([geodetic_to_ned(lat, lon, cfg.origin) for lat, lon in cfg.waypoints])
    path = Polyline(wp)
    s0 = path.project(np.zeros(2))
    u0 = cfg.own_speed
    T = cfg.duration
    heading_of = lambda s: math.degrees(math.atan2(*path.dir[path._seg(s)][::-1])) % 360.0  # noqa: E731

    # blocking: on the centre line of the last segment, same direction, 0.8 m/s
    v_b = 0.8
    s_b = 880.0
    blocking = Target(
        mmsi=211900001, name="SYNTH BLOCKER", role="blocking", dims=(60, 20, 6, 6), callsign="DSYN1",
        track=tuple(_timed([path.point(s_b), path.point(s_b + v_b * T)], v_b)), ship_type=70,
        notes="catches up near t = (s_b - s0)/(u0 - v_b)")

    # crossing ferry: waits at the starboard bank of segment 3 (seen from t = 0), departs so that it is on the
    # crossing point t_c = 60 s after it is first seen, ``lead`` s before the own vessel's nominal arrival there:
    # the crossing is avoidable (its stern clears the own hull's corridor ~20 m ahead of the bow on the nominal
    # passage) but inside the view frustum and the horizon, so the MPC has to plan around it
    t_c, lead, v_c, half = 60.0, 25.0, 3.5, 105.0
    s_c = s0 + u0 * (t_c + lead)
    i_c = path._seg(s_c)
    n_c = np.array([-path.dir[i_c][1], path.dir[i_c][0]])  # starboard normal of the crossed segment
    p_c = path.point(s_c)
    a, b = p_c + half * n_c, p_c - 100.0 * n_c  # starboard bank -> port bank
    t_dep = t_c - half / v_c
    t_arrive = t_c + 100.0 / v_c
    t_back = 200.0
    crossing = Target(
        mmsi=211900002, name="SYNTH FERRY", role="crossing", dims=(25, 15, 5, 5), callsign="DSYN2",
        track=((0.0, *a), (t_dep, *a), (t_arrive, *b), (t_back, *b), (t_back + (half + 100.0) / v_c, *a)),
        interval=5.0, ship_type=60,
        notes=f"on the crossing point (arc {s_c:.0f} m) at t = {t_c} s, {lead} s before the own vessel")

    # oncoming: reverse path, 20 m to port of the own path, 4 m/s, starting 132 m beyond the last waypoint
    off_o, v_o = -20.0, 4.0
    end_ext = path.point(path.length + 132.0, off_o)
    pts = [end_ext] + [path.offset_vertex(i, off_o) for i in range(len(wp) - 1, 0, -1)]
    pts.append(path.point(-300.0, off_o))
    oncoming = Target(
        mmsi=211900003, name="SYNTH ONCOMING", role="oncoming", dims=(70, 30, 8, 8), callsign="DSYN3",
        track=tuple(_timed(pts, v_o)), ship_type=70)

    moored = [
        Target(mmsi=211900004, name="SYNTH MOORED ONE", role="moored", dims=(50, 15, 5, 5), callsign="DSYN4",
               track=((0.0, *path.point(620.0, 75.0)),), status=5, interval=180.0,
               rest_heading=heading_of(620.0), ship_type=79),
        Target(mmsi=211900005, name="SYNTH MOORED TWO", role="moored", dims=(30, 10, 4, 5), callsign="DSYN5",
               track=((0.0, *path.point(path.s[1] + 10.0, 45.0)),), status=5, interval=180.0,
               rest_heading=heading_of(path.s[1] + 10.0), ship_type=80),
        Target(mmsi=211900006, name="", role="moored", dims=None,
               track=((0.0, *path.point(1000.0, -60.0)),), status=5, interval=180.0,
               rest_heading=(heading_of(1000.0) + 180.0) % 360.0, notes="no static message: default hull"),
    ]

    # class B yacht: eastwards, 45 m to port, 2.5 m/s, heading not available
    s_y, v_y, off_y = 700.0, 2.5, -45.0
    i_y = path._seg(s_y)
    ypts = [path.point(s_y, off_y)] + [path.offset_vertex(i, off_y) for i in range(i_y, 0, -1)]
    ypts.append(path.point(-400.0, off_y))
    yacht = Target(mmsi=211900007, name="SYNTH YACHT", role="class_b", dims=(8, 4, 2, 2), callsign="DSYN7",
                   track=tuple(_timed(ypts, v_y)), ais_class="B", interval=30.0, heading_available=False,
                   ship_type=37)
    return [blocking, crossing, oncoming, *moored, yacht]


def _tag(sentence: str, fields: str) -> str:
    return f"\\{fields}*{_xor_checksum(fields.encode()):02X}\\{sentence}"


def _report_times(target: Target, first: float, duration: float) -> list[float]:
    return [float(t) for t in np.arange(first, duration + 1e-9, target.interval)]


def generate(cfg: TrafficConfig | None = None) -> tuple[list[str], list[dict[str, object]]]:
    """The NMEA log lines and the truth rows of ``pf_kiel`` (deterministic for a given ``cfg.seed``).

    Returns
    -------
    lines : list of str
        Tag-blocked sentences in time order.
    truth : list of dict
        Rows with :data:`TRUTH_COLUMNS`: ``kind = "report"`` for every position report as encoded
        (before AIS quantisation), ``kind = "grid"`` every ``grid_step`` s for evaluation.
    """
    cfg = cfg or TrafficConfig()
    rng = np.random.default_rng(cfg.seed)
    targets = pf_kiel_targets(cfg)
    events: list[tuple[float, int, list[str]]] = []  # (t, order, sentences)
    truth: list[dict[str, object]] = []
    order = 0
    seq = 0

    def row(kind: str, tg: Target, t: float) -> dict[str, object]:
        pos, hdg, cog, sog = tg.state(t)
        lat, lon = ned_to_geodetic(pos[0], pos[1], cfg.origin)
        d = tg.dims or ("", "", "", "")
        return {"kind": kind, "t": t, "unix_time": cfg.epoch + t, "mmsi": tg.mmsi, "name": tg.name,
                "role": tg.role, "lat": round(float(lat), 7), "lon": round(float(lon), 7),
                "north": float(pos[0]), "east": float(pos[1]), "heading_deg": hdg, "cog_deg": cog,
                "sog_mps": sog, "status": tg.status if tg.ais_class == "A" else "",
                "a": d[0], "b": d[1], "c": d[2], "d": d[3]}

    # seeded first-report offsets (whole seconds below min(interval, 10 s)); the earliest is t = 0 so
    # that the log's first time stamp is the scenario epoch
    firsts = np.array([rng.integers(0, max(1, int(min(tg.interval, 10.0)))) for tg in targets], dtype=float)
    firsts -= firsts.min()
    for tg, first in zip(targets, firsts, strict=True):
        for t in _report_times(tg, float(first), cfg.duration):
            r = row("report", tg, t)
            hdg = int(round(float(r["heading_deg"]))) % 360 if tg.heading_available else 511  # type: ignore[arg-type]
            data: dict[str, object] = {
                "mmsi": tg.mmsi, "lat": r["lat"], "lon": r["lon"],
                "speed": round(float(r["sog_mps"]) / KNOT, 1),  # type: ignore[arg-type]
                "course": round(float(r["cog_deg"]), 1) % 360.0,  # type: ignore[arg-type]
                "heading": hdg, "second": int(cfg.epoch + t) % 60,
            }
            if tg.ais_class == "A":
                data.update(type=1, status=tg.status, accuracy=1)
            else:
                data.update(type=18, accuracy=1, cs=1)
            r["heading_deg"] = hdg if tg.heading_available else ""
            truth.append(r)
            sentences = encode_dict(data, talker_id="AI", sentence_type="VDM",  # type: ignore[arg-type]
                                    radio_channel="A" if order % 2 == 0 else "B")
            events.append((t, order, sentences))
            order += 1
        if tg.dims is None:
            continue
        a, b, c, d = tg.dims
        for t in np.arange(1.0 + (tg.mmsi % 5), cfg.duration + 1e-9, tg.static_interval):
            if tg.ais_class == "A":
                static = [{"type": 5, "mmsi": tg.mmsi, "ais_version": 0, "callsign": tg.callsign,
                           "shipname": tg.name, "ship_type": tg.ship_type, "to_bow": a, "to_stern": b,
                           "to_port": c, "to_starboard": d, "epfd": 1, "destination": "KIEL", "dte": 0}]
            else:
                static = [{"type": 24, "mmsi": tg.mmsi, "partno": 0, "shipname": tg.name},
                          {"type": 24, "mmsi": tg.mmsi, "partno": 1, "ship_type": tg.ship_type,
                           "callsign": tg.callsign, "to_bow": a, "to_stern": b, "to_port": c,
                           "to_starboard": d}]
            for s_data in static:
                sentences = encode_dict(s_data, talker_id="AI", sentence_type="VDM",  # type: ignore[arg-type]
                                        radio_channel="B" if order % 2 == 0 else "A", seq_id=seq % 10)
                seq += 1 if len(sentences) > 1 else 0
                events.append((float(t), order, sentences))
                order += 1

    events.sort(key=lambda e: (e[0], e[1]))
    lines: list[str] = []
    group = 0
    for t, _, sentences in events:
        unix = int(cfg.epoch + t)
        if len(sentences) == 1:
            lines.append(_tag(sentences[0], f"s:{cfg.station},c:{unix}"))
            continue
        group += 1
        for k, s in enumerate(sentences, start=1):
            fields = f"g:{k}-{len(sentences)}-{group},s:{cfg.station},c:{unix}" if k == 1 else \
                f"g:{k}-{len(sentences)}-{group}"
            lines.append(_tag(s, fields))

    for tg in targets:
        for t in np.arange(0.0, cfg.duration + 1e-9, cfg.grid_step):
            r = row("grid", tg, float(t))
            if not tg.heading_available:
                r["heading_deg"] = ""
            truth.append(r)
    return lines, truth


def write(directory: Path = DATA_DIR, cfg: TrafficConfig | None = None,
          stem: str = "pf_kiel_traffic") -> tuple[Path, Path]:
    """Write ``<stem>.nmea`` and ``<stem>_truth.csv`` into ``directory``; returns both paths."""
    lines, truth = generate(cfg)
    directory.mkdir(parents=True, exist_ok=True)
    nmea = directory / f"{stem}.nmea"
    nmea.write_text("\n".join(lines) + "\n")
    csv_path = directory / f"{stem}_truth.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TRUTH_COLUMNS)
        w.writeheader()
        for r in truth:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) and k not in ("lat", "lon") else v)
                        for k, v in r.items()})
    return nmea, csv_path


def read_truth(path: Path | str = DATA_DIR / "pf_kiel_traffic_truth.csv") -> list[dict[str, str]]:
    """Rows of a truth CSV (strings, as written)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


@dataclass(frozen=True)
class TruthTrack:
    """True track of one target on the truth grid (for evaluation and figures)."""

    mmsi: int
    name: str
    role: str
    t: np.ndarray  # (k,) s
    position: np.ndarray  # (k, 2) NED, m
    heading: np.ndarray  # (k,) rad (COG where the target sends no heading)
    polygon: np.ndarray  # (n, 2) body FRD footprint, m (default hull where the target sends no dimensions)

    def pose(self, t: float) -> tuple[np.ndarray, float]:
        """Interpolated NED position and heading at ``t`` (held outside the grid)."""
        n = float(np.interp(t, self.t, self.position[:, 0]))
        e = float(np.interp(t, self.t, self.position[:, 1]))
        k = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))
        return np.array([n, e]), float(self.heading[k])

    def polygon_at(self, t: float) -> np.ndarray:
        """True footprint in NED at ``t``, shape (n, 2), m."""
        from msv_model.obstacles import polygon_world

        p, psi = self.pose(t)
        return polygon_world(p, psi, self.polygon)


def truth_tracks(path: Path | str = DATA_DIR / "pf_kiel_traffic_truth.csv", default_length: float = 30.0,
                 default_beam: float = 8.0, bow_fraction: float = 0.1) -> dict[int, TruthTrack]:
    """True tracks of every target of a truth CSV (grid rows), keyed by MMSI.

    Footprints follow :func:`msv_ais_bridge.tracks.footprint` with the same defaults as the bridge, so a
    collision check against them is the check against what the bridge publishes.
    """
    from msv_ais_bridge.tracks import footprint

    rows: dict[int, list[dict[str, str]]] = {}
    for r in read_truth(path):
        if r["kind"] == "grid":
            rows.setdefault(int(r["mmsi"]), []).append(r)
    out = {}
    for mmsi, rs in rows.items():
        rs.sort(key=lambda r: float(r["t"]))
        hdg = [float(r["heading_deg"] or r["cog_deg"]) for r in rs]
        dims = None if rs[0]["a"] == "" else tuple(float(rs[0][k]) for k in "abcd")
        out[mmsi] = TruthTrack(
            mmsi=mmsi, name=rs[0]["name"], role=rs[0]["role"],
            t=np.array([float(r["t"]) for r in rs]),
            position=np.array([[float(r["north"]), float(r["east"])] for r in rs]),
            heading=np.radians(hdg),
            polygon=footprint(dims, default_length, default_beam, bow_fraction))  # type: ignore[arg-type]
    return out
