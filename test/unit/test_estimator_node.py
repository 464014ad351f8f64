"""msv_estimator node in-process: lockstep ticks -> one odometry per tick equal to the core, bad messages reported."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry
from node_harness import NodeHarness
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_estimator.config import lumped_config
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_estimator.node import EstimatorNode
from msv_estimator.synthetic import simulate
from msv_model.cybership2 import CyberShip2
from msv_ros import convert, qos, wire

SEED = 7


class Harness(NodeHarness):
    """Plays the simulator and the controller around the estimator node."""

    def __init__(self, ctx, overrides):
        super().__init__(ctx, EstimatorNode(context=ctx, parameter_overrides=overrides), "harness", namespace=None)
        p = self.peer
        self.pub_pose = p.create_publisher(PoseWithCovarianceStamped, "sim/pose_measurement", qos.SENSOR)
        self.pub_u = p.create_publisher(JointState, "allocation/actuators", qos.COMMAND)
        self.pub_clock = p.create_publisher(Clock, "/clock", qos.CLOCK)
        self.events: list[tuple[str, float, object]] = []
        self.diag: list[dict[str, str]] = []
        # in the controller's order: inputs first, the trigger (odometry) last
        p.create_subscription(WrenchStamped, "estimator/disturbance",
                              lambda m: self.events.append(("dist", convert.from_stamp(m.header.stamp), m)),
                              qos.COMMAND)
        p.create_subscription(Odometry, "estimator/odometry",
                              lambda m: self.events.append(("odom", convert.from_stamp(m.header.stamp), m)),
                              qos.COMMAND)
        p.create_subscription(DiagnosticArray, "msv_estimator/diagnostics",
                              lambda m: self.diag.append({kv.key: kv.value for kv in m.status[0].values}),
                              qos.COMMAND)
        self.spin_until(lambda: all(pub.get_subscription_count() > 0 for pub in (self.pub_pose, self.pub_u,
                                                                              self.pub_clock))
                   and self.peer.count_publishers("estimator/odometry") > 0)

    def n_odom(self):
        return sum(1 for e in self.events if e[0] == "odom")

    def tick(self, t, expect_odom=True):
        n = self.n_odom()
        self.pub_clock.publish(convert.clock_msg(t))
        if expect_odom:
            self.spin_until(lambda: self.n_odom() > n)
        else:
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                self.ex.spin_once(timeout_sec=0.01)



@pytest.fixture
def harness(rclpy_context):
    h = Harness(rclpy_context, [Parameter("seed", value=SEED), Parameter("diagnostics_period", value=0.1)])
    yield h
    h.close()


def test_node_matches_core_and_publishes_in_order(harness):
    cs = CyberShip2()
    cfg = lumped_config(seed=SEED)
    run = simulate(cs, cfg.x0, cfg.u0, 1.0, seed=70, d_ned=np.array([0.3, -0.2, 0.0]))
    core = Estimator(cfg)
    jp = 0
    for k, t in enumerate(run.t[:61]):
        while jp < run.t_pose.size and run.t_pose[jp] <= t:
            R = np.eye(3) * 0.05**2
            harness.pub_pose.publish(convert.pose_measurement_msg(run.t_pose[jp], run.y_pose[jp], R))
            core.add_measurement(Channel.POSE, run.t_pose[jp], run.y_pose[jp])
            jp += 1
        harness.tick(float(t))
        core.step(float(t))
        harness.pub_u.publish(convert.actuators_msg(float(t), run.u[k]))
        core.set_input(run.u[k], float(t))
        harness.settle(0.02)
        last = [e for e in harness.events if e[0] == "odom"][-1]
        _, eta, nu, P = convert.from_odometry(last[2])
        assert last[1] == pytest.approx(t, abs=1e-9)
        np.testing.assert_allclose(eta[:2], core.x[:2], atol=1e-9)
        assert math.remainder(eta[2] - core.x[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(nu, core.x[3:6], atol=1e-9)
        np.testing.assert_allclose(np.diag(P), np.diag(core.P)[:6], rtol=1e-9)
    # one odometry per tick; the d_hat of a stamp is there when a subscriber like the controller handles the odometry
    kinds = [(e[0], round(e[1], 6)) for e in harness.events]
    odoms = [t for k, t in kinds if k == "odom"]
    assert odoms == [round(float(t), 6) for t in run.t[:61]]
    for i, (k, t) in enumerate(kinds):
        if k == "odom":
            assert ("dist", t) in kinds[:i]
    d_last = [e for e in harness.events if e[0] == "dist"][-1][2]
    _, d_hat, _ = convert.from_wrench(d_last, expected=convert.Frame.WORLD)
    np.testing.assert_allclose(d_hat, core.disturbance, atol=1e-9)


def test_node_reports_bad_input_and_keeps_running(harness):
    R = np.eye(3) * 0.05**2
    harness.tick(0.0)
    harness.pub_pose.publish(convert.pose_measurement_msg(0.05, np.array([-1.0, -1.0, 0.5]), R))
    bad = convert.pose_measurement_msg(0.10, np.array([-1.0, -1.0, 0.5]), R)
    bad.pose.pose.position.x = float("nan")
    harness.pub_pose.publish(bad)
    harness.pub_pose.publish(convert.pose_measurement_msg(0.02, np.array([-1.0, -1.0, 0.5]), R))  # backwards
    u_bad = convert.actuators_msg(0.0, np.zeros(5))
    u_bad.name = ["a", "b", "c", "d", "e"]
    harness.pub_u.publish(u_bad)
    harness.settle()
    harness.tick(0.05)
    harness.tick(0.05)  # duplicate tick: republished, not propagated
    odoms = [e for e in harness.events if e[0] == "odom"]
    assert [round(e[1], 6) for e in odoms[-2:]] == [0.05, 0.05]
    harness.tick(0.01, expect_odom=False)  # backwards tick: ignored
    assert all(e[1] >= 0.05 - 1e-9 for e in harness.events[-1:])
    harness.tick(0.10)
    harness.settle(0.3)
    d = harness.diag[-1]
    assert d["rejected_pose"] == "1"
    assert d["backwards_stamps"] == "1"
    assert d["rejected_actuators"] == "1"
    assert d["duplicate_ticks"] == "1"
    assert d["backwards_ticks"] == "1"
    assert d["updates"] == "1"
    assert float(d["nis"]) >= 0.0
    assert d["r_std_pose"].startswith("[")
    # parameters are fixed while running
    r = harness.node.set_parameters([Parameter("n_iekf", value=3)])[0]
    assert not r.successful and "restart the node" in r.reason


def test_node_drops_malformed_serialized_input_and_keeps_running(harness):
    """The estimator reads its inputs raw (msv_ros.wire): a cut-off pose, garbage actuators and a clock of 5
    bytes, published as bytes, are counted and dropped; the filter ticks on as if they never came."""
    harness.tick(0.0)
    pose = wire.encode_pose_measurement(0.05, np.array([-1.0, -1.0, 0.5]), np.eye(3) * 0.05**2)
    harness.pub_pose.publish(pose[:60])
    harness.pub_u.publish(wire.ENCAPSULATION_LE + bytes(range(40)))
    harness.pub_clock.publish(b"\x00\x01\x00\x00\x07")
    c = harness.node.diag.counters
    harness.spin_until(lambda: c.get("rejected_pose", 0) == 1 and c.get("rejected_actuators", 0) == 1
                       and c.get("rejected_clock", 0) == 1)
    harness.tick(0.05)
    assert round(harness.events[-1][1], 6) == 0.05 and harness.node.est.t == pytest.approx(0.05)


@pytest.mark.parametrize(("model", "expect"), [
    ("COMBINED", {"p0_disturbance_std": [5e-4, 5e-4, 5e-4], "dt_ekf": 0.01}),  # Tab. 9.3
    ("MARINER", {"dt_ekf": 0.05, "n_iekf": 1, "adaptive": False, "r_pose_std": [3.87, 3.87, 0.32]}),
])
def test_node_defaults_follow_the_model(rclpy_context, model, expect):
    node = EstimatorNode(context=rclpy_context, parameter_overrides=[Parameter("model", value=model)])
    try:
        cfg = node.params.config
        assert cfg.model.name == model
        for k, v in expect.items():
            assert getattr(cfg, k) == v, k
        assert (Channel.WIND in node.est.channels) == (model == "COMBINED")
        assert node.layout.size == (1 if model == "MARINER" else 5)
    finally:
        node.destroy_node()


def test_node_rejects_a_bad_model_name(rclpy_context):
    with pytest.raises(ValueError, match="not one of"):
        EstimatorNode(context=rclpy_context, parameter_overrides=[Parameter("model", value="WIND")])


def test_node_restarts_the_filter_when_the_clock_jumps_back(harness):
    harness.tick(0.0)
    harness.tick(5.0)
    harness.tick(0.0)  # > restart_threshold (1 s) behind: a new simulation run
    odoms = [e for e in harness.events if e[0] == "odom"]
    assert [round(e[1], 6) for e in odoms] == [0.0, 5.0, 0.0]
    assert harness.node.est.t == 0.0
    harness.tick(0.01)
    harness.settle(0.3)
    assert harness.diag[-1]["restarts"] == "1"


def test_tick_waits_for_a_due_measurement_that_arrives_after_it(harness):
    """DDS may deliver the tick of t_k before the measurement stamped t_k: the tick waits for it (determinism)."""
    cfg = lumped_config(seed=SEED)
    core = Estimator(cfg)
    R = np.eye(3) * 0.05**2
    rng = np.random.default_rng(3)
    ticks = [round(0.01 * k, 6) for k in range(16)]
    for t in ticks:
        late = t in (0.10,)  # published after its tick
        y = np.array([-1.0, -1.0, 0.52]) + rng.normal(0, 0.05, 3)
        due = abs(t / 0.05 - round(t / 0.05)) < 1e-9 and t != 0.15  # no measurement at 0.15: a timeout
        if due and not late:
            harness.pub_pose.publish(convert.pose_measurement_msg(t, y, R))
            harness.settle(0.02)
        if due:
            core.add_measurement(Channel.POSE, t, y)
        n = harness.n_odom()
        harness.pub_clock.publish(convert.clock_msg(t))
        if late:
            harness.settle(0.02)
            assert harness.n_odom() == n  # still waiting for the pose stamped t
            harness.pub_pose.publish(convert.pose_measurement_msg(t, y, R))
        harness.spin_until(lambda n=n: harness.n_odom() > n)
        core.step(t)
    last = [e for e in harness.events if e[0] == "odom"][-1]
    _, eta, nu, _ = convert.from_odometry(last[2])
    np.testing.assert_allclose(eta[:2], core.x[:2], atol=1e-9)
    np.testing.assert_allclose(nu, core.x[3:6], atol=1e-9)
    assert harness.node.est.counters["updates"] == core.counters["updates"] == 3
    for t in (0.16, 0.17, 0.18, 0.19, 0.2):  # no measurement is due (0.2 is not on the learned schedule)
        harness.tick(t)
    harness.settle(0.3)
    d = harness.diag[-1]
    assert d["sync_timeout_pose"] == "1"  # the tick of 0.15 waited in vain, once
    assert "sync_given_up_pose" not in d


def test_mariner_node_tracks_with_rudder_commands(rclpy_context):
    """Issue 3 item 6: the Mariner EKF (10.11) in the node, rudder on joint ``rudder`` of allocation/actuators."""
    from msv_estimator.config import mariner_config

    h = Harness(rclpy_context, [Parameter("model", value="MARINER"), Parameter("seed", value=3),
                                Parameter("diagnostics_period", value=0.5)])
    try:
        cfg = mariner_config(seed=3)
        core = Estimator(cfg)
        R = np.diag([3.87, 3.87, 0.32]) ** 2
        x = np.array(cfg.x0)
        for k in range(21):
            t = round(0.05 * k, 6)
            y = x[:3] + np.array([1.0, -2.0, 0.05])
            h.pub_pose.publish(convert.pose_measurement_msg(t, y, R))
            core.add_measurement(Channel.POSE, t, y)
            h.settle(0.01)
            h.tick(t)
            core.step(t)
            h.pub_u.publish(convert.actuators_msg(t, np.array([0.1]), convert.MARINER_ACTUATORS))
            core.set_input(np.array([0.1]), t)
            h.settle(0.01)
            x[0] += 0.05 * cfg.x0[3]
        _, eta, nu, _ = convert.from_odometry([e for e in h.events if e[0] == "odom"][-1][2])
        np.testing.assert_allclose(np.r_[eta[:2], nu], np.r_[core.x[:2], core.x[3:6]], atol=1e-9)
        h.settle(0.3)
        d = h.diag[-1]
        assert d["model"] == "mariner" and "rejected_actuators" not in d
        assert d["updates"] == "21"
    finally:
        h.close()


def test_tick_waits_for_the_command_that_drives_it(harness):
    """Lockstep: the sim steps after u(t_k-1); its /clock(t_k) may reach the estimator before that u does."""
    cfg = lumped_config(seed=SEED)
    core = Estimator(cfg)
    R = np.eye(3) * 0.05**2
    y0 = np.array([-1.0, -1.0, 0.52])
    harness.pub_pose.publish(convert.pose_measurement_msg(0.0, y0, R))
    core.add_measurement(Channel.POSE, 0.0, y0)
    harness.settle(0.05)
    harness.tick(0.0)
    core.step(0.0)
    for k, t in enumerate((0.01, 0.02, 0.03, 0.04)):
        u = np.array([20.0 + 5 * k, 0.1, -10.0, -0.1, 30.0])  # a different command each step
        t_prev = round(t - 0.01, 6)
        if k % 2 == 0:  # command first, then the tick (the usual order)
            harness.pub_u.publish(convert.actuators_msg(t_prev, u))
            harness.settle(0.02)
            harness.tick(t)
        else:  # the tick overtakes the command
            n = harness.n_odom()
            harness.pub_clock.publish(convert.clock_msg(t))
            harness.settle(0.02)
            assert harness.n_odom() == n  # waiting for u(t_prev)
            harness.pub_u.publish(convert.actuators_msg(t_prev, u))
            harness.spin_until(lambda n=n: harness.n_odom() > n)
        core.set_input(u, t_prev)
        core.step(t)
        _, eta, nu, _ = convert.from_odometry([e for e in harness.events if e[0] == "odom"][-1][2])
        np.testing.assert_allclose(nu, core.x[3:6], atol=1e-12)


def test_node_refuses_foreign_frames_and_impossible_covariances(harness):
    """A pose in another frame than map and one with a negative variance are refused with a named diagnostic;
    an all-zero covariance is accepted and counted; the filter goes on with the good ones."""
    R = np.eye(3) * 0.05**2
    harness.tick(0.0)
    odom_frame = convert.pose_measurement_msg(0.05, np.array([-1.0, -1.0, 0.5]), R, frame_id="odom")
    harness.pub_pose.publish(odom_frame)
    harness.pub_pose.publish(wire.encode_pose_measurement(0.05, np.array([-1.0, -1.0, 0.5]), R,
                                                          frame_id="base_link"))
    harness.pub_pose.publish(convert.pose_measurement_msg(0.05, np.array([-1.0, -1.0, 0.5]), np.diag([1, -1, 1.0])))
    harness.pub_pose.publish(convert.pose_measurement_msg(0.05, np.array([-1.0, -1.0, 0.5]), np.zeros((3, 3))))
    c = harness.node.diag.counters
    harness.spin_until(lambda: c.get("rejected_pose", 0) == 2 and c.get("bad_covariances", 0) == 1)
    harness.tick(0.05)
    harness.tick(0.10)
    harness.settle(0.3)
    d = harness.diag[-1]
    assert d["rejected_pose"] == "2" and d["bad_covariances"] == "1" and d["zero_covariances"] == "1"
    assert d["updates"] == "1"


def test_node_propagates_a_1e9_command_as_the_plant_applies_it(harness):
    """Shaft speeds of +-1e9 on allocation/actuators: saturated as in the plant, counted, the estimate finite."""
    harness.tick(0.0)
    u = np.array([1e9, 0.0, -1e9, 0.0, 1e9])
    harness.pub_u.publish(convert.actuators_msg(0.0, u))
    harness.spin_until(lambda: harness.node.est.counters["saturated_inputs"] == 1)
    for k in range(1, 11):
        harness.pub_u.publish(convert.actuators_msg(0.01 * k, u))
        harness.tick(0.01 * k)
    est = harness.node.est
    cs = CyberShip2()
    assert np.all(np.isfinite(est.x)) and est.counters["divergences"] == 0
    assert np.all(est.u_applied <= cs.u_max) and np.all(est.u_applied >= cs.u_min)
    assert est.u_applied[0] == pytest.approx(min(15.0 + 10 * 0.15, 33.0))  # 10 steps of the 15/s rate limit
    harness.settle(0.3)
    assert int(harness.diag[-1]["saturated_inputs"]) >= 10
