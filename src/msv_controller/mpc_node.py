"""ROS 2 node ``msv_mpc``: predictive path following of the Mariner with collision avoidance (Ch. 10).

Thin: converts each message once (msv_ros.convert; ENU/FLU -> NED/FRD), calls
:class:`msv_controller.nmpc.PathFollowingNMPC`, publishes. Topics (relative, namespace ``/msv``):

- sub ``estimator/odometry`` (Odometry): x_hat. Every odometry message stamped t is answered by one
  ``allocation/actuators`` message stamped t (lockstep: the simulator waits for it, docs/INTERFACES.md): the
  planned rudder at t by piece-wise linear interpolation (6.69). When t has reached the next MPC time
  (the grid t_i = i t_hor / N of simulated time, :func:`~msv_controller.nmpc.next_mpc_time`) the OCP is solved
  first, from this x_hat, and the answer uses the new plan.
- sub ``/clock``: a tick whose odometry has not come within ``sync_timeout`` s of *wall* time
  (:class:`msv_ros.sync.LockstepSync`; simulated time stands still while the lockstep simulator waits) is
  answered directly with the current plan (or rudder hold), so that a dead or decimating estimator never blocks
  the simulator (reported ``sync_timeout_odometry``).
- sub ``guidance/path`` (nav_msgs/Path, latched): the waypoints (NED after conversion).
- sub ``ais/obstacles`` (MarkerArray): AIS targets (``msv_ros.convert.from_obstacles``); DELETE markers drop a
  target, targets not refreshed for ``obstacle_timeout`` s are dropped. With ``obstacle_delay`` > 0 a solve at t
  uses, per target, its newest report stamped <= t - obstacle_delay (a short history per target is kept): the
  bridge's snapshots arrive asynchronously to the lockstep loop, so without the delay a solve may or may not
  see a report of the last second (not reproducible); 2 s (two 1 Hz snapshots) makes lockstep runs repeatable.
- ``solve_in_background`` (real time): the OCP of an MPC time t_i is solved in a worker thread (CasADi releases
  the GIL while IPOPT runs) and every odometry, that of t_i included, is answered at once from the current plan;
  the new plan replaces it when the solve ends. Its first input is fixed to the current plan's value at t_i
  (6.73), so the switch is continuous. So a solve never blocks the loop: without it a real-time answer waits
  for the solve (tens of ms, up to the CPU budget). Lockstep runs keep it off: the answer of t_i then uses the
  plan of t_i, which makes runs repeatable (the simulator waits anyway).
- pub ``allocation/actuators`` (JointState, joint ``rudder``, position = delta in rad, sign of Tab. 10.1).
- pub ``controller/prediction`` (nav_msgs/Path): predicted poses x_k with the stage times as stamps.
- pub ``controller/culling`` (MarkerArray, only while it has a subscriber, e.g. the recorder): per solve, the
  predicted obstacle faces the NLP got, kept or culled by rule, the own faces kept or culled (7.61b), the
  reference points p(theta_k) and the radar range (:mod:`msv_controller.culling_msg`; Fig. 10.4).
- pub ``msv_mpc/diagnostics``: status, solver status, solve / culling time, iterations, obstacles and dual
  variables before / after culling, faces culled per rule, variables (all / free / of the NLP solved), slack,
  fallback used and why.

Bad input (NaN odometry, malformed path or markers, solver failure) is reported and never stops the node; the
vessel keeps the previous feasible plan (shifted) or rudder hold.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from msv_controller.culling import FACE_RULES
from msv_controller.culling_msg import culling_markers
from msv_controller.culling_view import CullingView
from msv_controller.nmpc import MPCResult, NMPCConfig, PathFollowingNMPC, next_mpc_time
from msv_controller.obstacle_memory import ObstacleMemory
from msv_guidance.path import WaypointPath
from msv_model.capabilities import require_planning_model
from msv_model.registry import make_vessel
from msv_ros import convert, qos, wire
from msv_ros.convert import MessageError
from msv_ros.diagnostics import Diagnostics
from msv_ros.graph import Subscribed
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import run_node
from msv_ros.sync import LockstepSync, Release, validate_sync


@dataclass(frozen=True)
class MPCNodeParams:
    """Node-level parameters; the controller's own are :class:`~msv_controller.nmpc.NMPCConfig` (``mpc.*``).

    Attributes
    ----------
    vessel : the vessel the NMPC plans for (:func:`msv_model.registry.make_vessel`: a registered name or a YAML
        parameter file); it must be a model the NMPC can plan with (:class:`msv_model.capabilities.PlanningModel`:
        one rudder, a service speed, a hull polygon)
    obstacle_timeout : s of simulated time after which a target without a new report is dropped
    sync_timeout : wall s after a /clock tick without its odometry after which the tick is answered directly
    sync_give_up : consecutive ticks without their odometry after which ticks are answered at once (0: never)
    diagnostics_period : minimum simulated time between two diagnostics messages (s); 0: one per MPC solve
    waypoints : optional flat list [x_1, y_1, x_2, y_2, ...] of NED waypoints (m) used until a
        ``guidance/path`` message arrives
    obstacle_delay : s; a solve at t uses per target its newest report stamped <= t - obstacle_delay (0: the
        newest received; > 0 for reproducible lockstep runs, see the module docstring)
    solve_in_background : solve in a worker thread and answer every odometry at once from the current plan
        (for real time; see the module docstring)
    """

    vessel: str = "mariner"
    obstacle_timeout: float = 120.0
    sync_timeout: float = 0.2
    sync_give_up: int = 0
    diagnostics_period: float = 0.0
    waypoints: list[float] = field(default_factory=list)
    obstacle_delay: float = 0.0
    solve_in_background: bool = False




def _validate_node(p: MPCNodeParams) -> None:
    if not p.vessel:
        raise ValueError("vessel: must not be empty")
    if not (p.obstacle_timeout > 0.0 and p.diagnostics_period >= 0.0 and p.obstacle_delay >= 0.0):
        raise ValueError("obstacle_timeout must be > 0, diagnostics_period and obstacle_delay >= 0")
    validate_sync(p, allow_no_wait=False)  # a tick answered before its odometry would not use the estimate
    if len(p.waypoints) % 2:
        raise ValueError("waypoints: need an even number of values [x1, y1, x2, y2, ...]")


def _validate_mpc(c: NMPCConfig) -> None:
    """NMPCConfig checks itself in ``__post_init__`` (raised while the parameters are rebuilt)."""
    if c.k_max < 0 or c.n_faces_max < 3:
        raise ValueError("need k_max >= 0, n_faces_max >= 3")


class MPCNode(Node):
    """The NMPC node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("msv_mpc", **kwargs)
        self.node_params = declare_dataclass_parameters(self, MPCNodeParams(), validate=_validate_node,
            fixed=("vessel", "diagnostics_period", "waypoints", "solve_in_background"))
        self.params = declare_dataclass_parameters(self, NMPCConfig(), validate=_validate_mpc, prefix="mpc.",
            fixed="the NMPC is built at start")
        np_ = self.node_params.config
        self.model = require_planning_model(make_vessel(np_.vessel), "the path-following NMPC")
        self.mpc = PathFollowingNMPC(self.params.config, self.model)
        if self.params.config.compiled_nlp_dir:  # every NLP now, so that no compile happens during the run
            t0 = time.monotonic()
            self.mpc.prebuild()
            self.get_logger().info(f"{len(self.mpc.compiled_libraries)} of {self.mpc.n_nlps} NLPs compiled, from "
                                   f"{self.params.config.compiled_nlp_dir} in {time.monotonic() - t0:.1f} s")
        self.dt_mpc = self.mpc.cfg.dt
        self.diag = Diagnostics(self, period=np_.diagnostics_period)
        self.obstacles = ObstacleMemory()
        self._next_solve: float | None = None
        self._last_answered: float | None = None
        self._last_odom_t: float | None = None
        self._x_hat: np.ndarray | None = None
        self._last_msg: bytes | None = None  # the last answer, serialized (re-sent for a re-sent step)
        # a /clock tick (payload: its stamp [ns]) waits for its odometry, which answers it
        self._sync: LockstepSync[int] = LockstepSync(
            self, self._lacking, self._release, lambda: self.node_params.config, self.diag.problem, what="tick",
            fallback="answering with the current plan")
        # background solves (solve_in_background): one worker; the solve in flight and its MPC time
        self._worker = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="mpc_solve")
                        if np_.solve_in_background else None)
        self._inflight: tuple[float, Future] | None = None
        self._path_pending: WaypointPath | None = None  # a path that came during a background solve
        if np_.waypoints:
            try:
                self.mpc.set_path(WaypointPath.from_waypoints(np.reshape(np_.waypoints, (-1, 2))))
            except ValueError as e:
                self.diag.problem("rejected_path", f"parameter waypoints: {e}")
        self.pub_u = self.create_publisher(JointState, "allocation/actuators", qos.COMMAND)
        self.pub_pred = self.create_publisher(Path, "controller/prediction", qos.COMMAND)
        self.pub_cull = self.create_publisher(MarkerArray, "controller/culling", qos.COMMAND)
        self._cull_subscribed = Subscribed(self.pub_cull)  # recorder / viewers only
        self.create_subscription(Path, "guidance/path", self.on_path, qos.LATCHED)
        self.create_subscription(MarkerArray, "ais/obstacles", self.on_obstacles, qos.COMMAND)
        # (raw: the serialized bytes, read by msv_ros.wire, as the DP nodes do)
        self.create_subscription(Odometry, "estimator/odometry", self.on_odometry, qos.COMMAND, raw=True)
        self.create_subscription(Clock, "/clock", self.on_clock, qos.CLOCK)
        if self._worker is not None:  # collects a finished background solve (the odometry collects too)
            self.create_timer(max(0.01, 0.25 * np_.sync_timeout), self._collect,
                              clock=RosClock(clock_type=ClockType.STEADY_TIME))
        c = self.mpc.cfg
        self.get_logger().info(
            f"NMPC ready: N={c.N}, t_hor={c.t_hor} s, form {c.constraint_form.value} "
            f"({'full body' if c.full_body else 'singleton'}), culling {'on' if c.culling else 'off'}, "
            f"{self.mpc.n_w} decision variables, CPU budget {c.max_cpu_time} s"
            + (", solves in the background" if np_.solve_in_background else ""))

    def destroy_node(self) -> None:
        if self._worker is not None:  # a solve in flight ends within its CPU budget
            self._worker.shutdown(wait=True, cancel_futures=True)
        super().destroy_node()

    # ------------------------------------------------------------------------------------ callbacks
    def on_path(self, msg: Path) -> None:
        try:
            _, eta, _ = convert.from_path(msg)
            path = WaypointPath.from_waypoints(eta[:, :2])
        except (MessageError, ValueError) as e:
            self.diag.problem("rejected_path", f"{e}; keeping the previous path")
            return
        if self._inflight is not None:  # the worker is using the path: set it once the solve is collected
            self._path_pending = path
            return
        self._set_path(path)

    def _set_path(self, path: WaypointPath) -> None:
        self.mpc.set_path(path)
        self.diag.set("path_waypoints", len(path.waypoints))
        self.diag.set("path_length_m", path.length)
        self._next_solve = None  # solve at the next odometry

    def on_obstacles(self, msg: MarkerArray) -> None:
        try:
            obs, deleted = convert.from_obstacles(msg)
        except Exception as e:  # noqa: BLE001 - malformed markers must never stop the node
            self.diag.problem("rejected_obstacles", f"{type(e).__name__}: {e}")
            return
        self.obstacles.delete(deleted)
        bad = self.obstacles.add(obs)
        if bad:
            self.diag.problem("rejected_targets", f"{bad} target(s) with non-finite or too small footprints")
        self.diag.set("targets", len(self.obstacles))

    def on_odometry(self, msg: bytes | Odometry) -> None:
        try:
            stamp = wire.stamp_ns(msg)
        except MessageError as e:  # not even a stamp to answer with: the tick timer answers the step
            self.diag.problem("rejected_odometry", f"{e}; no stamp to answer")
            return
        t = convert.from_stamp_ns(stamp)
        try:
            _, eta, nu, _ = wire.decode_odometry(msg)
            self._x_hat = np.r_[eta, nu]
        except MessageError as e:
            self.diag.problem("rejected_odometry", f"{e}; answering with the current plan")
            self._answer(stamp, t, resend=True)
            return
        self._last_odom_t = t
        self._sync.hit("odometry")
        self._collect()
        if self._next_solve is None or t >= self._next_solve - 1e-6 or t < self._next_solve - 2 * self.dt_mpc:
            if self._worker is None:
                self._solve(t, self._x_hat)
            elif self._inflight is None:
                self._submit(t, self._x_hat)
            else:  # cannot happen within the CPU budget (a fifth of the MPC step); reported if it does
                self.diag.problem("solve_overrun", f"the solve of t={self._inflight[0]:.2f} s still runs at the "
                                  f"MPC time t={t:.2f} s: this one is skipped")
                self._next_solve = next_mpc_time(t, self.dt_mpc)
        self._answer(stamp, t, resend=True)

    def on_clock(self, msg: Clock) -> None:
        if self._sync.held is not None:  # a newer tick: the lockstep simulator gave up the waiting one
            self._sync.drop()
        self._sync.trigger(convert.from_clock(msg), convert.stamp_ns(msg.clock))

    def _lacking(self, t: float, _: int) -> list[str]:
        """``odometry`` until the step ``t`` is answered (its odometry answers it)."""
        return ["odometry"] if self._last_answered is None or t > self._last_answered else []

    def _release(self, t: float, stamp: int, why: Release) -> None:
        if self._last_answered is None or t > self._last_answered:  # not answered by its odometry
            self._answer(stamp, t)

    # -------------------------------------------------------------------------------------- helpers
    def _obstacles_for(self, t: float) -> list[Any]:
        cfg = self.node_params.config
        timed_out = self.obstacles.expire(t, cfg.obstacle_timeout)
        if timed_out:
            self.diag.count("targets_timed_out", timed_out)
        return self.obstacles.select(t, cfg.obstacle_delay)

    def _step(self, t: float, x_hat: np.ndarray, obstacles: list[Any],
              with_view: bool = False) -> tuple[MPCResult, CullingView | str | None] | Exception:
        """The core's iteration (in the node's thread, or in the worker) and, with ``with_view``, its culling
        view (taken before the next iteration changes it; why not, if that failed); an exception is returned,
        not raised (the node's thread reports both)."""
        try:
            res = self.mpc.step(t, x_hat, obstacles)
        except Exception as e:  # noqa: BLE001 - the core should not raise; never let it stop the loop
            return e
        view: CullingView | str | None = None
        if with_view:
            try:
                view = self.mpc.culling_view(res)
            except Exception as e:  # noqa: BLE001 - a view is for viewers: its failure must not cost the plan
                view = f"{type(e).__name__}: {e}"
        return res, view

    def _solve(self, t: float, x_hat: np.ndarray) -> None:
        res = self._step(t, x_hat, self._obstacles_for(t), self._cull_subscribed.wanted())
        self._next_solve = next_mpc_time(t, self.dt_mpc)
        self._finish(t, res)

    def _submit(self, t: float, x_hat: np.ndarray) -> None:
        """Start the solve of MPC time t in the worker; the answers go on from the current plan meanwhile."""
        assert self._worker is not None
        self._inflight = (t, self._worker.submit(self._step, t, x_hat.copy(), self._obstacles_for(t),
                                                 self._cull_subscribed.wanted()))
        self._next_solve = next_mpc_time(t, self.dt_mpc)

    def _collect(self) -> None:
        """Report a finished background solve (its plan is already the core's current one)."""
        if self._inflight is None or not self._inflight[1].done():
            return
        t, fut = self._inflight
        self._inflight = None
        self._finish(t, fut.result())
        if self._path_pending is not None:
            path, self._path_pending = self._path_pending, None
            self._set_path(path)

    def _finish(self, t: float, out: tuple[MPCResult, CullingView | str | None] | Exception) -> None:
        if isinstance(out, Exception):
            self.diag.error("mpc_exception", f"{type(out).__name__}: {out}; keeping the previous plan")
            return
        res, view = out
        self._report(t, res)
        if np.all(np.isfinite(res.x_pred)):
            try:
                self.pub_pred.publish(convert.path_msg(t, res.x_pred[:, :3], times=res.t_plan))
            except MessageError:
                pass
        if isinstance(view, str):
            self.diag.problem("culling_view_failed", view)
        elif view is not None:
            try:
                self.pub_cull.publish(culling_markers(view))
            except MessageError as e:
                self.diag.problem("culling_view_rejected", str(e))

    def _answer(self, stamp: int, t: float, resend: bool = False) -> None:
        """Publish the command of step ``t``; a step already answered is answered again only with ``resend``
        (its odometry came again: the lockstep simulator re-sent the step because it missed the answer, e.g.
        its subscription had not matched this publisher yet), with the same message."""
        if self._last_answered is not None and t == self._last_answered:
            if resend and self._last_msg is not None:
                self.pub_u.publish(self._last_msg)
                self.diag.count("answers_resent")
            return  # already answered this step
        u = self.mpc.current_command(t)
        if not np.all(np.isfinite(u)):
            u = np.zeros(1)
        m = wire.encode_actuators(t, u, self.model.actuators, stamp_ns=stamp)  # exactly the step's stamp (lockstep)
        self.pub_u.publish(m)
        self._last_msg = m
        self._last_answered = t
        self._sync.update()  # a waiting tick up to t is answered now

    def _report(self, t: float, r: MPCResult) -> None:
        d = self.diag
        d.count("solves")
        d.set("status", r.status.value)
        d.set("solver_status", r.solver_status)
        d.set("solver", r.solver)  # whose solution (mpc.solver; "ipopt" after a fatrop solve that was not usable)
        if r.solver_fallback:
            d.count("solver_fallbacks")  # fatrop's solve not usable (or unsafe): IPOPT solved too
        d.set("solve_time_ms", 1e3 * r.solve_time)
        d.set("cull_time_ms", 1e3 * r.cull_time)
        d.set("iterations", r.iterations)
        d.set("cost", r.cost)
        d.set("max_slack", r.max_slack)
        d.set("fallback_used", r.fallback_used)
        d.set("obstacles_before", r.n_obstacles_before)
        d.set("obstacles_after", r.n_obstacles_after)
        d.set("dual_before", r.n_dual_before)
        d.set("dual_after", r.n_dual_after)
        d.set("dual_mu_before", r.n_dual_mu_before)
        d.set("dual_mu_after", r.n_dual_mu_after)
        d.set("dual_lambda_before", r.n_dual_lambda_before)
        d.set("dual_lambda_after", r.n_dual_lambda_after)
        for k in FACE_RULES:
            d.set(f"culled_{k}", r.culled_by.get(k, 0))
        d.set("decision_vars", r.n_decision_vars)
        d.set("free_vars", r.n_free_vars)
        d.set("nlp_vars", r.n_nlp_vars)  # of the NLP solved (the slot-sized one, see nmpc.slot_variants)
        d.set("path_segments", f"{r.path_segments[0]}-{r.path_segments[1]}")  # the NLP's window of the path
        if not r.path_window_covers:
            d.problem("path_window_short", f"the horizon reaches beyond path segments {r.path_segments[0]}-"
                      f"{r.path_segments[1]} (n_seg_window too small for this path): the plan runs straight on")
        if np.isfinite(r.theta_pred[0]):
            d.set("theta", float(r.theta_pred[0]))
        d.set("rudder_deg", float(np.rad2deg(r.u_plan[0, 0])))
        if r.fallback_used:
            d.count("fallbacks")
            d.problem(f"fallback_{r.status.value}", r.message)
        elif r.message:
            d.set("note", r.message)
        d.update(t)


def main(args: list[str] | None = None) -> None:
    """Entry point ``msv-mpc``."""
    run_node(MPCNode, args)


if __name__ == "__main__":
    main()
