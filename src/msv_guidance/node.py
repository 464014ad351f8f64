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

from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_guidance.config import (
    GuidanceNodeConfig,
    build_generator,
    build_path,
    build_reference,
    validate_config,
)
from msv_guidance.goal import GoalRefused, check_goal, check_path_frame
from msv_guidance.path import WaypointPath
from msv_guidance.reference import ReferenceGenerator
from msv_ros import convert, qos
from msv_ros.diagnostics import Diagnostics
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import run_node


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
