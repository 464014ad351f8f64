"""The bridge's pure core: source -> decoder -> tracker -> snapshot, and its diagnostics (no ROS).

The node calls :meth:`AisBridge.step` once per publish period with the simulated time and the own vessel's
NED position; everything else (what is due, what is dropped and why) happens here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msv_ais_bridge.decode import DropReason, NmeaDecoder
from msv_ais_bridge.sources import CsvSource, NmeaLogSource, Source, SourceType, TimeBase, UdpSource
from msv_ais_bridge.tracks import Snapshot, Tracker, TrackerConfig

_IGNORED = (DropReason.NOT_AIS, DropReason.OWN_VESSEL)  # not errors: not counted in dropped_total


@dataclass(frozen=True)
class SourceConfig:
    """Where AIS comes from (node parameters ``source_type``, ``source_path``, ``udp_host``, ...)."""

    source_type: SourceType = SourceType.NMEA_LOG
    path: str = ""
    udp_host: str = "127.0.0.1"
    udp_port: int = 10110
    time_base: TimeBase = TimeBase()
    fragment_timeout: float = 5.0
    loop: bool = False  # NMEA log: replay again from the start at its end


def make_source(cfg: SourceConfig, decoder: NmeaDecoder, clock: Callable[[], float] | None = None) -> Source:
    """Build the configured source (raises FileNotFoundError / ValueError / OSError with a clear text).

    ``clock`` (s) stamps live input on reception (UDP); recorded input carries its own times."""
    if cfg.source_type is SourceType.NMEA_LOG:
        return NmeaLogSource(Path(cfg.path), decoder, cfg.time_base, loop=cfg.loop)
    if cfg.source_type is SourceType.CSV:
        return CsvSource(Path(cfg.path), cfg.time_base)
    return UdpSource(decoder, cfg.udp_host, cfg.udp_port, clock=clock)


class AisBridge:
    """Source, decoder and tracker wired together.

    Parameters
    ----------
    source_config : SourceConfig
    tracker_config : TrackerConfig
    source : Source, optional
        An already built source (tests); otherwise built from ``source_config``.
    clock : callable, optional
        The receiver's clock for live sources (see :class:`~msv_ais_bridge.sources.UdpSource`).
    """

    def __init__(self, source_config: SourceConfig | None = None, tracker_config: TrackerConfig | None = None,
                 source: Source | None = None, clock: Callable[[], float] | None = None) -> None:
        self.source_config = source_config or SourceConfig()
        self.decoder = NmeaDecoder(fragment_timeout=self.source_config.fragment_timeout)
        self.tracker = Tracker(tracker_config)
        self.source = source if source is not None else make_source(self.source_config, self.decoder, clock)
        self.reports = 0
        self.source_errors = 0  # polls of the source that raised (the bridge went on with its tracks)
        self.source_error = ""  # the last such error
        self._last_diag_t: float | None = None
        self._last_counts = (0, 0)  # (sentences, reports) at the last diagnostics

    def ingest(self, t_now: float) -> int:
        """Merge every report due at ``t_now`` (s) into the tracks; returns how many."""
        reports = self.source.poll(t_now)
        self.reports += len(reports)
        self.tracker.update_many(reports)
        return len(reports)

    def step(self, t_now: float, own_position: np.ndarray | None = None) -> Snapshot:
        """Ingest everything due at ``t_now`` (s) and return the targets to publish.

        A source that fails (raises) is counted in ``source_errors`` with its last error; the tracks are
        still expired and the snapshot is still taken, so that no failure of an input freezes the output.
        """
        try:
            self.ingest(t_now)
        except Exception as e:  # noqa: BLE001 - any input failure: reported, the bridge goes on
            self.source_errors += 1
            self.source_error = repr(e)
        self.decoder.expire(t_now)
        return self.tracker.snapshot(t_now, own_position)

    def drops(self) -> Counter[DropReason]:
        """All drop counters (decoder, CSV rows, tracker)."""
        total: Counter[DropReason] = Counter()
        total.update(self.decoder.drops)
        total.update(getattr(self.source, "drops", Counter()))
        total.update(self.tracker.drops)
        return total

    def diagnostics(self, t_now: float, snapshot: Snapshot | None = None) -> dict[str, float | int | str]:
        """Key/value diagnostics: targets, rates (per simulated second since the last call), drops by reason."""
        sentences = self.decoder.sentences
        dt = (t_now - self._last_diag_t) if self._last_diag_t is not None else 0.0
        s_rate = (sentences - self._last_counts[0]) / dt if dt > 0 else 0.0
        r_rate = (self.reports - self._last_counts[1]) / dt if dt > 0 else 0.0
        self._last_diag_t, self._last_counts = t_now, (sentences, self.reports)
        drops = self.drops()
        values: dict[str, float | int | str] = {
            "source": self.source_config.source_type.value,
            "targets": self.tracker.n_targets,
            "targets_published": len(snapshot.obstacles) if snapshot is not None else 0,
            "targets_deleted": len(snapshot.deleted) if snapshot is not None else 0,
            "sentences": sentences,
            "comments": getattr(self.source, "comments", 0),  # '#' lines: not sentences, not drops
            "sentences_per_s": s_rate,
            "reports": self.reports,
            "reports_per_s": r_rate,
            "fragments_pending": self.decoder.pending,
            "dropped_total": sum(v for k, v in drops.items() if k not in _IGNORED),
            "source_exhausted": int(self.source.exhausted),
            "source_errors": self.source_errors,
            "source_error": self.source_error,
        }
        for reason in DropReason:
            values[f"dropped_{reason.value}"] = drops.get(reason, 0)
        values["static_known"] = len(self.tracker.static)  # MMSIs with static data in the store
        for key in ("stale_dropped", "evicted", "static_expired", "static_evicted", "out_of_range",
                    "sog_not_available", "heading_not_available", "heading_held", "heading_unknown",
                    "cog_not_available"):
            values[key] = self.tracker.stats.get(key, 0)
        for mt, n in sorted(self.decoder.decoded_by_type.items()):
            values[f"decoded_type_{mt}"] = n
        for st, n in sorted(self.tracker.ship_types().items()):  # targets by ITU ship type (0: unknown)
            values[f"ship_type_{st}"] = n
        return values

    def close(self) -> None:
        self.source.close()
