"""A node's diagnostics (:class:`Diagnostics`, published on ``<node name>/diagnostics``) and its clock in
seconds (:func:`now_s`)."""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from msv_ros import qos
from msv_ros.convert import Level, diagnostics_msg


def now_s(node: Node) -> float:
    """The node's clock (simulated time with ``use_sim_time``) in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9



class Diagnostics:
    """Counters and last values of a node, published on ``<node name>/diagnostics`` at most every ``period``.

    The period is in the node's clock (simulated time). Nodes call :meth:`update` with the current sample
    time from their main callback; with ``use_timer=True`` a timer on the node clock also publishes (use it
    for nodes whose main callback can stop, e.g. on missing input). A jump of time backwards (replay,
    restart) re-arms the publication.

    The published level is the worst level raised since the last publication (:meth:`problem` raises WARN,
    :meth:`error` ERROR), with the last problem message.
    """

    def __init__(self, node: Node, period: float = 1.0, use_timer: bool = False, throttle_s: float = 1.0):
        self._node = node
        self._name = node.get_name()
        self._period = float(period)
        self._throttle = float(throttle_s)
        self._pub = node.create_publisher(DiagnosticArray, f"{self._name}/diagnostics", qos.COMMAND)
        self.values: dict[str, object] = {}
        self.counters: dict[str, int] = {}
        self._level = Level.OK
        self._message = ""
        self._last_pub: float | None = None
        self._last_log: dict[str, float] = {}
        self._timer = node.create_timer(self._period, self._on_timer) if use_timer else None

    def set(self, key: str, value: object) -> None:
        """Record the latest value of ``key`` (numbers, strings, arrays)."""
        self.values[key] = value

    def count(self, key: str, n: int = 1) -> int:
        """Add ``n`` to counter ``key``; returns its new value."""
        c = self.counters.get(key, 0) + n
        self.counters[key] = c
        return c

    def problem(self, key: str, message: str, level: Level = Level.WARN) -> int:
        """Count a handled problem (rejected message, timeout, fallback), log it (throttled), raise the level."""
        c = self.count(key)
        if level > self._level:
            self._level = level
        self._message = f"{key}: {message}"
        wall = time.monotonic()
        if wall - self._last_log.get(key, -math.inf) >= self._throttle:
            self._last_log[key] = wall
            log = self._node.get_logger()
            text = f"{key} (#{c}): {message}"
            if level >= Level.ERROR:
                log.error(text)
            else:
                log.warning(text)
        return c

    def error(self, key: str, message: str) -> int:
        """:meth:`problem` with level ERROR."""
        return self.problem(key, message, Level.ERROR)

    def due(self, t: float) -> bool:
        """True if :meth:`update` at time ``t`` would publish (to compute costly values only then)."""
        return self._last_pub is None or t - self._last_pub >= self._period or t < self._last_pub

    def update(self, t: float) -> bool:
        """Publish if ``period`` has passed since the last publication (in the node's time ``t``)."""
        if self.due(t):
            self.publish(t)
            return True
        return False

    def publish(self, t: float) -> None:
        """Publish now, stamped ``t``, and reset the level to OK."""
        values: dict[str, object] = {**self.counters, **self.values}
        self._pub.publish(diagnostics_msg(t, self._name, values, self._level, self._message))
        self._last_pub = t
        self._level = Level.OK
        self._message = ""

    def _on_timer(self) -> None:
        self.update(now_s(self._node))
