"""msv_tools.bag: MCAP ROS 2 profile writing/reading, schema text, survival of a killed writer."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, Vector3Stamped, WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from msv_ros import convert as cv
from msv_tools import bag as bagmod
from msv_tools.bag import BagError, BagWriter, read_bag

PROJECT_TYPES = [Clock, PoseWithCovarianceStamped, Vector3Stamped, Odometry, WrenchStamped,
                 MultiDOFJointTrajectory, Path, JointState, MarkerArray, DiagnosticArray]


def test_message_definition_format():
    text = bagmod.message_definition("geometry_msgs/msg/Vector3Stamped")
    parts = text.split("\n" + "=" * 80 + "\n")
    # top-level text first, then each dependency once, depth first, in sorted order per level
    assert parts[0].startswith("# This represents a Vector3 with reference coordinate frame and timestamp")
    assert [p.splitlines()[0] for p in parts[1:]] == [
        "MSG: geometry_msgs/Vector3", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert bagmod.message_definition("std_msgs/String") == (
        (bagmod._share_dirs()[0] / "std_msgs/msg/String.msg").read_text())
    with pytest.raises(BagError, match="not installed|no .msg definition"):
        bagmod.message_definition("nope_msgs/msg/Nothing")


def test_type_names():
    assert bagmod.type_name_of(Odometry()) == "nav_msgs/msg/Odometry"
    assert bagmod.normalize_type("nav_msgs/Odometry") == "nav_msgs/msg/Odometry"
    assert bagmod.message_class("sensor_msgs/msg/JointState") is JointState
    assert bagmod.has_leading_stamp(Odometry) and bagmod.has_leading_stamp(Clock)
    assert not bagmod.has_leading_stamp(MarkerArray) and not bagmod.has_leading_stamp(String)


def _write_sample(path, n=200):
    rng = np.random.default_rng(5)
    truth = []
    with BagWriter(path, chunk_size=4096) as w:
        for k in range(n):
            t = 0.01 * k
            eta, nu = rng.normal(size=3), rng.normal(size=3)
            truth.append((t, eta, nu))
            wall = 1_700_000_000_000_000_000 + k * 1_000_000
            w.write("/clock", cv.clock_msg(t), wall)
            w.write("/msv/sim/ground_truth", cv.odometry_msg(t, eta, nu), wall + 1)
            if k % 5 == 0:
                w.write("/msv/allocation/actuators", cv.actuators_msg(t, rng.normal(size=5)), wall + 2)
        w.write("/msv/ais/obstacles", MarkerArray(), 1_700_000_000_000_000_000 + n * 1_000_000)
    return truth


def test_round_trip_with_ros_types(tmp_path):
    path = tmp_path / "run.mcap"
    truth = _write_sample(path)
    bag = read_bag(path)
    assert not bag.truncated
    assert {n: i.type for n, i in bag.topics.items()} == {
        "/clock": "rosgraph_msgs/msg/Clock",
        "/msv/sim/ground_truth": "nav_msgs/msg/Odometry",
        "/msv/allocation/actuators": "sensor_msgs/msg/JointState",
        "/msv/ais/obstacles": "visualization_msgs/msg/MarkerArray",
    }
    assert bag.count("sim/ground_truth") == 200 and bag.count("allocation/actuators") == 40
    t, eta, nu, P = bag.extract("sim/ground_truth", cv.from_odometry)
    np.testing.assert_allclose(t, [x[0] for x in truth], atol=1e-9)
    np.testing.assert_allclose(eta, np.array([x[1] for x in truth]), atol=1e-12)
    np.testing.assert_allclose(nu, np.array([x[2] for x in truth]), atol=1e-12)
    assert P.shape == (200, 6, 6)
    # publish_time = header stamp (sim time); log_time = the given receive time
    np.testing.assert_allclose(bag.publish_times("/clock"), t, atol=1e-9)
    assert bag.raw["/clock"][1].log_time - bag.raw["/clock"][0].log_time == 1_000_000
    # no header: publish_time = log_time
    (r,) = bag.raw["/msv/ais/obstacles"]
    assert r.publish_time == r.log_time
    # written without profiles: rosbag2's empty list; the type hash of the installed type
    assert bag.topics["/clock"].qos == "[]" and bagmod.parse_qos_yaml(bag.topics["/clock"].qos) == []
    assert bag.topics["/clock"].type_hash == bagmod.type_hash("rosgraph_msgs/msg/Clock")
    assert bag.topics["/clock"].type_hash.startswith("RIHS01_")


def test_schema_is_ros2_profile_and_decodable_by_mcap_ros2(tmp_path):
    path = tmp_path / "types.mcap"
    with BagWriter(path) as w:
        for i, cls in enumerate(PROJECT_TYPES):
            w.write(f"/t{i}", cls(), 1000 + i)
        w.write("/odom", cv.odometry_msg(2.5, np.array([1.0, 2.0, 0.3]), np.zeros(3)), 2000)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
        decoded = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    assert len(decoded) == len(PROJECT_TYPES) + 1
    odom = decoded["/odom"]
    # the dynamic decoder sees ENU: x = east = 2, y = north = 1
    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (2.0, 1.0)
    assert odom.header.stamp.sec == 2 and odom.header.stamp.nanosec == 500_000_000
    assert odom.child_frame_id == "base_link"


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not a bag at all")
    with pytest.raises(BagError, match="not a readable MCAP file"):
        read_bag(p)


_KILL_WRITER = textwrap.dedent("""
    import sys, time
    from std_msgs.msg import String
    from msv_tools.bag import BagWriter
    w = BagWriter(sys.argv[1], chunk_size=2048)
    k = 0
    while True:
        w.write("/count", String(data=str(k)), 1_000_000_000 + k)
        k += 1
        if k % 50 == 0:
            w.flush()                  # as the recorder's wall-clock timer does
        if k == 1000:
            print("ready", flush=True)
        time.sleep(0.0001)
""")


def test_sigkilled_writer_leaves_readable_prefix(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILL_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    bag = read_bag(path)
    assert bag.truncated
    values = [int(m.data) for m in bag.msgs("/count")]
    # a gap-free prefix: every message up to the last complete chunk, in order
    assert len(values) >= 1000
    assert values == list(range(len(values)))


def test_content_digest_ignores_receive_times_only(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    for path, shift, value in ((a, 0, 1.0), (b, 123_456, 1.0), (c, 0, 1.0 + 1e-12)):
        with BagWriter(path) as w:
            for k in range(10):
                w.write("/msv/controller/tau", cv.wrench_msg(0.01 * k, np.full(3, value), cv.Frame.BODY),
                        1000 + k + shift)
                w.write("/msv/controller/diagnostics",
                        cv.diagnostics_msg(0.01 * k, "controller", {"solve_time": 1e-4 * (k + shift)}),
                        1000 + k + shift)
    da, db, dc = (bagmod.content_digest(read_bag(p)) for p in (a, b, c))
    assert list(da) == ["/msv/controller/tau"]  # diagnostics excluded by default
    assert da == db  # other receive times, same content
    assert da != dc  # a 1e-12 difference in one value is a different content


def test_topic_rates_are_in_simulated_time(tmp_path):
    """msv_tools.summary.topic_rates: a stamped topic's rate is over its stamps; a topic without a header (the
    AIS MarkerArray) is timed through the recorded /clock, so a 1 Hz topic of a run 4x faster than real time
    shows 1 Hz, not 4 Hz."""
    from msv_tools.summary import topic_rates

    path = tmp_path / "rates.mcap"
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        for k in range(401):  # 20 s of simulated time at 20 Hz, 4x faster than real time
            t = 0.05 * k
            wall = t0 + int(round(t / 4.0 * 1e9))
            w.write("/clock", cv.clock_msg(t), wall)
            w.write("/msv/estimator/odometry", cv.odometry_msg(t, np.zeros(3), np.zeros(3)), wall + 1000)
            if k % 20 == 0:  # 1 Hz of simulated time
                w.write("/msv/ais/obstacles", MarkerArray(), wall + 2000)
    rates = topic_rates(read_bag(path))
    assert rates["/clock"] == (401, pytest.approx(20.0))
    assert rates["/msv/estimator/odometry"] == (401, pytest.approx(20.0))
    n, hz = rates["/msv/ais/obstacles"]
    assert n == 21 and hz == pytest.approx(1.0, rel=1e-3)


def test_run_parameters_round_trip_as_params_file(tmp_path):
    """msv-record --run-params/--scenario-file: one metadata record per node (a params file that
    ``--params-file`` takes back), the scenario text and the version; Bag.run_parameters reads them."""
    import yaml

    from msv_tools.record import write_run_metadata

    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({
        "/msv/msv_sim": {"ros__parameters": {"wind_speed": 5.0, "dt": 0.01, "u0": [1.0, 0.0]}},
        "/msv/msv_estimator": {"ros__parameters": {"window": 20}},
        "/**": {"ros__parameters": {"use_sim_time": True}},
    }))
    scenario = tmp_path / "dp_x.yaml"
    scenario.write_text("dp_x:\n  final_time: 10.0  # comment kept\n")
    path = tmp_path / "run.mcap"
    with BagWriter(path) as w:
        write_run_metadata(w, params, scenario, "dp_x")
        w.write("/clock", cv.clock_msg(0.0), 1000)
    bag = read_bag(path)
    assert bag.run_parameters() == {
        "/msv/msv_sim": {"wind_speed": 5.0, "dt": 0.01, "u0": [1.0, 0.0]},
        "/msv/msv_estimator": {"window": 20},
        "/**": {"use_sim_time": True},
    }
    assert bag.node_parameters("msv_sim") == {"use_sim_time": True, "wind_speed": 5.0, "dt": 0.01, "u0": [1.0, 0.0]}
    assert bag.node_parameters("nope") is None
    # each record's text is itself a params file of that node
    rec = bag.metadata["msv_params:/msv/msv_sim"]
    assert yaml.safe_load(rec["yaml"]) == {"/msv/msv_sim": {"ros__parameters": {
        "wind_speed": 5.0, "dt": 0.01, "u0": [1.0, 0.0]}}}
    assert bag.scenario_text == scenario.read_text()
    assert bag.metadata["msv_scenario"]["name"] == "dp_x"
    assert set(bag.version) == {"version", "git_revision"} and bag.version["version"] == "0.1.0"
    assert read_bag(path).run_parameters() == bag.run_parameters()
    # an old bag: nothing recorded
    old = tmp_path / "old.mcap"
    with BagWriter(old) as w:
        w.write("/clock", cv.clock_msg(0.0), 1000)
    assert read_bag(old).run_parameters() == {} and read_bag(old).scenario_text is None


def test_run_parameter_records_are_params_files_rcl_accepts(tmp_path):
    """One value object under two names (a shared u0) must not become a YAML alias: rcl refuses them."""
    u0 = [15.0, 0.0, 15.0]
    text = bagmod.params_yaml("/msv/msv_sim", {"u0": u0, "u_init": u0})
    assert "&" not in text and "*" not in text
    import yaml

    assert yaml.safe_load(text) == {"/msv/msv_sim": {"ros__parameters": {"u0": u0, "u_init": u0}}}
    f = tmp_path / "p.yaml"
    f.write_text(text)
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(args=["x", "--ros-args", "--params-file", str(f)], context=ctx)  # raises on aliases
    rclpy.shutdown(context=ctx)
