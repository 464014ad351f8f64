"""Honest parameters, per node: each node declares exactly the parameters the launcher checks
(msv_tools.node_parameters), every one with a description (and a range where it has one), and a parameter the
node uses only at start is refused when set while it runs, with the reason, through the node's parameter
services (what ``ros2 param set`` calls)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from msv_ros.container import load_component
from msv_ros.params import ROS_BUILTIN_PARAMETERS, parameter_names
from msv_tools.node_parameters import node_parameter_sets

# component -> (a parameter fixed while running and a new value, a parameter that may change and a new value)
CASES: dict[str, tuple[tuple[str, Any], tuple[str, Any] | None]] = {
    "msv-sim": (("wind_speed", 5.0), None),
    "msv-estimator": (("n_iekf", 3), None),
    "msv-guidance": (("duration", 40.0), None),  # no fixed parameter: duration is accepted (republished)
    "msv-controller": (("vessel", "mariner"), ("poles_x", [-0.3, -0.3])),
    "msv-allocation": (("diagnostics_period", 2.0), ("sync_timeout", 0.1)),
    "msv-mpc": (("mpc.N", 10), ("sync_timeout", 0.5)),
    "msv-ais-bridge": (("radar_range", 900.0), None),
}
DYNAMIC_ONLY = {"msv-guidance"}


def _value(v: Any) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
    if isinstance(v, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    if isinstance(v, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(x) for x in v])


class Client:
    """A test node calling another node's parameter services."""

    def __init__(self, ctx: Any, target: Node) -> None:
        self.node = Node("param_client", context=ctx)
        self.exec = SingleThreadedExecutor(context=ctx)
        self.exec.add_node(self.node)
        self.exec.add_node(target)
        self.fqn = target.get_fully_qualified_name()

    def call(self, srv: Any, name: str, request: Any) -> Any:
        client = self.node.create_client(srv, f"{self.fqn}/{name}")
        deadline = time.monotonic() + 10.0
        while not client.service_is_ready():
            assert time.monotonic() < deadline, f"{self.fqn}/{name} not available"
            self.exec.spin_once(timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            assert time.monotonic() < deadline, f"{self.fqn}/{name}: no answer"
            self.exec.spin_once(timeout_sec=0.05)
        self.node.destroy_client(client)
        return future.result()

    def set(self, name: str, value: Any) -> tuple[bool, str]:
        req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=_value(value))])
        r = self.call(SetParameters, "set_parameters", req).results[0]
        return r.successful, r.reason

    def describe(self, names: list[str]) -> list[Any]:
        return list(self.call(DescribeParameters, "describe_parameters",
                              DescribeParameters.Request(names=names)).descriptors)

    def close(self) -> None:
        self.exec.shutdown()
        self.node.destroy_node()


@pytest.fixture(params=sorted(CASES))
def built(request: pytest.FixtureRequest, rclpy_context: Any) -> Iterator[tuple[str, Node, Client]]:
    component = request.param
    node = load_component(component)(context=rclpy_context)
    client = Client(rclpy_context, node)
    try:
        yield component, node, client
    finally:
        client.close()
        node.destroy_node()


def test_node_declares_what_the_launcher_checks_described_and_fixed(built: tuple[str, Node, Client]) -> None:
    component, node, client = built
    sets = node_parameter_sets(component, {})
    assert sets is not None
    expected = set(parameter_names(sets))
    declared = set(node._parameters) - set(ROS_BUILTIN_PARAMETERS)
    assert declared == expected, (sorted(declared - expected), sorted(expected - declared))
    # every parameter described (ros2 param describe), through the service
    names = sorted(expected)
    for name, d in zip(names, client.describe(names), strict=True):
        assert d.name == name and d.description.strip() and d.description != name, name
    (fixed, fixed_value), dynamic = CASES[component]
    before = node.get_parameter(fixed).value
    ok, reason = client.set(fixed, fixed_value)
    if component in DYNAMIC_ONLY:
        assert ok, reason
    else:
        # (the estimator's own refusal of every change answers first: "estimator parameters are fixed ...")
        assert not ok and "fixed while" in reason and "restart the node" in reason, reason
        assert node.get_parameter(fixed).value == before  # nothing changed
        (d,) = client.describe([fixed])
        assert "fixed while running" in d.description and "fixed while the node runs" in d.additional_constraints
    if dynamic is not None:
        ok, reason = client.set(*dynamic)
        assert ok, reason


def test_ranges_in_the_descriptors(rclpy_context: Any) -> None:
    node = load_component("msv-sim")(context=rclpy_context)
    client = Client(rclpy_context, node)
    try:
        dt, seed = client.describe(["dt", "seed"])
        assert dt.floating_point_range[0].from_value == 0.0 and dt.floating_point_range[0].to_value > 1e300
        assert seed.integer_range[0].from_value == 0
        assert "in [0, inf]" in dt.additional_constraints
    finally:
        client.close()
        node.destroy_node()
