"""msv_estimator: the AIEKF node (Ch. 8, Sec. 9.1.4, 10.1.3), a thin wrapper around :mod:`msv_estimator.estimator`.

Topics (relative to the node's namespace, docs/INTERFACES.md):

- in  ``sim/pose_measurement`` (PoseWithCovarianceStamped, map): y = eta + v (9.4d). A frame_id other than
  ``map`` is refused (``rejected_pose``). The message covariance (the simulator's true R) is not used for the
  update (the estimator's R is its own adaptive estimate), but checked: one that is not finite, symmetric and
  positive semi-definite marks a broken publisher and its measurement is refused (``bad_covariances``); an
  all-zero one ("unknown") is accepted and counted (``zero_covariances``).
- in  ``sim/wind_measurement`` (Vector3Stamped, base_link): apparent wind velocity; converted to
  [V_wa, gamma_wa] (9.10f) with ``msv_model.wind.apparent_wind_from_vector``. Combined model only.
- in  ``allocation/actuators`` (JointState): u; the actuator state follows it through the vessel's bounds and
  rate limits (the simulator's own expression, ``msv_model.actuators``) and is propagated through
  tau_c = g(x_hat, u) (5.64)-(5.71). A command beyond the bounds is saturated as in the plant
  (``saturated_inputs``); one stamped at or before the last accepted one is ignored, as the plant ignores it.
- in  ``/clock`` (rosgraph_msgs/Clock): each tick t_k propagates to t_k and fuses the measurements stamped
  <= t_k. The measurement subscriptions are created before the clock subscription (lockstep protocol).
- out ``estimator/disturbance`` (WrenchStamped, map ENU): d_hat, stamped t_k (lumped / combined).
- out ``estimator/wind`` (Vector3Stamped, map ENU): estimated true wind velocity v_w,t (combined).
- out ``estimator/odometry`` (Odometry): x_hat stamped t_k, pose in map (ENU), twist in base_link (FLU), with
  the 3x3 pose and twist covariance blocks. Published last, after d_hat and wind of the same stamp, because the
  controller is triggered by it.
- out ``estimator/updates`` (diagnostic_msgs/DiagnosticArray, one status ``msv_estimator/update``), after each
  tick that made a measurement update (accepted or gated), stamped t_k: ``channels``, ``accepted``, ``nis``,
  ``dof``, ``gate``, ``innovation`` (y - h(x^-), NED [m, m, rad], wind rows [m/s, rad]) and ``R_std_<channel>``
  (sqrt diag of the adaptive R after the update): the filter's rate, for Fig. 9.4 / 9.8 and the NIS test. A
  standard type with a stamp and named values (no interface package needed; ros2 topic echo, Foxglove and
  ``msv_ros.convert.from_diagnostics`` read it). With more than one update in a tick the last one is sent
  (``updates`` says how many).
- out ``msv_estimator/diagnostics`` (DiagnosticArray): NIS, adaptive R std, iterations, gate rejections,
  timeouts / coasting, stale input, rejected messages, step time.

Lockstep determinism (:class:`msv_ros.sync.LockstepSync`): DDS does not order messages across topics, so a
measurement may arrive after the tick of its own stamp. A tick at which a regularly arriving measurement is due
(its channel's last stamp + its last interval, :class:`msv_ros.sync.PeriodicSchedule`) therefore waits for it, at
most ``sync_timeout`` s of wall time (reported; 0: ticks never wait); after ``sync_give_up`` consecutive timeouts
that channel's ticks stop waiting until it is back on schedule. A measurement that still comes late is fused at
the next tick (stamp = filter time), so nothing is lost. Likewise a tick waits for the command stamped with the
filter time (it drives the propagation to the tick) as long as every previous command arrived before its tick: in
lockstep the simulator only steps after that command, but its /clock may overtake it.

Look-ahead (``look_ahead``, on by default): when the command stamped with the filter time arrives, the node
has the core compute the next tick's first propagation step (:meth:`Estimator.prepare`) and, unless a
measurement is due at that tick, serializes the messages of the predicted estimate. The tick then publishes
them if its estimate is bit-identical to the prediction (else it encodes as before). In real time this moves
the propagation and the encoding from the measurement -> command chain into the idle time after the command
(in a container, after the simulator has received it); in lockstep the work is the same, only earlier.

Duplicate ticks republish the estimate without propagating; a backwards tick is ignored and reported, unless it
is more than ``restart_threshold`` behind (a restarted simulation): then the filter starts again at that time.
Parameters are those of :class:`msv_estimator.config.EstimatorConfig` (flat names, e.g. ``model: LUMPED``,
``x0``, ``u0``, ``seed``) plus ``diagnostics_period``; the defaults follow the model (``LUMPED``: Tab. 9.2,
``COMBINED``: Tab. 9.3, ``MARINER``: Sec. 10.1.3). They are fixed once the node runs (a set is rejected with
the reason: restart the node to change the filter).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_estimator.config import EstimatorConfig, ModelKind, config_from_parameters, validate
from msv_estimator.estimator import (
    COUNTER_KEYS,
    Estimator,
    MeasurementStatus,
    StepReport,
    TickStatus,
    covariance_problem,
)
from msv_estimator.models import Channel, ObserverModel
from msv_model.wind import apparent_wind_from_vector
from msv_ros import qos, wire
from msv_ros.convert import Frame, Level, MessageError, diagnostics_msg
from msv_ros.diagnostics import Diagnostics
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import run_node
from msv_ros.sync import LockstepSync, PeriodicSchedule, Release, validate_sync

# estimator counters that are problems (logged, level WARN) when they grow; divergences are logged with their
# reason (level ERROR), bad covariances by on_pose
_PROBLEMS = tuple(k for k in COUNTER_KEYS if k not in ("updates", "divergences", "reinitialisations",
                                                         "bad_covariances"))
_MESSAGES = {
    "saturated_inputs": "command beyond the actuator bounds: propagating with the saturated input the plant "
                        "applies",
    "stale_inputs": "command stamped at or before the last accepted one: ignored (as the plant ignores it)",
    "zero_covariances": "pose measurement with an all-zero covariance ('unknown'): accepted, the estimator uses "
                        "its own R",
    "frozen_measurements": "sensor repeats exactly the same values: frozen, its repeats are refused",
}


@dataclass
class EstimatorNodeConfig(EstimatorConfig):
    """:class:`EstimatorConfig` plus the node's own parameters."""

    diagnostics_period: float = 1.0  # s of simulated time between diagnostics messages
    # a tick this far behind the filter time is a restarted simulation: the filter starts again there
    restart_threshold: float = 1.0
    # lockstep determinism: a tick at which a regularly arriving measurement is due waits (wall time) for it
    sync_timeout: float = 0.05  # s of wall time a tick waits for a due measurement (0: ticks never wait)
    sync_give_up: int = 3  # consecutive timeouts of a channel after which its ticks no longer wait (0: never)
    # once the command of a step is in, compute the next tick's propagation step and encode its messages, so
    # that a tick without a measurement only publishes (module docstring); the same messages either way
    look_ahead: bool = True


def validate_node_config(cfg: EstimatorNodeConfig) -> None:
    validate(cfg)
    if not cfg.diagnostics_period > 0.0:
        raise ValueError(f"diagnostics_period must be > 0, got {cfg.diagnostics_period}")
    if not cfg.restart_threshold > 0.0:
        raise ValueError(f"restart_threshold must be > 0, got {cfg.restart_threshold}")
    validate_sync(cfg)


class EstimatorNode(Node):
    """The estimator node; ``**node_kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__("msv_estimator", **node_kwargs)  # type: ignore[arg-type]
        # the defaults of the other parameters depend on the model (Tab. 9.2, Tab. 9.3, Sec. 10.1.3): read it first
        kind = self.declare_parameter("model", ModelKind.LUMPED.name).value
        self.undeclare_parameter("model")
        try:
            defaults = config_from_parameters({"model": kind})
        except ValueError:
            defaults = EstimatorConfig()  # the declaration below reports the bad name
        node_defaults = EstimatorNodeConfig(**{f.name: getattr(defaults, f.name) for f in fields(EstimatorConfig)})
        self.params = declare_dataclass_parameters(self, node_defaults, validate=validate_node_config,
            fixed="the filter is built at start")
        cfg = self.params.config
        self.add_on_set_parameters_callback(self._reject_changes)
        self.est = Estimator(cfg)
        self.layout = self.est.vessel.actuators  # the joints of allocation/actuators, as the vessel model names them
        self.diag = Diagnostics(self, period=cfg.diagnostics_period)
        self._reported = dict.fromkeys(COUNTER_KEYS, 0)
        # the measurement schedules (dt_y, Tab. 9.2: the simulator samples at t = 0, dt_y, 2 dt_y, ...)
        self._schedules = {c: PeriodicSchedule(cfg.dt_y) for c in self.est.channels}
        # a tick waits for its due measurements and its command; a late command stops the waiting for commands
        # at once, until they are on schedule again
        self._sync: LockstepSync[None] = LockstepSync(
            self, self._lacking, self._release, lambda: self.params.config, self.diag.problem, what="tick",
            fallback="the tick goes on without it (a late measurement is fused at the next tick, a late command "
            "replaced by the last one)", give_up_after={"actuators": 1})
        self._diag_t: float | None = None  # sim time the diagnostics values were last filled
        self._step_max_s = 0.0  # longest core step since then
        # look-ahead: ((t, x bytes, P bytes), messages) of the predicted estimate of the next tick
        self._ahead_msgs: tuple[tuple[float, bytes, bytes], tuple[bytes | None, bytes | None, bytes]] | None = None
        self._u_stamp: float | None = None  # stamp of the last accepted command

        self.pub_dist = self.create_publisher(WrenchStamped, "estimator/disturbance", qos.COMMAND)
        self.pub_wind = self.create_publisher(Vector3Stamped, "estimator/wind", qos.COMMAND)
        self.pub_odom = self.create_publisher(Odometry, "estimator/odometry", qos.COMMAND)
        self.pub_updates = self.create_publisher(DiagnosticArray, "estimator/updates", qos.COMMAND)
        # measurements and inputs first, the tick last (docs/INTERFACES.md, lockstep protocol)
        # (raw: the serialized bytes, read by msv_ros.wire; rclpy's message objects cost more than DDS here)
        self.create_subscription(PoseWithCovarianceStamped, "sim/pose_measurement", self.on_pose, qos.SENSOR,
                                 raw=True)
        if Channel.WIND in self.est.channels:
            self.create_subscription(Vector3Stamped, "sim/wind_measurement", self.on_wind, qos.SENSOR, raw=True)
        self.create_subscription(JointState, "allocation/actuators", self.on_actuators, qos.COMMAND, raw=True)
        self.create_subscription(Clock, "/clock", self.on_clock, qos.CLOCK, raw=True)
        self.get_logger().info(
            f"{cfg.model.name} model, {cfg.filter.name} with {cfg.iterations} iteration(s), adaptive R "
            f"{'on' if cfg.adaptive else 'off'}, dt_ekf {cfg.dt_ekf} s, gate "
            f"{cfg.gate_probability if cfg.gating else 'off'}"
        )

    def _reject_changes(self, params: list[Parameter]) -> SetParametersResult:
        names = {f.name for f in EstimatorNodeConfig.__dataclass_fields__.values()}
        if any(p.name in names for p in params):
            return SetParametersResult(successful=False,
                                       reason="estimator parameters are fixed while running; restart the node")
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _status(self, channel: Channel, status: MeasurementStatus, t: float) -> None:
        if status is not MeasurementStatus.BUFFERED:
            self._report_counters()
            self.get_logger().debug(f"{channel.value} stamped {t:.6f} s: {status.value}")
            return
        if not self.est.is_ahead(t):  # a stamp from the future must not move the channel's schedule
            on_schedule = self._schedules[channel].note(t)
            self._sync.hit(channel.value, resume=on_schedule)  # back on its schedule: wait for it again
        # released only when nothing else is missing either (the command of the step may still be on its way)
        self._sync.update()

    def on_pose(self, msg: bytes | PoseWithCovarianceStamped) -> None:
        try:
            t, eta, R = wire.decode_pose_measurement(msg)
        except MessageError as e:
            self.diag.problem("rejected_pose", str(e))
            return
        status = self.est.add_measurement(Channel.POSE, t, eta, R)
        if status is MeasurementStatus.BAD_COVARIANCE:
            self.diag.problem("bad_covariances", f"pose measurement stamped {t:.6f} s refused: "
                              f"{covariance_problem(R)}")
        self._status(Channel.POSE, status, t)

    def on_wind(self, msg: bytes | Vector3Stamped) -> None:
        try:
            t, vec, _ = wire.decode_vector3_stamped(msg, expected=Frame.BODY)
        except MessageError as e:
            self.diag.problem("rejected_wind", str(e))
            return
        V_wa, gamma_wa = apparent_wind_from_vector(vec[:2])  # (5.60), (5.62)
        self._status(Channel.WIND, self.est.add_measurement(Channel.WIND, t, np.array([V_wa, gamma_wa])), t)

    def on_actuators(self, msg: bytes | JointState) -> None:
        try:
            t, u = wire.decode_actuators(msg, self.layout)
        except MessageError as e:
            self.diag.problem("rejected_actuators", f"{e}; keeping the last command")
            return
        if self.est.set_input(u, t):
            self._u_stamp = t
            if self._sync.held is None:
                self._prepare_next()
            else:
                self._sync.update()

    def _prepare_next(self) -> None:
        """Look-ahead (module docstring): the next tick's propagation step and, if no measurement is due then,
        the messages of its estimate."""
        self._ahead_msgs = None
        if not self.params.config.look_ahead:
            return
        nxt = self.est.prepare()
        if nxt is None:
            return
        t, x, P = nxt
        if self._missing_measurements(t):  # the tick will fuse a measurement: it publishes another estimate
            return
        try:
            self._ahead_msgs = (_estimate_key(t, x, P), _encode_outputs(self.est.model, t, x, P))
        except MessageError:  # a non-finite prediction: the tick keeps the last estimate and reports it
            pass

    # ------------------------------------------------------------------ tick
    def on_clock(self, msg: bytes | Clock) -> None:
        try:
            t = wire.decode_clock(msg)
        except MessageError as e:
            self.diag.problem("rejected_clock", str(e))
            return
        self._sync.trigger(t, None)  # a waiting older tick goes first

    def _release(self, t: float, _: None, why: Release) -> None:
        self._tick(t)

    def _lacking(self, t: float, _: None) -> list[str]:
        """The channels whose measurement stamped ``t`` is due (regular schedule) but has not arrived, and
        ``actuators`` if the command a tick at ``t`` needs has not (:meth:`_input_missing`)."""
        out = [c.value for c, s in self._schedules.items() if s.due(t)]
        return out + ["actuators"] if self._input_missing(t) else out

    def _missing_measurements(self, t: float) -> bool:
        """A measurement stamped ``t`` is due and waited for."""
        return any(name != "actuators" for name in self._sync.waiting_for(t, None))

    def _input_missing(self, t: float) -> bool:
        """The command of the filter time (it drives the propagation to ``t``) has not arrived, although the
        command of every earlier tick did (lockstep: the simulator only steps after it got that command)."""
        est = self.est
        if not (est.started and t > est.t + 1e-9):
            return False
        if self._u_stamp is None:
            return True  # the first command of the run (answering the first tick) is still on its way
        # on schedule: the last command is the previous step's, the one of the filter time is still to come
        dt = self.params.config.dt_ekf
        return est.t - dt - 1e-9 <= self._u_stamp < est.t - 1e-9

    def _tick(self, t: float) -> None:
        if self.est.started and t < self.est.t - self.params.config.restart_threshold:
            self.diag.problem("restarts", f"clock jumped back from {self.est.t:.3f} s to {t:.3f} s: "
                              "simulation restarted, the filter starts again")
            self.est = Estimator(self.params.config, model=self.est.model)
            self._reported = dict.fromkeys(COUNTER_KEYS, 0)
            self._schedules = {c: PeriodicSchedule(self.params.config.dt_y) for c in self.est.channels}
            self._u_stamp = None
            self._sync.reset()
        if self.est.started and t > self.est.t + 1e-9 and self._u_stamp is not None \
                and abs(self._u_stamp - self.est.t) < 1e-9:
            self._sync.hit("actuators", resume=True)  # the commands are (back) on schedule: wait for them again
        attempts = self.est.counters["updates"] + self.est.counters["gate_rejections"]
        try:
            w0 = time.perf_counter()
            rep = self.est.step(t)
            step_s = time.perf_counter() - w0
        except Exception as e:  # noqa: BLE001 - a node never dies on one bad tick; reported
            self.diag.error("internal_error", f"step at {t:.6f} s failed: {e!r}")
            return
        if rep.status is TickStatus.BACKWARDS:
            self._report_counters()
            self.diag.update(self.est.t)
            return
        self._publish(rep, step_s)
        if rep.fused + rep.gated > 0 and self.est.counters["updates"] + self.est.counters["gate_rejections"] \
                > attempts:
            self._publish_update(rep)

    def _publish_update(self, rep: StepReport) -> None:
        """``estimator/updates``: NIS, innovation and adaptive R of the last measurement update of this tick."""
        est = self.est
        f = est.filter
        if f is None:
            return
        y = np.asarray(f.y, dtype=float)
        names = "pose" if y.size == 3 else "+".join(c.name.lower() for c in est.channels)
        gate = f.threshold(int(y.size)) if f.gate_probability is not None else math.inf
        values: dict[str, object] = {"channels": names, "accepted": rep.gated == 0, "updates": rep.fused + rep.gated,
                                     "nis": float(f.nis), "dof": int(y.size), "gate": float(gate),
                                     "innovation": y.tolist()}
        for c in est.channels:
            values[f"R_std_{c.name.lower()}"] = est.R_std(c).tolist()
        try:
            self.pub_updates.publish(diagnostics_msg(est.t, "msv_estimator/update", values,
                                                     Level.OK if rep.gated == 0 else Level.WARN))
        except Exception as e:  # noqa: BLE001 - never lose the estimate over a side channel; reported
            self.diag.error("publish_failed", f"estimator/updates: {e!r}")

    def _publish(self, rep: StepReport, step_s: float) -> None:
        est = self.est
        t = est.t
        x, P = est.x, est.P
        ahead, self._ahead_msgs = self._ahead_msgs, None
        try:
            if ahead is not None and ahead[0] == _estimate_key(t, x, P):
                dist, wind, odom = ahead[1]  # encoded by _prepare_next from this very estimate
            else:
                dist, wind, odom = _encode_outputs(est.model, t, x, P)
            if dist is not None:
                self.pub_dist.publish(dist)
            if wind is not None:
                self.pub_wind.publish(wind)
            self.pub_odom.publish(odom)
        except MessageError as e:  # cannot happen with a finite estimate; reported if it does
            self.diag.error("publish_failed", str(e))
        self._report_counters()
        dg = self.diag
        self._step_max_s = max(self._step_max_s, step_s)
        if est.coasting:  # raises the published level to WARN while it lasts (log throttled)
            if est.receiving(Channel.POSE):
                c = est.counters
                dg.problem("coasting", f"pose measurements arrive but none was fused for > "
                           f"{est.cfg.measurement_timeout} s (gate rejections {c['gate_rejections']}, numerical "
                           f"failures {c['numerical_failures']}): predicting only")
            else:
                dg.problem("coasting", f"no usable pose measurement for > {est.cfg.measurement_timeout} s: "
                           "predicting only")
        if est.recovering:
            dg.problem("recovering", f"re-initialised after a divergence ({est.last_divergence}): waiting for "
                       "the next pose measurement", Level.ERROR)
        last = self._diag_t
        if last is None or t - last >= self.params.config.diagnostics_period or t < last:  # due (as Diagnostics)
            self._diag_t = t
            for k, v in est.diagnostics().items():
                dg.set(k, v)
            dg.set("step_time_us", 1e6 * step_s)
            dg.set("step_time_max_us", 1e6 * self._step_max_s)
            dg.set("prediction_steps", rep.steps)
            if est.model.idx_d is not None:
                dg.set("d_std", np.sqrt(np.diag(P)[est.model.idx_d]).tolist())
            self._step_max_s = 0.0
        dg.update(t)

    def _report_counters(self) -> None:
        """Log each new problem the core counted (the counts themselves go out as diagnostics values)."""
        c = self.est.counters
        for k in _PROBLEMS:
            if c[k] > self._reported[k]:
                self.diag.problem(k, f"{c[k]} so far (estimator core)" + (f": {_MESSAGES[k]}" if k in _MESSAGES
                                                                           else ""))
                self._reported[k] = c[k]
        if c["divergences"] > self._reported["divergences"]:
            self._reported["divergences"] = c["divergences"]
            self.diag.error("divergences", f"estimate diverged ({self.est.last_divergence}); re-initialised "
                            f"from the last pose measurement, the next one is fused ungated "
                            f"(#{c['reinitialisations']})")


def _estimate_key(t: float, x: np.ndarray, P: np.ndarray) -> tuple[float, bytes, bytes]:
    """What identifies an estimate's messages exactly (the look-ahead's test for reusing them)."""
    return t, x.tobytes(), P.tobytes()


def _encode_outputs(model: ObserverModel, t: float, x: np.ndarray, P: np.ndarray
                    ) -> tuple[bytes | None, bytes | None, bytes]:
    """The serialized d_hat (None without a disturbance state), wind (None without a wind state) and odometry of
    the estimate (x, P) at t, as published (module docstring)."""
    d, w = model.disturbance_of(x), model.wind_velocity_of(x)
    dist = None if d is None else wire.encode_wrench(t, d, Frame.WORLD)
    wind = None if w is None else wire.encode_vector3_stamped(t, w, Frame.WORLD)
    return dist, wind, wire.encode_odometry(t, x[0:3], x[3:6], P[0:6, 0:6])


def main(args: list[str] | None = None) -> None:
    """Entry point ``msv-estimator``."""
    run_node(EstimatorNode, args)


if __name__ == "__main__":
    main()
