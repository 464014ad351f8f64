#!/usr/bin/env python3
"""Benchmark of the node spin: round trips per second between two rclpy processes (ping-pong of an Odometry),
with rclpy's SingleThreadedExecutor, with ``msv_ros.spin.spin_lean`` (``run_node(..., lean=True)``) and
with rclpy's experimental C++ ``EventsExecutor`` (Jazzy 7.1; spun by ``spin_once`` in a loop: its ``spin()``
kept an idle process at ~80 % CPU here and outlived SIGTERM).

Each round trip is two DDS hops and two callbacks, as a lockstep step is a chain of them. Writes the section
``spin`` of docs/BENCHMARKS.md. Uses ROS_DOMAIN_ID from the environment.

    scripts/bench_spin.py [--duration 5] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np


def spin_events(factory) -> None:
    """``run_node`` with rclpy's experimental EventsExecutor (for this comparison only)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    rclpy.init()
    node = factory()
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def node_main(role: str, mode: str, duration: float) -> None:
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    from msv_ros import convert as cv
    from msv_ros import qos
    from msv_ros.spin import run_node

    class Pong(Node):
        def __init__(self) -> None:
            super().__init__("bench_pong")
            self.pub = self.create_publisher(Odometry, "bench/b", qos.COMMAND)
            self.create_subscription(Odometry, "bench/a", self.pub.publish, qos.COMMAND)

    class Ping(Node):
        def __init__(self) -> None:
            super().__init__("bench_ping")
            self.pub = self.create_publisher(Odometry, "bench/a", qos.COMMAND)
            self.create_subscription(Odometry, "bench/b", self.on_b, qos.COMMAND)
            self.msg = cv.odometry_msg(0.0, np.zeros(3), np.zeros(3))
            self.n = 0
            self.t0: float | None = None
            self.create_timer(0.1, self.kick)

        def kick(self) -> None:
            if self.t0 is None and self.pub.get_subscription_count() > 0:
                time.sleep(1.0)
                self.t0 = time.monotonic()
                self.cpu0 = time.process_time()
                self.pub.publish(self.msg)
            elif self.t0 is not None and time.monotonic() - self.t0 > duration:
                cpu = time.process_time() - self.cpu0
                print(f"{self.n / (time.monotonic() - self.t0):.1f} {cpu / max(self.n, 1) * 1e6:.1f}", flush=True)
                raise SystemExit(0)

        def on_b(self, m: Odometry) -> None:
            self.n += 1
            self.pub.publish(m)

    cls = Ping if role == "ping" else Pong
    if mode == "events":
        spin_events(cls)
    else:
        run_node(cls, [], lean=mode == "lean")


def measure(mode: str, duration: float) -> tuple[float, float]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    pong = subprocess.Popen([sys.executable, __file__, "--node", "pong", mode, str(duration)], env=env)
    try:
        out = subprocess.run([sys.executable, __file__, "--node", "ping", mode, str(duration)], env=env,
                             capture_output=True, text=True, timeout=duration + 60, check=True).stdout
    finally:
        pong.send_signal(2)
        try:
            pong.wait(20)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait(5)
    rate, cpu = out.strip().splitlines()[-1].split()
    return float(rate), float(cpu)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--node", nargs=3, help=argparse.SUPPRESS)
    p.add_argument("--no-write", action="store_true")
    opts = p.parse_args()
    if opts.node:
        node_main(opts.node[0], opts.node[1], float(opts.node[2]))
        return
    from msv_tools.benchmarks import emit_section, machine_line

    results: dict[str, list[tuple[float, float]]] = {"executor": [], "lean": [], "events": []}
    for _ in range(opts.repeat):  # interleaved: the machine is shared
        for mode in results:
            results[mode].append(measure(mode, opts.duration))
            rate, cpu = results[mode][-1]
            print(f"{mode}: {rate:.0f} round trips/s, {cpu:.0f} us CPU of the ping process per round trip",
                  flush=True)
    best = {m: max(r for r, _ in v) for m, v in results.items()}
    cpu_best = {m: min(c for _, c in v) for m, v in results.items()}
    load = os.getloadavg()[0]
    md = "\n".join([
        "## Node spin (`scripts/bench_spin.py`)",
        "",
        machine_line() + f" · load average {load:.1f}",
        "",
        "Ping-pong of an Odometry between two rclpy processes (two DDS hops and two callbacks per round trip), "
        f"best of {opts.repeat} interleaved runs of {opts.duration:g} s:",
        "",
        "| spin | round trips/s (best) | CPU µs of one process per round trip (lowest) |",
        "|---|---|---|",
        f"| rclpy SingleThreadedExecutor | {best['executor']:.0f} | {cpu_best['executor']:.0f} |",
        f"| `msv_ros.spin.spin_lean` (`run_node(..., lean=True)`) | {best['lean']:.0f} | "
        f"{cpu_best['lean']:.0f} |",
        f"| rclpy.experimental.EventsExecutor (C++, `spin_once` loop) | {best['events']:.0f} | "
        f"{cpu_best['events']:.0f} |",
        "",
        "The CPU figure (one callback, one publish and the DDS threads of the process) is the one to trust on a "
        "loaded machine; the rate depends on the load.",
    ])
    emit_section("spin", md, write=not opts.no_write)
    if not opts.no_write:
        print("wrote section 'spin' of docs/BENCHMARKS.md")


if __name__ == "__main__":
    main()
