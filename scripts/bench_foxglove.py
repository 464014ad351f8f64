#!/usr/bin/env python3
"""Cost of the Foxglove bridge to the control loop: closed-loop latency of a real-time ``dp_lumped`` run with
``msv-launch --foxglove``, with and without a connected client, interleaved in ONE run.

The run alternates segments of ``--segment`` s (wall): no client (the bridge runs, holds no ROS subscription),
then a Foxglove WebSocket client (this script, speaking the protocol with ``websockets``) connected and
subscribed to what a DP layout shows (odometry, ground truth, tau, actuators, sim/hull, the diagnostics, the
reference), and so on. The host is a shared 2-core machine: A/B in one run, interleaved, so that the load of
other work falls on both conditions alike; the first ``--settle`` s of each segment are left out.

Latency per step: from the bag, ``log_time`` of ``allocation/actuators`` stamped t_k minus ``log_time`` of the
``/clock`` stamped t_k (both receive times at the recorder), as ``scripts/bench_dp.py`` measures it.

Writes the section ``foxglove`` of docs/BENCHMARKS.md.

    scripts/bench_foxglove.py [--duration 120] [--segment 10] [--domain-id 68] [--no-write]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from msv_ros import convert
from msv_tools.benchmarks import emit_section, machine_line

TOPICS = ("estimator/odometry", "sim/ground_truth", "controller/tau", "allocation/actuators", "sim/hull",
          "msv_controller/diagnostics", "msv_guidance/diagnostics", "guidance/reference")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _client_segments(port: int, stop: threading.Event, segment: float, marks: list[tuple[str, int]],
                           counts: dict[str, int]) -> None:
    import websockets

    while not stop.is_set():  # wait for the server
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            await ws.close()
            break
        except OSError:
            await asyncio.sleep(0.2)
    await asyncio.sleep(3.0)  # the graph is released and running
    while not stop.is_set():
        marks.append(("none", time.time_ns()))
        await asyncio.sleep(segment)
        if stop.is_set():
            break
        marks.append(("client", time.time_ns()))
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            channels: dict[str, int] = {}
            end = time.monotonic() + segment
            subscribed = False
            while time.monotonic() < end and not stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except TimeoutError:
                    m = None
                if isinstance(m, bytes):
                    counts["messages"] += 1
                    counts["bytes"] += len(m)
                elif m is not None:
                    d = json.loads(m)
                    if d["op"] == "advertise":
                        channels.update({c["topic"]: c["id"] for c in d["channels"]})
                if not subscribed and all(f"/msv/{t}" in channels for t in TOPICS):
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": i, "channelId": channels[f"/msv/{t}"]} for i, t in enumerate(TOPICS)]}))
                    subscribed = True
    marks.append(("end", time.time_ns()))


def _latencies(bag_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(clock log_time ns, latency ms) per step."""
    from msv_tools.bag import read_bag

    bag = read_bag(bag_path)
    first_clock: dict[int, int] = {}
    for lt, m in bag.messages("/clock"):
        first_clock.setdefault(convert.stamp_ns(m.clock), int(lt))
    act: dict[int, int] = {}
    for r in bag.raw[bag.resolve("allocation/actuators")]:
        act.setdefault(int(r.publish_time), int(r.log_time))
    common = sorted(set(first_clock) & set(act))
    t = np.array([first_clock[s] for s in common], dtype=np.int64)
    lat = np.array([act[s] - first_clock[s] for s in common], dtype=float) * 1e-6
    return t, lat


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=120.0)
    p.add_argument("--segment", type=float, default=10.0)
    p.add_argument("--settle", type=float, default=1.0)
    p.add_argument("--domain-id", type=int, default=68)
    p.add_argument("--no-write", action="store_true")
    a = p.parse_args()

    from msv_tools.launch import launch_scenario
    from msv_tools.scenario import Mode

    port = _free_port()
    tmp = Path(tempfile.mkdtemp(prefix="bench_foxglove_"))
    bag = tmp / "run.mcap"
    box: dict[str, Any] = {}
    stop = threading.Event()

    def run() -> None:
        box["res"] = launch_scenario("dp_lumped", duration=a.duration, mode=Mode.REALTIME, domain_id=a.domain_id,
                                     bag_path=bag, quiet=True, foxglove=port, log_dir=tmp / "logs")
        stop.set()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    marks: list[tuple[str, int]] = []
    counts = {"messages": 0, "bytes": 0}
    asyncio.run(_client_segments(port, stop, a.segment, marks, counts))
    th.join()
    res = box["res"]
    if res.returncode != 0:
        print(f"run failed: {res.reason}, logs in {res.log_dir}")
        return 1
    t, lat = _latencies(bag)
    groups: dict[str, list[float]] = {"none": [], "client": []}
    segs = 0
    for (kind, t0), (_, t1) in zip(marks[:-1], marks[1:], strict=False):
        if kind not in groups:
            continue
        m = (t >= t0 + int(a.settle * 1e9)) & (t < t1)
        groups[kind].extend(lat[m].tolist())
        segs += kind == "client"
    rows = []
    for kind, label in (("none", "bridge running, no client"), ("client", "client connected and subscribed")):
        x = np.asarray(groups[kind])
        rows.append(f"| {label} | {x.size} | {np.median(x):.3f} | {np.percentile(x, 99):.3f} | {x.max():.3f} |")
    med = [float(np.median(groups[k])) for k in ("none", "client")]
    p99 = [float(np.percentile(groups[k], 99)) for k in ("none", "client")]
    lines = [
        "## foxglove",
        "",
        f"Closed-loop latency of a real-time `dp_lumped` run with `msv-launch --foxglove` ({a.duration:g} s, 100 Hz), "
        f"with and without a Foxglove client, **interleaved in one run**: {a.segment:g} s segments alternate "
        f"between no client and a WebSocket client subscribed to {len(TOPICS)} channels "
        f"({', '.join(TOPICS)}); the first {a.settle:g} s of each segment left out. Latency per step: recorder "
        "receive time of `allocation/actuators` stamped t_k minus that of `/clock` stamped t_k. Shared 2-core "
        "host with other work running: compare the two rows of this run, not across runs. A client segment "
        "lasts longer than --segment: it includes connecting, subscribing and the close handshake.",
        "",
        "| condition | steps | median [ms] | p99 [ms] | max [ms] |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Client: {counts['messages']} messages, {counts['bytes'] / 1e6:.1f} MB over {segs} connected segments. "
        f"Ratio client / no client: median {med[1] / med[0]:.2f}, p99 {p99[1] / p99[0]:.2f}. Without a client the "
        "bridge holds no ROS subscription (test/integration/test_guidance_graph.py checks it on the graph), so the "
        "loop's publishers have no extra reader.",
        "",
        f"`scripts/bench_foxglove.py --duration {a.duration:g} --segment {a.segment:g} --domain-id {a.domain_id}`; "
        f"{machine_line()}.",
    ]
    emit_section("foxglove", lines, write=not a.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
