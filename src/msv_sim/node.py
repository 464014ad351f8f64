"""msv_sim: the plant simulator node. Owns simulated time (publishes /clock) and runs in one of two modes:

- LOCKSTEP: step k publishes the sensors due at t_k, the evaluation topics and /clock = t_k, then waits for an
  actuator command stamped t_k before integrating to t_{k+1} (docs/INTERFACES.md, "Lockstep protocol").
  A missing command is re-requested (the same step re-sent) and, after ``lockstep_retries`` timeouts, the
  last command is held and the step taken anyway; both are reported.
- REALTIME: steps on the wall clock at dt / realtime_factor with the latest command; the closed-loop latency
  (wall time from publishing a step to receiving the command stamped with it) is measured.

The numerics live in :mod:`msv_sim.core`; this node only converts and publishes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty

from msv_model.wind import apparent_wind_vector_body, true_wind_velocity
from msv_ros import convert, qos, wire
from msv_ros.convert import Frame, MessageError
from msv_ros.diagnostics import Diagnostics
from msv_ros.graph import MatchReporter, Subscribed
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import spin_lean
from msv_sim.config import Mode, SimNodeConfig, build_plant, validate_sim_config
from msv_sim.core import StepOutput


class SimNode(Node):
    def __init__(self, **node_kwargs: Any) -> None:
        """``node_kwargs`` go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides`` in tests)."""
        super().__init__("msv_sim", **node_kwargs)
        self.params = declare_dataclass_parameters(self, SimNodeConfig(), validate=validate_sim_config,
            fixed="the plant, sensors and step schedule are built at start")
        c = self.params.config
        self.plant = build_plant(c)
        self.model = self.plant.model
        self.layout = self.model.actuators  # joint names and kinds of allocation/actuators, sim/actuators_applied
        self.R_pose = np.diag(np.square(c.pose_std))
        self.wind_truth_every = max(1, int(round(c.wind_truth_period / c.dt)))
        self.n_steps = int(round(c.final_time / c.dt))
        # publishers (sensor topics first)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, "sim/pose_measurement", qos.SENSOR)
        self.pub_wind = self.create_publisher(Vector3Stamped, "sim/wind_measurement", qos.SENSOR)
        self.pub_truth = self.create_publisher(Odometry, "sim/ground_truth", qos.COMMAND)
        self.pub_dist = self.create_publisher(WrenchStamped, "sim/disturbance", qos.COMMAND)
        self.pub_wind_force = self.create_publisher(WrenchStamped, "sim/wind_force", qos.COMMAND)
        self.pub_wind_true = self.create_publisher(Vector3Stamped, "sim/wind_true", qos.COMMAND)
        self.pub_applied = self.create_publisher(JointState, "sim/actuators_applied", qos.COMMAND)
        self._evaluation_subscribed = Subscribed(self.pub_truth, self.pub_dist, self.pub_wind_force, self.pub_wind_true,
                                                 self.pub_applied)
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", qos.CLOCK)
        self.diag = Diagnostics(self, period=1.0)
        self.create_subscription(JointState, "allocation/actuators", self.on_actuators, qos.COMMAND, raw=True)
        # start gate: with wait_for_start, time does not begin before the launcher has seen every node
        self.gate_open = not c.wait_for_start
        self.create_subscription(Empty, "launcher/start", self.on_start, qos.LATCHED)
        # timers on the steady (wall) clock: the simulator is the source of simulated time
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.mode = c.mode
        self.done = False
        self.on_done: Callable[[], object] | None = None
        self.exit_code = 0
        self.started = False  # first command of the graph received
        self.retries = 0
        self.wall_start = time.monotonic()
        self.wall_first_cmd: float | None = None
        self.last: StepOutput | None = None
        self.last_msgs: list[tuple[object, object]] = []
        self._pending_eval: tuple[StepOutput, int] | None = None  # evaluation topics of the last step, unsent
        self.waiting_ns = -1
        self.last_command_ns = -1
        self.published_at = time.monotonic()
        self.publish_wall: dict[int, float] = {}
        self.latencies = np.full(self.n_steps + 1, np.nan)
        self.n_latency = 0
        if self.mode is Mode.LOCKSTEP:
            self.create_timer(0.02, self.on_watchdog, clock=steady)
        else:
            self.create_timer(c.dt / c.realtime_factor, self.on_realtime_tick, clock=steady)
        if self.gate_open:
            self.publish_step()
        self.get_logger().info(
            f"{self.model.name}: {self.mode.value} mode, dt={c.dt} s, final_time={c.final_time} s, seed={c.seed}"
        )

    def _stop(self, code: int) -> None:
        self.exit_code, self.done = code, True
        if self.on_done is not None:
            self.on_done()

    def on_start(self, _msg: Empty) -> None:
        if not self.gate_open:
            self.gate_open = True
            self.wall_start = time.monotonic()  # the startup timeout counts from the start signal
            self.get_logger().info("start signal received: simulated time begins")
            self.publish_step()

    # ------------------------------------------------------------------ publishing one step
    def publish_step(self, resend: bool = False) -> None:
        """Publish step k's graph inputs (sensors, then the ``/clock`` tick) and queue its evaluation topics.

        The evaluation topics (truth, disturbance, wind, applied command) are built and published by
        :meth:`flush_evaluation` once the command for the step has arrived (or before the next step at the
        latest), so they are off the step's critical path: in a container (one thread for all nodes) publishing
        them here would delay the estimator by their cost. Their stamps, and so the bag's content, do not
        depend on when they are sent. A ``resend`` (lockstep timeout) repeats only the graph's inputs: the
        evaluation topics of a step are published once, so a bag never holds a step's ground truth twice."""
        out = self.last
        if not resend or out is None:
            self.flush_evaluation()  # the previous step's, if no command came for it
            out = self.last = self.plant.output()
            self.last_msgs = self._graph_messages(out)
            self._pending_eval = (out, self.plant.k)
        for pub, msg in self.last_msgs:
            pub.publish(msg)  # type: ignore[attr-defined]
        now = time.monotonic()
        self.published_at = now
        self.waiting_ns = convert.stamp_ns(convert.to_stamp(out.t))
        if not resend:
            self.publish_wall[self.waiting_ns] = now
            if len(self.publish_wall) > 1000:
                self.publish_wall.pop(next(iter(self.publish_wall)))

    def _graph_messages(self, out: StepOutput) -> list[tuple[object, object]]:
        """What the graph computes the step's answer from: due measurements, then the tick of the step."""
        t = out.t
        msgs: list[tuple[object, object]] = []
        if out.pose_measurement is not None:
            stamp = t if out.pose_stamp is None else out.pose_stamp  # a stamp-jitter fault moves it
            msgs.append((self.pub_pose, wire.encode_pose_measurement(stamp, out.pose_measurement, self.R_pose)))
        if out.wind_measurement is not None:
            vec = apparent_wind_vector_body(*out.wind_measurement)
            stamp = t if out.wind_stamp is None else out.wind_stamp
            msgs.append((self.pub_wind, wire.encode_vector3_stamped(stamp, vec, Frame.BODY)))
        msgs.append((self.pub_clock, wire.encode_clock(t)))  # the tick of this step, right after its sensors
        return msgs

    def _evaluation_wanted(self) -> bool:
        """Someone (the recorder, a viewer) subscribes to an evaluation topic: only then are they built (a
        ``--no-record`` lockstep run saves their construction and publishing on every step)."""
        return self._evaluation_subscribed.wanted()

    def flush_evaluation(self) -> None:
        """Publish the queued evaluation topics of the last published step (if anyone subscribes to them)."""
        pending, self._pending_eval = self._pending_eval, None
        if pending is not None and self._evaluation_wanted():
            for pub, msg in self._evaluation_messages(*pending):
                pub.publish(msg)  # type: ignore[attr-defined]

    def _evaluation_messages(self, out: StepOutput, k: int) -> list[tuple[object, object]]:
        """Evaluation topics of step ``k`` (for the recorder; no node of the loop uses them)."""
        t = out.t
        msgs: list[tuple[object, object]] = [
            (self.pub_truth, wire.encode_odometry(t, out.x[:3], out.x[3:])),
            (self.pub_dist, wire.encode_wrench(t, out.d_lumped_ned, Frame.WORLD)),
        ]
        if k % self.wind_truth_every == 0:
            msgs.append((self.pub_wind_force, wire.encode_wrench(t, out.tau_wind, Frame.BODY)))
            vn, ve = true_wind_velocity(*out.wind_true)
            msgs.append((self.pub_wind_true, wire.encode_vector3_stamped(t, np.array([vn, ve]), Frame.WORLD)))
        msgs.append((self.pub_applied, wire.encode_actuators(t, out.u_applied, self.layout)))
        return msgs

    # ------------------------------------------------------------------ stepping
    def advance(self) -> None:
        try:
            self.plant.step()
        except FloatingPointError as e:
            self.get_logger().fatal(f"plant diverged: {e}")
            self._stop(3)
            return
        self.retries = 0
        if self.plant.k > self.n_steps:
            self.finish()
            return
        self.publish_step()
        t = self.plant.t
        wall = time.monotonic() - (self.wall_first_cmd or self.wall_start)
        if self.diag.due(t):  # the statistics only when they are published (a percentile is O(n))
            self._set_stats(t, wall)
            self.diag.publish(t)

    def _set_stats(self, t: float, wall: float) -> None:
        self.diag.set("step", self.plant.k)
        if self.plant.cfg.pose_faults.any or self.plant.cfg.wind_faults.any:  # what the fault options injected
            for k, n in self.plant.fault_counts.items():
                self.diag.set(f"fault_{k}", n)
        self.diag.set("real_time_factor", t / wall if wall > 0 else 0.0)
        if self.n_latency:
            lat = self.latencies[: self.n_latency]
            self.diag.set("latency_median_ms", float(np.median(lat) * 1e3))
            self.diag.set("latency_p99_ms", float(np.percentile(lat, 99) * 1e3))

    def finish(self) -> None:
        self.flush_evaluation()
        wall = time.monotonic() - (self.wall_first_cmd or self.wall_start)
        t = self.n_steps * self.params.config.dt
        msg = f"final time {t:.2f} s reached after {wall:.2f} s wall (real-time factor {t / wall:.2f})"
        if self.n_latency:
            lat = self.latencies[: self.n_latency] * 1e3
            msg += f"; latency median {np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms"
        self._set_stats(t, wall)
        self.diag.publish(self.plant.t)
        self.get_logger().info(msg)
        self._stop(0)

    def on_actuators(self, msg: bytes | JointState) -> None:
        try:
            _, u = wire.decode_actuators(msg, self.layout)
        except MessageError as e:
            self.diag.problem("rejected_command", str(e))
            return
        stamp = wire.stamp_ns(msg)
        # only the answer to the current step (lockstep) or a newer one (real time) may change the command:
        # a late answer to an older step must not overwrite it
        lockstep = self.mode is Mode.LOCKSTEP
        if (lockstep and stamp < self.waiting_ns) or stamp <= self.last_command_ns:
            self.diag.count("late_command")
            return
        try:
            self.plant.set_command(u)
        except ValueError as e:
            self.diag.problem("rejected_command", str(e))
            return
        self.last_command_ns = stamp
        sent = self.publish_wall.get(stamp)
        if sent is not None and self.n_latency < self.latencies.size:
            self.latencies[self.n_latency] = time.monotonic() - sent
            self.n_latency += 1
            self.publish_wall.pop(stamp, None)  # first answer only
        if not self.started:
            self.started = True
            self.wall_first_cmd = time.monotonic()
            self.get_logger().info("first actuator command received: the graph is running")
        if stamp == self.waiting_ns:
            self.flush_evaluation()  # the step is answered: its evaluation topics go out now
        if lockstep and not self.done and stamp == self.waiting_ns:
            self.advance()

    def on_watchdog(self) -> None:
        if self.done or not self.gate_open:
            return
        c = self.params.config
        waited = time.monotonic() - self.published_at
        if not self.started:
            if time.monotonic() - self.wall_start > c.startup_timeout:
                self.get_logger().fatal(f"no actuator command within startup_timeout = {c.startup_timeout} s")
                self._stop(2)
            elif waited > c.lockstep_timeout:
                self.publish_step(resend=True)  # nodes still starting: ask again
            return
        if waited <= c.lockstep_timeout:
            return
        self.retries += 1
        if self.retries <= c.lockstep_retries:
            self.diag.problem("lockstep_timeout", f"no command for t = {self.plant.t:.2f} s after {waited:.2f} s; "
                              f"re-sending the step ({self.retries}/{c.lockstep_retries})")
            self.publish_step(resend=True)
        else:
            self.diag.error("lockstep_hold", f"no command for t = {self.plant.t:.2f} s: holding the last command")
            self.advance()

    def on_realtime_tick(self) -> None:
        if self.done or not self.gate_open:
            return
        if not self.started:
            if time.monotonic() - self.wall_start > self.params.config.startup_timeout:
                self.get_logger().fatal("no actuator command within startup_timeout")
                self._stop(2)
                return
            self.publish_step(resend=True)
            return
        self.advance()


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = None
    code = 0
    lean = os.environ.get("MSV_SPIN", "") == "lean"
    try:
        node = SimNode()
        MatchReporter(node)  # for the launcher's start gate
        if lean:
            node.on_done = rclpy.try_shutdown  # leaves spin_lean at the final time
            spin_lean(node)
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while rclpy.ok() and not node.done:
                executor.spin_once(timeout_sec=0.1)
        code = node.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # rclpy raises RCLError ("context is not valid") when shut down mid-wait
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            code = node.exit_code
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        raise SystemExit(code)


if __name__ == "__main__":
    main()
