"""msv_controller: the DP controller node (feedback linearization + pole placement, Sec. 6.1, 9.1.2, 9.1.4).

Thin ROS wrapper around :mod:`msv_controller.feedback_linearization`. Topics (relative to the node's
namespace, docs/INTERFACES.md):

- in  ``estimator/odometry`` (nav_msgs/Odometry): x_hat. **Each message triggers one tau**, stamped with the
  odometry stamp (lockstep protocol: the chain answers every odometry message, also a rejected one).
- in  ``estimator/disturbance`` (geometry_msgs/WrenchStamped, map): d_hat (NED after conversion).
- in  ``estimator/wind`` (geometry_msgs/Vector3Stamped, map): estimated true wind velocity (combined model).
- in  ``guidance/reference`` (trajectory_msgs/MultiDOFJointTrajectory, latched): eta*, eta_dot*, eta_ddot*; the first
  odometry waits up to ``reference_wait`` (wall clock after start-up) for it, then the first estimate is held.
- out ``controller/tau`` (WrenchStamped, base_link FLU): tau*_c after the output saturation.
- out ``controller/tau_feedback`` (WrenchStamped, base_link FLU): tau_fb before the feed-forwards.
- out ``msv_controller/diagnostics`` (DiagnosticArray): see docs/CONTROLLER.md.

tau*_c goes out first; tau_fb and the diagnostics values follow through ``msv_ros.spin.defer`` (in a
container: once the chain has reached the simulator).

Input pairing (:class:`msv_ros.sync.LockstepSync`): when a feed-forward is on and its input has been seen
before, the odometry of t_k waits until the d_hat (and wind) of t_k has arrived too, so the result does not
depend on the order in which DDS delivers the estimator's messages (a second run gives the same tau). After
``sync_timeout`` seconds of wall time, or when a newer odometry overtakes it, the latest values are used instead
(reported); after ``sync_give_up`` consecutive misses the node stops waiting for that input (reported), e.g. when
the estimator publishes it at a lower rate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_controller.feedback_linearization import (
    ControlOutput,
    FeedbackLinearizationConfig,
    FeedbackLinearizationController,
    ReferencePoint,
    saturate,
)
from msv_guidance.reference import ReferenceTrajectory
from msv_model.capabilities import require_force_model
from msv_model.registry import make_vessel
from msv_model.wind import true_wind_from_velocity
from msv_ros import convert, qos, wire
from msv_ros.convert import Frame, MessageError
from msv_ros.diagnostics import Diagnostics
from msv_ros.graph import Subscribed
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import defer, run_node
from msv_ros.sync import LockstepSync, Release, validate_sync


@dataclass(frozen=True)
class ControllerNodeConfig:
    """ROS parameters of ``msv_controller`` (declared with these defaults).

    Attributes
    ----------
    vessel : the vessel (:func:`msv_model.registry.make_vessel`: a registered name or a YAML parameter file); the
        controller needs a force model (:class:`msv_model.capabilities.ForceModel`: M, n(x), wind force).
    poles_x, poles_y, poles_psi : closed-loop poles [1/s] (Tab. 9.2).
    disturbance_feedforward, wind_feedforward, flatness_feedforward : switches of
        :class:`FeedbackLinearizationConfig` (Sec. 9.1.4, Fig. 9.7a, (6.16)).
    tau_min, tau_max : output limits [X N, Y N, N N m] (FRD) of tau*_c; the default is the force envelope
        used for CyberShip II by colav-simulator (docs/MODEL.md, Sources: X in [-4, 8] N,
        Y in [-4, 4] N, N in [-2.5, 2.5] N m). The allocation saturates the actuators again.
    reference_wait : wall-clock seconds after start-up during which odometry waits for the first reference
        (so that a run does not depend on whether guidance's latched reference or the first estimate comes
        first); after it the controller holds the first estimate until a reference arrives. 0 = never wait.
    sync_timeout : wall-clock seconds an odometry message waits for the d_hat / wind of its stamp (0: never).
    sync_give_up : consecutive misses after which the node stops waiting for that input (0: never).
    diagnostics_period : simulated seconds between diagnostics messages.
    """

    vessel: str = "cybership2"
    # the core's defaults (Tab. 9.2), written once in FeedbackLinearizationConfig
    poles_x: tuple[float, float] = FeedbackLinearizationConfig.poles_x
    poles_y: tuple[float, float] = FeedbackLinearizationConfig.poles_y
    poles_psi: tuple[float, float] = FeedbackLinearizationConfig.poles_psi
    disturbance_feedforward: bool = FeedbackLinearizationConfig.disturbance_feedforward
    wind_feedforward: bool = FeedbackLinearizationConfig.wind_feedforward
    flatness_feedforward: bool = FeedbackLinearizationConfig.flatness_feedforward
    tau_min: tuple[float, float, float] = (-4.0, -4.0, -2.5)
    tau_max: tuple[float, float, float] = (8.0, 4.0, 2.5)
    reference_wait: float = 5.0
    sync_timeout: float = 0.05
    sync_give_up: int = 3
    diagnostics_period: float = 1.0

    def control(self) -> FeedbackLinearizationConfig:
        """The core's config (validates the poles)."""
        return FeedbackLinearizationConfig(
            poles_x=tuple(self.poles_x),  # type: ignore[arg-type]
            poles_y=tuple(self.poles_y),  # type: ignore[arg-type]
            poles_psi=tuple(self.poles_psi),  # type: ignore[arg-type]
            disturbance_feedforward=self.disturbance_feedforward,
            wind_feedforward=self.wind_feedforward,
            flatness_feedforward=self.flatness_feedforward,
        )


def validate_config(cfg: ControllerNodeConfig) -> None:
    """Reject parameters the node cannot run with (ValueError with the reason)."""
    cfg.control()
    lo, hi = np.asarray(cfg.tau_min, dtype=float), np.asarray(cfg.tau_max, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"tau_min/tau_max: expected 3 values [X, Y, N], got {lo.tolist()} / {hi.tolist()}")
    if not np.all(lo < hi):
        raise ValueError(f"tau_min {lo.tolist()} must be below tau_max {hi.tolist()}")
    if not (math.isfinite(cfg.reference_wait) and cfg.reference_wait >= 0):
        raise ValueError(f"reference_wait must be >= 0, got {cfg.reference_wait}")
    validate_sync(cfg)
    if not cfg.diagnostics_period > 0:
        raise ValueError(f"diagnostics_period must be > 0, got {cfg.diagnostics_period}")


class _Input:
    """Latest value of a feed-forward input and its stamp."""

    def __init__(self) -> None:
        self.value: np.ndarray | None = None
        self.t = -math.inf


class ControllerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        """``kwargs`` go to :class:`rclpy.node.Node` (``cli_args`` in a container, ``context`` in tests)."""
        super().__init__("msv_controller", **kwargs)
        self.params = declare_dataclass_parameters(self, ControllerNodeConfig(), validate=validate_config,
            fixed=("vessel", "diagnostics_period", "reference_wait"))
        cfg = self.params.config
        self.model = require_force_model(make_vessel(cfg.vessel), "the DP controller")
        self._cfg = cfg
        self.ctrl = FeedbackLinearizationController(self.model, cfg.control())
        self.diag = Diagnostics(self, period=cfg.diagnostics_period)

        self.pub_tau = self.create_publisher(WrenchStamped, "controller/tau", qos.COMMAND)
        self.pub_tau_fb = self.create_publisher(WrenchStamped, "controller/tau_feedback", qos.COMMAND)
        self._tau_fb_subscribed = Subscribed(self.pub_tau_fb)  # recorder / viewers only

        self._reference: ReferenceTrajectory | None = None
        # the reference at the next step's expected stamp, evaluated after this step's chain (_look_ahead)
        self._ref_ahead: tuple[ReferenceTrajectory, float, ReferencePoint] | None = None
        self._hold_eta: np.ndarray | None = None
        self._dist = _Input()
        self._wind = _Input()
        self._last_t: float | None = None
        self._safe_tau = np.zeros(3)
        self._safe_tau_fb = np.zeros(3)
        # an odometry that came while the first reference is awaited (reference_wait): (t, x_hat)
        self._early: tuple[float, np.ndarray] | None = None
        self._started = False  # the reference wait is over
        self._reference_deadline = time.monotonic() + cfg.reference_wait
        self._sync: LockstepSync[np.ndarray] = LockstepSync(
            self, self._lacking, self._release, lambda: self.params.config, self.diag.problem, what="odometry",
            fallback="using the latest", count_overtaken=True)

        # inputs first, the trigger (odometry) last: when several are ready, rclpy handles them in this order
        self.create_subscription(MultiDOFJointTrajectory, "guidance/reference", self.on_reference, qos.LATCHED)
        # (raw: the serialized bytes, read by msv_ros.wire; rclpy's message objects cost more than DDS here)
        self.create_subscription(WrenchStamped, "estimator/disturbance", self.on_disturbance, qos.COMMAND, raw=True)
        self.create_subscription(Vector3Stamped, "estimator/wind", self.on_wind, qos.COMMAND, raw=True)
        self.create_subscription(Odometry, "estimator/odometry", self.on_odometry, qos.COMMAND, raw=True)
        # the end of the reference wait (wall clock: simulated time stands still while lockstep waits for us)
        self._early_timer = self.create_timer(max(cfg.reference_wait, 1e-3), self._end_reference_wait,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag.set("reference_source", "none")
        self.get_logger().info(
            f"DP controller ready: poles x {cfg.poles_x}, y {cfg.poles_y}, psi {cfg.poles_psi}; feed-forward "
            f"disturbance={cfg.disturbance_feedforward} wind={cfg.wind_feedforward} "
            f"flatness={cfg.flatness_feedforward}"
        )

    # ------------------------------------------------------------------ inputs
    def on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            s = convert.from_reference(msg)
            self._reference = ReferenceTrajectory(s.t, s.eta, s.eta_dot, s.eta_ddot)
        except (MessageError, ValueError) as e:
            self.diag.problem("rejected_reference", f"{e}; keeping the previous reference")
            return
        self.diag.count("references_received")
        self.diag.set("reference_source", "guidance")
        self.diag.set("reference_span", [self._reference.t_start, self._reference.t_end])
        self.get_logger().info(
            f"reference received: {s.t.size} points, t in [{s.t[0]:.3f}, {s.t[-1]:.3f}] s"
        )
        self._end_reference_wait()  # the wait for d_hat / wind of an early odometry starts now

    def on_disturbance(self, msg: bytes | WrenchStamped) -> None:
        try:
            t, d, _ = wire.decode_wrench(msg, expected=Frame.WORLD)
        except MessageError as e:
            self.diag.problem("rejected_disturbance", f"{e}; keeping the last d_hat")
            return
        self._store(self._dist, "disturbance", t, d)

    def on_wind(self, msg: bytes | Vector3Stamped) -> None:
        try:
            t, v, _ = wire.decode_vector3_stamped(msg, expected=Frame.WORLD)
        except MessageError as e:
            self.diag.problem("rejected_wind", f"{e}; keeping the last wind estimate")
            return
        V, beta = true_wind_from_velocity(v[:2])  # inverse of (5.58): x_w = [V_wt, beta_wt]
        self._store(self._wind, "wind", t, np.array([V, beta]))

    def _store(self, inp: _Input, name: str, t: float, value: np.ndarray) -> None:
        if t < inp.t:
            self.diag.problem(f"backwards_{name}", f"stamp {t:.6f} s < last {inp.t:.6f} s; ignored")
            return
        inp.value, inp.t = value, t
        self._sync.update()

    # ------------------------------------------------------------------ trigger
    def on_odometry(self, msg: bytes | Odometry) -> None:
        try:
            t, eta, nu, _ = wire.decode_odometry(msg)
        except MessageError as e:
            self.diag.problem("rejected_odometry", f"{e}; republishing the last safe tau")
            try:
                t_msg = wire.stamp_s(msg)  # the stamp of the answer, even if the rest is rejected
            except MessageError:
                t_msg = math.nan  # not even a stamp: answered with the last one (_publish_fallback)
            self._publish_fallback(t_msg)
            return
        if self._last_t is not None and t < self._last_t:
            self.diag.problem(
                "backwards_odometry", f"stamp {t:.6f} s < last {self._last_t:.6f} s; republishing the last safe tau"
            )
            self._publish_fallback(t)
            return
        x_hat = np.concatenate([eta, nu])
        if not self._started and self._waiting_for_reference():  # starting up: only the newest estimate is answered
            if self._early is not None:
                self.diag.count("replaced_while_waiting_for_reference")
            self._early = (t, x_hat)
            return
        self._end_reference_wait()
        self._sync.trigger(t, x_hat)

    def _needed(self) -> list[tuple[str, _Input]]:
        cfg = self.params.config
        out = []
        if cfg.disturbance_feedforward:
            out.append(("disturbance", self._dist))
        if cfg.wind_feedforward:
            out.append(("wind", self._wind))
        return out

    def _lacking(self, t: float, _: np.ndarray) -> list[str]:
        """The feed-forward inputs (seen before) whose newest stamp is behind ``t``."""
        return [name for name, inp in self._needed() if inp.value is not None and inp.t < t]

    def _release(self, t: float, x_hat: np.ndarray, why: Release) -> None:
        self._compute_and_publish(t, x_hat)

    def _waiting_for_reference(self) -> bool:
        return self._reference is None and time.monotonic() < self._reference_deadline

    def _end_reference_wait(self) -> None:
        """A reference came or the wait for it ended: the early odometry (if any) goes to the synchronizer."""
        if self._started or self._waiting_for_reference():
            return
        self._started = True
        self._early_timer.cancel()
        early, self._early = self._early, None
        if early is not None:
            self._sync.trigger(*early)

    # ------------------------------------------------------------------ control
    def _refresh_controller(self) -> None:
        cfg = self.params.config
        if cfg is not self._cfg:
            if cfg.control() != self._cfg.control():
                self.ctrl = FeedbackLinearizationController(self.model, cfg.control())
                self.get_logger().info(f"controller parameters changed: {cfg.control()}")
            self._cfg = cfg

    def _reference_at(self, t: float, x_hat: np.ndarray) -> ReferencePoint:
        if self._reference is not None:
            ahead, self._ref_ahead = self._ref_ahead, None
            if ahead is not None and ahead[0] is self._reference and ahead[1] == t:
                return ahead[2]
            return ReferencePoint(*self._reference.evaluate(t))
        if self._hold_eta is None:
            self._hold_eta = x_hat[:3].copy()
            self.diag.set("reference_source", "hold_first_estimate")
            self.diag.set("hold_eta", self._hold_eta)
            self.diag.problem("no_reference", f"no guidance/reference (waited {self.params.config.reference_wait} "
                              f"s): holding the first estimate eta = {np.round(x_hat[:3], 4).tolist()} (NED)")
        return ReferencePoint.stationary(self._hold_eta)

    def _compute_and_publish(self, t: float, x_hat: np.ndarray) -> None:
        self._refresh_controller()
        cfg = self._cfg
        t0 = time.perf_counter()
        for name, inp in self._needed():
            if inp.value is not None and inp.t >= t:
                self._sync.hit(name)
        try:
            ref = self._reference_at(t, x_hat)
            out = self.ctrl.compute(x_hat, ref, d_hat=self._dist.value, x_w_hat=self._wind.value)
        except ValueError as e:
            self.diag.error("control_failed", f"{e}; republishing the last safe tau")
            self._publish_fallback(t)
            return
        tau, sat = saturate(out.tau_c, np.asarray(cfg.tau_min), np.asarray(cfg.tau_max))
        if sat.any():
            self.diag.problem(
                "saturated", f"tau*_c {np.round(out.tau_c, 4).tolist()} clipped to {np.round(tau, 4).tolist()}"
            )
        self._publish(t, tau, out.tau_fb)
        self._safe_tau, self._safe_tau_fb = tau, out.tau_fb
        t_prev, self._last_t = self._last_t, t
        d_hat_age = t - self._dist.t if self._dist.value is not None else -1.0
        # the diagnostics values after the chain (the allocation waits for tau only); out and ref are this
        # step's own arrays
        defer(self, self._report, t, out, ref.eta, d_hat_age, time.perf_counter() - t0)
        if self._reference is not None and t_prev is not None and t > t_prev:
            defer(self, self._look_ahead, self._reference, t, t_prev)

    def _look_ahead(self, reference: ReferenceTrajectory, t: float, t_prev: float) -> None:
        """Evaluate the reference at the stamp the next odometry has if the steps stay regular (in integer ns,
        as the stamps are); the next step uses it only for exactly that reference and stamp."""
        ns = convert.stamp_ns(convert.to_stamp(t))
        t_next = convert.from_stamp_ns(2 * ns - convert.stamp_ns(convert.to_stamp(t_prev)))
        try:
            self._ref_ahead = (reference, t_next, ReferencePoint(*reference.evaluate(t_next)))
        except ValueError:  # the step evaluates it again and reports the failure
            self._ref_ahead = None

    def _report(self, t: float, out: ControlOutput, eta_ref: np.ndarray, d_hat_age: float, compute_s: float) -> None:
        d = self.diag
        d.count("tau_published")
        d.set("t", t)
        d.set("tau_c", out.tau_c)
        d.set("tau_fb", out.tau_fb)
        d.set("tau_disturbance_ff", out.tau_d)
        d.set("tau_wind_ff", out.tau_w)
        d.set("error", out.error)
        d.set("error_dot", out.error_dot)
        d.set("eta_ref", eta_ref)
        d.set("d_hat_age", d_hat_age)
        d.set("compute_time_us", 1e6 * compute_s)
        d.update(t)

    def _publish(self, t: float, tau: np.ndarray, tau_fb: np.ndarray) -> None:
        """tau*_c now; tau_fb, which only the recorder and viewers read, after the chain (``defer``)."""
        self.pub_tau.publish(wire.encode_wrench(t, tau, Frame.BODY))
        defer(self, self._publish_feedback, t, tau_fb)

    def _publish_feedback(self, t: float, tau_fb: np.ndarray) -> None:
        if self._tau_fb_subscribed.wanted():
            self.pub_tau_fb.publish(wire.encode_wrench(t, tau_fb, Frame.BODY))

    def _publish_fallback(self, t: float) -> None:
        """Answer a rejected estimate with the last safe tau (zero before the first), stamped ``t``."""
        if not math.isfinite(t):
            t = self._last_t if self._last_t is not None else 0.0
        self._publish(t, self._safe_tau, self._safe_tau_fb)
        defer(self, self._report_fallback, t)  # in the order of the reports of the steps before

    def _report_fallback(self, t: float) -> None:
        self.diag.count("fallback_published")
        self.diag.update(t)


def main(args: list[str] | None = None) -> None:
    run_node(ControllerNode, args)


if __name__ == "__main__":
    main()
