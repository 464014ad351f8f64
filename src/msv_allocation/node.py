"""ROS 2 node ``msv_allocation``: τ* (``controller/tau``) -> u* (``allocation/actuators``) by the QP (6.24).

Thin: converts each message once (msv_ros.convert; FLU/ENU -> FRD/NED), calls
:class:`msv_allocation.core.Allocator`, publishes. Topics (relative, namespace ``/msv`` from the launcher):

- sub ``controller/tau`` (WrenchStamped, base_link): τ*; each message gives exactly one ``allocation/actuators``
  message with the *same stamp* (lockstep: the simulator waits for that stamp, docs/INTERFACES.md)
- sub ``estimator/odometry`` (Odometry): x̂, for the surge dependence of g(x, u)
- pub ``allocation/actuators`` (JointState): u* (joint names of INTERFACES.md)
- pub ``allocation/tau_realized`` (WrenchStamped, base_link): g(x̂, u*)
- pub ``msv_allocation/diagnostics`` (DiagnosticArray): solve times, status, slack, fallback, linearization error

u* goes out first; g(x̂, u*) and the diagnostics values follow through ``msv_ros.spin.defer`` (in a
container: once the chain has reached the simulator, so that they do not delay its command).

Bad input: τ* or x̂ with NaN/Inf or a wrong frame is rejected and reported; for a rejected τ* the last safe
command is published again with the new stamp. A τ* whose stamp is not newer than the last one (duplicate or
backwards) is not allocated again (that would apply the rate limits twice in one step): the last command is
re-sent with its stamp and the event counted. A demand beyond capacity is saturated with slack (status
``saturated``, reported). A solver failure holds the last safe command (status ``held``, reported as an error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from msv_allocation.config import AllocationConfig, validate
from msv_allocation.core import AllocationInputError, AllocationResult, Allocator, Status
from msv_model.capabilities import require_force_model
from msv_model.registry import make_vessel
from msv_ros import convert, qos, wire
from msv_ros.convert import Frame, MessageError
from msv_ros.diagnostics import Diagnostics
from msv_ros.graph import Subscribed
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import defer, run_node
from msv_ros.sync import LockstepSync, Release, validate_sync


@dataclass(frozen=True)
class NodeParams:
    """Node-level parameters (the allocation's own are :class:`~msv_allocation.config.AllocationConfig`).

    Attributes
    ----------
    vessel : str
        The vessel (:func:`msv_model.registry.make_vessel`: a registered name or a YAML parameter file); the
        allocation needs a force model g(x, u) (:class:`msv_model.capabilities.ForceModel`).
    diagnostics_period : float
        Minimum simulated time between two diagnostics messages [s]; 0 publishes one per τ*.
    sync_timeout : float
        Wall-clock seconds a τ* waits for the odometry with its stamp (deterministic lockstep runs); 0 = never.
    sync_give_up : int
        Consecutive misses after which τ* no longer waits for the odometry; 0 = never give up.
    """

    vessel: str = "cybership2"
    diagnostics_period: float = 0.0
    sync_timeout: float = 0.05  # s of wall time a tau* waits for the odometry of its stamp (0: never wait)
    sync_give_up: int = 0  # consecutive misses after which tau* no longer waits for the odometry (0: never)


def _validate_node(p: NodeParams) -> None:
    if not p.diagnostics_period >= 0.0:
        raise ValueError(f"diagnostics_period: must be >= 0, got {p.diagnostics_period}")
    if not p.vessel:
        raise ValueError("vessel: must not be empty")
    validate_sync(p)


class AllocationNode(Node):
    """The control allocation node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """``kwargs`` go to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides`` in tests)."""
        super().__init__("msv_allocation", **kwargs)
        self.node_params = declare_dataclass_parameters(self, NodeParams(), validate=_validate_node,
            fixed=("vessel", "diagnostics_period"))
        self.model = require_force_model(make_vessel(self.node_params.config.vessel), "the control allocation")
        self.params = declare_dataclass_parameters(
            self, AllocationConfig(), validate=lambda c: validate(c, self.model.n_u)
        )
        self._config = self.params.config
        self.allocator = Allocator(self.model, self._config)
        self._x_hat: np.ndarray | None = None
        self._last_ns: int | None = None  # stamp of the last allocated τ* [ns]
        self.diag = Diagnostics(self, period=self.node_params.config.diagnostics_period)
        self.pub_u = self.create_publisher(JointState, "allocation/actuators", qos.COMMAND)
        self.pub_tau = self.create_publisher(WrenchStamped, "allocation/tau_realized", qos.COMMAND)
        self._tau_subscribed = Subscribed(self.pub_tau)  # recorder / viewers only
        self._x_by_stamp: dict[int, np.ndarray] = {}
        # a τ* (stamp ns -> payload (ns, message)) waits for the odometry of its stamp
        self._sync: LockstepSync[tuple[int, bytes | WrenchStamped]] = LockstepSync(
            self, self._lacking, self._release, lambda: self.node_params.config, self.diag.problem, what="tau*",
            fallback="allocating with the latest estimate")
        # (raw: the serialized bytes, read by msv_ros.wire; rclpy's message objects cost more than DDS here)
        self.create_subscription(Odometry, "estimator/odometry", self.on_odometry, qos.COMMAND, raw=True)
        self.create_subscription(WrenchStamped, "controller/tau", self.on_tau, qos.COMMAND, raw=True)
        fallback = self._config.fallback_solver.name if self._config.fallback_enabled else "off"
        self.get_logger().info(f"allocation ready: QP (6.24) by OSQP, fallback {fallback}, dt {self._config.dt} s")

    # ------------------------------------------------------------------ callbacks
    def on_odometry(self, msg: bytes | Odometry) -> None:
        """x̂ = [η, ν] (NED/FRD) for g(x, u)."""
        try:
            _, eta, nu, _ = wire.decode_odometry(msg)
            ns = wire.stamp_ns(msg)
        except MessageError as e:
            self.diag.problem("rejected_odometry", f"{e}; keeping the previous estimate")
            return
        self._x_hat = np.concatenate((eta, nu))
        self._x_by_stamp[ns] = self._x_hat
        while len(self._x_by_stamp) > 64:
            self._x_by_stamp.pop(next(iter(self._x_by_stamp)))
        self._sync.update()

    def on_tau(self, msg: bytes | WrenchStamped) -> None:
        """Allocate τ* with the x̂ of the same stamp, publish u* with the stamp of τ*.

        τ* and x̂ come from different nodes, so DDS may deliver τ* first: then τ* waits (at most
        ``sync_timeout`` s of wall time, reported) for the odometry of its stamp, so that a lockstep run does
        not depend on delivery order. After the timeout, or when a newer τ* comes, the latest x̂ is used.
        """
        try:
            ns = wire.stamp_ns(msg)
        except MessageError as e:  # no stamp to answer with: the simulator re-asks (lockstep) or steps on
            self._sync.overtake()  # as a newer τ*, it ends the wait of a waiting one
            self.diag.problem("rejected_tau", f"{e}; no command for it")
            return
        self._sync.trigger(convert.from_stamp_ns(ns), (ns, msg))

    def _lacking(self, t: float, payload: tuple[int, bytes | WrenchStamped]) -> list[str]:
        """``odometry`` while the odometry of the τ*'s stamp has not come (once any odometry has)."""
        return ["odometry"] if payload[0] not in self._x_by_stamp and self._x_hat is not None else []

    def _release(self, t: float, payload: tuple[int, bytes | WrenchStamped], why: Release) -> None:
        ns, msg = payload
        x = self._x_by_stamp.get(ns)
        if x is not None:
            self._sync.hit("odometry")
        self._allocate(ns, msg, x if x is not None else self._x_hat)

    def _allocate(self, ns: int, msg: bytes | WrenchStamped, x_hat: np.ndarray | None) -> None:
        """Allocate τ* of ``msg`` (stamped ``ns``) and publish u* with exactly that stamp."""
        t = convert.from_stamp_ns(ns)
        stamp = ns
        if self._last_ns is not None and ns <= self._last_ns:
            # a second u* for the same (or an older) step would advance the rate limits (6.24d) twice
            key = "duplicate_tau" if ns == self._last_ns else "backwards_tau"
            self.diag.problem(key, f"tau stamped {t:.9f} s after {self._last_ns * 1e-9:.9f} s; last command re-sent")
            self._publish_hold(stamp, t)
            return
        self._last_ns = ns
        self._maybe_rebuild()
        try:
            _, tau_star, _ = wire.decode_wrench(msg, expected=Frame.BODY)
        except MessageError as e:
            self.diag.problem("rejected_tau", f"{e}; holding the last safe command")
            self._publish_hold(stamp, t)
            return
        if x_hat is None:
            self.diag.count("tau_before_odometry")
            x = np.zeros(6)  # at rest until the first estimate
        else:
            x = x_hat
        try:
            res = self.allocator.allocate(tau_star, x)
        except AllocationInputError as e:
            self.diag.problem("rejected_tau", f"{e}; holding the last safe command")
            self._publish_hold(stamp, t)
            return
        except Exception as e:  # noqa: BLE001 - a solver exception must never stop the loop
            self.diag.error("allocation_exception", f"{type(e).__name__}: {e}; holding the last safe command")
            self._publish_hold(stamp, t)
            return
        self._publish(stamp, t, res.u, res.tau)
        defer(self, self._report, t, res)  # after the chain: the simulator waits for u* only

    # ------------------------------------------------------------------ helpers
    def _maybe_rebuild(self) -> None:
        """Rebuild the allocator after an accepted parameter change, keeping the previous command."""
        cfg = self.params.config
        if cfg is self._config:
            return
        u_prev = self.allocator.u_prev
        self.allocator = Allocator(self.model, cfg)
        self.allocator.reset(u_prev)
        self._config = cfg
        self.get_logger().info("allocation parameters changed: allocator rebuilt")

    def _publish(self, stamp: int, t: float, u: np.ndarray, tau: np.ndarray) -> None:
        """u* and g(x̂, u*) stamped exactly ``stamp`` (ns, the stamp of τ*: lockstep pairs them by it); g(x̂, u*),
        which only the recorder and viewers read, after the chain (``defer``)."""
        self.pub_u.publish(wire.encode_actuators(t, u, self.model.actuators, stamp_ns=stamp))
        defer(self, self._publish_realized, stamp, t, tau)

    def _publish_realized(self, stamp: int, t: float, tau: np.ndarray) -> None:
        if self._tau_subscribed.wanted() and np.isfinite(tau).all():
            self.pub_tau.publish(wire.encode_wrench(t, tau, Frame.BODY, stamp_ns=stamp))

    def _publish_hold(self, stamp: int, t: float) -> None:
        u = self.allocator.u_prev
        x = self._x_hat if self._x_hat is not None else np.zeros(6)
        self._publish(stamp, t, u, self.allocator.propulsion(x, u))
        defer(self, self._report_held, t)  # in the order of the reports of the steps before

    def _report_held(self, t: float) -> None:
        self.diag.count("held")
        self.diag.set("status", Status.HELD.value)
        self.diag.update(t)

    def _report(self, t: float, res: AllocationResult) -> None:
        d = self.diag
        d.set("status", res.status.value)
        d.set("solver", res.solver.value)
        d.set("qp_status", res.qp_status)
        d.set("qp_solve_time_us", 1e6 * res.qp_solve_time)
        d.set("nlp_solve_time_us", 1e6 * res.nlp_solve_time)
        d.set("total_time_us", 1e6 * res.total_time)
        d.set("iterations", res.iterations)
        d.set("slack", res.slack)
        d.set("slack_norm", math.sqrt(float(res.slack @ res.slack)))  # = np.linalg.norm (the same sqrt of the dot)
        d.set("fallback_used", res.fallback_used)
        d.set("fallback_reason", str(res.fallback_reason.name or "NONE"))
        d.set("linearization_error", res.linearization_error)
        d.set("nonfinite_jacobian", res.nonfinite_jacobian)
        d.set("u", res.u)
        if res.fallback_used:
            d.count("fallbacks")
        if res.status is Status.SATURATED:
            d.problem("saturated", f"demand beyond capacity, slack {res.slack.round(4).tolist()} [N, N, Nm]")
        elif res.status is Status.HELD:
            d.error("solver_failure", f"{res.message or res.qp_status}; holding the last safe command")
        d.update(t)


def main(args: list[str] | None = None) -> None:
    """Entry point ``msv-allocation``."""
    run_node(AllocationNode, args)


if __name__ == "__main__":
    main()
