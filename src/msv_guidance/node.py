"""msv_guidance: publishes the DP reference eta*, eta_dot*, eta_ddot* (Tab. 9.2 set-point, smooth transitions)
and the waypoint path of predictive path following (Sec. 10.1.2, Tab. 10.2); takes goals and paths at run time.

Thin ROS wrapper around :mod:`msv_guidance.reference` and :mod:`msv_guidance.goal` (docs/GUIDANCE.md):

- out ``guidance/reference`` (trajectory_msgs/MultiDOFJointTrajectory, latched: RELIABLE + TRANSIENT_LOCAL,
  depth 1). With ``window`` > 0 (default): a window of the reference, the samples on the grid
  k * sample_period from ``window_back`` s before the node's clock to ``window`` s after it, republished every
  ``republish_period`` s and at once after an accepted goal; ``header.stamp`` = 0, ``time_from_start`` = the
  sample's time on the clock (simulated time in simulation). With ``window`` = 0: the whole reference over
  ``duration`` once (and after every accepted parameter change).
- in  ``guidance/goal_pose`` (geometry_msgs/PoseStamped, map, ENU): the new set-point from the moment it arrives,
  through the reference filter from its current state; bad goals are refused with the reason (diagnostics).
- in  ``guidance/waypoints_in`` (nav_msgs/Path, map, ENU): replaces the path; republished on ``guidance/path``.
- out ``guidance/path`` (nav_msgs/Path, latched): the waypoints of (10.7) in ``map`` (ENU), ``header.stamp`` = 0,
  heading 0; when ``waypoints`` / ``waypoints_geodetic`` is set or a path arrived on ``guidance/waypoints_in``.
- out ``msv_guidance/diagnostics``.

Parameters (``ros__parameters`` of ``msv_guidance``): see :class:`GuidanceNodeConfig`. Set-points and
waypoints are NED (x north, y east, heading clockwise from north in degrees); the messages are ENU (REP-103):
the conversion happens only at the message boundary (``msv_ros.convert``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_guidance.goal import GoalLimits, GoalRefused, check_goal, check_path_frame, waypoints_from_geodetic
from msv_guidance.path import WaypointPath
from msv_guidance.reference import (
    ReferenceFilterConfig,
    ReferenceGenerator,
    ReferenceTrajectory,
    parse_setpoints,
    sample_reference,
)
from msv_ros import convert, qos
from msv_ros.node_utils import Diagnostics, declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class GuidanceNodeConfig:
    """ROS parameters of ``msv_guidance`` (see the module docstring).

    Attributes
    ----------
    setpoints : flat list [t0, x0, y0, psi0_deg, t1, ...] of set-points in NED (s, m, m, deg), times strictly
        increasing, on the node's clock (simulated time in simulation).
    omega_n : natural frequencies [rad/s] of the reference filter per DOF [x, y, psi].
    zeta : relative damping of the reference filter per DOF [x, y, psi].
    duration : s of reference sampled and published when window is 0 (the whole reference in one message).
    sample_period : s between two samples of the published reference.
    window : s of reference ahead of the clock in each guidance/reference message; 0: the whole duration once.
    window_back : s of past samples each window message keeps (a consumer a little behind the clock is covered).
    republish_period : s of the clock between two window messages (less than window - window_back).
    publish_reference : publish guidance/reference (false for path following: the MPC needs only the path).
    waypoints : flat list [x1, y1, x2, y2, ...] of path waypoints in NED [m]; empty: no path published.
    waypoints_geodetic : flat list [lat1, lon1, lat2, lon2, ...] of path waypoints [deg], converted once to NED
        about geodetic_origin (used when waypoints is empty).
    geodetic_origin : [lat0, lon0] [deg] of the local NED frame (the scenario origin) for waypoints_geodetic.
    goal_max_distance : m, a goal farther than this from the current reference position is refused.
    goal_max_future : s, a goal stamped further ahead of the clock is refused (stamp 0 means now).
    goal_quaternion_tolerance : a goal whose quaternion norm differs from 1, or whose roll/pitch [rad] exceed,
        this is refused.
    """

    setpoints: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    omega_n: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().omega_n))
    zeta: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().zeta))
    duration: float = 35.0
    sample_period: float = 0.05
    window: float = 10.0
    window_back: float = 1.0
    republish_period: float = 2.0
    publish_reference: bool = True
    waypoints: list[float] = field(default_factory=list)
    waypoints_geodetic: list[float] = field(default_factory=list)
    geodetic_origin: list[float] = field(default_factory=list)
    goal_max_distance: float = GoalLimits().max_distance
    goal_max_future: float = GoalLimits().max_future
    goal_quaternion_tolerance: float = GoalLimits().quaternion_tolerance

    def filter_config(self) -> ReferenceFilterConfig:
        return ReferenceFilterConfig(omega_n=tuple(self.omega_n), zeta=tuple(self.zeta))  # type: ignore[arg-type]

    def goal_limits(self) -> GoalLimits:
        return GoalLimits(max_distance=self.goal_max_distance, max_future=self.goal_max_future,
                          quaternion_tolerance=self.goal_quaternion_tolerance)


def build_reference(cfg: GuidanceNodeConfig) -> ReferenceTrajectory:
    """The sampled reference of a configuration over ``duration`` (ValueError if the configuration is invalid)."""
    return sample_reference(parse_setpoints(cfg.setpoints), cfg.filter_config(), cfg.duration, cfg.sample_period)


def build_generator(cfg: GuidanceNodeConfig, t0: float = 0.0) -> ReferenceGenerator:
    """The on-line reference of a configuration (window mode), its grid starting at ``t0`` [s]."""
    return ReferenceGenerator(parse_setpoints(cfg.setpoints), cfg.filter_config(), cfg.sample_period, t0=t0)


def build_path(cfg: GuidanceNodeConfig) -> WaypointPath | None:
    """The waypoint path (10.7) of a configuration, ``None`` without waypoints (ValueError if invalid).
    ``waypoints`` (NED) if given, else ``waypoints_geodetic`` converted about ``geodetic_origin``."""
    if cfg.waypoints:
        if len(cfg.waypoints) % 2:
            raise ValueError(f"waypoints: need pairs [x1, y1, x2, y2, ...] (NED), got {len(cfg.waypoints)} values")
        return WaypointPath.from_waypoints(np.reshape(np.asarray(cfg.waypoints, dtype=float), (-1, 2)))
    if cfg.waypoints_geodetic:
        return WaypointPath.from_waypoints(waypoints_from_geodetic(cfg.waypoints_geodetic, cfg.geodetic_origin))
    return None


def validate_config(cfg: GuidanceNodeConfig) -> None:
    build_path(cfg)
    parse_setpoints(cfg.setpoints)
    cfg.filter_config()
    if not cfg.duration > 0:
        raise ValueError(f"duration must be > 0, got {cfg.duration}")
    if not 0 < cfg.sample_period <= cfg.duration:
        raise ValueError(f"sample_period must be in (0, duration], got {cfg.sample_period}")
    n = cfg.duration / cfg.sample_period
    if cfg.window == 0 and n > 200_000:
        raise ValueError(f"duration / sample_period = {n:.0f} points is too many for one message (max 200000)")
    if not (math.isfinite(cfg.window) and cfg.window >= 0):
        raise ValueError(f"window must be >= 0 (0: the whole duration in one message), got {cfg.window}")
    if cfg.window > 0:
        if not (math.isfinite(cfg.window_back) and cfg.window_back >= 0):
            raise ValueError(f"window_back must be >= 0, got {cfg.window_back}")
        if not 0 < cfg.republish_period < cfg.window:
            raise ValueError(f"republish_period must be in (0, window = {cfg.window}), got {cfg.republish_period}")
        if (cfg.window + cfg.window_back) / cfg.sample_period > 20_000:
            raise ValueError("(window + window_back) / sample_period is too many points for one message (max 20000)")
    for name in ("goal_max_distance", "goal_max_future", "goal_quaternion_tolerance"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v}")


class GuidanceNode(Node):
    #: s of clock ahead of the last sample beyond which the window restarts at the clock instead of catching up
    MAX_CLOCK_JUMP = 3600.0

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("msv_guidance", **kwargs)
        self.params = declare_dataclass_parameters(self, GuidanceNodeConfig(), validate=validate_config)
        self.diag = Diagnostics(self, period=1.0)
        self.pub = self.create_publisher(MultiDOFJointTrajectory, "guidance/reference", qos.LATCHED)
        self.pub_path = self.create_publisher(Path, "guidance/path", qos.LATCHED)
        self.create_subscription(PoseStamped, "guidance/goal_pose", self.on_goal, qos.COMMAND)
        self.create_subscription(Path, "guidance/waypoints_in", self.on_waypoints, qos.COMMAND)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._gen: ReferenceGenerator | None = None
        self._timer: Any = None
        self._runtime_path: WaypointPath | None = None
        self._publish()

    # ------------------------------------------------------------------ time
    def now(self) -> float:
        """The node's clock [s] (simulated time when use_sim_time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_parameters_set(self, params: list[Parameter]) -> None:
        self._publish()

    # ------------------------------------------------------------------ inputs
    def on_goal(self, msg: PoseStamped) -> None:
        cfg = self.params.config
        now = self.now()
        try:
            if not cfg.publish_reference:
                raise GoalRefused("publish_reference is false (path following): goals set DP set-points")
            if self._gen is None:
                raise GoalRefused("window is 0 (the whole reference is published once): goals need window > 0")
            p, q = msg.pose.position, msg.pose.orientation
            gen = self._follow_clock(self._gen, max(now, 0.0))
            t = max(now, gen.t_first)
            eta_ref = gen.state_at(t)[0]
            eta = check_goal(msg.header.frame_id, convert.from_stamp(msg.header.stamp), (p.x, p.y, p.z),
                             (q.x, q.y, q.z, q.w), now, eta_ref, cfg.goal_limits())
            t_goal = gen.set_goal(t, eta)
        except (GoalRefused, ValueError) as e:
            n = self.diag.count("goals_refused")
            self.diag.problem("refused_goal", f"goal refused: {e}")
            self.diag.set("last_refusal", str(e))
            self.get_logger().warning(f"goal #{n} refused: {e}")
            self.diag.publish(now)
            return
        self.diag.count("goals_accepted")
        self.diag.set("goal", eta.tolist())
        self.diag.set("goal_time", t_goal)
        self.get_logger().info(f"goal accepted at t = {t_goal:.3f} s: eta* = {np.round(eta, 4).tolist()} (NED, rad)")
        self._publish_window()

    def on_waypoints(self, msg: Path) -> None:
        try:
            check_path_frame(msg.header.frame_id)
            for k, ps in enumerate(msg.poses):
                if ps.header.frame_id not in ("", "map"):
                    raise GoalRefused(f"pose {k} has frame_id '{ps.header.frame_id}', not 'map'")
            _, eta, _ = convert.from_path(msg)
            path = WaypointPath.from_waypoints(eta[:, :2])
            out = convert.path_msg(0.0, path.waypoints)
        except (GoalRefused, ValueError) as e:
            self.diag.count("paths_refused")
            self.diag.problem("refused_path", f"path refused: {e}; keeping the previous path")
            self.get_logger().warning(f"path refused: {e}")
            self.diag.publish(self.now())
            return
        self._runtime_path = path
        self._send_path(out, path, "guidance/waypoints_in")

    # ------------------------------------------------------------------ outputs
    def _publish(self) -> None:
        cfg = self.params.config
        self._publish_path(cfg)
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        self._gen = None
        if not cfg.publish_reference:
            self.diag.publish(self.now())
            return
        if cfg.window > 0:
            self._gen = build_generator(cfg, max(self.now(), 0.0))
            self._timer = self.create_timer(cfg.republish_period, self._publish_window)
            self._publish_window()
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

    def _publish_window(self) -> None:
        gen, cfg = self._gen, self.params.config
        if gen is None:
            return
        now = max(self.now(), 0.0)
        gen = self._follow_clock(gen, now)
        try:
            lo = max(now - cfg.window_back, gen.t_first)
            ref = gen.window(lo, now + cfg.window)
            msg = convert.reference_msg(0.0, ref.t, ref.eta, ref.eta_dot, ref.eta_ddot)
        except (ValueError, convert.MessageError) as e:  # validated before, so only a bug gets here
            self.diag.error("reference_failed", f"{e}; nothing published")
            self.diag.publish(now)
            return
        self.pub.publish(msg)
        gen.forget_before(lo)
        n = self.diag.count("references_published")
        self.diag.set("points", int(ref.t.size))
        self.diag.set("window", [ref.t_start, ref.t_end])
        self.diag.set("setpoint", gen.active_setpoint(now).tolist())
        self.diag.publish(now)
        if n == 1:
            self.get_logger().info(
                f"reference windows: {ref.t.size} points, [{ref.t_start:.2f}, {ref.t_end:.2f}] s, every "
                f"{cfg.republish_period} s; {len(cfg.setpoints) // 4} set-point(s) (NED) {cfg.setpoints}")

    def _follow_clock(self, gen: ReferenceGenerator, now: float) -> ReferenceGenerator:
        if now < gen.t_first or now - gen.t_last > self.MAX_CLOCK_JUMP:
            # the clock went back (a new simulation) or jumped far ahead: start again from it, settled at the
            # set-point active then (generating the samples in between would take long and mean nothing)
            self.diag.problem("clock_jump", f"clock at {now:.3f} s, reference samples in [{gen.t_first:.3f}, "
                                            f"{gen.t_last:.3f}] s: reference restarted at the clock")
            gen = self._gen = build_generator(self.params.config, now)
        return gen

    def _publish_path(self, cfg: GuidanceNodeConfig) -> None:
        try:
            path = build_path(cfg)
            if path is None:
                return
            msg = convert.path_msg(0.0, path.waypoints)
        except (ValueError, convert.MessageError) as e:  # validated before, so only a bug gets here
            self.diag.error("path_failed", f"{e}; no path published")
            return
        self._send_path(msg, path, "parameters")

    def _send_path(self, msg: Path, path: WaypointPath, source: str) -> None:
        self.pub_path.publish(msg)
        self.diag.count("paths_published")
        self.diag.set("path_waypoints", len(path.waypoints))
        self.diag.set("path_length_m", path.length)
        self.diag.set("path_source", source)
        self.get_logger().info(
            f"path published ({source}): {len(path.waypoints)} waypoints (NED), {path.length:.1f} m")


def main(args: list[str] | None = None) -> None:
    run_node(GuidanceNode, args)


if __name__ == "__main__":
    main()
