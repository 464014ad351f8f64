"""What a node sees of the ROS graph: the matched-publisher reports of the launcher's start gate
(:class:`MatchReporter`), whether a topic has subscribers (:class:`Subscribed`) and foreign publishers on the
node's own topics (:class:`PublisherGuard`)."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from msv_ros import qos
from msv_ros.diagnostics import Diagnostics

RCLError = _rclpy.RCLError

#: latched topic (relative to the node's namespace) on which every node reports how many publishers each of
#: its subscriptions has matched; the launcher releases simulated time only when every subscription has
#: matched every publisher of its topic that the launcher sees (see :class:`MatchReporter`)
MATCH_TOPIC = "launcher/matched"


class Subscribed:
    """``wanted()``: whether any of ``publishers`` has a subscriber, asked of the middleware at most every
    ``period`` s of wall time. For topics only the recorder or a viewer reads (a node builds and publishes them
    only then): ``get_subscription_count`` costs a few µs per publisher and call, on every step of the loop.
    A subscriber that appears is served from the next query on, within ``period`` (the launcher starts the
    simulated time only once the recorder matches every topic, so a recorded run misses nothing)."""

    def __init__(self, *publishers: Any, period: float = 0.2) -> None:
        self.publishers = publishers
        self.period = float(period)
        self._next = -math.inf
        self._wanted = False

    def wanted(self) -> bool:
        now = time.monotonic()
        if now >= self._next:
            self._wanted = any(p.get_subscription_count() > 0 for p in self.publishers)
            self._next = now + self.period
        return self._wanted


class MatchReporter:
    """Reports, latched on :data:`MATCH_TOPIC`, how many publishers each subscription of ``node`` has matched.

    DDS matching between two nodes is invisible to a third participant (the launcher): it sees both
    endpoints, not whether they found each other. A volatile message sent before the match is lost, which in
    lockstep changes the run (a lost first estimate made the MPC answer t = 0 without one). So every node
    publishes ``DiagnosticStatus(name=<node>, values=[(topic, matched count)])`` whenever the counts change
    (checked every ``period`` s of wall time for ``duration`` s after start-up), and the launcher waits for
    matched >= the publishers it sees on every topic. Several subscriptions on one topic (the TimeSource's
    ``/clock`` and the node's own) report the lowest count.

    Every node gets one (``run_node``, ``msv-container``, the simulator's own ``main``), so it also starts the
    node's :class:`PublisherGuard` (``self.guard``): the check that nobody else publishes on its topics.
    """

    def __init__(self, node: Node, period: float = 0.1, duration: float = 120.0):
        self._node = node
        self.guard = PublisherGuard(node)
        self._pub = node.create_publisher(DiagnosticStatus, MATCH_TOPIC, qos.LATCHED)
        self._last: dict[str, int] | None = None
        self._until = time.monotonic() + duration
        self._timer = node.create_timer(period, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.check()

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for sub in self._node.subscriptions:
            n = sub.get_publisher_count()
            out[sub.topic_name] = min(n, out.get(sub.topic_name, n))
        return out

    def check(self) -> None:
        if time.monotonic() > self._until:
            self._timer.cancel()
            return
        counts = self.counts()
        if counts != self._last:
            self._last = counts
            values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counts.items())]
            self._pub.publish(DiagnosticStatus(name=self._node.get_name(), values=values))


#: topics every node may share with others (all other topics a node publishes are its own)
SHARED_TOPICS = ("/rosout", "/parameter_events")


class PublisherGuard:
    """Refuses a second publisher on the topics only this node may own: every topic it publishes (``/clock`` of
    the simulator, its outputs, its diagnostics) but :data:`SHARED_TOPICS` and :data:`MATCH_TOPIC`.

    Every ``period`` s of wall time it asks the middleware who publishes on each of them; a publisher of another
    node (a second graph on the domain, a replay, a stray tool) is reported once per new set of publishers:
    logged as an error naming the topic and the other nodes, and raised as ERROR ``foreign_publisher`` in the
    node's :class:`Diagnostics` (its ``diag`` attribute) when it has one. ``conflicts`` holds the current
    ``{topic: [other publishers' node names]}``. The launcher refuses to start a graph on a domain in use;
    this is what a node sees when one appears later anyway.
    """

    def __init__(self, node: Node, period: float = 2.0, shared: Sequence[str] = ()) -> None:
        self._node = node
        ns = node.get_namespace().rstrip("/")
        self._shared = {*SHARED_TOPICS, f"{ns}/{MATCH_TOPIC}", *shared}
        self.conflicts: dict[str, list[str]] = {}
        self._reported: dict[str, tuple[str, ...]] = {}
        self._timer = node.create_timer(period, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def foreign_publishers(self) -> dict[str, list[str]]:
        """``{topic: [node names]}`` of the other nodes publishing on this node's own topics."""
        me = (self._node.get_name(), self._node.get_namespace())
        out: dict[str, list[str]] = {}
        for topic in sorted({p.topic_name for p in self._node.publishers} - self._shared):
            others = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                             for i in self._node.get_publishers_info_by_topic(topic)
                             if (i.node_name, i.node_namespace) != me})
            if others:
                out[topic] = others
        return out

    def check(self) -> None:
        try:
            found = self.foreign_publishers()
        except (RCLError, RuntimeError):  # the node is being torn down
            return
        self.conflicts = found
        for topic, others in found.items():
            if tuple(others) == self._reported.get(topic):
                continue
            self._reported[topic] = tuple(others)
            text = (f"{topic} is this node's own topic but {', '.join(others)} also publish(es) on it: another "
                    f"graph on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}? Their messages mix with "
                    f"ours; stop them or use another domain id")
            diag = getattr(self._node, "diag", None)
            if isinstance(diag, Diagnostics):
                diag.error("foreign_publisher", text)
            else:
                self._node.get_logger().error(f"foreign_publisher: {text}")
        for topic in set(self._reported) - set(found):
            del self._reported[topic]
