"""The tools on a tiny real graph (msv_tools.smoke): launch, record, crash, Ctrl-C, SIGKILL, replay, topic."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from msv_ros import convert as cv
from msv_tools.bag import BagWriter, read_bag
from msv_tools.launch import StopReason, launch_scenario

pytestmark = pytest.mark.integration

PY = sys.executable
SMOKE_DT = 0.01


def _check_ground_truth(bag, t_max: float) -> np.ndarray:
    t, eta, nu, _ = bag.extract("sim/ground_truth", cv.from_odometry)
    d = np.diff(t)
    np.testing.assert_allclose(d, SMOKE_DT, atol=1e-9)  # no message lost, in order
    np.testing.assert_allclose(eta[:, 0], t * 1.0, atol=1e-9)  # smoke vessel moves north at 1 m/s
    assert t[-1] <= t_max + 1e-9
    return t


def test_launch_runs_to_final_time_and_records(tmp_path, ros_domain):
    count_file = tmp_path / "count.txt"
    # speed 4: 400 steps/s wall, which the Python listener (executor) follows without loss
    res = launch_scenario("_smoke", {"listener": {"count_file": str(count_file)}, "sim": {"speed": 4}},
                          duration=2.0,
                          domain_id=ros_domain, bag_dir=tmp_path, log_dir=tmp_path / "logs", timeout=90)
    assert res.returncode == 0 and res.reason is StopReason.FINAL_TIME, res
    assert res.sim_time is not None and res.sim_time >= 2.0
    assert res.exit_codes["recorder"] == 0 and not res.died
    bag = read_bag(res.bag_path)
    assert not bag.truncated
    assert bag.metadata["msv_record"]["scenario"] == "_smoke"
    t = _check_ground_truth(bag, t_max=res.sim_time)
    assert t[0] == 0.0 and t[-1] >= 1.9  # recorded from the first step on
    clock = bag.publish_times("/clock")
    assert clock[0] == 0.0 and np.all(np.diff(clock) > 0)
    # the listener got its parameter and the stream (a Python node on a loaded machine may drop a few)
    assert 0.9 * bag.count("sim/ground_truth") <= int(count_file.read_text()) <= bag.count("sim/ground_truth")
    assert "real-time factor" in res.summary and "/msv/sim/ground_truth" in res.summary
    params = yaml.safe_load((tmp_path / "logs" / "params.yaml").read_text())
    assert params["/msv/sim"]["ros__parameters"]["final_time"] == 2.0  # --duration, given to the sim node
    assert params["/msv/listener"]["ros__parameters"]["count_file"] == str(count_file)
    # every node's resolved parameters (defaults included) and the scenario's text are in the bag
    from msv_tools.scenario import find_scenario
    from msv_tools.smoke import SmokeSimConfig

    sim = bag.node_parameters("sim")
    assert sim is not None and sim["speed"] == 4.0 and sim["final_time"] == 2.0 and sim["use_sim_time"] is True
    assert sim["crash_at"] == SmokeSimConfig().crash_at  # a default nobody set
    assert bag.node_parameters("listener")["count_file"] == str(count_file)
    assert bag.scenario_text == find_scenario("_smoke").read_text()


def test_launch_reports_a_crashing_node(tmp_path, ros_domain):
    res = launch_scenario("_smoke", {"sim": {"crash_at": 0.5}}, duration=30.0, domain_id=ros_domain,
                          bag_dir=tmp_path, log_dir=tmp_path / "logs", timeout=90)
    assert res.returncode == 1 and res.reason is StopReason.NODE_DIED
    assert res.died == {"sim": 1}
    assert "deliberate crash" in (tmp_path / "logs" / "sim.log").read_text()
    bag = read_bag(res.bag_path)
    assert not bag.truncated  # the recorder finished the file after the crash
    _check_ground_truth(bag, t_max=0.5)


def test_launch_reports_a_crashing_node_in_a_container(tmp_path, ros_domain):
    """--compose: the nodes run in one msv-container process; a crash of one takes the container down, the
    launcher names the container and its nodes, the traceback names the node, and the bag is complete."""
    res = launch_scenario("_smoke", {"sim": {"crash_at": 0.5}}, duration=30.0, domain_id=ros_domain,
                          bag_dir=tmp_path, log_dir=tmp_path / "logs", timeout=90, compose=True)
    assert res.returncode == 1 and res.reason is StopReason.NODE_DIED
    assert res.died == {"container": 1}
    log = (tmp_path / "logs" / "container.log").read_text()
    assert "deliberate crash" in log and "in node /msv/sim" in log
    bag = read_bag(res.bag_path)
    assert not bag.truncated
    _check_ground_truth(bag, t_max=0.5)


def test_ctrl_c_leaves_a_complete_bag(tmp_path, ros_env):
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen([PY, "-m", "msv_tools.launch", "_smoke", "--duration", "100", "--set", "sim.speed=2",
                             "-o", str(out), "--log-dir", str(tmp_path / "logs"), "--domain-id",
                             ros_env["ROS_DOMAIN_ID"]], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the bag (read while written) holds data, then Ctrl-C
            time.sleep(0.3)
            if out.exists():
                partial = read_bag(out)
                if "/msv/sim/ground_truth" in partial.topics and partial.count("sim/ground_truth") > 10:
                    break
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout
    assert "stopping: interrupted" in stdout and f"bag: {out}" in stdout
    bag = read_bag(out)
    assert not bag.truncated and bag.count("sim/ground_truth") > 10
    _check_ground_truth(bag, t_max=100.0)


def test_sigkilled_recorder_leaves_readable_prefix(tmp_path, ros_env):
    out = tmp_path / "killed.mcap"
    sim = subprocess.Popen([PY, "-m", "msv_tools.smoke", "sim", "--ros-args", "-r", "__ns:=/msv",
                            "-p", "speed:=5.0", "-p", "wait_truth_subscribers:=1"], env=ros_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rec = subprocess.Popen([PY, "-m", "msv_tools.record", "--known", "-o", str(out), "--flush-period", "0.2"],
                           env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (out.exists() and out.stat().st_size > 20000):
            time.sleep(0.1)
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        for p in (rec, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(10)
    bag = read_bag(out)
    assert bag.truncated
    assert bag.count("sim/ground_truth") > 50
    _check_ground_truth(bag, t_max=1e6)  # a gap-free prefix


def _synthetic_bag(path: Path, n: int = 100) -> None:
    with BagWriter(path) as w:
        for k in range(n):
            t = k * SMOKE_DT
            wall = 1_000_000_000_000 + k * 2_000_000  # recorded at 500 Hz wall
            w.write("/clock", cv.clock_msg(t), wall)
            w.write("/msv/sim/ground_truth", cv.odometry_msg(t, np.array([t, 0.0, 0.0]), np.zeros(3)), wall + 1)
            w.write("/msv/controller/tau", cv.wrench_msg(t, np.ones(3), cv.Frame.BODY), wall + 2)


def test_replay_into_a_listener(tmp_path, ros_env):
    src = tmp_path / "src.mcap"
    _synthetic_bag(src, n=100)
    count_file = tmp_path / "count.txt"
    listener = subprocess.Popen([PY, "-m", "msv_tools.smoke", "listener", "--ros-args", "-r", "__ns:=/msv",
                                 "-p", f"count_file:={count_file}"], env=ros_env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        rep = subprocess.run([PY, "-m", "msv_tools.replay", str(src), "--rate", "0.5", "--wait", "20",
                              "--topics", "sim/ground_truth", "/clock"], env=ros_env, capture_output=True,
                             text=True, timeout=90)
        wall = time.monotonic() - t0
        assert rep.returncode == 0, rep.stderr
        # paced: 100 messages over 0.198 s of recording at rate 0.5 -> about 0.4 s (plus start-up)
        assert "200 messages on 2 topics" in rep.stdout and "/msv/controller/tau" not in rep.stdout
        assert wall > 0.39
    finally:
        listener.send_signal(signal.SIGINT)
        listener.wait(20)
    assert int(count_file.read_text()) == 100


def test_topic_list_echo_info(tmp_path, ros_env):
    sim = subprocess.Popen([PY, "-m", "msv_tools.smoke", "sim", "--ros-args", "-r", "__ns:=/msv",
                            "-p", "speed:=1.0"], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def topic(*args: str) -> str:
            r = subprocess.run([PY, "-m", "msv_tools.topic", "--timeout", "30", *args], env=ros_env,
                               capture_output=True, text=True, timeout=60)
            assert r.returncode == 0, r.stderr
            return r.stdout

        for _ in range(10):  # discovery can take a while on a loaded machine
            listing = topic("list", "-t", "--spin-time", "2")
            if "/msv/sim/ground_truth [nav_msgs/msg/Odometry]" in listing:
                break
        assert "/msv/sim/ground_truth [nav_msgs/msg/Odometry]" in listing
        assert "/clock [rosgraph_msgs/msg/Clock]" in listing
        docs = [d for d in yaml.safe_load_all(topic("echo", "sim/ground_truth", "-n", "2")) if d]
        assert len(docs) == 2
        assert docs[0]["header"]["frame_id"] == "map" and docs[0]["child_frame_id"] == "base_link"
        assert len(docs[0]["pose"]["covariance"]) == 36
        # north motion appears as +y in ENU
        assert docs[1]["pose"]["pose"]["position"]["y"] >= docs[0]["pose"]["pose"]["position"]["y"]
        info = topic("info", "sim/ground_truth")
        assert "Type: nav_msgs/msg/Odometry" in info and "Publisher count: 1" in info
    finally:
        sim.send_signal(signal.SIGINT)
        sim.wait(20)


def test_realtime_parameters_apply_only_in_realtime_runs(tmp_path):
    """``realtime_parameters`` of a scenario are merged over ``parameters`` in real-time runs only, under the
    command-line overrides; a section for a node the scenario does not run is an error."""
    from msv_tools.launch import Mode, ScenarioError, load_scenario

    lock = load_scenario("dp_lumped", mode=Mode.LOCKSTEP)
    rt = load_scenario("dp_lumped", mode=Mode.REALTIME)
    assert "nlp_deadline" not in lock.parameters["msv_allocation"]
    assert lock.parameters["msv_allocation"]["nlp_max_cpu_time"] == 0.5
    assert rt.parameters["msv_allocation"]["nlp_deadline"] == 0.004
    assert rt.parameters["msv_allocation"]["nlp_max_cpu_time"] == 0.004
    assert rt.parameters["msv_allocation"]["sync_timeout"] == 0.5  # the rest of `parameters` is kept
    over = load_scenario("dp_lumped", mode=Mode.REALTIME, overrides={"msv_allocation": {"nlp_deadline": 0.002}})
    assert over.parameters["msv_allocation"]["nlp_deadline"] == 0.002
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario:\n  final_time: 1.0\n  nodes:\n    - {name: msv_sim, executable: msv-sim}\n"
                   "realtime_parameters:\n  nobody:\n    ros__parameters: {x: 1}\n")
    load_scenario(bad, mode=Mode.LOCKSTEP)  # not read in lockstep
    with pytest.raises(ScenarioError, match="realtime_parameters.nobody: no such node"):
        load_scenario(bad, mode=Mode.REALTIME)


def test_runtime_parameter_changes_are_recorded_and_fixed_ones_refused(tmp_path, ros_domain, rclpy_context):
    """While a launched run goes on, a parameter set through the node's service is answered as the node decides:
    a fixed one is refused with its reason (and nothing changes), an accepted one is in the bag as a
    /parameter_events message (rcl_interfaces/msg/ParameterEvent), as rosbag2 users record it."""
    import threading

    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    result = {}
    run = threading.Thread(target=lambda: result.setdefault("res", launch_scenario(
        "_smoke", {"sim": {"speed": 2}}, duration=12.0, domain_id=ros_domain, bag_dir=tmp_path,
        log_dir=tmp_path / "logs", timeout=120)))
    run.start()
    node = Node("param_setter", context=rclpy_context)  # root namespace, no /clock: not a foreign graph
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)

    def set_param(name: str, value: ParameterValue) -> tuple[bool, str]:
        client = node.create_client(SetParameters, "/msv/listener/set_parameters")
        deadline = time.monotonic() + 60.0
        while not client.service_is_ready():
            assert time.monotonic() < deadline, "listener not up"
            ex.spin_once(timeout_sec=0.1)
        future = client.call_async(SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
        while not future.done():
            assert time.monotonic() < deadline
            ex.spin_once(timeout_sec=0.05)
        r = future.result().results[0]
        return r.successful, r.reason

    try:
        # wait for simulated time to run (the recorder subscribed, the start gate open)
        deadline = time.monotonic() + 60.0
        while not (tmp_path / "logs" / "recorder.status.json").exists() or node.count_publishers("/clock") == 0:
            assert time.monotonic() < deadline
            time.sleep(0.2)
        time.sleep(2.0)
        ok, reason = set_param("count_file", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                            string_value="/tmp/elsewhere"))
        assert not ok and "count_file is fixed while the node runs" in reason, reason
        ok, reason = set_param("use_sim_time", ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False))
        assert ok, reason
    finally:
        ex.shutdown()
        node.destroy_node()
        run.join(150)
    res = result["res"]
    assert res.returncode == 0, res
    events = read_bag(res.bag_path).msgs("/parameter_events")
    changed = [(e.node, p.name, p.value.bool_value) for e in events for p in e.changed_parameters]
    assert ("/msv/listener", "use_sim_time", False) in changed, changed
    assert not any(name == "count_file" for _, name, _ in changed)
