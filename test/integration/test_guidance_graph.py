"""Goals into a running DP graph: from rclpy, and from a Foxglove WebSocket client through ``msv-foxglove``.

One graph serves both (a launch costs a minute of the suite): ``dp_lumped`` (lockstep) with a faster reference
filter (omega_n = 0.15 rad/s, still below the position poles of Tab. 9.2). Shortly before simulated time 30 s an
rclpy peer publishes bad goals; at 30 s (the start transient of Tab. 9.2 is over) the Foxglove client publishes
a goal 1 m north and 0.5 m east with heading 10 deg. Checked on the recorded bag and on what the client
received:

- the reference of the bag (its windows stitched) is, from the goal's time on, the third-order filter's
  response from eta* = 0 (from rest) to the goal (ODE solver, independent of the filter's matrix exponential);
- the vessel follows it (ground truth within 0.1 m / 2 deg of eta*(t) from 5 s after the goal on) and ends
  within 5 cm / 1 deg of the goal (the filter has done 98 % after 50 s);
- every bad goal (rclpy peer) is refused with its reason, the client's garbage too, and the run goes on;
- the Foxglove client speaks the protocol itself (``websockets``; server written by foxglove-sdk): it finds
  ``/msv/estimator/odometry`` among the advertised channels, decodes the CDR it receives with the advertised
  ``ros2msg`` schema (mcap_ros2's dynamic decoder, not our code), sees the bridge subscribe the ROS topic only
  once it subscribes, reads a node's parameters, publishes the goal through ``clientPublish`` and is refused
  on a topic it may not publish on.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytestmark = pytest.mark.integration

GOAL_NED = np.array([1.0, 0.5, math.radians(10.0)])
OMEGA = [0.15, 0.15, 0.3]
T_GOAL = 30.0  # s: after the Tab. 9.2 start transient (position ~23 s, heading ~24 s, docs/DP_RESULTS.md)
DURATION = 80.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _launch_in_thread(bag: Path, domain: int, foxglove: int | None) -> tuple[threading.Thread, dict[str, Any]]:
    from msv_tools.launch import launch_scenario

    box: dict[str, Any] = {}

    def run() -> None:
        box["result"] = launch_scenario(
            "dp_lumped", {"msv_guidance": {"omega_n": OMEGA}}, duration=DURATION, domain_id=domain, bag_path=bag,
            quiet=True, timeout=600.0, foxglove=foxglove)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, box


def _goal_pose(eta_ned: np.ndarray, frame: str = "map", stamp: float = 0.0) -> Any:
    from geometry_msgs.msg import PoseStamped

    from msv_model.frames import pose_ned_to_enu, yaw_to_quaternion
    from msv_ros import convert

    x, y, yaw = pose_ned_to_enu(eta_ned)
    m = PoseStamped()
    m.header.frame_id = frame
    m.header.stamp = convert.to_stamp(stamp)
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = yaw_to_quaternion(float(yaw))
    return m


def _filter_response(t: np.ndarray, t_goal: float) -> np.ndarray:
    """eta*(t) of the third-order filter (Fossen 2021, Sec. 12.1.1) from rest at 0 to the goal at t_goal."""
    w, z = np.asarray(OMEGA), np.ones(3)

    def f(_t, s):
        s = s.reshape(3, 3)
        d = np.empty_like(s)
        d[:, 0], d[:, 1] = s[:, 1], s[:, 2]
        d[:, 2] = w**3 * (GOAL_NED - s[:, 0]) - (2 * z + 1) * w**2 * s[:, 1] - (2 * z + 1) * w * s[:, 2]
        return d.ravel()

    tt = np.asarray(t) - t_goal
    out = np.zeros((tt.size, 3))
    m = tt > 0
    if m.any():
        sol = solve_ivp(f, (0, tt[m].max()), np.zeros(9), t_eval=tt[m], rtol=1e-10, atol=1e-12)
        out[m] = sol.y.reshape(3, 3, -1)[:, 0, :].T
    return out


def _check_run(bag: Path, t_goal_min: float) -> None:
    from msv_guidance.reference import stitch
    from msv_ros import convert
    from msv_tools.dp_analysis import load_dp_run

    run = load_dp_run(bag)
    windows = []
    for m in run.bag.msgs("guidance/reference"):
        r = convert.from_reference(m)
        windows.append((r.t, r.eta, r.eta_dot, r.eta_ddot))
    assert len(windows) >= 25  # one per republish_period (2 s) of 60 s, and one for the goal
    assert max(w[0].size for w in windows) <= 223  # small whatever the run's length (+1: a goal's own sample)
    ref = stitch(windows)
    # before the goal eta* = 0 exactly (settled filter); the goal's own sample, the filter state at its time, is
    # the last one at rest
    first_moved = int(np.argmax(np.any(ref.eta != 0.0, axis=1)))
    assert first_moved > 0
    t_g = float(ref.t[first_moved - 1])
    assert t_goal_min <= t_g < t_goal_min + 3.0, t_g
    sel = ref.t <= DURATION
    np.testing.assert_allclose(ref.eta[sel], _filter_response(ref.t[sel], t_g), atol=2e-6)
    # the vessel follows eta*(t) and reaches the goal
    truth_t, truth = run.truth.t, run.truth.v
    after = truth_t >= T_GOAL + 5.0
    eta_ref = np.column_stack([np.interp(truth_t[after], ref.t, ref.eta[:, i]) for i in range(3)])
    err = truth[after, :3] - eta_ref
    assert np.max(np.hypot(err[:, 0], err[:, 1])) < 0.1
    assert np.max(np.abs(err[:, 2])) < math.radians(2.0)
    final = truth[-1, :3] - GOAL_NED
    assert math.hypot(final[0], final[1]) < 0.05, final
    assert abs(final[2]) < math.radians(1.0), final


def _peer(domain: int) -> tuple[Any, Any, Any]:
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("goal_test", context=ctx)  # outside /msv: the launcher refuses a foreign node in its namespace
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return ctx, node, ex


def _bad_goals() -> list[tuple[Any, str]]:
    """Goals the guidance node must refuse, each with a word of its reason."""
    bad = [(_goal_pose(GOAL_NED, frame="odom"), "frame_id"),
           (_goal_pose(np.array([math.nan, 0.0, 0.0])), "non-finite"),
           (_goal_pose(GOAL_NED, stamp=1e4), "ahead of the clock"),
           (_goal_pose(np.array([500.0, 0.0, 0.0])), "max_distance")]
    q = _goal_pose(GOAL_NED)
    q.pose.orientation.w = 3.0
    bad.append((q, "unit length"))
    return bad


# ------------------------------------------------------------------------------------------ Foxglove client
class FoxgloveClient:
    """A minimal client of the Foxglove WebSocket protocol (spec: foxglove/ws-protocol docs/spec.md; the
    foxglove-sdk server names it ``foxglove.sdk.v1``, older servers ``foxglove.websocket.v1``)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.status: list[str] = []
        self.params: list[dict[str, Any]] = []
        self.messages: list[tuple[int, int, bytes]] = []  # (subscription id, receive time ns, payload)

    async def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                msg = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except TimeoutError:
                return
            if isinstance(msg, bytes):
                assert msg[0] == 0x01, msg[0]  # Message Data
                sub_id, t_ns = struct.unpack_from("<IQ", msg, 1)
                self.messages.append((sub_id, t_ns, msg[13:]))
                continue
            m = json.loads(msg)
            op = m["op"]
            if op == "serverInfo":
                self.server_info = m
            elif op == "advertise":
                for ch in m["channels"]:
                    self.channels[ch["topic"]] = ch
            elif op == "status":
                self.status.append(m["message"])
            elif op == "parameterValues":
                self.params.extend(m["parameters"])

    async def send_json(self, **m: Any) -> None:
        await self.ws.send(json.dumps(m))

    async def publish(self, channel_id: int, payload: bytes) -> None:
        await self.ws.send(struct.pack("<BI", 0x01, channel_id) + payload)  # Client Message Data


def _bridge_subscribers(node: Any, topic: str) -> int:
    return sum(1 for i in node.get_subscriptions_info_by_topic(topic) if i.node_name == "msv_foxglove")


def test_goals_from_rclpy_and_a_foxglove_client(tmp_path: Path) -> None:
    """One graph serves both goal paths: bad goals from an rclpy peer are refused with their reasons, the good
    one comes from the Foxglove client through the bridge and moves the vessel."""
    import websockets
    from conftest import next_domain_id
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from mcap_ros2._dynamic import generate_dynamic
    from rclpy.serialization import serialize_message

    from msv_ros import qos

    domain = next_domain_id()
    port = _free_port()
    bag = tmp_path / "foxglove.mcap"
    th, box = _launch_in_thread(bag, domain, port)
    ctx, node, ex = _peer(domain)
    out: dict[str, Any] = {}
    state: dict[str, Any] = {"refusals": [], "accepted": 0}

    def on_diag(arr: DiagnosticArray) -> None:
        for st in arr.status:
            vals = {kv.key: kv.value for kv in st.values}
            if "last_refusal" in vals and vals["last_refusal"] not in state["refusals"]:
                state["refusals"].append(vals["last_refusal"])
            state["accepted"] = max(state["accepted"], int(vals.get("goals_accepted", "0") or 0))

    node.create_subscription(DiagnosticArray, "/msv/msv_guidance/diagnostics", on_diag, qos.COMMAND)
    goal_pub = node.create_publisher(PoseStamped, "/msv/guidance/goal_pose", qos.COMMAND)
    bad = _bad_goals()

    async def client() -> None:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}",
                                              subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        async with ws:
            c = FoxgloveClient(ws)
            odom = "/msv/estimator/odometry"
            while odom not in c.channels and time.monotonic() < deadline:
                await c.pump(0.5)
            assert c.server_info["name"] == "msv-gnc"
            assert {"clientPublish", "parameters"} <= set(c.server_info["capabilities"])
            ch = c.channels[odom]
            assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", "nav_msgs/msg/Odometry",
                                                                                "ros2msg")
            ex.spin_once(timeout_sec=0.1)
            out["subs_before"] = _bridge_subscribers(node, odom)
            decode = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
            await c.send_json(op="subscribe", subscriptions=[{"id": 7, "channelId": ch["id"]}])
            until = time.monotonic() + 10.0  # DDS discovery of the new reader (seconds under load)
            while _bridge_subscribers(node, odom) == 0 and time.monotonic() < until:
                await c.pump(0.2)
                ex.spin_once(timeout_sec=0.01)
            out["subs_after"] = _bridge_subscribers(node, odom)
            # parameters of a node, by foxglove_bridge's naming
            # the bridge creates its service clients on discovery, so one request normally suffices; on a
            # loaded host a request may still time out (reported as a status), and a user asks again
            for attempt in range(3):
                await c.send_json(op="getParameters", parameterNames=["/msv/msv_guidance.omega_n"],
                                  id=f"p{attempt}")
                until = time.monotonic() + 10.0
                while not c.params and time.monotonic() < until:
                    await c.pump(0.2)
                if c.params:
                    break
            out["param_attempts"] = attempt + 1
            out["params"] = list(c.params)
            # not allowed: publishing on the controller's command topic
            await c.send_json(op="advertise", channels=[{"id": 2, "topic": "/msv/controller/tau", "encoding": "cdr",
                                                         "schemaName": "geometry_msgs/msg/WrenchStamped",
                                                         "schemaEncoding": "ros2msg", "schema": ""}])
            await c.send_json(op="advertise", channels=[{"id": 1, "topic": "/msv/guidance/goal_pose",
                                                         "encoding": "cdr",
                                                         "schemaName": "geometry_msgs/msg/PoseStamped",
                                                         "schemaEncoding": "ros2msg", "schema": ""}])
            t_sim = 0.0
            sent = None
            bad_sent = False
            while th.is_alive():
                await c.pump(0.2)
                ex.spin_once(timeout_sec=0.01)
                if not bad_sent and t_sim >= T_GOAL - 2.0:
                    for msg, _ in bad:
                        goal_pub.publish(msg)
                        ex.spin_once(timeout_sec=0.05)
                    bad_sent = True
                for _sid, _t, payload in c.messages[-5:]:
                    m = decode(payload)
                    t_sim = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                if sent is None and t_sim >= T_GOAL:
                    await c.publish(1, b"garbage")  # does not deserialize: dropped with a status
                    await c.publish(1, serialize_message(_goal_pose(GOAL_NED)))
                    sent = t_sim
                if t_sim >= DURATION - 1.0:
                    break
            until = time.monotonic() + 5.0  # the last diagnostics (1 Hz wall at most)
            while time.monotonic() < until and (state["accepted"] < 1 or len(state["refusals"]) < len(bad)):
                ex.spin_once(timeout_sec=0.1)
            out["sent"] = sent
            out["status"] = list(c.status)
            out["decoded"] = [decode(p) for sid, _t, p in c.messages if sid == 7]

    try:
        asyncio.run(client())
        th.join(timeout=120)
    finally:
        ex.shutdown()
        node.destroy_node()
        import rclpy

        rclpy.try_shutdown(context=ctx)
    res = box["result"]
    assert res.returncode == 0, f"{res.reason}, died {res.died}, logs in {res.log_dir}"
    assert out["subs_before"] == 0 and out["subs_after"] == 1  # no client, no subscription
    decoded = out["decoded"]
    assert len(decoded) > 100
    last = decoded[-1]
    assert last.header.frame_id == "map" and last.child_frame_id == "base_link"
    # what the client decoded is the estimate in ENU: near the goal (east 0.5, north 1.0) at the end
    assert math.hypot(last.pose.pose.position.x - 0.5, last.pose.pose.position.y - 1.0) < 0.1
    (p,) = out["params"]
    assert p["name"] == "/msv/msv_guidance.omega_n" and p["value"] == pytest.approx(OMEGA)
    assert any("/msv/controller/tau" in s and "not allowed" in s for s in out["status"]), out["status"]
    assert any("does not deserialize" in s for s in out["status"]), out["status"]
    for _, reason in bad:
        assert any(reason in r for r in state["refusals"]), (reason, state["refusals"])
    assert state["accepted"] == 1  # the client's goal, not the garbage nor the bad ones
    assert out["sent"] is not None
    _check_run(bag, out["sent"] - 0.5)
