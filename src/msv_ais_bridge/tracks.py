"""One track per MMSI: reports merged into targets, footprints, radar range, stale timeout (pure, numpy).

The thesis (Sec. 10.2) predicts each obstacle from "its currently observed heading angle and average
observed speed within the last minute of AIS data transmission if that particular vessel lies in the
simulated radar range of the controlled vessel for that amount of time. Otherwise, the speed is estimated
based on the most recent transmitted data". :meth:`Tracker.snapshot` implements exactly that, and returns
:class:`~msv_model.obstacles.Obstacle` objects in the local NED frame about the scenario origin.

Per report the tracker does O(1) work and no coordinate conversion (AIS rates can be thousands of
sentences per second); the geodetic → NED conversion runs vectorised over all targets in each snapshot.
Memory is bounded: at most ``max_targets`` tracks (least recently updated evicted), at most
``max_speed_samples`` speed samples per track, static data of at most ``max_targets`` MMSIs.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass

import numpy as np

from msv_ais_bridge.decode import DropReason, PositionReport, Report, StaticReport
from msv_model.frames import geodetic_to_ned
from msv_model.obstacles import Obstacle


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of the tracker (node parameters of the same names).

    Attributes
    ----------
    origin_lat, origin_lon : float
        Geodetic origin of the local NED / ``map`` frame, deg (default: the ``pf_kiel`` start, Tab. 10.2).
    radar_range : float
        Targets farther than this from the own vessel are not published, m (``inf``: no limit).
    stale_timeout : float
        A target without a position report for this long is dropped, s. Class A ships at anchor or moored
        report every 3 min (ITU-R M.1371-5), so the default keeps them through one lost report.
    static_timeout : float
        Static data (name, dimensions, ship type) are kept per MMSI this long after their last static report,
        s, also while the MMSI has no track (before its first position, after a stale drop or an eviction),
        for at most ``max_targets`` MMSIs (least recently updated dropped first). Class A ships send them
        every 6 min; a target that comes back within the timeout has its name and hull again.
    speed_window : float
        Averaging window of the speed over ground, s (Sec. 10.2: one minute).
    max_targets : int
        Bound on the number of tracks; the least recently updated track is evicted beyond it.
    max_speed_samples : int
        Bound on the speed samples kept per track.
    default_length, default_beam : float
        Hull used where AIS gives no dimensions (reference point at its centre), m.
    bow_fraction : float
        Length of the pointed bow as a fraction of the ship length (0: rectangular footprint).
    cog_min_sog : float
        Where AIS has no heading (511), the COG stands in for it only at a speed over ground of at least this,
        m/s (about 1 kn): a moored ship's COG means nothing (often 0.0, "north"). Below it the last valid
        heading is held; without one the orientation is unknown (:func:`orientation_free_footprint`).
    """

    origin_lat: float = 54.36658
    origin_lon: float = 10.13914
    radar_range: float = 1500.0
    stale_timeout: float = 400.0
    static_timeout: float = 21600.0
    speed_window: float = 60.0
    max_targets: int = 10000
    max_speed_samples: int = 128
    default_length: float = 30.0
    default_beam: float = 8.0
    bow_fraction: float = 0.1
    cog_min_sog: float = 0.5

    def __post_init__(self) -> None:
        if not (-90.0 <= self.origin_lat <= 90.0 and -180.0 <= self.origin_lon <= 180.0):
            raise ValueError(f"origin ({self.origin_lat}, {self.origin_lon}) is not a valid lat/lon in deg")
        for name in ("radar_range", "stale_timeout", "static_timeout", "speed_window", "default_length",
                     "default_beam"):
            v = getattr(self, name)
            if not v > 0.0:
                raise ValueError(f"{name} must be > 0, got {v}")
        if not self.cog_min_sog >= 0.0:
            raise ValueError(f"cog_min_sog must be >= 0 m/s, got {self.cog_min_sog}")
        if not 0.0 <= self.bow_fraction < 1.0:
            raise ValueError(f"bow_fraction must be in [0, 1), got {self.bow_fraction}")
        if self.max_targets < 1 or self.max_speed_samples < 1:
            raise ValueError("max_targets and max_speed_samples must be >= 1")


def footprint(dims: tuple[float, float, float, float] | None, default_length: float = 30.0,
              default_beam: float = 8.0, bow_fraction: float = 0.1) -> np.ndarray:
    """Convex hull footprint in body FRD from the AIS dimensions, shape (5, 2) or (4, 2), m.

    Parameters
    ----------
    dims : (A, B, C, D) or None
        Distances from the position reference point to bow, stern, port and starboard, m. ``None``: a
        default hull of ``default_length`` × ``default_beam`` centred on the reference point.
    bow_fraction : float
        The bow is a point at x = A, y = (D − C)/2 with shoulders ``bow_fraction``·(A + B) aft of it;
        0 gives the bounding rectangle.

    Returns
    -------
    numpy.ndarray
        Vertices [x_forward, y_starboard], chart-counter-clockwise (bow, port shoulder, port stern,
        starboard stern, starboard shoulder).
    """
    if dims is None:
        a = b = 0.5 * default_length
        c = d = 0.5 * default_beam
    else:
        a, b, c, d = dims
    if bow_fraction <= 0.0:
        return np.array([[a, -c], [-b, -c], [-b, d], [a, d]], dtype=float)
    shoulder = a - bow_fraction * (a + b)
    return np.array([[a, 0.5 * (d - c)], [shoulder, -c], [-b, -c], [-b, d], [shoulder, d]], dtype=float)


def orientation_free_footprint(dims: tuple[float, float, float, float] | None, default_length: float = 30.0,
                               default_beam: float = 8.0) -> np.ndarray:
    """Footprint of a target whose orientation is unknown, shape (4, 2), body FRD, m.

    The square of half-side R = √(max(A, B)² + max(C, D)²) about the reference point: R is the farthest the
    hull reaches from it, so the square holds the hull at every heading (published with heading 0, it is
    axis-aligned in NED). Vertices chart-counter-clockwise, as :func:`footprint`'s.
    """
    if dims is None:
        a = b = 0.5 * default_length
        c = d = 0.5 * default_beam
    else:
        a, b, c, d = dims
    r = math.hypot(max(a, b), max(c, d))
    return np.array([[r, -r], [-r, -r], [-r, r], [r, r]], dtype=float)


class Track:
    """State of one target (mutable, updated in place for speed)."""

    __slots__ = ("mmsi", "t", "lat", "lon", "sog", "cog", "heading", "heading_known", "name", "dims",
                 "ship_type", "samples", "in_range_since", "reports", "polygon", "square")

    def __init__(self, mmsi: int, max_samples: int) -> None:
        self.mmsi = mmsi
        self.t = -math.inf  # time of the last position report, s
        self.lat = math.nan
        self.lon = math.nan
        self.sog = math.nan
        self.cog = math.nan
        self.heading = math.nan
        self.heading_known = False  # heading reported, or COG at speed, now or held from before
        self.name = ""
        self.dims: tuple[float, float, float, float] | None = None
        self.ship_type = 0  # ITU type of ship and cargo, 0: not available
        self.samples: deque[tuple[float, float]] = deque(maxlen=max_samples)  # (t, sog)
        self.in_range_since: float | None = None
        self.reports = 0
        self.polygon: np.ndarray | None = None  # cached footprint (depends on dims only)
        self.square: np.ndarray | None = None  # cached orientation-free footprint (dims only)

    @property
    def has_position(self) -> bool:
        return self.reports > 0


class StaticData:
    """Static data of one MMSI (kept apart from its track, see ``TrackerConfig.static_timeout``)."""

    __slots__ = ("t", "name", "dims", "ship_type")

    def __init__(self) -> None:
        self.t = -math.inf  # time of the last static report, s
        self.name = ""
        self.dims: tuple[float, float, float, float] | None = None
        self.ship_type = 0


@dataclass
class Snapshot:
    """Targets to publish at time ``t`` and the MMSIs whose markers must be deleted."""

    t: float
    obstacles: list[Obstacle]
    deleted: list[int]


class Tracker:
    """Merges position and static reports into one track per MMSI.

    Parameters
    ----------
    config : TrackerConfig
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: OrderedDict[int, Track] = OrderedDict()  # least recently updated first; all with a position
        self.static: OrderedDict[int, StaticData] = OrderedDict()  # per MMSI, least recently updated first
        self.drops: Counter[DropReason] = Counter()
        self.stats: Counter[str] = Counter()  # position/static reports used, stale, evicted, out of range
        self._published: set[int] = set()
        self._evicted_published: list[int] = []

    # -- reports -------------------------------------------------------------------------------------
    def _track(self, mmsi: int) -> Track:
        tr = self.tracks.get(mmsi)
        if tr is None:
            if len(self.tracks) >= self.config.max_targets:
                old, _ = self.tracks.popitem(last=False)
                self.stats["evicted"] += 1
                if old in self._published:  # its markers must still be deleted
                    self._published.discard(old)
                    self._evicted_published.append(old)
            tr = Track(mmsi, self.config.max_speed_samples)
            st = self.static.get(mmsi)
            if st is not None:  # known from static reports (before this position, or before a stale drop)
                tr.name, tr.dims, tr.ship_type = st.name, st.dims, st.ship_type
            self.tracks[mmsi] = tr
        else:
            self.tracks.move_to_end(mmsi)
        return tr

    def update(self, report: Report) -> bool:
        """Merge one report; returns False (and counts why) if it was rejected."""
        if type(report) is PositionReport:
            return self._position(report)
        return self._static(report)  # type: ignore[arg-type]

    def update_many(self, reports: tuple[Report, ...] | list[Report]) -> None:
        """Merge several reports (in order)."""
        for r in reports:
            self.update(r)

    def _position(self, r: PositionReport) -> bool:
        tracks = self.tracks
        tr = tracks.get(r.mmsi)
        if tr is None:
            tr = self._track(r.mmsi)
        else:
            if r.t < tr.t:  # timestamps going backwards: rejected
                self.drops[DropReason.TIME_BACKWARDS] += 1
                return False
            tracks.move_to_end(r.mmsi)
        sog = r.sog
        if sog != sog:  # NaN: not available -> keep the last known speed (0 if none)
            sog = tr.sog if tr.sog == tr.sog else 0.0
            self.stats["sog_not_available"] += 1
        cog = r.cog
        hdg = r.heading
        known = True
        if hdg != hdg:  # 511: heading from the COG under way, else the last valid heading, else unknown
            self.stats["heading_not_available"] += 1
            if cog == cog and sog >= self.config.cog_min_sog:
                hdg = cog
            elif tr.heading_known:
                hdg = tr.heading
                self.stats["heading_held"] += 1
            else:
                hdg, known = 0.0, False  # placeholder: the footprint is orientation-free
                self.stats["heading_unknown"] += 1
        if cog != cog:  # 360: course from heading (NaN when that is unknown too)
            self.stats["cog_not_available"] += 1
            cog = hdg if known else math.nan
        samples = tr.samples
        if samples and samples[-1][0] == r.t:
            samples.pop()  # duplicate report (two receivers): keep one sample per time
        samples.append((r.t, sog))
        tr.t, tr.lat, tr.lon, tr.sog, tr.cog, tr.heading = r.t, r.lat, r.lon, sog, cog, hdg
        tr.heading_known = known
        tr.reports += 1
        self.stats["position_reports"] += 1
        return True

    def _static(self, r: StaticReport) -> bool:
        """Static data go to the per-MMSI store, and to the track if the MMSI has one (a track is made by
        a position report only: static data alone never make a target)."""
        store = self.static
        st = store.get(r.mmsi)
        if st is None:
            if len(store) >= self.config.max_targets:
                store.popitem(last=False)
                self.stats["static_evicted"] += 1
            st = store[r.mmsi] = StaticData()
        else:
            store.move_to_end(r.mmsi)
        st.t = max(st.t, r.t)
        if r.name is not None:
            st.name = r.name
        if r.dims is not None:
            st.dims = r.dims
        if r.ship_type:
            st.ship_type = r.ship_type
        self.stats["static_reports"] += 1
        tr = self.tracks.get(r.mmsi)
        if tr is None:
            return True
        self.tracks.move_to_end(r.mmsi)
        tr.name, tr.ship_type = st.name, st.ship_type
        if st.dims != tr.dims:
            tr.dims = st.dims
            tr.polygon = tr.square = None
        return True

    # -- snapshot ------------------------------------------------------------------------------------
    def averaged_speed(self, tr: Track, t_now: float) -> float:
        """Speed over ground for the prediction (Sec. 10.2), m/s.

        The mean of the samples of the last ``speed_window`` seconds (up to the last report) if the target
        has been inside the radar range for at least that long, else the most recent speed.
        """
        w = self.config.speed_window
        if tr.in_range_since is None or t_now - tr.in_range_since < w:
            return tr.sog
        t0 = tr.t - w
        total, n = 0.0, 0
        for ts, v in reversed(tr.samples):
            if ts < t0:
                break
            total += v
            n += 1
        return total / n if n else tr.sog

    def snapshot(self, t_now: float, own_position: np.ndarray | None = None) -> Snapshot:
        """Targets at time ``t_now`` (s) within the radar range of ``own_position`` (NED, m).

        Drops stale targets (no report for ``stale_timeout``), converts all positions to NED (vectorised),
        applies the radar range (about the origin while the own position is unknown) and returns the
        obstacles to publish plus the MMSIs that were published before and must now be deleted.
        """
        cfg = self.config
        deleted: list[int] = list(self._evicted_published)
        self._evicted_published.clear()
        stale = [m for m, tr in self.tracks.items() if t_now - tr.t > cfg.stale_timeout]
        for m in stale:
            del self.tracks[m]  # its static data stay in the store
            self.stats["stale_dropped"] += 1
        store = self.static
        while store:
            mmsi, st = next(iter(store.items()))
            if t_now - st.t <= cfg.static_timeout:
                break
            del store[mmsi]
            self.stats["static_expired"] += 1
        live = list(self.tracks.values())
        published: set[int] = set()
        obstacles: list[Obstacle] = []
        if live:
            lat = np.fromiter((tr.lat for tr in live), float, len(live))
            lon = np.fromiter((tr.lon for tr in live), float, len(live))
            ned = geodetic_to_ned(lat, lon, (cfg.origin_lat, cfg.origin_lon)).T.reshape(-1, 2)
            own = np.zeros(2) if own_position is None else np.asarray(own_position, float)[:2]
            dist = np.hypot(ned[:, 0] - own[0], ned[:, 1] - own[1])
            in_range = dist <= cfg.radar_range
            for k, tr in enumerate(live):
                if not in_range[k]:
                    tr.in_range_since = None
                    continue
                if tr.in_range_since is None:
                    tr.in_range_since = t_now
                sog = self.averaged_speed(tr, t_now)
                course = tr.cog
                if tr.heading_known:
                    if tr.polygon is None:
                        tr.polygon = footprint(tr.dims, cfg.default_length, cfg.default_beam, cfg.bow_fraction)
                    polygon = tr.polygon
                else:
                    if tr.square is None:
                        tr.square = orientation_free_footprint(tr.dims, cfg.default_length, cfg.default_beam)
                    polygon = tr.square
                    if course != course:  # neither heading nor course: no direction to move it in
                        course, sog = 0.0, 0.0
                obstacles.append(Obstacle(mmsi=tr.mmsi, t_report=tr.t, position=ned[k].copy(),
                                          heading=tr.heading, sog=sog, course=course, polygon=polygon,
                                          name=tr.name, ship_type=tr.ship_type, heading_known=tr.heading_known))
                published.add(tr.mmsi)
            self.stats["out_of_range"] = int(len(live) - int(in_range.sum()))
        else:
            self.stats["out_of_range"] = 0
        deleted.extend(sorted(self._published - published))
        self._published = published
        return Snapshot(t=t_now, obstacles=obstacles, deleted=deleted)

    def ship_types(self) -> Counter[int]:
        """Tracks with a position by ITU ship type (0: not known)."""
        return Counter(tr.ship_type for tr in self.tracks.values())

    @property
    def n_targets(self) -> int:
        """Number of tracks (every track has a position)."""
        return len(self.tracks)
