"""msv-container (ROS 2 composition): component lookup, argument parsing, several nodes spun by one thread,
and a raising callback named in the traceback. The full graph composed is checked in
``test/integration/test_dp_scenarios.py`` (same bag content as one process per node)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.node import Node

from msv_ros import convert as cv
from msv_ros import qos
from msv_ros.container import ComponentError, ComponentSpec, build_nodes, load_component, main, parse_node_arg
from msv_tools.launch import ScenarioError, container_command, load_scenario


def test_parse_node_arg():
    assert parse_node_arg("sim=msv-sim") == ComponentSpec("sim", "msv-sim", False)
    assert parse_node_arg("est=msv_estimator.node:EstimatorNode:sim_time") == \
        ComponentSpec("est", "msv_estimator.node:EstimatorNode", True)
    for bad in ("msv-sim", "=msv-sim", "sim="):
        with pytest.raises(ComponentError, match="NAME=COMPONENT"):
            parse_node_arg(bad)


def test_every_node_executable_is_a_registered_component():
    from msv_allocation.node import AllocationNode
    from msv_sim.node import SimNode

    assert load_component("msv-sim") is SimNode
    assert load_component("msv_allocation.node:AllocationNode") is AllocationNode
    for exe in ("msv-sim", "msv-estimator", "msv-controller", "msv-mpc", "msv-allocation", "msv-guidance",
                "msv-ais-bridge"):
        assert issubclass(load_component(exe), Node), exe


def test_unknown_component_is_a_clear_error(capsys):
    with pytest.raises(ComponentError, match="unknown component 'msv-nothing'.*msv-sim"):
        load_component("msv-nothing")
    with pytest.raises(ComponentError, match="not an rclpy Node class"):
        load_component("msv_ros.convert:MessageError")
    with pytest.raises(ComponentError, match="No module named"):
        load_component("no_such_module:Thing")
    assert main(["--node", "a=msv-nothing"]) == 2
    assert "unknown component" in capsys.readouterr().err
    assert main(["--list"]) == 0
    assert "msv_sim.node:SimNode" in capsys.readouterr().out


def test_launcher_builds_the_container_command():
    sc = load_scenario("dp_lumped")
    cmd = container_command(sc, ["--ros-args", "-r", "__ns:=/msv"])
    assert cmd[1:3] == ["-m", "msv_ros.container"]
    nodes = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--node"]
    assert nodes == ["msv_sim=msv-sim", "msv_estimator=msv-estimator:sim_time", "msv_guidance=msv-guidance:sim_time",
                     "msv_controller=msv-controller:sim_time", "msv_allocation=msv-allocation:sim_time"]
    assert cmd[-3:] == ["--ros-args", "-r", "__ns:=/msv"]
    assert container_command(sc, [], busy_poll=True)[3] == "--busy-poll"
    sc.nodes[0] = type(sc.nodes[0])("odd", ("/bin/true",), True, "")
    with pytest.raises(ScenarioError, match="no component known"):
        container_command(sc, [])


def test_components_are_renamed_and_get_their_own_sim_time(rclpy_context):
    from msv_guidance.node import GuidanceNode

    a, b = build_nodes([ComponentSpec("guide_a", "msv-guidance", False),
                        ComponentSpec("guide_b", "msv-guidance", True)], context=rclpy_context)
    try:
        assert isinstance(a, GuidanceNode) and (a.get_name(), b.get_name()) == ("guide_a", "guide_b")
        assert a.get_parameter("use_sim_time").value is False
        assert b.get_parameter("use_sim_time").value is True
    finally:
        a.destroy_node()
        b.destroy_node()


def test_sim_time_nodes_share_one_clock_subscription(rclpy_context):
    """share_clock_subscription: one /clock subscription for the container's sim-time nodes; every one of their
    clocks still follows /clock, a wall-time node is untouched, and use_sim_time := false still works."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from msv_ros.container import share_clock_subscription

    specs = [ComponentSpec("g_a", "msv-guidance", True), ComponentSpec("g_b", "msv-guidance", False),
             ComponentSpec("g_c", "msv-guidance", True), ComponentSpec("g_d", "msv-guidance", True)]
    nodes = build_nodes(specs, context=rclpy_context)
    talker = Node("clock_talker", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    try:
        def clock_subs() -> int:
            return sum(1 for n in nodes for s in n.subscriptions if s.topic_name == "/clock")

        assert clock_subs() == 3
        assert share_clock_subscription(nodes) == 2
        assert clock_subs() == 1
        pub = talker.create_publisher(type(cv.clock_msg(0.0)), "/clock", qos.CLOCK)
        for n in (*nodes, talker):
            ex.add_node(n)
        sim = [nodes[0], nodes[2], nodes[3]]
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        for t in (12.5, 13.25):
            pub.publish(cv.clock_msg(t))
            while (any(n.get_clock().now().nanoseconds != round(t * 1e9) for n in sim)
                   and time.monotonic() < deadline):
                ex.spin_once(timeout_sec=0.01)
            assert [n.get_clock().now().nanoseconds for n in sim] == [round(t * 1e9)] * 3
        assert nodes[1].get_clock().now().nanoseconds > 1e18  # system time (ns since 1970)
        nodes[3].set_parameters([Parameter("use_sim_time", value=False)])
        assert nodes[3].get_clock().now().nanoseconds > 1e18
        assert nodes[2].get_clock().now().nanoseconds == round(13.25 * 1e9)
    finally:
        ex.shutdown()
        for n in (*nodes, talker):
            n.destroy_node()


def test_spin_lean_serves_several_nodes_in_one_thread(rclpy_context):
    """A relay chain talker -> first -> second inside one spin: every message passes both nodes, in order."""
    from msv_ros.spin import spin_lean

    first, second = Node("first", context=rclpy_context), Node("second", context=rclpy_context)
    talker = Node("talker", context=rclpy_context)
    relay = first.create_publisher(type(cv.clock_msg(0.0)), "relayed", qos.COMMAND)
    first.create_subscription(type(cv.clock_msg(0.0)), "source", relay.publish, qos.COMMAND)
    got: list[float] = []
    second.create_subscription(type(cv.clock_msg(0.0)), "relayed",
                               lambda m: got.append(m.clock.sec + 1e-9 * m.clock.nanosec), qos.COMMAND)
    pub = talker.create_publisher(type(cv.clock_msg(0.0)), "source", qos.COMMAND)
    thread = threading.Thread(target=spin_lean, args=([first, second],), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while (pub.get_subscription_count() < 1 or relay.get_subscription_count() < 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        for k in range(50):
            pub.publish(cv.clock_msg(0.1 * k))
            time.sleep(0.005)  # within KEEP_LAST 10 of qos.COMMAND
        while len(got) < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        rclpy_context.try_shutdown()
        thread.join(5)
    assert not thread.is_alive()
    np.testing.assert_allclose(got, 0.1 * np.arange(50), atol=1e-9)
    for n in (first, second, talker):
        n.destroy_node()


def test_a_raising_callback_is_named_in_the_traceback(rclpy_context):
    from msv_ros.spin import spin_lean

    quiet, faulty = Node("quiet", context=rclpy_context), Node("faulty", context=rclpy_context)

    def boom(_msg: object) -> None:
        raise ZeroDivisionError("bad step")

    faulty.create_subscription(type(cv.clock_msg(0.0)), "tick", boom, qos.COMMAND)
    talker = Node("talker", context=rclpy_context)
    pub = talker.create_publisher(type(cv.clock_msg(0.0)), "tick", qos.COMMAND)
    caught: list[BaseException] = []

    def spin() -> None:
        try:
            spin_lean([quiet, faulty])
        except ZeroDivisionError as e:
            caught.append(e)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    pub.publish(cv.clock_msg(1.0))
    thread.join(10)
    assert caught, "the exception must leave spin_lean"
    assert any("node /faulty" in n and "/tick" in n for n in caught[0].__notes__)
    for n in (quiet, faulty, talker):
        n.destroy_node()


def test_busy_polling_needs_a_container(tmp_path):
    """One polling process per node would keep every core busy: refused before anything starts."""
    from msv_tools.launch import launch_scenario

    with pytest.raises(ScenarioError, match="busy polling needs the nodes composed"):
        launch_scenario("dp_lumped", busy_poll=True, compose=False, log_dir=tmp_path, record=False)
