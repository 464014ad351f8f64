"""msv_controller and msv_guidance as processes: tau per odometry stamp equals the core; bad input is answered.

The nodes run as subprocesses (their console entry points) on this test's own ROS_DOMAIN_ID (conftest), with
use_sim_time false: the controller is driven by message stamps only. The test plays the estimator (odometry,
disturbance) and reads ``controller/tau`` back.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.integration

BIN = Path(sys.prefix) / "bin"
SETPOINTS = "[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, -0.5, 20.0]"  # NED: hold the origin, then move at t = 1 s


def _start(name: str, args: list[str], env: dict[str, str], log_dir: Path) -> subprocess.Popen:
    exe = shutil.which(name, path=str(BIN)) or name
    log = open(log_dir / f"{name}.log", "w")
    return subprocess.Popen([exe, "--ros-args", *args], env=env, stdout=log, stderr=subprocess.STDOUT)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Harness:
    """An in-process test node: publishes estimator topics, collects controller outputs by stamp."""

    def __init__(self, ctx) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Vector3Stamped, WrenchStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        from msv_ros import convert, qos

        self.convert = convert
        self.node = Node("controller_test_harness", context=ctx)
        self.exec = SingleThreadedExecutor(context=ctx)
        self.exec.add_node(self.node)
        self.pub_odom = self.node.create_publisher(Odometry, "estimator/odometry", qos.COMMAND)
        self.pub_dist = self.node.create_publisher(WrenchStamped, "estimator/disturbance", qos.COMMAND)
        self.pub_wind = self.node.create_publisher(Vector3Stamped, "estimator/wind", qos.COMMAND)
        self.tau: dict[int, list[np.ndarray]] = {}
        self.tau_fb: dict[int, list[np.ndarray]] = {}
        self.diag: dict[str, str] = {}
        self.reference = None

        def on_tau(store):
            def cb(msg):
                _, tau, _ = convert.from_wrench(msg, expected=convert.Frame.BODY)
                store.setdefault(convert.stamp_ns(msg.header.stamp), []).append(tau)

            return cb

        def on_diag(msg):
            for kv in msg.status[0].values:
                self.diag[kv.key] = kv.value

        def on_ref(msg):
            self.reference = convert.from_reference(msg)

        self.node.create_subscription(WrenchStamped, "controller/tau", on_tau(self.tau), qos.COMMAND)
        self.node.create_subscription(WrenchStamped, "controller/tau_feedback", on_tau(self.tau_fb), qos.COMMAND)
        self.node.create_subscription(DiagnosticArray, "msv_controller/diagnostics", on_diag, qos.COMMAND)
        self.node.create_subscription(MultiDOFJointTrajectory, "guidance/reference", on_ref, qos.LATCHED)

    def spin_until(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.exec.spin_once(timeout_sec=0.02)

    def wait_for_controller(self) -> None:
        self.spin_until(
            lambda: self.pub_odom.get_subscription_count() > 0 and self.pub_dist.get_subscription_count() > 0
            and self.node.count_publishers("controller/tau") > 0,
            15.0, "the controller's subscriptions",
        )

    def odometry(self, t: float, x: np.ndarray, nan: bool = False) -> int:
        msg = self.convert.odometry_msg(t, x[:3], x[3:])
        if nan:
            msg.pose.pose.position.x = math.nan
        self.pub_odom.publish(msg)
        return self.convert.stamp_ns(msg.header.stamp)

    def disturbance(self, t: float, d: np.ndarray) -> None:
        self.pub_dist.publish(self.convert.wrench_msg(t, d, self.convert.Frame.WORLD))

    def wind(self, t: float, V_wt: float, beta_wt: float) -> None:
        """Estimated true wind (9.10d) as the air-motion velocity (5.58) in map."""
        from msv_model.wind import true_wind_velocity

        v = np.array(true_wind_velocity(V_wt, beta_wt), dtype=float)
        self.pub_wind.publish(self.convert.vector3_stamped_msg(t, v, self.convert.Frame.WORLD))

    def tau_at(self, stamp: int, count: int = 1) -> np.ndarray:
        """The ``count``-th controller/tau stamped ``stamp`` (waits for controller/tau_feedback too)."""
        self.spin_until(lambda: len(self.tau.get(stamp, [])) >= count and len(self.tau_fb.get(stamp, [])) >= count,
                        5.0, f"tau stamped {stamp} ns")
        return self.tau[stamp][count - 1]

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exec.spin_once(timeout_sec=0.005)

    def set_parameter(self, node: str, name: str, value: list[float]) -> tuple[bool, str]:
        """Set a double-array parameter of ``node`` through its set_parameters service."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, f"{node}/set_parameters")
        self.spin_until(client.service_is_ready, 5.0, f"{node}/set_parameters")
        req = SetParameters.Request()
        req.parameters = [Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(v) for v in value]))]
        future = client.call_async(req)
        self.spin_until(future.done, 5.0, f"set {node}.{name}")
        self.node.destroy_client(client)
        result = future.result().results[0]
        return result.successful, result.reason

    def close(self) -> None:
        self.exec.shutdown()
        self.node.destroy_node()


@pytest.fixture
def harness(rclpy_context) -> Iterator[Harness]:
    h = Harness(rclpy_context)
    try:
        yield h
    finally:
        h.close()


@pytest.fixture
def core():
    from msv_controller.feedback_linearization import FeedbackLinearizationController
    from msv_model import CyberShip2

    return FeedbackLinearizationController(CyberShip2())


def expected_tau(core, x, ref_point, d, x_w=None):
    from msv_controller.feedback_linearization import saturate

    out = core.compute(x, ref_point, d_hat=d, x_w_hat=x_w)
    tau, _ = saturate(out.tau_c, np.array([-4.0, -4.0, -2.5]), np.array([8.0, 4.0, 2.5]))
    return tau, out


def test_controller_follows_guidance_and_handles_bad_input(ros_env, tmp_path, harness, core) -> None:
    from msv_controller.feedback_linearization import ReferencePoint
    from msv_guidance.reference import ReferenceTrajectory

    env = {**ros_env, "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"]}
    procs = [
        _start("msv-guidance", ["-p", f"setpoints:={SETPOINTS}", "-p", "duration:=10.0", "-p", "window:=0.0"],
               env, tmp_path),
        _start("msv-controller", ["-p", "diagnostics_period:=0.01", "-p", "sync_timeout:=0.3"], env, tmp_path),
    ]
    try:
        harness.wait_for_controller()
        harness.spin_until(lambda: harness.reference is not None, 10.0, "guidance/reference")
        ref = harness.reference
        assert ref.t[0] == 0.0 and ref.t[-1] == pytest.approx(10.0) and ref.t.size == 201
        traj = ReferenceTrajectory(ref.t, ref.eta, ref.eta_dot, ref.eta_ddot)
        rng = np.random.default_rng(7)

        # warm-up at t = 0 until the controller reports the guidance reference (latched, may come after us)
        x0 = np.array([-1.0, -1.0, math.radians(30.0), 0.0, 0.0, 0.0])
        for k in range(1, 200):
            harness.tau_at(harness.odometry(0.0, x0), count=k)
            harness.exec.spin_once(timeout_sec=0.02)
            if harness.diag.get("reference_source") == "guidance":
                break
        else:
            raise AssertionError("controller never reported the guidance reference")

        # normal operation: d_hat first, then the odometry of the same stamp (the estimator's order)
        last_tau = None
        for t in (0.5, 1.25, 2.0, 3.3):
            x = x0 + rng.normal(0.0, [0.3, 0.3, 0.2, 0.05, 0.05, 0.05])
            d = rng.normal(0.0, 0.3, 3)
            harness.disturbance(t, d)
            stamp = harness.odometry(t, x)
            tau = harness.tau_at(stamp)
            exp, out = expected_tau(core, x, ReferencePoint(*traj.evaluate(t)), d)
            np.testing.assert_allclose(tau, exp, atol=1e-9)
            np.testing.assert_allclose(harness.tau_fb[stamp][0], out.tau_fb, atol=1e-9)
            last_tau = tau

        # pairing by stamp: odometry first, its d_hat 30 ms later -> tau uses the d_hat of its own stamp
        t = 4.0
        x = x0 + rng.normal(0.0, 0.1, 6)
        d = np.array([0.4, -0.3, 0.05])
        stamp = harness.odometry(t, x)
        harness.spin_for(0.03)
        assert stamp not in harness.tau  # waiting for the d_hat of its stamp
        harness.disturbance(t, d)
        tau = harness.tau_at(stamp)
        exp, _ = expected_tau(core, x, ReferencePoint(*traj.evaluate(t)), d)
        np.testing.assert_allclose(tau, exp, atol=1e-9)
        last_tau = tau

        # d_hat stops coming: each odometry waits sync_timeout (0.3 s), then uses the latest d_hat; after
        # sync_give_up (3) misses in a row the controller stops waiting and answers at once
        for k, t in enumerate((4.1, 4.2, 4.3, 4.4)):
            t_sent = time.monotonic()
            tau = harness.tau_at(harness.odometry(t, x))
            waited = time.monotonic() - t_sent
            exp, _ = expected_tau(core, x, ReferencePoint(*traj.evaluate(t)), d)
            np.testing.assert_allclose(tau, exp, atol=1e-9)
            if k < 3:
                assert waited >= 0.3
        assert waited < 0.25
        harness.spin_until(lambda: int(harness.diag.get("sync_given_up_disturbance", "0")) == 1, 3.0,
                           "sync_given_up")
        assert int(harness.diag["sync_timeout_disturbance"]) == 3
        last_tau = tau

        # NaN in the odometry: rejected, answered with the last safe tau under the new stamp
        rejected_before = int(harness.diag.get("rejected_odometry", "0"))
        stamp = harness.odometry(4.5, x, nan=True)
        np.testing.assert_array_equal(harness.tau_at(stamp), last_tau)
        harness.spin_until(lambda: int(harness.diag.get("rejected_odometry", "0")) > rejected_before, 3.0,
                           "rejected_odometry in diagnostics")

        # a stamp that goes backwards: rejected, answered with the last safe tau
        stamp = harness.odometry(1.0, x)
        np.testing.assert_array_equal(harness.tau_at(stamp), last_tau)
        harness.spin_until(lambda: int(harness.diag.get("backwards_odometry", "0")) >= 1, 3.0,
                           "backwards_odometry in diagnostics")

        # far from the reference: tau*_c saturates at the output limits, reported
        x_far = np.array([-50.0, 60.0, 0.0, 0.0, 0.0, 0.0])
        harness.disturbance(5.0, np.zeros(3))
        tau = harness.tau_at(harness.odometry(5.0, x_far))
        exp, out = expected_tau(core, x_far, ReferencePoint(*traj.evaluate(5.0)), np.zeros(3))
        assert np.any(np.abs(out.tau_c) > [8.0, 4.0, 2.5])
        np.testing.assert_allclose(tau, exp, atol=1e-9)
        harness.spin_until(lambda: int(harness.diag.get("saturated", "0")) >= 1, 3.0, "saturated in diagnostics")

        # malformed bytes (the controller reads estimator/odometry raw, msv_ros.wire): a message cut after its
        # stamp is answered with the last safe tau at that stamp and reported; the node keeps running
        from msv_ros import wire

        rejected_before = int(harness.diag.get("rejected_odometry", "0"))
        harness.pub_odom.publish(wire.encode_odometry(6.0, x_far[:3], x_far[3:])[:80])
        np.testing.assert_array_equal(harness.tau_at(6_000_000_000), tau)
        harness.spin_until(lambda: int(harness.diag.get("rejected_odometry", "0")) > rejected_before, 3.0,
                           "rejected_odometry for the cut-off message")

        # after the end of the reference: the last point is held
        harness.disturbance(20.0, np.zeros(3))
        x = np.array([1.1, -0.4, 0.3, 0.0, 0.0, 0.0])
        tau = harness.tau_at(harness.odometry(20.0, x))
        exp, _ = expected_tau(core, x, ReferencePoint.stationary(ref.eta[-1]), np.zeros(3))
        np.testing.assert_allclose(tau, exp, atol=1e-9)
        # guidance republishes on a parameter change; an invalid change is rejected with the reason
        ok, reason = harness.set_parameter("msv_guidance", "setpoints", [0.0, 5.0, 5.0, 90.0])
        assert ok, reason
        harness.spin_until(lambda: harness.reference.eta[0, 0] == pytest.approx(5.0), 5.0, "new reference")
        np.testing.assert_allclose(harness.reference.eta[-1], [5.0, 5.0, math.pi / 2], atol=1e-9)
        ok, reason = harness.set_parameter("msv_guidance", "setpoints", [0.0, 5.0, 5.0])
        assert not ok and "groups of 4" in reason
        ok, reason = harness.set_parameter("msv_controller", "poles_psi", [-0.6, 0.7])
        assert not ok and "Hurwitz" in reason
        assert all(p.poll() is None for p in procs), "a node died"
    finally:
        _stop(procs)
        for p in procs:
            assert p.returncode in (0, -signal.SIGINT), (tmp_path / "msv-controller.log").read_text()


def test_first_odometry_waits_for_the_reference(ros_env, tmp_path, harness, core) -> None:
    """Start-up order must not matter: the first estimate waits for guidance's latched reference.

    Also the combined case (Tab. 9.3): d_hat and the estimated wind both feed forward (Fig. 9.7a).
    """
    from msv_controller.feedback_linearization import (
        FeedbackLinearizationConfig,
        FeedbackLinearizationController,
        ReferencePoint,
    )

    env = {**ros_env, "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"]}
    procs = [_start("msv-controller", ["-p", "reference_wait:=30.0", "-p", "wind_feedforward:=true"], env, tmp_path)]
    core = FeedbackLinearizationController(core.model, FeedbackLinearizationConfig(wind_feedforward=True))
    try:
        harness.wait_for_controller()
        harness.spin_until(lambda: harness.pub_wind.get_subscription_count() > 0, 5.0, "wind subscription")
        x = np.array([2.0, -3.0, 0.4, 0.05, -0.02, 0.01])
        d = np.array([0.1, -0.2, 0.03])
        harness.disturbance(0.0, d)
        harness.wind(0.0, 2.0, -math.pi / 2)
        stamp = harness.odometry(0.0, x)
        harness.spin_for(0.5)
        assert stamp not in harness.tau  # no reference yet: the controller waits
        procs.append(_start("msv-guidance", ["-p", f"setpoints:={SETPOINTS}", "-p", "window:=0.0"], env, tmp_path))
        tau = harness.tau_at(stamp)
        exp, out = expected_tau(core, x, ReferencePoint.stationary(np.zeros(3)), d, x_w=np.array([2.0, -math.pi / 2]))
        assert np.linalg.norm(out.tau_w) > 0.1  # the wind term is really in there
        np.testing.assert_allclose(tau, exp, atol=1e-9)
    finally:
        _stop(procs)


def test_controller_holds_first_estimate_without_reference(ros_env, tmp_path, harness, core) -> None:
    from msv_controller.feedback_linearization import ReferencePoint

    env = {**ros_env, "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"]}
    procs = [_start("msv-controller", ["-p", "disturbance_feedforward:=false", "-p", "reference_wait:=0.3"],
                    env, tmp_path)]
    try:
        harness.wait_for_controller()
        harness.spin_for(0.3)
        x_first = np.array([2.0, -3.0, 0.4, 0.0, 0.0, 0.0])
        harness.tau_at(harness.odometry(0.0, x_first))
        x = np.array([2.5, -2.0, 0.1, 0.1, 0.0, 0.02])
        harness.disturbance(0.1, np.array([1.0, 1.0, 1.0]))  # ignored: feed-forward switched off
        tau = harness.tau_at(harness.odometry(0.1, x))
        exp, _ = expected_tau(core, x, ReferencePoint.stationary(x_first[:3]), None)
        np.testing.assert_allclose(tau, exp, atol=1e-9)
    finally:
        _stop(procs)
    assert "holding the first estimate" in (tmp_path / "msv-controller.log").read_text()


def test_controller_refuses_to_start_with_unstable_poles(ros_env, tmp_path) -> None:
    env = {**ros_env, "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"]}
    p = _start("msv-controller", ["-p", "poles_x:=[0.1, -0.2]"], env, tmp_path)
    try:
        assert p.wait(timeout=15) != 0
    finally:
        _stop([p])
    log = (tmp_path / "msv-controller.log").read_text()
    assert "poles_x" in log and "Hurwitz" in log
