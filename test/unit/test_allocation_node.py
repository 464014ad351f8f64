"""msv_allocation node: one u* per τ* with the same stamp (lockstep), frames, bad input, diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from node_harness import NodeHarness, diag_values
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from msv_allocation.config import AllocationConfig
from msv_allocation.core import Allocator
from msv_allocation.node import AllocationNode
from msv_model import frames
from msv_model.cybership2 import CyberShip2
from msv_ros import convert, qos, wire
from msv_ros.convert import Frame

NAMES = ["propeller_port", "rudder_port", "propeller_starboard", "rudder_starboard", "tunnel_bow"]


class Harness(NodeHarness):
    """The allocation node plus a peer that plays controller and estimator and records the outputs."""

    def __init__(self, context, overrides=None):
        node = AllocationNode(context=context, namespace="/msv", parameter_overrides=overrides or [])
        super().__init__(context, node)
        self.pub_tau = self.peer.create_publisher(WrenchStamped, "controller/tau", qos.COMMAND)
        self.pub_odom = self.peer.create_publisher(Odometry, "estimator/odometry", qos.COMMAND)
        self.u: list[JointState] = []
        self.tau: list[WrenchStamped] = []
        self.diag: list[DiagnosticArray] = []
        self.peer.create_subscription(JointState, "allocation/actuators", self.u.append, qos.COMMAND)
        self.peer.create_subscription(WrenchStamped, "allocation/tau_realized", self.tau.append, qos.COMMAND)
        self.peer.create_subscription(DiagnosticArray, "msv_allocation/diagnostics", self.diag.append, qos.COMMAND)
        self.spin_until(lambda: self.pub_tau.get_subscription_count() > 0 and self.pub_odom.get_subscription_count() > 0
                        and self.node.pub_u.get_subscription_count() > 0)  # fmt: skip

    def send_tau(self, t, tau, frame=Frame.BODY):
        msg = convert.wrench_msg(t, np.nan_to_num(tau), frame)
        fx, fy, mz = (float(v) for v in frames.body_frd_to_flu(tau))  # NaN passes through (raw message)
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z = fx, fy, mz
        return self.publish_and_wait(self.pub_tau, msg, self.u)



@pytest.fixture
def harness(rclpy_context):
    h = Harness(rclpy_context)
    yield h
    h.close()


def test_one_command_per_tau_with_its_stamp_and_core_result(harness):
    model = CyberShip2()
    ref = Allocator(model, AllocationConfig())
    odom = convert.odometry_msg(0.0, np.zeros(3), np.array([0.1, 0.0, 0.0]))
    harness.pub_odom.publish(odom)
    harness.spin_until(lambda: harness.node._x_hat is not None)
    x = np.r_[0, 0, 0, 0.1, 0, 0]
    rng = np.random.default_rng(2)
    for k in range(5):
        t = 0.01 * (k + 1) + 1e-9 * 7  # odd nanoseconds: the stamp must be copied, not re-rounded
        tau = np.array([1.5, -0.05, 0.02]) + rng.normal(0, 0.01, 3)
        msg = harness.send_tau(t, tau)
        expected = ref.allocate(tau, x)
        assert list(msg.name) == NAMES
        assert convert.stamp_ns(msg.header.stamp) == round(t * 1e9)
        t_u, u = convert.from_actuators(msg)
        np.testing.assert_allclose(u, expected.u, atol=1e-9)  # same core, FLU -> FRD done once
    harness.spin_until(lambda: len(harness.tau) >= 5)
    t_r, tau_r, frame = convert.from_wrench(harness.tau[-1], expected=Frame.BODY)
    np.testing.assert_allclose(tau_r, expected.tau, atol=1e-9)
    harness.spin_until(lambda: len(harness.diag) >= 5)
    v = diag_values(harness.diag[-1])
    assert v["status"] in ("ok", "saturated") and v["solver"] == "osqp"
    assert v["qp_solve_time_us"] > 0 and "linearization_error" in v and "slack" in v


def test_nan_tau_republishes_last_safe_command_with_new_stamp(harness):
    first = harness.send_tau(0.01, np.array([1.6, 0.0, 0.0]))
    _, u_safe = convert.from_actuators(first)
    held = harness.send_tau(0.02, np.array([np.nan, 0.0, 0.0]))
    assert convert.stamp_ns(held.header.stamp) == 20_000_000
    np.testing.assert_array_equal(convert.from_actuators(held)[1], u_safe)
    harness.spin_until(lambda: any(diag_values(d).get("rejected_tau", 0) >= 1 for d in harness.diag))
    # and it keeps running
    after = harness.send_tau(0.03, np.array([1.6, 0.0, 0.0]))
    assert convert.stamp_ns(after.header.stamp) == 30_000_000


def test_wrong_frame_and_nan_odometry_rejected(harness):
    harness.send_tau(0.01, np.array([1.6, 0.0, 0.0]))
    bad = convert.odometry_msg(0.0, np.zeros(3), np.zeros(3))
    bad.twist.twist.linear.x = float("inf")
    harness.pub_odom.publish(bad)
    harness.spin_until(lambda: harness.node.diag.counters.get("rejected_odometry", 0) >= 1)
    assert harness.node._x_hat is None
    held = harness.send_tau(0.02, np.array([1.6, 0.0, 0.0]), frame=Frame.WORLD)  # τ* must be in base_link
    assert convert.stamp_ns(held.header.stamp) == 20_000_000
    assert harness.node.diag.counters["rejected_tau"] == 1


def test_malformed_serialized_inputs_are_counted_and_the_node_keeps_allocating(harness):
    """tau* and x_hat are read raw (msv_ros.wire). Truncated odometry and garbage bytes are counted and dropped.
    A tau* whose stamp is readable but whose wrench is cut off is answered with the last safe command, stamped as
    it was. A tau* without even a stamp gets no answer, is counted, and the next good one is allocated."""
    h = harness
    first = h.send_tau(0.01, np.array([1.6, 0.0, 0.0]))
    _, u_safe = convert.from_actuators(first)
    h.pub_odom.publish(wire.encode_odometry(0.02, np.zeros(3), np.zeros(3))[:100])
    h.pub_odom.publish(wire.ENCAPSULATION_LE + bytes(200))
    h.spin_until(lambda: h.node.diag.counters.get("rejected_odometry", 0) == 2)
    held = h.publish_and_wait(h.pub_tau, wire.encode_wrench(0.02, np.ones(3), Frame.BODY)[:40], h.u)
    assert convert.stamp_ns(held.header.stamp) == 20_000_000
    np.testing.assert_array_equal(convert.from_actuators(held)[1], u_safe)
    n = len(h.u)
    h.pub_tau.publish(b"\x00\x01\x00\x00\x01")
    h.spin_until(lambda: h.node.diag.counters.get("rejected_tau", 0) == 2)
    h.settle(0.1)
    assert len(h.u) == n  # nothing to answer it with
    after = h.send_tau(0.03, np.array([1.6, 0.0, 0.0]))
    assert convert.stamp_ns(after.header.stamp) == 30_000_000


def test_demand_beyond_capacity_reported_saturated(harness):
    for k in range(3):
        harness.send_tau(0.01 * (k + 1), np.array([50.0, 20.0, 10.0]))
    harness.spin_until(lambda: len(harness.diag) >= 3)
    v = diag_values(harness.diag[-1])
    assert v["status"] == "saturated" and v["slack_norm"] > 10
    assert harness.node.diag.counters["saturated"] == 3


def test_invalid_parameter_rejected(rclpy_context):
    with pytest.raises(ValueError, match="W_u: weights must be finite and > 0"):
        AllocationNode(context=rclpy_context, parameter_overrides=[Parameter("W_u", value=[1.0, 0.0, 1.0, 4.0, 2.0])])


def test_parameter_change_rebuilds_allocator_keeping_last_command(harness):
    first = harness.send_tau(0.01, np.array([1.6, 0.0, 0.0]))
    _, u1 = convert.from_actuators(first)
    r = harness.node.set_parameters([Parameter("W_tau", value=[1.0, -1.0, 10.0])])[0]
    assert not r.successful and "W_tau: weights must be finite and > 0" in r.reason
    assert harness.node.set_parameters([Parameter("dt", value=0.02)])[0].successful
    second = harness.send_tau(0.02, np.array([-5.0, 0.0, 0.0]))  # beyond one step: rate-limited
    _, u2 = convert.from_actuators(second)
    assert harness.node.allocator.config.dt == 0.02
    step = 0.02 * CyberShip2().u_rate_max
    np.testing.assert_allclose(np.abs(u2 - u1)[[0, 2]], step[[0, 2]], rtol=1e-9)  # new rate step, from u1


def test_duplicate_or_backwards_stamp_resends_last_command(harness):
    first = harness.send_tau(0.05, np.array([-5.0, 0.0, 0.0]))  # rate-limited: a second allocation would move u
    _, u1 = convert.from_actuators(first)
    dup = harness.send_tau(0.05, np.array([-5.0, 0.0, 0.0]))
    np.testing.assert_array_equal(convert.from_actuators(dup)[1], u1)
    back = harness.send_tau(0.04, np.array([-5.0, 0.0, 0.0]))
    assert convert.stamp_ns(back.header.stamp) == 40_000_000
    np.testing.assert_array_equal(convert.from_actuators(back)[1], u1)
    c = harness.node.diag.counters
    assert c["duplicate_tau"] == 1 and c["backwards_tau"] == 1
    nxt = harness.send_tau(0.06, np.array([-5.0, 0.0, 0.0]))
    assert not np.array_equal(convert.from_actuators(nxt)[1], u1)


def test_node_runs_its_nonlinear_fallback_with_the_ipsqp_solver(rclpy_context):
    # issue 4: the project's IP-SQP selected by parameter as the fallback solver of the running node. The case
    # of test_allocation.py::test_fallback_with_ipsqp_agrees_with_ipopt (at rest, dt = 0.1 s, u0 = 0) needs it.
    overrides = [Parameter("fallback_solver", value="ipsqp"), Parameter("dt", value=0.1),
                 Parameter("u0", value=[0.0] * 5)]  # fmt: skip
    h = Harness(rclpy_context, overrides)
    try:
        h.pub_odom.publish(convert.odometry_msg(0.1, np.zeros(3), np.zeros(3)))  # the stamp of the first tau*
        h.spin_until(lambda: h.node._x_hat is not None)
        tau = np.array([0.5, -0.5, 0.1])
        msg = h.send_tau(0.1, tau)
        cfg = h.node.allocator.config
        expected = Allocator(CyberShip2(), cfg).allocate(tau, np.zeros(6))
        assert expected.fallback_used and expected.solver.value == "ipsqp"
        np.testing.assert_allclose(convert.from_actuators(msg)[1], expected.u, atol=1e-9)
        h.spin_until(lambda: len(h.diag) >= 1)
        v = diag_values(h.diag[-1])
        assert v["solver"] == "ipsqp" and v["fallback_used"] == 1 and v["nlp_solve_time_us"] > 0
        after = h.send_tau(0.2, tau)  # and it keeps allocating
        assert convert.stamp_ns(after.header.stamp) == 200_000_000
    finally:
        h.close()
