"""rclpy node ``msv_ais_bridge``: AIS in (NMEA log / UDP / CSV), ``ais/obstacles`` MarkerArray out.

Thin: parameters -> :class:`~msv_ais_bridge.core.AisBridge`; on every publish period of the node's clock
(simulated time with ``use_sim_time``: driven by ``/clock``) it steps the core at t_k = k / publish_rate and
publishes the snapshot (``msv_ais_bridge.msg.marker_array``) and ``ais_bridge/diagnostics``. The own
vessel's position for the radar range comes from ``own_pose_topic`` (nav_msgs/Odometry, default
``estimator/odometry``); until one arrives the range is taken about the origin.

Bad input never stops the node: malformed sentences are counted by reason in the diagnostics; a source that
cannot be opened (missing file, port in use) or an unexpected error in a step is logged, reported with level
ERROR, and the node keeps publishing (an empty target list).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from visualization_msgs.msg import MarkerArray

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import Report
from msv_ais_bridge.msg import marker_array
from msv_ais_bridge.sources import SourceType, TimeBase
from msv_ais_bridge.tracks import TrackerConfig
from msv_ros import qos, wire
from msv_ros.convert import Level, MessageError, diagnostics_msg, from_clock
from msv_ros.diagnostics import now_s
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import run_node

PACKAGE_DATA = Path(__file__).resolve().parent / "data"
DEFAULT_LOG = PACKAGE_DATA / "pf_kiel_traffic.nmea"


@dataclass(frozen=True)
class BridgeNodeConfig:
    """Node parameters (names as declared). See docs/AIS.md.

    Attributes
    ----------
    source_type : AIS input: NMEA_LOG (a file replayed on its time stamps), UDP (NMEA sentences on a UDP port)
        or CSV.
    udp_host : address the UDP source listens on.
    udp_port : port the UDP source listens on.
    max_targets : bound on the number of tracks; the least recently updated track is evicted beyond it.
    bow_fraction : length of the pointed bow as a fraction of the ship length (0: rectangular footprint).
    own_pose_topic : odometry topic of the own vessel (the radar range is around it).
    frame_id : frame of the published obstacles.
    """

    source_type: SourceType = SourceType.NMEA_LOG
    source_path: str = ""  # "" -> the packaged pf_kiel traffic log
    udp_host: str = "127.0.0.1"
    udp_port: int = 10110
    log_epoch: float = 0.0  # unix s mapped to time_offset; 0 -> the first time stamp of the file
    time_offset: float = 0.0  # simulated time of log_epoch, s
    untimed_rate: float = 10.0  # lines/s for logs without time stamps
    max_time_jump: float = 60.0  # s: a recorded time stamp jumping more, unconfirmed by its neighbours, is dropped
    fragment_timeout: float = 5.0  # s
    loop_log: bool = False  # NMEA log: replay it again from the start at its end (1 s after its last line)
    origin_lat: float = 54.36658  # deg, Tab. 10.2 start
    origin_lon: float = 10.13914  # deg
    radar_range: float = 1500.0  # m
    stale_timeout: float = 400.0  # s
    static_timeout: float = 21600.0  # s: static data kept per MMSI after its last static report (6 h)
    speed_window: float = 60.0  # s (Sec. 10.2)
    max_targets: int = 10000
    default_length: float = 30.0  # m
    default_beam: float = 8.0  # m
    bow_fraction: float = 0.1
    cog_min_sog: float = 0.5  # m/s: heading 511 -> COG only at this speed or more (moored ships' COG is noise)
    publish_rate: float = 1.0  # Hz
    own_pose_topic: str = "estimator/odometry"
    frame_id: str = "map"

    def tracker(self) -> TrackerConfig:
        return TrackerConfig(origin_lat=self.origin_lat, origin_lon=self.origin_lon,
                             radar_range=self.radar_range, stale_timeout=self.stale_timeout,
                             static_timeout=self.static_timeout,
                             speed_window=self.speed_window, max_targets=self.max_targets,
                             default_length=self.default_length, default_beam=self.default_beam,
                             bow_fraction=self.bow_fraction, cog_min_sog=self.cog_min_sog)

    def source(self) -> SourceConfig:
        path = self.source_path or (str(DEFAULT_LOG) if self.source_type is SourceType.NMEA_LOG else "")
        return SourceConfig(source_type=self.source_type, path=path, udp_host=self.udp_host,
                            udp_port=self.udp_port, fragment_timeout=self.fragment_timeout, loop=self.loop_log,
                            time_base=TimeBase(epoch=self.log_epoch if self.log_epoch > 0.0 else None,
                                               offset=self.time_offset, untimed_rate=self.untimed_rate,
                                               max_jump=self.max_time_jump))


def _validate(cfg: BridgeNodeConfig) -> None:
    cfg.tracker()
    cfg.source()
    if not cfg.publish_rate > 0.0:
        raise ValueError(f"publish_rate must be > 0 Hz, got {cfg.publish_rate}")
    if not 0 < cfg.udp_port < 65536:
        raise ValueError(f"udp_port must be in 1..65535, got {cfg.udp_port}")


class _NoSource:
    """Stands in for a source that could not be opened (the node keeps running and says why)."""

    exhausted = True

    def poll(self, t_now: float) -> list[Report]:
        return []

    def close(self) -> None:
        pass


class AisBridgeNode(Node):
    """The bridge node (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("msv_ais_bridge", **kwargs)
        self.params = declare_dataclass_parameters(self, BridgeNodeConfig(), validate=_validate,
            fixed="the source and tracker are built at start")
        c = self.params.config
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        if not self.sim_time and c.time_offset == 0.0:  # wall clock: replay a log from now on
            c = dataclasses.replace(c, time_offset=now_s(self))
        self.cfg = c
        self.source_error = ""
        try:
            self.core = AisBridge(c.source(), c.tracker(), clock=lambda: now_s(self))  # UDP: reception time
        except (OSError, ValueError) as e:
            self.source_error = f"cannot open {c.source_type.value} source: {e}"
            self.get_logger().error(self.source_error)
            self.core = AisBridge(c.source(), c.tracker(), source=_NoSource())
        self.errors = 0
        self.bad_pose = 0
        self.own: np.ndarray | None = None
        self.last_k: int | None = None
        self.pub = self.create_publisher(MarkerArray, "ais/obstacles", qos.COMMAND)
        self.pub_diag = self.create_publisher(DiagnosticArray, "ais_bridge/diagnostics", qos.COMMAND)
        self.create_subscription(Odometry, c.own_pose_topic, self.on_odometry, qos.COMMAND, raw=True)  # msv_ros.wire
        if self.sim_time:
            self.create_subscription(ClockMsg, "/clock", self.on_clock, qos.CLOCK)
        else:
            self.create_timer(1.0 / c.publish_rate, self.on_timer)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if c.source_type is SourceType.UDP:  # drain the socket often, on the wall clock
            self.create_timer(0.05, self.on_poll, clock=steady)
        else:  # wakes the executor now and then: with only subscriptions, rclpy 7.1 can miss a SIGTERM
            self.create_timer(0.5, lambda: None, clock=steady)
        self.get_logger().info(
            f"AIS bridge: {c.source_type.value} source {self.core.source_config.path or c.udp_port}, origin "
            f"({c.origin_lat}, {c.origin_lon}), radar range {c.radar_range} m, publishing at {c.publish_rate} Hz")

    # -- inputs --------------------------------------------------------------------------------------
    def on_odometry(self, msg: bytes | Odometry) -> None:
        try:
            _, eta, _, _ = wire.decode_odometry(msg)
        except MessageError as e:
            self.bad_pose += 1
            self.get_logger().warning(f"own pose rejected: {e}", throttle_duration_sec=5.0)
            return
        self.own = eta[:2].copy()

    def on_clock(self, msg: ClockMsg) -> None:
        self.tick(from_clock(msg))

    def on_timer(self) -> None:
        self.tick(now_s(self))

    def on_poll(self) -> None:
        """UDP: ingest what has arrived, stamped with the node's time on reception (published on the next
        tick; the tick's own poll stamps what it reads with the node's time too, not with t_k)."""
        try:
            self.core.ingest(now_s(self))
        except Exception as e:  # noqa: BLE001 - a node never dies on input
            self.errors += 1
            self.get_logger().error(f"UDP ingest failed: {e!r}", throttle_duration_sec=5.0)

    # -- output --------------------------------------------------------------------------------------
    def tick(self, t: float) -> None:
        """Step and publish once per period, at t_k = k / publish_rate (deterministic under lockstep)."""
        if not math.isfinite(t):
            return
        k = math.floor(t * self.cfg.publish_rate + 1e-9)
        if self.last_k is not None and k <= self.last_k:
            if k < self.last_k:  # time jumped backwards (replay restart): re-arm
                self.last_k = k
            return
        self.last_k = k
        t_k = k / self.cfg.publish_rate
        level, message = Level.OK, ""
        snap = None
        try:
            snap = self.core.step(t_k, self.own)
            self.pub.publish(marker_array(snap.obstacles, snap.deleted, t_k, self.cfg.frame_id))
        except Exception as e:  # noqa: BLE001 - reported, the node keeps running
            self.errors += 1
            level, message = Level.ERROR, f"step failed: {e!r}"
            self.get_logger().error(message, throttle_duration_sec=5.0)
        values = self.core.diagnostics(t_k, snap)
        values["step_errors"] = self.errors
        values["own_pose_rejected"] = self.bad_pose
        values["own_pose_known"] = int(self.own is not None)
        notes = []
        if self.source_error:
            level, message = Level.ERROR, self.source_error
        elif level is Level.OK:
            if values["source_errors"]:
                level = Level.WARN
                notes.append(f"source failed {values['source_errors']} times, last: {values['source_error']}")
            if values["source_exhausted"]:
                notes.append("source exhausted (end of log): tracks kept until stale")
            if values["dropped_total"]:
                notes.append("some input dropped (see dropped_* counts)")
            message = "; ".join(notes)
        self.pub_diag.publish(diagnostics_msg(t_k, "ais_bridge", values, level, message))

    def destroy_node(self) -> None:
        self.core.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(AisBridgeNode, args)


if __name__ == "__main__":
    main()


__all__ = ["AisBridgeNode", "BridgeNodeConfig", "main"]
