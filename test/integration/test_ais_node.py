"""The msv_ais_bridge node as a process on sim time: MarkerArray content and diagnostics on pf_kiel."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from msv_ais_bridge.traffic import pf_kiel_targets
from msv_ros.convert import from_obstacles as obstacles_from_marker_array

pytestmark = pytest.mark.integration


def test_ais_bridge_node_publishes_pf_kiel_targets(ros_env: dict[str, str], rclpy_context: object) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import MarkerArray

    from msv_ros import qos
    from msv_ros.convert import from_diagnostics, to_stamp

    proc = subprocess.Popen(
        [sys.executable, "-m", "msv_ais_bridge.node", "--ros-args", "-r", "__ns:=/msv",
         "-p", "use_sim_time:=true", "-p", "publish_rate:=2.0", "-p", "radar_range:=1500.0"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node("ais_test", context=rclpy_context)
    arrays: list[MarkerArray] = []
    diags: list[DiagnosticArray] = []
    node.create_subscription(MarkerArray, "/msv/ais/obstacles", arrays.append, qos.COMMAND)
    node.create_subscription(DiagnosticArray, "/msv/ais_bridge/diagnostics", diags.append, qos.COMMAND)
    clock = node.create_publisher(Clock, "/clock", qos.CLOCK)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 30.0
        while node.count_subscribers("/clock") < 2 or node.count_publishers("/msv/ais/obstacles") < 1:
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            assert time.monotonic() < deadline, "bridge node did not come up"
            ex.spin_once(timeout_sec=0.1)
        t = 0.0
        while t <= 15.0 and time.monotonic() < deadline:  # 15 s of sim time, 0.1 s steps
            clock.publish(Clock(clock=to_stamp(t)))
            ex.spin_once(timeout_sec=0.02)
            t += 0.1
        end = time.monotonic() + 2.0
        while time.monotonic() < end and not any(from_diagnostics(d)[0].t >= 15.0 for d in diags):
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        proc.send_signal(signal.SIGTERM)  # what a launcher sends
        try:
            out = proc.communicate(timeout=10)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
            pytest.fail(f"bridge node ignored SIGTERM:\n{out}")
    assert proc.returncode == 0, out
    assert len(arrays) >= 20, out
    obstacles, deleted = obstacles_from_marker_array(arrays[-1])
    assert deleted == []
    by_mmsi = {o.mmsi: o for o in obstacles}
    targets = {tg.mmsi: tg for tg in pf_kiel_targets()}
    assert set(by_mmsi) == set(targets)  # all seven within range after their first reports
    for mmsi, ob in by_mmsi.items():
        tg = targets[mmsi]
        assert ob.t_report <= 15.0
        assert ob.position == pytest.approx(tg.state(ob.t_report)[0], abs=0.3)
        assert ob.name == tg.name
    ids = {(m.ns, m.id) for m in arrays[-1].markers}
    assert ids == {(ns, mmsi) for ns in ("footprint", "velocity", "name") for mmsi in targets}
    reading = from_diagnostics(diags[-1])[0]
    assert reading.name == "ais_bridge"
    assert reading.values["targets"] == 7.0 and reading.values["dropped_total"] == 0.0
    assert reading.values["decoded_type_5"] >= 5.0


def test_node_survives_a_missing_source_and_bad_pose(rclpy_context: object, tmp_path: Path) -> None:
    """In process: a source that cannot be opened and a NaN own pose are reported, the node keeps ticking."""
    import math

    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter

    from msv_ais_bridge.node import AisBridgeNode
    from msv_ros.convert import Level, from_diagnostics

    node = AisBridgeNode(context=rclpy_context, parameter_overrides=[
        Parameter("source_path", value=str(tmp_path / "missing.nmea"))])
    diags = []
    node.pub_diag.publish = diags.append  # capture what would be published
    arrays = []
    node.pub.publish = arrays.append
    try:
        bad = Odometry()
        bad.pose.pose.position.x = math.nan
        node.on_odometry(bad)
        node.tick(0.0)
        node.tick(0.5)  # same period: nothing new
        node.tick(1.0)
        assert len(diags) == 2 and len(arrays) == 2 and arrays[-1].markers == []
        reading = from_diagnostics(diags[-1])[0]
        assert reading.level is Level.ERROR and "missing.nmea" in reading.message
        assert reading.values["own_pose_rejected"] == 1.0 and reading.values["own_pose_known"] == 0.0
    finally:
        node.destroy_node()


def _one_line_log(tmp_path: Path) -> Path:
    from pyais.encode import encode_dict
    from pyais.util import checksum as xor_checksum

    s = encode_dict({"type": 1, "mmsi": 211000001, "lat": 54.367, "lon": 10.139, "speed": 1.0, "course": 10.0,
                     "heading": 10}, talker_id="AI", sentence_type="VDM")[0]
    fields = "c:1560938400"
    p = tmp_path / "one.nmea"
    p.write_text(f"\\{fields}*{xor_checksum(fields.encode()):02X}\\{s}\n")
    return p


def test_node_keeps_publishing_after_the_end_of_its_log(rclpy_context: object, tmp_path: Path) -> None:
    """A one-line log: every tick after the first used to fail (I/O on the closed file), for good."""
    from rclpy.parameter import Parameter

    from msv_ais_bridge.node import AisBridgeNode
    from msv_ros.convert import Level, from_diagnostics

    node = AisBridgeNode(context=rclpy_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("source_path", value=str(_one_line_log(tmp_path))),
        Parameter("stale_timeout", value=5.0)])
    diags: list = []
    arrays: list = []
    node.pub_diag.publish = diags.append  # capture what would be published
    node.pub.publish = arrays.append
    try:
        for t in range(0, 8):
            node.tick(float(t))
        assert len(arrays) == len(diags) == 8
        first, _ = obstacles_from_marker_array(arrays[0])
        assert [o.mmsi for o in first] == [211000001]
        obstacles, deleted = obstacles_from_marker_array(arrays[6])  # t = 6 > 0 + stale_timeout
        assert obstacles == [] and deleted == [211000001]
        reading = from_diagnostics(diags[-1])[0]
        assert reading.level is Level.OK and reading.values["step_errors"] == 0.0
        assert reading.values["source_exhausted"] == 1.0 and "exhausted" in reading.message
    finally:
        node.destroy_node()


def test_node_stamps_udp_reports_once_on_reception(rclpy_context: object, monkeypatch: pytest.MonkeyPatch
                                                  ) -> None:
    """The 50 ms poll reads at 10.3 s, the 1 Hz tick at t_k = 10 s: no report may be stamped t_k after it."""
    import socket as so

    from pyais.encode import encode_dict
    from rclpy.parameter import Parameter

    import msv_ais_bridge.node as node_module
    from msv_ais_bridge.node import AisBridgeNode
    from msv_ros.convert import from_diagnostics

    probe = so.socket(so.AF_INET, so.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    now = [10.3]
    monkeypatch.setattr(node_module, "now_s", lambda _node: now[0])
    node = AisBridgeNode(context=rclpy_context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("source_type", value="UDP"),
        Parameter("udp_port", value=port)])
    diags: list = []
    node.pub_diag.publish = diags.append
    node.pub.publish = lambda _msg: None
    tx = so.socket(so.AF_INET, so.SOCK_DGRAM)
    try:
        def sentence(lat: float) -> bytes:
            return (encode_dict({"type": 1, "mmsi": 211000001, "lat": lat, "lon": 10.139, "speed": 1.0,
                                 "course": 10.0, "heading": 10}, talker_id="AI", sentence_type="VDM")[0]
                    + "\r\n").encode()

        tx.sendto(sentence(54.367), ("127.0.0.1", port))
        deadline = time.monotonic() + 2.0
        while node.core.reports == 0 and time.monotonic() < deadline:
            node.on_poll()
            time.sleep(0.005)
        now[0] = 10.35
        tx.sendto(sentence(54.3671), ("127.0.0.1", port))
        time.sleep(0.05)
        node.tick(10.35)  # t_k = 10.0
        reading = from_diagnostics(diags[-1])[0]
        assert reading.values["reports"] == 2.0
        assert reading.values["dropped_time_backwards"] == 0.0
        assert node.core.tracker.tracks[211000001].t == pytest.approx(10.35)
    finally:
        tx.close()
        node.destroy_node()
