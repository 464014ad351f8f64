"""msv_mpc node: one rudder command per odometry with the same stamp, solves every t_hor/N, bad input."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from node_harness import NodeHarness, diag_values
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from msv_controller.mpc_node import MPCNode
from msv_ros import convert, qos
from msv_ros.convert import MARINER_ACTUATORS

U0 = 7.7175


class Harness(NodeHarness):
    """The MPC node plus a peer playing simulator clock, estimator and guidance."""

    def __init__(self, context, overrides=None):
        base = [Parameter("mpc.k_max", value=1), Parameter("mpc.terminal_collision_stages", value=0)]
        node = MPCNode(context=context, namespace="/msv", parameter_overrides=base + (overrides or []))
        super().__init__(context, node)
        self.pub_odom = self.peer.create_publisher(Odometry, "estimator/odometry", qos.COMMAND)
        self.pub_path = self.peer.create_publisher(Path, "guidance/path", qos.LATCHED)
        self.pub_clock = self.peer.create_publisher(Clock, "/clock", qos.CLOCK)
        self.u: list[JointState] = []
        self.pred: list[Path] = []
        self.diag: list[DiagnosticArray] = []
        self.peer.create_subscription(JointState, "allocation/actuators", self.u.append, qos.COMMAND)
        self.peer.create_subscription(Path, "controller/prediction", self.pred.append, qos.COMMAND)
        self.peer.create_subscription(DiagnosticArray, "msv_mpc/diagnostics", self.diag.append, qos.COMMAND)
        self.spin_until(lambda: self.pub_odom.get_subscription_count() > 0
                        and self.pub_path.get_subscription_count() > 0 and self.node.pub_u.get_subscription_count() > 0)

    def send_path(self, wps):
        self.pub_path.publish(convert.path_msg(0.0, np.asarray(wps, float)))
        self.spin_until(lambda: self.node.mpc.path is not None)

    def send_odom(self, t, x, raw_nan=False):
        msg = convert.odometry_msg(t, x[:3], x[3:])
        if raw_nan:
            msg.pose.pose.position.x = float("nan")
        return self.publish_and_wait(self.pub_odom, msg, self.u)



@pytest.fixture
def harness(rclpy_context):
    h = Harness(rclpy_context)
    yield h
    h.close()


def test_answers_each_odometry_with_its_stamp_and_solves_every_mpc_step(harness) -> None:
    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    x = np.array([0.0, 40.0, 0.0, U0, 0.0, 0.0])  # 40 m east of a northbound path
    dt = harness.node.dt_mpc
    stamps = [0.0, 0.1, 0.2, dt, dt + 0.1]
    for t in stamps:
        m = harness.send_odom(t, x)
        assert convert.from_stamp(m.header.stamp) == pytest.approx(t, abs=1e-9)
        assert list(m.name) == ["rudder"]
    assert harness.node.diag.counters["solves"] == 2  # at t = 0 and t = t_hor / N
    # the plan turns to port (positive delta, Tab. 10.1 sign) towards the path, interpolated (6.69)
    _, u = convert.from_actuators(harness.u[-1], MARINER_ACTUATORS)
    assert u[0] > 0.0
    r = harness.node.mpc.last_result
    assert u[0] == pytest.approx(r.command(dt + 0.1)[0])
    harness.spin_until(lambda: len(harness.pred) >= 2 and len(harness.diag) >= 2)
    assert len(harness.pred[-1].poses) == harness.node.mpc.cfg.N + 1
    vals = diag_values(harness.diag[-1])
    assert vals["status"] == "optimal" and vals["fallback_used"] in (0.0, "False", False)


def test_nan_odometry_is_answered_and_reported(harness) -> None:
    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    x = np.array([0.0, 0.0, 0.0, U0, 0.0, 0.0])
    harness.send_odom(0.0, x)
    m = harness.send_odom(0.1, x, raw_nan=True)  # rejected, still answered with the current plan
    assert convert.from_stamp(m.header.stamp) == pytest.approx(0.1)
    assert harness.node.diag.counters["rejected_odometry"] == 1
    _, u = convert.from_actuators(m, MARINER_ACTUATORS)
    assert np.isfinite(u[0])


def test_without_path_holds_rudder_with_diagnostic(harness) -> None:
    m = harness.send_odom(0.0, np.array([0.0, 0.0, 0.0, U0, 0.0, 0.0]))
    _, u = convert.from_actuators(m, MARINER_ACTUATORS)
    assert u[0] == 0.0
    assert harness.node.mpc.last_result.status.value == "invalid_input"
    assert harness.node.diag.counters["fallbacks"] == 1


def test_clock_answered_without_estimator(harness) -> None:
    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    n = len(harness.u)
    harness.pub_clock.publish(convert.clock_msg(3.0))
    harness.spin_until(lambda: len(harness.u) > n)
    assert convert.from_stamp(harness.u[-1].header.stamp) == pytest.approx(3.0)
    assert harness.node.diag.counters["sync_timeout_odometry"] == 1


def test_invalid_parameter_rejected(rclpy_context) -> None:
    with pytest.raises(ValueError, match="sigma"):
        MPCNode(context=rclpy_context, parameter_overrides=[Parameter("mpc.sigma", value=3.0)])


def test_tick_then_odometry_answered_once(harness) -> None:
    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    x = np.array([0.0, 0.0, 0.0, U0, 0.0, 0.0])
    harness.pub_clock.publish(convert.clock_msg(0.5))
    harness.spin_until(lambda: harness.node._sync.held is not None)
    m = harness.send_odom(0.5, x)  # the estimator's odometry of the same tick
    assert convert.from_stamp(m.header.stamp) == pytest.approx(0.5)
    end = time.monotonic() + 0.6  # longer than sync_timeout: no second answer for t = 0.5
    while time.monotonic() < end:
        harness.ex.spin_once(timeout_sec=0.05)
    assert sum(convert.from_stamp(u.header.stamp) == pytest.approx(0.5) for u in harness.u) == 1
    assert "sync_timeout_odometry" not in harness.node.diag.counters


def test_obstacle_delay_uses_the_newest_report_old_enough(rclpy_context) -> None:
    """obstacle_delay: a solve at t sees per target its newest report stamped <= t - delay (lockstep
    reproducibility: independent of when the bridge's last snapshot arrived)."""
    from msv_ais_bridge.msg import marker_array
    from msv_model.obstacles import Obstacle

    h = Harness(rclpy_context, [Parameter("obstacle_delay", value=2.0)])
    try:
        seen: list[list] = []
        real_step = h.node.mpc.step
        h.node.mpc.step = lambda t, x, obs=(), **kw: (seen.append(list(obs)), real_step(t, x, obs, **kw))[1]
        hull = np.array([[10.0, 0.0], [-10.0, 4.0], [-10.0, -4.0]])

        def ob(mmsi, t_report, north):
            return Obstacle(mmsi=mmsi, t_report=t_report, position=np.array([north, 300.0]), heading=0.0, sog=0.0,
                            course=0.0, polygon=hull, name="")

        for t_r in (5.0, 6.0, 7.0):  # three snapshots; MMSI 2 is first reported at 7 s
            h.node.on_obstacles(marker_array([ob(1, t_r, 100.0 + t_r)] + ([ob(2, 7.0, 0.0)] if t_r == 7.0 else []),
                                             [], t_r))
        h.node.on_obstacles(marker_array([ob(1, 7.0, 107.0)], [], 7.0))  # a republished snapshot: no duplicate
        h.send_path([[0.0, 0.0], [5000.0, 0.0]])
        h.send_odom(8.0, np.array([0.0, 0.0, 0.0, U0, 0.0, 0.0]))
        assert [(o.mmsi, o.t_report, o.position[0]) for o in seen[-1]] == [(1, 6.0, 106.0)]  # 2 s old; 2 too new
        assert [o.t_report for o in h.node.obstacles._history[1]] == [5.0, 6.0, 7.0]
    finally:
        h.close()


def test_resent_step_is_answered_again(harness) -> None:
    """Lockstep: the simulator re-sends a step whose answer it missed (e.g. before DDS matched it); the estimator
    republishes that odometry and the MPC must answer it again, with the same command."""
    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    x = np.array([0.0, 20.0, 0.0, U0, 0.0, 0.0])
    first = harness.send_odom(0.0, x)
    again = harness.send_odom(0.0, x)  # times out without a second answer
    assert convert.from_stamp(again.header.stamp) == 0.0 and list(again.position) == list(first.position)
    assert len(harness.u) == 2


def test_background_solve_does_not_block_the_answers(rclpy_context) -> None:
    """solve_in_background (real time): the odometry of an MPC time is answered while its OCP is still being
    solved (from the current plan), the new plan takes over once the solve ends, continuously (its first input
    is the old plan's value at t_i), and a path that comes during the solve is set after it."""
    h = Harness(rclpy_context, [Parameter("solve_in_background", value=True)])
    gate, started = threading.Event(), threading.Event()
    try:
        h.send_path([[0.0, 0.0], [5000.0, 0.0]])
        real_step = h.node.mpc.step

        def held_step(*args, **kwargs):  # the solve waits until the test lets it go
            started.set()
            gate.wait(30.0)
            return real_step(*args, **kwargs)

        h.node.mpc.step = held_step
        x = np.array([0.0, 40.0, 0.0, U0, 0.0, 0.0])  # 40 m east of a northbound path
        m = h.send_odom(0.0, x)  # an MPC time: the solve starts in the worker ...
        h.spin_until(started.is_set)
        assert convert.from_stamp(m.header.stamp) == 0.0  # ... and the step is answered meanwhile
        assert convert.from_actuators(m, MARINER_ACTUATORS)[1][0] == 0.0  # no plan yet: rudder amidships
        m = h.send_odom(0.05, x)
        assert convert.from_stamp(m.header.stamp) == pytest.approx(0.05)
        h.pub_path.publish(convert.path_msg(0.0, np.array([[0.0, 0.0], [4000.0, 0.0], [4000.0, 3000.0]])))
        h.spin_until(lambda: h.node._path_pending is not None)
        assert len(h.node.mpc.path.waypoints) == 2  # not while the worker uses the path
        assert "solves" not in h.node.diag.counters
        gate.set()
        h.spin_until(lambda: h.node.mpc.last_result is not None)
        r = h.node.mpc.last_result
        assert r.command(0.0)[0] == 0.0  # (6.73): the new plan starts from the input that was applied
        m = h.send_odom(0.1, x)  # collects the solve: reported, prediction published, the new path set
        assert h.node.diag.counters["solves"] == 1
        assert convert.from_actuators(m, MARINER_ACTUATORS)[1][0] == pytest.approx(r.command(0.1)[0])
        assert r.command(0.1)[0] > 0.0  # turning to port, towards the path
        h.spin_until(lambda: len(h.pred) >= 1)
        assert len(h.node.mpc.path.waypoints) == 3
        h.send_odom(0.15, x)  # a new path: solved again at once
        h.spin_until(lambda: h.node._inflight is None and h.node.mpc.last_result is not r)
    finally:
        gate.set()
        h.close()


def test_culling_markers_per_solve_while_subscribed(harness) -> None:
    """controller/culling: one MarkerArray per solve, stamped with the MPC time, whose faces per rule are the
    solve's culling counts (diagnostics culled_*); nothing is built while nobody subscribes."""
    from visualization_msgs.msg import MarkerArray

    from msv_ais_bridge.msg import marker_array
    from msv_controller.culling_msg import culling_view_from_markers
    from msv_model.obstacles import Obstacle

    harness.send_path([[0.0, 0.0], [5000.0, 0.0]])
    box = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])
    ship = Obstacle(mmsi=7, t_report=0.0, position=np.array([250.0, 60.0]), heading=0.0, sog=0.0, course=0.0,
                    polygon=box, name="")
    harness.node.on_obstacles(marker_array([ship], [], 0.0))
    x = np.array([0.0, 0.0, 0.0, U0, 0.0, 0.0])
    harness.send_odom(0.0, x)  # a solve with no subscriber: no view
    assert harness.node.diag.counters["solves"] == 1
    got: list[MarkerArray] = []
    harness.peer.create_subscription(MarkerArray, "controller/culling", got.append, qos.COMMAND)
    harness.spin_until(lambda: harness.node.pub_cull.get_subscription_count() > 0)
    harness.node._cull_subscribed._next = 0.0  # ask the middleware again now (it caches the answer for 0.2 s)
    dt = harness.node.dt_mpc
    harness.send_odom(dt, x)
    harness.spin_until(lambda: len(got) >= 1)
    assert len(got) == 1  # the solve at t = 0 built none
    view = culling_view_from_markers(got[0])
    assert view.t == pytest.approx(dt, abs=1e-9)
    r = harness.node.mpc.last_result
    c = view.counts()
    assert c["kept_obstacle_faces"] == r.n_dual_mu_after > 0
    for rule in ("frustum", "occlusion", "backface_obstacle", "backface_vessel"):
        assert c[rule] == r.culled_by[rule]
    assert view.reference_points.shape == (harness.node.mpc.cfg.N + 1, 2)
    assert view.radar_range == harness.node.mpc.cfg.radar_range
