"""msv_sim node: the lockstep handshake, bad commands, late commands, a dead controller (timeout -> hold)."""

from __future__ import annotations

import numpy as np
import pytest
from node_harness import NodeHarness
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_ros import convert, qos, wire
from msv_sim.node import SimNode

U = np.array([15.0, 0.0, 15.0, 0.0, -10.0])


class Harness(NodeHarness):
    """The simulator plus a peer playing the allocation."""

    def __init__(self, context, overrides):
        super().__init__(context, SimNode(context=context, namespace="/msv", parameter_overrides=overrides))
        self.ticks: list[float] = []
        self.peer.create_subscription(Clock, "/clock", lambda m: self.ticks.append(convert.from_clock(m)), qos.CLOCK)
        self.pub_u = self.peer.create_publisher(JointState, "allocation/actuators", qos.COMMAND)
        self.spin_until(lambda: self.pub_u.get_subscription_count() > 0 and len(self.ticks) > 0)

    def answer(self, t: float, u: np.ndarray = U, nan: bool = False) -> None:
        msg = convert.actuators_msg(t, u)
        if nan:
            msg.velocity = [float("nan")] * 5
        self.pub_u.publish(msg)


@pytest.fixture
def harness(rclpy_context):
    h = Harness(rclpy_context, [Parameter("final_time", value=1.0), Parameter("lockstep_timeout", value=0.2),
                                Parameter("lockstep_retries", value=1)])
    yield h
    h.close()


def test_lockstep_steps_only_on_the_answer_to_the_current_step(harness):
    h = harness
    assert h.node.plant.k == 0
    h.answer(0.0)
    h.spin_until(lambda: h.node.plant.k == 1)
    h.answer(0.0)  # a late answer to step 0 neither steps nor overwrites the command
    h.settle(0.1)
    assert h.node.plant.k == 1 and h.node.diag.counters.get("late_command", 0) >= 1
    h.answer(0.01)
    h.spin_until(lambda: h.node.plant.k == 2)
    h.spin_until(lambda: max(h.ticks) > 0.015)  # the tick of the new step goes out
    assert max(h.ticks) == pytest.approx(0.02)


def test_bad_command_is_rejected_and_the_node_keeps_waiting(harness):
    h = harness
    h.answer(0.0, nan=True)
    h.settle(0.1)
    assert h.node.plant.k == 0 and h.node.diag.counters["rejected_command"] == 1
    h.answer(0.0)
    h.spin_until(lambda: h.node.plant.k == 1)


def test_malformed_serialized_command_is_rejected_and_the_node_keeps_waiting(harness):
    """The sim reads allocation/actuators raw (msv_ros.wire): truncated CDR and garbage after a valid header,
    published as bytes by another node, are counted and dropped; the next good answer steps the plant."""
    h = harness
    good = wire.encode_actuators(0.0, U)
    h.pub_u.publish(good[:30])
    h.pub_u.publish(wire.ENCAPSULATION_LE + bytes(range(7, 47)))
    h.spin_until(lambda: h.node.diag.counters.get("rejected_command", 0) == 2)
    assert h.node.plant.k == 0
    h.pub_u.publish(good)
    h.spin_until(lambda: h.node.plant.k == 1)


def test_dead_controller_resends_then_holds(harness):
    h = harness
    h.answer(0.0)
    h.spin_until(lambda: h.node.plant.k == 1)
    # nobody answers step 1: after one re-send (timeout 0.2 s) the sim holds the last command and steps on
    h.spin_until(lambda: h.node.plant.k == 2, timeout=5.0)
    assert h.node.diag.counters["lockstep_timeout"] == 1
    assert h.node.diag.counters["lockstep_hold"] == 1
    np.testing.assert_allclose(h.node.plant.u_cmd, U)


def test_resend_repeats_the_tick_not_the_evaluation_topics(harness):
    """A lockstep re-send repeats the graph's inputs (the tick) but the ground truth of a step goes out once."""
    from nav_msgs.msg import Odometry

    h = harness
    truth: list[float] = []
    h.peer.create_subscription(Odometry, "sim/ground_truth", lambda m: truth.append(convert.from_stamp(m.header.stamp)),
                               qos.COMMAND)
    h.spin_until(lambda: h.peer.count_publishers("/msv/sim/ground_truth") > 0)
    h.settle(0.3)
    h.answer(0.0)
    h.spin_until(lambda: h.node.plant.k == 1)
    h.spin_until(lambda: h.node.plant.k == 2, timeout=5.0)  # step 1: one re-send, then the hold
    h.settle(0.1)
    assert h.node.diag.counters["lockstep_timeout"] == 1
    assert h.ticks.count(0.01) == 2  # the tick of step 1 and its re-send
    # step 1's ground truth went out once (before step 2); step 2's waits for its command (off the critical path)
    assert truth.count(0.01) == 1 and truth.count(0.02) == 0
    h.answer(0.02)
    h.spin_until(lambda: truth.count(0.02) == 1)
    h.settle(0.1)
    assert truth.count(0.01) == 1 and truth.count(0.02) == 1
