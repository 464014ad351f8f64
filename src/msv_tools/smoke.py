"""Tiny test nodes for the tools (launcher, recorder, replay): ``python -m msv_tools.smoke sim|listener``.

- ``sim``: a stand-in simulator. Advances simulated time by ``dt`` every ``dt / speed`` seconds of wall
  time, publishes ``/clock``, ``sim/ground_truth`` (a vessel moving north at ``speed_north`` m/s) and
  ``sim/diagnostics``. With ``crash_at >= 0`` it raises at that simulated time (to test crash handling);
  with ``exit_at >= 0`` it exits normally at that simulated time.
- ``listener``: counts ``sim/ground_truth`` messages and writes the count to ``count_file`` on exit.

Scenario ``config/scenarios/_smoke.yaml`` runs them under ``msv-launch``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Empty

from msv_ros import convert, qos
from msv_ros.diagnostics import Diagnostics
from msv_ros.params import declare_dataclass_parameters
from msv_ros.spin import run_node


@dataclass(frozen=True)
class SmokeSimConfig:
    """Parameters of the smoke simulator.

    Attributes
    ----------
    dt : s of simulated time per step.
    speed_north : m/s the smoke vessel moves north.
    crash_at : simulated time [s] at which the node raises (crash handling tests); < 0: never.
    exit_at : simulated time [s] at which the node exits normally; < 0: never.
    """

    dt: float = 0.01
    speed: float = 10.0  # simulated seconds per wall second
    speed_north: float = 1.0
    crash_at: float = -1.0
    exit_at: float = -1.0
    final_time: float = -1.0  # >= 0: hold time there (publish nothing more) until stopped, like msv-sim
    # do not start time before the launcher's start signal (msv_tools.launch: latched launcher/start, sent
    # once every node is up and the recorder hears every publisher) ...
    wait_for_start: bool = False
    # ... or, without the launcher, before this many subscriptions have matched, and then start_settle s more
    # (matching is asymmetric: the subscriber side may need longer to accept our samples than we to see it)
    wait_clock_subscribers: int = 0
    wait_truth_subscribers: int = 0
    start_settle: float = 1.0


class SmokeExit(Exception):
    """Normal end of the smoke simulator."""


class SmokeSim(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim", **kwargs)
        self.cfg = declare_dataclass_parameters(self, SmokeSimConfig(), fixed=True).config
        self.k = 0
        self._matched_at: float | None = None
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", qos.CLOCK)
        self.pub_truth = self.create_publisher(Odometry, "sim/ground_truth", qos.COMMAND)
        self.diag = Diagnostics(self, period=1.0)
        self._start_received = False
        self.create_subscription(Empty, "launcher/start", self._on_start, qos.LATCHED)
        self.create_timer(self.cfg.dt / self.cfg.speed, self.step, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_start(self, _msg: Empty) -> None:
        self._start_received = True

    def step(self) -> None:
        if self.k == 0 and self.cfg.wait_for_start and not self._start_received:
            return
        if self.k == 0 and (self.cfg.wait_clock_subscribers or self.cfg.wait_truth_subscribers):
            if (self.pub_clock.get_subscription_count() < self.cfg.wait_clock_subscribers
                    or self.pub_truth.get_subscription_count() < self.cfg.wait_truth_subscribers):
                self._matched_at = None
                return
            wall = time.monotonic()
            if self._matched_at is None:
                self._matched_at = wall
            if wall - self._matched_at < self.cfg.start_settle:
                return
        t = self.k * self.cfg.dt
        if 0 <= self.cfg.crash_at <= t:
            raise RuntimeError(f"smoke sim: deliberate crash at t = {t:.2f} s")
        if 0 <= self.cfg.exit_at <= t:
            raise SmokeExit
        if 0 <= self.cfg.final_time < t - 1e-9:
            return
        eta = np.array([self.cfg.speed_north * t, 0.0, 0.0])
        self.pub_truth.publish(convert.odometry_msg(t, eta, np.array([self.cfg.speed_north, 0.0, 0.0])))
        self.pub_clock.publish(convert.clock_msg(t))
        self.diag.count("steps")
        self.diag.update(t)
        self.k += 1


@dataclass(frozen=True)
class ListenerConfig:
    """Parameters of the smoke listener.

    Attributes
    ----------
    count_file : file the number of received sim/ground_truth messages is written to on exit ("": none).
    """

    count_file: str = ""


class Listener(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("listener", **kwargs)
        self.cfg = declare_dataclass_parameters(self, ListenerConfig(), fixed=True).config
        self.count = 0
        self.create_subscription(Odometry, "sim/ground_truth", self.on_truth, qos.COMMAND)

    def on_truth(self, msg: Odometry) -> None:
        self.count += 1

    def destroy_node(self) -> None:
        if self.cfg.count_file:
            Path(self.cfg.count_file).write_text(str(self.count))
        if self.context.ok():
            self.get_logger().info(f"received {self.count} ground-truth messages")
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    argv = sys.argv[1:] if args is None else args
    if not argv or argv[0] not in ("sim", "listener"):
        raise SystemExit("usage: python -m msv_tools.smoke sim|listener [--ros-args ...]")
    factory = SmokeSim if argv[0] == "sim" else Listener
    try:
        run_node(factory, argv[1:], lean=True)
    except SmokeExit:
        pass


if __name__ == "__main__":
    main()
