"""The node helpers of msv_ros: parameters from dataclasses (params), diagnostics rate limit (diagnostics),
finite checks (checks), the lean spinner (spin), matched-publisher reports and Subscribed (graph)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from msv_ros import convert as cv
from msv_ros import qos
from msv_ros.checks import require_finite
from msv_ros.convert import MessageError
from msv_ros.diagnostics import Diagnostics
from msv_ros.params import declare_dataclass_parameters


class Model(enum.Enum):
    LUMPED = enum.auto()
    WIND = enum.auto()


@dataclass(frozen=True)
class Wind:
    speed: float = 2.0
    direction: float = -math.pi / 2


@dataclass(frozen=True)
class Cfg:
    dt: float = 0.01
    n_iter: int = 2
    model: Model = Model.LUMPED
    gate: bool = True
    r0: list[float] = field(default_factory=lambda: [0.1, 0.2])
    wind: Wind = field(default_factory=Wind)


def _validate(cfg: Cfg) -> None:
    if cfg.dt <= 0:
        raise ValueError(f"dt must be > 0, got {cfg.dt}")


def _spin_until(spinner, done, what: str, step: float = 0.5, timeout: float = 20.0) -> None:
    """Wake the LeanSpinner (at most ``step`` s each) until ``done()``; AssertionError naming ``what`` after
    ``timeout`` s."""
    import time

    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, what
        spinner.spin_once(step)


def test_parameters_defaults_overrides_and_validation(rclpy_context):
    overrides = [Parameter("dt", value=1), Parameter("model", value="WIND"), Parameter("wind.speed", value=3)]
    node = Node("p", context=rclpy_context, parameter_overrides=overrides)
    try:
        b = declare_dataclass_parameters(node, Cfg(), validate=_validate)
        assert b.config == Cfg(dt=1.0, model=Model.WIND, wind=Wind(speed=3.0))
        assert isinstance(b.config.dt, float)
        # rejected sets leave the config unchanged and say why
        r = node.set_parameters([Parameter("dt", value=-1.0)])[0]
        assert not r.successful and "dt must be > 0" in r.reason
        r = node.set_parameters([Parameter("model", value="MPC")])[0]
        assert not r.successful and "not one of ['LUMPED', 'WIND']" in r.reason
        r = node.set_parameters([Parameter("r0", value=[1.0, math.nan])])[0]
        assert not r.successful and "non-finite" in r.reason
        assert b.config.dt == 1.0 and b.config.model is Model.WIND
        # accepted set updates the config
        assert node.set_parameters([Parameter("wind.direction", value=0.5)])[0].successful
        assert b.config.wind.direction == 0.5
    finally:
        node.destroy_node()


def test_parameters_bad_override_fails_at_start(rclpy_context):
    node = Node("p2", context=rclpy_context, parameter_overrides=[Parameter("dt", value=-0.5)])
    try:
        with pytest.raises(ValueError, match="dt must be > 0"):
            declare_dataclass_parameters(node, Cfg(), validate=_validate)
    finally:
        node.destroy_node()


def test_diagnostics_rate_limited_in_node_time(rclpy_context):
    node = Node("diag_test", context=rclpy_context, namespace="/msv")
    listener = Node("listener", context=rclpy_context)
    got: list[DiagnosticArray] = []
    listener.create_subscription(DiagnosticArray, "/msv/diag_test/diagnostics", got.append, qos.COMMAND)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(listener)
    try:
        d = Diagnostics(node, period=1.0)
        published = []
        for k in range(301):  # 3 s at 100 Hz
            t = 0.01 * k
            d.count("ticks")
            if k == 150:
                d.problem("rejected_pose", "NaN in pose")
            published.append(d.update(t))
        assert sum(published) == 4  # t = 0, 1, 2, 3
        for _ in range(100):
            ex.spin_once(timeout_sec=0.05)
            if len(got) == 4:
                break
        assert len(got) == 4
        readings = [cv.from_diagnostics(m)[0] for m in got]
        assert [r.t for r in readings] == pytest.approx([0.0, 1.0, 2.0, 3.0])
        assert readings[-1].values["ticks"] == 301.0
        assert readings[2].level is cv.Level.WARN and "NaN in pose" in readings[2].message
        assert readings[3].level is cv.Level.OK  # level resets after publication
    finally:
        ex.shutdown()
        listener.destroy_node()
        node.destroy_node()


def test_require_finite():
    np.testing.assert_array_equal(require_finite("x", [1, 2], shape=(2,)), [1.0, 2.0])
    with pytest.raises(MessageError, match="x: non-finite"):
        require_finite("x", [1.0, math.inf])
    with pytest.raises(MessageError, match=r"expected shape \(3,\)"):
        require_finite("x", [1.0], shape=(3,))


def test_spin_lean_serves_subscriptions_timers_and_sim_time(rclpy_context):
    import threading
    import time

    from nav_msgs.msg import Odometry
    from rclpy.clock import Clock, ClockType
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock as ClockMsg

    from msv_ros.spin import spin_lean

    lean = Node("lean", context=rclpy_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    talker = Node("talker", context=rclpy_context)
    got, infos, steady_ticks, sim_ticks = [], [], [], []
    # A history deep enough for the whole burst: the test is about spin_lean serving every message it is
    # given, not about KEEP_LAST 10 (qos.COMMAND) dropping the oldest when this thread lags under CI load.
    burst = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=200)
    lean.create_subscription(Odometry, "odom", lambda m: got.append(cv.from_odometry(m)[0]), burst)
    lean.create_subscription(Odometry, "odom", lambda m, info: infos.append(info), burst)
    lean.create_timer(0.05, lambda: steady_ticks.append(1), clock=Clock(clock_type=ClockType.STEADY_TIME))
    lean.create_timer(0.1, lambda: sim_ticks.append(lean.get_clock().now().nanoseconds * 1e-9))  # sim time
    pub = talker.create_publisher(Odometry, "odom", burst)
    clock_pub = talker.create_publisher(ClockMsg, "/clock", qos.CLOCK)
    thread = threading.Thread(target=spin_lean, args=(lean,), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while (pub.get_subscription_count() < 2 or clock_pub.get_subscription_count() < 1) \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        for k in range(101):  # 0 .. 1 s of simulated time
            clock_pub.publish(cv.clock_msg(0.01 * k))
            pub.publish(cv.odometry_msg(0.01 * k, np.zeros(3), np.zeros(3)))
            time.sleep(0.002)
        while len(got) < 101 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
    finally:
        rclpy_context.try_shutdown()
        thread.join(5)
    assert not thread.is_alive()  # returns on shutdown
    assert got == pytest.approx([0.01 * k for k in range(101)])  # every message, in order
    assert len(infos) == 101 and "received_timestamp" in infos[0]
    assert len(steady_ticks) >= 3
    assert 8 <= len(sim_ticks) <= 11 and all(t <= 1.0 + 1e-9 for t in sim_ticks)  # 0.1 s timer on sim time
    lean.destroy_node()
    talker.destroy_node()


def test_spinner_of_several_nodes_serves_a_chain_among_them_in_one_wake_up(rclpy_context):
    """A container's lockstep step is a chain of messages among its own nodes: the spinner of several nodes
    sweeps, so one wake-up serves it to the end (what :func:`defer` relies on)."""

    from std_msgs.msg import Int32

    from msv_ros.spin import LeanSpinner

    first, second, talker = (Node(n, context=rclpy_context) for n in ("first", "second", "talker"))
    to_b = first.create_publisher(Int32, "b", qos.COMMAND)
    to_c = second.create_publisher(Int32, "c", qos.COMMAND)
    ends: list[int] = []
    got_a: list[int] = []

    def on_a(m: Int32) -> None:
        got_a.append(m.data)
        to_b.publish(Int32(data=m.data + 1))

    first.create_subscription(Int32, "a", on_a, qos.COMMAND)
    first.create_subscription(Int32, "c", lambda m: ends.append(m.data), qos.COMMAND)  # before "b" in the order
    second.create_subscription(Int32, "b", lambda m: to_c.publish(Int32(data=m.data + 1)), qos.COMMAND)
    start = talker.create_publisher(Int32, "a", qos.COMMAND)
    spinner = LeanSpinner([first, second])
    try:
        pubs = (start, to_b, to_c)
        _spin_until(spinner, lambda: min(p.get_subscription_count() for p in pubs) >= 1, "no match", 0.01)
        spinner.spin_once(0.0)  # anything pending from the start-up
        start.publish(Int32(data=1))
        _spin_until(spinner, lambda: bool(got_a), "first hop not served")
        assert ends == [3]  # the wake-up that served the first hop served the whole chain
    finally:
        spinner.close()


def test_deferred_calls_run_after_the_chain_they_were_queued_in(rclpy_context):
    """defer(): at once without a LeanSpinner; under one, at the end of the wake-up, after the messages its
    callbacks published to the process's own nodes (the container's chain), in order, and at close()."""

    from std_msgs.msg import Int32

    from msv_ros.spin import LeanSpinner, defer

    first, second, talker = (Node(n, context=rclpy_context) for n in ("first_d", "second_d", "talker_d"))
    events: list[str] = []
    defer(first, events.append, "at once")  # not spun by a LeanSpinner yet
    assert events == ["at once"]
    events.clear()
    to_b = first.create_publisher(Int32, "b_d", qos.COMMAND)

    def on_a(m: Int32) -> None:
        events.append(f"a{m.data}")
        to_b.publish(Int32(data=m.data))
        defer(first, events.append, f"deferred a{m.data}")
        defer(first, lambda: defer(second, events.append, "queued by a deferred call"))

    first.create_subscription(Int32, "a_d", on_a, qos.COMMAND)
    second.create_subscription(Int32, "b_d", lambda m: events.append(f"b{m.data}"), qos.COMMAND)
    start = talker.create_publisher(Int32, "a_d", qos.COMMAND)
    spinner = LeanSpinner([first, second])
    try:
        _spin_until(spinner, lambda: min(start.get_subscription_count(), to_b.get_subscription_count()) >= 1,
                    "no match", 0.01)
        spinner.spin_once(0.0)
        start.publish(Int32(data=1))
        _spin_until(spinner, lambda: bool(events), "not served")
        assert events == ["a1", "b1", "deferred a1", "queued by a deferred call"]
        events.clear()
        defer(second, events.append, "left for close")
    finally:
        spinner.close()
    assert events == ["left for close"]
    defer(second, events.append, "after close")  # the spinner is gone: at once again
    assert events[-1] == "after close"


def test_the_spinners_other_executor_never_takes_a_message(rclpy_context):
    """The executor that serves parameter services every other_period leaves subscriptions (and timers) to the
    spinner: a message pending at its turn is served by the spinner, with its error notes and in its order."""
    import time

    from std_msgs.msg import Int32

    from msv_ros.spin import LeanSpinner

    node, talker = Node("served", context=rclpy_context), Node("talker_o", context=rclpy_context)
    got: list[int] = []
    node.create_subscription(Int32, "o", lambda m: got.append(m.data), qos.COMMAND)
    pub = talker.create_publisher(Int32, "o", qos.COMMAND)
    spinner = LeanSpinner(node)
    try:
        _spin_until(spinner, lambda: pub.get_subscription_count() >= 1, "no match", 0.01)
        pub.publish(Int32(data=5))
        time.sleep(0.3)  # delivered by now
        spinner._fallback.spin_once(timeout_sec=0.2)
        assert got == []  # not the other executor's
        _spin_until(spinner, lambda: bool(got), "not served")
        assert got == [5]
    finally:
        spinner.close()
        node.destroy_node()
        talker.destroy_node()


def test_match_reporter_reports_matched_publishers(rclpy_context):
    """A node's subscriptions' matched-publisher counts, latched on launcher/matched whenever they change; the
    lowest count where several subscriptions share a topic."""
    import time

    from diagnostic_msgs.msg import DiagnosticStatus
    from nav_msgs.msg import Odometry

    from msv_ros.graph import MATCH_TOPIC, MatchReporter

    node = Node("reporting", context=rclpy_context)
    node.create_subscription(Odometry, "odom", lambda m: None, qos.COMMAND)
    node.create_subscription(Odometry, "odom", lambda m: None, qos.COMMAND)
    node.create_subscription(Odometry, "other", lambda m: None, qos.COMMAND)
    got: list[dict[str, int]] = []
    launcher = Node("launcher_side", context=rclpy_context)
    launcher.create_subscription(DiagnosticStatus, MATCH_TOPIC,
                                 lambda m: got.append({kv.key: int(kv.value) for kv in m.values}), qos.LATCHED)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    ex.add_node(launcher)
    reporter = MatchReporter(node, period=0.05)
    assert reporter.counts() == {"/odom": 0, "/other": 0}
    talker = Node("talker", context=rclpy_context)
    pub = talker.create_publisher(Odometry, "odom", qos.COMMAND)
    deadline = time.monotonic() + 20
    while (not got or got[-1].get("/odom") != 1) and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    assert got[0] == {"/odom": 0, "/other": 0}  # the first report, latched for a launcher that joins late
    assert got[-1] == {"/odom": 1, "/other": 0}  # both /odom subscriptions matched the talker
    assert pub.get_subscription_count() == 2
    ex.shutdown()
    for n in (node, launcher, talker):
        n.destroy_node()


def test_subscribed_asks_the_middleware_at_most_once_per_period(monkeypatch):
    """Subscribed.wanted() queries get_subscription_count only when its period has passed: a subscriber that
    appears is seen at the next query, one that leaves likewise; the publishers are asked in order, any one
    with a subscriber is enough."""
    from msv_ros import graph

    class Pub:
        def __init__(self) -> None:
            self.count, self.asked = 0, 0

        def get_subscription_count(self) -> int:
            self.asked += 1
            return self.count

    now = [100.0]
    monkeypatch.setattr(graph.time, "monotonic", lambda: now[0])
    a, b = Pub(), Pub()
    s = graph.Subscribed(a, b, period=0.25)
    assert not s.wanted() and (a.asked, b.asked) == (1, 1)
    b.count = 1
    now[0] += 0.125
    assert not s.wanted() and (a.asked, b.asked) == (1, 1)  # within the period: the last answer
    now[0] += 0.125
    assert s.wanted() and (a.asked, b.asked) == (2, 2)
    b.count = 0
    now[0] += 0.375
    assert not s.wanted()
