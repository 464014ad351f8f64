"""msv_guidance: publishes the DP reference eta*, eta_dot*, eta_ddot* (Tab. 9.2 set-point, smooth transitions)
and the waypoint path of predictive path following (Sec. 10.1.2, Tab. 10.2).

Thin ROS wrapper around :mod:`msv_guidance.reference`:

- out ``guidance/reference`` (trajectory_msgs/MultiDOFJointTrajectory, latched: RELIABLE + TRANSIENT_LOCAL,
  depth 1): the whole reference sampled every ``sample_period`` over ``duration``, ``header.stamp`` = 0 (the
  start of simulated time), point k at ``time_from_start`` = k * sample_period (docs/INTERFACES.md). Published
  once at start-up and again after every accepted parameter change.
- out ``guidance/path`` (nav_msgs/Path, latched): the waypoints of (10.7) in ``map`` (ENU), ``header.stamp`` = 0,
  heading 0; only when ``waypoints`` is set (path following). Published at start-up and after every accepted
  parameter change, like the reference.
- out ``msv_guidance/diagnostics``.

Parameters (``ros__parameters`` of ``msv_guidance``):

- ``setpoints``: flat list ``[t0, x0, y0, psi0_deg, t1, x1, y1, psi1_deg, ...]`` in **NED** (x north, y east,
  heading clockwise from north in degrees), times in s, strictly increasing. The message is ENU (REP-103): the
  conversion happens only at the message boundary (``msv_ros.convert.reference_msg``). Default: eta* = 0 from
  t = 0 (Tab. 9.2).
- ``omega_n``, ``zeta``: the reference filter per DOF [x, y, psi] (rad/s, -).
- ``duration``, ``sample_period``: the time grid [s].
- ``publish_reference``: publish ``guidance/reference`` (default true; false for path following, where the MPC
  needs only the path).
- ``waypoints``: flat list ``[x1, y1, x2, y2, ...]`` of path waypoints in **NED** (m, about the scenario origin),
  at least 2 distinct ones (validated by :meth:`msv_guidance.path.WaypointPath.from_waypoints`); empty (default):
  no path is published.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_guidance.path import WaypointPath
from msv_guidance.reference import ReferenceFilterConfig, ReferenceTrajectory, parse_setpoints, sample_reference
from msv_ros import convert, qos
from msv_ros.node_utils import Diagnostics, declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class GuidanceNodeConfig:
    """ROS parameters of ``msv_guidance`` (see the module docstring).

    Attributes
    ----------
    setpoints : flat list [t0, x0, y0, psi0_deg, t1, ...] of set-points in NED (s, m, m, deg), times strictly
        increasing.
    omega_n : natural frequencies [rad/s] of the reference filter per DOF [x, y, psi].
    zeta : relative damping of the reference filter per DOF [x, y, psi].
    duration : s of reference sampled and published.
    sample_period : s between two samples of the published reference.
    publish_reference : publish guidance/reference (false for path following: the MPC needs only the path).
    waypoints : flat list [x1, y1, x2, y2, ...] of path waypoints in NED [m]; empty: no path published.
    """

    setpoints: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    omega_n: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().omega_n))
    zeta: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().zeta))
    duration: float = 35.0
    sample_period: float = 0.05
    publish_reference: bool = True
    waypoints: list[float] = field(default_factory=list)

    def filter_config(self) -> ReferenceFilterConfig:
        return ReferenceFilterConfig(omega_n=tuple(self.omega_n), zeta=tuple(self.zeta))  # type: ignore[arg-type]


def build_reference(cfg: GuidanceNodeConfig) -> ReferenceTrajectory:
    """The sampled reference of a configuration (ValueError if the configuration is invalid)."""
    return sample_reference(parse_setpoints(cfg.setpoints), cfg.filter_config(), cfg.duration, cfg.sample_period)


def build_path(cfg: GuidanceNodeConfig) -> WaypointPath | None:
    """The waypoint path (10.7) of a configuration, ``None`` without waypoints (ValueError if invalid)."""
    if not cfg.waypoints:
        return None
    if len(cfg.waypoints) % 2:
        raise ValueError(f"waypoints: need pairs [x1, y1, x2, y2, ...] (NED), got {len(cfg.waypoints)} values")
    return WaypointPath.from_waypoints(np.reshape(np.asarray(cfg.waypoints, dtype=float), (-1, 2)))


def validate_config(cfg: GuidanceNodeConfig) -> None:
    build_path(cfg)
    parse_setpoints(cfg.setpoints)
    cfg.filter_config()
    if not cfg.duration > 0:
        raise ValueError(f"duration must be > 0, got {cfg.duration}")
    if not 0 < cfg.sample_period <= cfg.duration:
        raise ValueError(f"sample_period must be in (0, duration], got {cfg.sample_period}")
    n = cfg.duration / cfg.sample_period
    if n > 200_000:
        raise ValueError(f"duration / sample_period = {n:.0f} points is too many for one message (max 200000)")


class GuidanceNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("msv_guidance", **kwargs)
        self.params = declare_dataclass_parameters(self, GuidanceNodeConfig(), validate=validate_config)
        self.diag = Diagnostics(self, period=1.0)
        self.pub = self.create_publisher(MultiDOFJointTrajectory, "guidance/reference", qos.LATCHED)
        self.pub_path = self.create_publisher(Path, "guidance/path", qos.LATCHED)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._publish()

    def _on_parameters_set(self, params: list[Parameter]) -> None:
        self._publish()

    def _publish(self) -> None:
        cfg = self.params.config
        self._publish_path(cfg)
        if not cfg.publish_reference:
            self.diag.publish(0.0)
            return
        try:
            ref = build_reference(cfg)
            msg = convert.reference_msg(0.0, ref.t, ref.eta, ref.eta_dot, ref.eta_ddot)
        except (ValueError, convert.MessageError) as e:  # validated before, so only a bug gets here
            self.diag.error("reference_failed", f"{e}; nothing published")
            self.diag.publish(0.0)
            return
        self.pub.publish(msg)
        n = self.diag.count("references_published")
        self.diag.set("points", int(ref.t.size))
        self.diag.set("setpoints", cfg.setpoints)
        self.diag.publish(0.0)
        self.get_logger().info(
            f"reference #{n} published: {ref.t.size} points over {ref.t[-1]:.2f} s, "
            f"{len(cfg.setpoints) // 4} set-point(s) (NED) {cfg.setpoints}"
        )


    def _publish_path(self, cfg: GuidanceNodeConfig) -> None:
        try:
            path = build_path(cfg)
            if path is None:
                return
            msg = convert.path_msg(0.0, path.waypoints)
        except (ValueError, convert.MessageError) as e:  # validated before, so only a bug gets here
            self.diag.error("path_failed", f"{e}; no path published")
            return
        self.pub_path.publish(msg)
        self.diag.count("paths_published")
        self.diag.set("path_waypoints", len(path.waypoints))
        self.diag.set("path_length_m", path.length)
        self.get_logger().info(f"path published: {len(path.waypoints)} waypoints (NED), {path.length:.1f} m")


def main(args: list[str] | None = None) -> None:
    run_node(GuidanceNode, args)


if __name__ == "__main__":
    main()
