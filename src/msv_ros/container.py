"""``msv-container``: several nodes in one process (ROS 2 composition), in place of rclcpp_components'
``component_container``.

Each node keeps its own name, parameters, topics and diagnostics; the nodes still talk over DDS topics (one
participant, so Fast DDS delivers between them in-process, without the transport and without waking another
process), and they are spun by one thread (:func:`msv_ros.spin.spin_lean`), in the order given. For a
serial loop such as the lockstep step sim -> estimator -> controller -> allocation -> sim this removes the
process-to-process hops that dominate its wall time (docs/BENCHMARKS.md, DP node graph); the sim-time nodes
also share one ``/clock`` subscription (:func:`share_clock_subscription`). The price is the
isolation of processes: a node that raises takes the container down (the traceback names the node), and the
nodes share one core.

Usage (``msv-launch SCENARIO --compose`` builds this command)::

    msv-container --node msv_sim=msv-sim --node msv_estimator=msv-estimator:sim_time ... \\
        --ros-args -r __ns:=/msv --params-file params.yaml

``--busy-poll`` makes the spin thread poll instead of sleeping between messages (lower real-time latency for
one core kept busy; :func:`msv_ros.spin.spin_lean`).

``--node NAME=COMPONENT[:sim_time]``: ``COMPONENT`` is an executable name registered in the entry-point group
``msv_gnc.components`` (pyproject.toml) or ``package.module:Class``; ``sim_time`` sets ``use_sim_time`` for
that node. The arguments after ``--ros-args`` are the process's global ROS arguments (namespace, parameter
files); every node is additionally renamed to ``NAME`` with its own ``-r __node:=NAME``.

The container exits when its context shuts down (Ctrl-C, SIGTERM) or when a node that owns the run (the
simulator: a node with an ``on_done`` hook and an ``exit_code``) has finished; its exit code is that node's.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

import rclpy
from rclpy.clock import ROSClock
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.time_source import TimeSource

from msv_ros import dds
from msv_ros.graph import MatchReporter
from msv_ros.spin import RCLError, spin_lean

GROUP = "msv_gnc.components"


class ComponentError(ValueError):
    """A ``--node`` argument that names no loadable node class."""


@dataclass(frozen=True)
class ComponentSpec:
    name: str
    component: str
    use_sim_time: bool = False


def parse_node_arg(text: str) -> ComponentSpec:
    """``NAME=COMPONENT[:sim_time]`` -> :class:`ComponentSpec`."""
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise ComponentError(f"--node {text!r}: expected NAME=COMPONENT[:sim_time]")
    sim_time = rest.endswith(":sim_time")
    component = rest[: -len(":sim_time")] if sim_time else rest
    return ComponentSpec(name, component, sim_time)


def registered_components() -> dict[str, str]:
    """``{executable name: "module:Class"}`` of the entry-point group :data:`GROUP`."""
    return {ep.name: ep.value for ep in entry_points(group=GROUP)}


def load_component(component: str) -> type[Node]:
    """The node class of ``component``: a registered executable name or ``package.module:Class``."""
    target = registered_components().get(component, component)
    module, sep, attr = target.partition(":")
    if not sep:
        known = ", ".join(sorted(registered_components())) or "none registered"
        raise ComponentError(f"unknown component {component!r} (registered: {known}; or give package.module:Class)")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ComponentError(f"component {component!r} ({target}): {e}") from None
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ComponentError(f"component {component!r} ({target}) is not an rclpy Node class")
    return cls


def build_nodes(specs: Sequence[ComponentSpec], **node_kwargs: Any) -> list[Node]:
    """One node per spec, renamed to its ``name``, each with its :class:`MatchReporter` (the launcher's start
    gate); rclpy must be initialized."""
    nodes: list[Node] = []
    for spec in specs:
        cls = load_component(spec.component)
        cli = ["--ros-args", "-r", f"__node:={spec.name}"]
        if spec.use_sim_time:
            cli += ["-p", "use_sim_time:=true"]
        node = cls(cli_args=cli, **node_kwargs)
        MatchReporter(node)
        nodes.append(node)
    return nodes


def share_clock_subscription(nodes: Sequence[Node]) -> int:
    """Let the sim-time nodes of one process follow ``/clock`` through one subscription instead of one each.

    Every rclpy node with ``use_sim_time`` has a TimeSource with its own ``/clock`` subscription, so in a
    container each tick is delivered and taken once per node (about 5 % of a lockstep ``dp_lumped`` step with
    four sim-time nodes: ``scripts/bench_dp_ab.py``). Here the first sim-time node's TimeSource
    keeps its subscription and drives the clocks of the others (``TimeSource.attach_clock``); theirs are
    detached from their nodes (``TimeSource.detach_node``: the subscription is destroyed). Their
    ``use_sim_time`` stays true and still works: set to false, a node's clock goes back to system time.
    rclpy has no public accessor for a node's TimeSource (``Node._time_source``); if it is not there (another
    rclpy), nothing is changed. Returns the number of subscriptions removed.
    """
    sim = [n for n in nodes if n.get_parameter("use_sim_time").value is True]
    sources = [ts for n in sim if isinstance(ts := getattr(n, "_time_source", None), TimeSource)]
    clocks = [c for n in sim if isinstance(c := n.get_clock(), ROSClock)]  # a node's clock is a ROSClock
    if len(sim) < 2 or len(sources) != len(sim) or len(clocks) != len(sim):
        return 0
    primary = sources[0]
    for ts, clock in zip(sources[1:], clocks[1:], strict=True):
        ts.detach_node()
        primary.attach_clock(clock)
    return len(sim) - 1


def run_container(specs: Sequence[ComponentSpec], ros_args: Sequence[str] | None = None,
                  busy_poll: bool = False) -> int:
    """Build the nodes and spin them until shutdown or until the run's owner is done; the exit code.
    ``busy_poll``: see :func:`msv_ros.spin.spin_lean` (one core kept busy for lower latency)."""
    dds.apply()  # loopback + SHM only unless MSV_DDS_NETWORK=1 (msv_ros.dds), before the participant exists
    rclpy.init(args=["msv-container", *(ros_args or [])])
    nodes: list[Node] = []
    try:
        nodes = build_nodes(specs)
        share_clock_subscription(nodes)
        for node in nodes:
            if hasattr(node, "on_done") and hasattr(node, "exit_code"):
                node.on_done = rclpy.try_shutdown  # the simulator ends the run at its final time
        spin_lean(nodes, busy_poll=busy_poll)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return max((int(getattr(n, "exit_code", 0)) for n in nodes), default=0)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in args:
        i = args.index("--ros-args")
        args, ros_args = args[:i], args[i:]
    p = argparse.ArgumentParser(prog="msv-container", description=__doc__.split("\n\n")[0])
    p.add_argument("--node", action="append", default=[], metavar="NAME=COMPONENT[:sim_time]",
                   help="a node of the container (repeatable; spun in this order)")
    p.add_argument("--list", action="store_true", help="print the registered components and exit")
    p.add_argument("--busy-poll", action="store_true",
                   help="never block in the wait set: lower latency, one core kept busy (spin_lean)")
    opts = p.parse_args(args)
    if opts.list:
        for name, target in sorted(registered_components().items()):
            print(f"{name:20s} {target}")
        return 0
    if not opts.node:
        p.error("at least one --node NAME=COMPONENT is needed")
    try:
        specs = [parse_node_arg(a) for a in opts.node]
        for s in specs:
            load_component(s.component)  # every component loadable before rclpy starts
    except ComponentError as e:
        print(f"msv-container: {e}", file=sys.stderr)
        return 2
    return run_container(specs, ros_args, busy_poll=opts.busy_poll)


if __name__ == "__main__":
    sys.exit(main())
