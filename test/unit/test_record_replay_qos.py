"""msv-record / msv-replay on a live graph: the publishers' offered QoS and type hash into the bag, back out of
``msv-replay`` as a subscriber sees them, latched topics latched for a late subscriber, and what a SIGKILLed
recorder loses (at most one flush period) before ``msv-bag recover`` makes the bag whole."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_ros import qos as msv_qos
from msv_tools import bag as bagmod
from msv_tools.bag import read_bag
from msv_tools.recover import truncation_note
from msv_tools.replay import replay, replay_qos

PY = sys.executable
BEST_EFFORT_7 = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                           durability=DurabilityPolicy.VOLATILE)
LATCHED_3 = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=3, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _wait(cond, timeout: float, spin: SingleThreadedExecutor | None = None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        if spin is not None:
            spin.spin_once(timeout_sec=0.05)
        else:
            time.sleep(0.05)
    return cond()


def _start_recorder(out: Path, env: dict[str, str], *extra: str) -> tuple[subprocess.Popen, Path]:
    ready = out.parent / f"{out.name}.ready"
    rec = subprocess.Popen([PY, "-m", "msv_tools.record", "--known", "--all", "-o", str(out), "--ready-file",
                            str(ready), "--discover-period", "0.1", *extra], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert _wait(ready.exists, 60), "recorder not ready"
    return rec, ready


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> str:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    return out or ""


def _record_publishers(tmp_path: Path, ctx, env) -> tuple[Path, dict[str, list]]:
    """Record /msv/guidance/reference (the project's LATCHED) and /chatter with two publishers of different
    QoS; returns the bag and each topic's publishers as discovered by a third node."""
    out = tmp_path / "qos_run"
    node = Node("qos_pubs", namespace="/msv", context=ctx)
    ref = node.create_publisher(MultiDOFJointTrajectory, "guidance/reference", msv_qos.LATCHED)
    a = node.create_publisher(String, "/chatter", BEST_EFFORT_7)
    b = node.create_publisher(String, "/chatter", LATCHED_3)
    rec, _ = _start_recorder(out, env)
    try:
        probe = Node("probe", context=ctx)
        assert _wait(lambda: len(probe.get_publishers_info_by_topic("/chatter")) == 2, 30)
        ref.publish(MultiDOFJointTrajectory(joint_names=["vessel"]))
        # wait for the recorder to subscribe to the discovered /chatter (both publishers matched)
        assert _wait(lambda: a.get_subscription_count() >= 1 and b.get_subscription_count() >= 1, 30)
        time.sleep(0.5)
        for k in range(20):
            a.publish(String(data=f"a{k}"))
            b.publish(String(data=f"b{k}"))
            time.sleep(0.01)
        time.sleep(1.0)
        discovered = {t: probe.get_publishers_info_by_topic(t) for t in ("/chatter", "/msv/guidance/reference")}
    finally:
        log = _stop(rec)
    assert rec.returncode == 0, log
    node.destroy_node()
    probe.destroy_node()
    return out, discovered


def test_recorder_stores_each_publishers_offered_qos_and_hash(tmp_path, rclpy_context, ros_env):
    out, discovered = _record_publishers(tmp_path, rclpy_context, ros_env)
    bag = read_bag(out)
    assert bag.count("/chatter") == 40 and bag.count("guidance/reference") == 1
    # one profile per publisher, as discovered (discovery carries no history/depth for a foreign topic)
    chatter = bagmod.parse_qos_yaml(bag.topics["/chatter"].qos)
    got = sorted((p.reliability, p.durability) for p in chatter)
    want = sorted((i.qos_profile.reliability, i.qos_profile.durability) for i in discovered["/chatter"])
    assert got == want == sorted([(ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
                                  (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)])
    assert [p.history for p in chatter] == [HistoryPolicy.UNKNOWN] * 2  # what rosbag2 records too
    # the project's topic: discovered policies, history and depth of the topic table (LATCHED: KEEP_LAST 1)
    (ref,) = bagmod.parse_qos_yaml(bag.topics["/msv/guidance/reference"].qos)
    (ref_info,) = discovered["/msv/guidance/reference"]
    assert (ref.reliability, ref.durability) == (ref_info.qos_profile.reliability, ref_info.qos_profile.durability)
    assert (ref.history, ref.depth) == (HistoryPolicy.KEEP_LAST, 1)
    assert ref.deadline == ref_info.qos_profile.deadline  # infinite, as the middleware reports it
    # the type hash the publishers announce, equal to the installed rosidl hash
    for topic, infos in discovered.items():
        assert bag.topics[topic].type_hash == str(infos[0].topic_type_hash)
        assert bag.topics[topic].type_hash == bagmod.type_hash(bag.topics[topic].type)
    # rosbags: the directory with metadata.yaml, hash-checked, every policy read
    with AnyReader([out]) as r:
        conns = {c.topic: c for c in r.connections}
        (q,) = conns["/msv/guidance/reference"].ext.offered_qos_profiles
        assert (q.history, q.depth, q.reliability, q.durability) == (
            QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
        assert {(q.reliability, q.durability) for q in conns["/chatter"].ext.offered_qos_profiles} == {
            (QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
            (QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)}


def test_qos_round_trip_through_replay(tmp_path, rclpy_context, ros_env):
    """Publisher QoS -> bag -> msv-replay -> what a subscriber's get_publishers_info_by_topic reports: the same
    reliability, durability and (discovered) depth as the original publishers; the replay's publishers are
    created with the recorded depth where the bag has it."""
    src = tmp_path / "src"
    with bagmod.BagWriter(src) as w:  # the profiles as the recorder writes them
        w.add_topic("/msv/guidance/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory", [msv_qos.LATCHED])
        w.add_topic("/be", "std_msgs/msg/String", [BEST_EFFORT_7])
        w.add_topic("/tl", "std_msgs/msg/String", [LATCHED_3])
        w.write("/msv/guidance/reference", MultiDOFJointTrajectory(joint_names=["v"]), 1_000)
        for k in range(5):
            w.write("/be", String(data=str(k)), 2_000 + k)
            w.write("/tl", String(data=str(k)), 2_000 + k)
    bag = read_bag(src)
    for topic, original in (("/msv/guidance/reference", msv_qos.LATCHED), ("/be", BEST_EFFORT_7),
                            ("/tl", LATCHED_3)):
        p = replay_qos(bag.topics[topic].qos)
        assert (p.reliability, p.durability, p.history, p.depth) == (
            original.reliability, original.durability, original.history, original.depth), topic
    # in process: the replay node's publishers as created
    node = Node("replay_probe", context=rclpy_context)
    replay(bag, node, ["/be", "/tl"], rate=0, wait=0.0)
    created = {p.topic_name: p.qos_profile for p in node.publishers if p.topic_name in ("/be", "/tl")}
    assert (created["/be"].depth, created["/be"].reliability) == (7, ReliabilityPolicy.BEST_EFFORT)
    assert (created["/tl"].depth, created["/tl"].durability) == (3, DurabilityPolicy.TRANSIENT_LOCAL)
    node.destroy_node()
    # across processes: original publishers and msv-replay's, as another participant discovers them
    probe = Node("probe", context=rclpy_context)
    orig = Node("orig", context=rclpy_context)
    orig_pubs = [orig.create_publisher(String, "/orig_be", BEST_EFFORT_7),
                 orig.create_publisher(String, "/orig_tl", LATCHED_3)]
    rep = subprocess.Popen([PY, "-m", "msv_tools.replay", str(src), "--rate", "0", "--wait", "0",
                            "--linger", "30"], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    try:
        assert _wait(lambda: all(probe.get_publishers_info_by_topic(t) for t in ("/be", "/tl", "/orig_be",
                                                                                 "/orig_tl")), 30)

        def seen(topic: str) -> tuple:
            (i,) = probe.get_publishers_info_by_topic(topic)
            return i.qos_profile.reliability, i.qos_profile.durability, i.qos_profile.depth

        assert seen("/be") == seen("/orig_be")
        assert seen("/tl") == seen("/orig_tl")
        assert seen("/be")[:2] == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
        assert seen("/tl")[:2] == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    finally:
        _stop(rep)
        del orig_pubs
        orig.destroy_node()
        probe.destroy_node()


def test_replay_keeps_the_reference_latched_for_a_late_subscriber(tmp_path, rclpy_context, ros_env):
    src = tmp_path / "ref"
    with bagmod.BagWriter(src) as w:
        w.add_topic("/msv/guidance/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory", [msv_qos.LATCHED])
        w.write("/msv/guidance/reference", MultiDOFJointTrajectory(joint_names=["vessel"]), 1_000)
        w.write("/msv/other", String(data="x"), 2_000)
    rep = subprocess.Popen([PY, "-m", "msv_tools.replay", str(src), "--rate", "0", "--wait", "0", "--linger", "30"],
                           env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = Node("late", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    got: list = []
    try:
        probe_ok = _wait(lambda: bool(node.get_publishers_info_by_topic("/msv/guidance/reference")), 30)
        assert probe_ok
        time.sleep(2.0)  # the replay has published everything (rate 0, no wait) before we subscribe
        node.create_subscription(MultiDOFJointTrajectory, "/msv/guidance/reference", got.append, msv_qos.LATCHED)
        assert _wait(lambda: bool(got), 20, spin=ex), "late subscriber got nothing"
        assert got[0].joint_names == ["vessel"]
    finally:
        ex.shutdown()
        node.destroy_node()
        _stop(rep)


FLUSH_PERIOD = 0.5


def test_sigkilled_recorder_loses_at_most_one_flush_period(tmp_path, rclpy_context, ros_env):
    """A recorder killed with SIGKILL: the bag holds every message up to the last closed chunk, which is at most
    --flush-period of wall time (plus the recording loop's latency) before the kill; msv-bag recover rewrites it
    so that rosbags opens it, and the report/replay note says where it ends."""
    out = tmp_path / "killed"
    node = Node("counter", namespace="/msv", context=rclpy_context)
    pub = node.create_publisher(String, "count", msv_qos.COMMAND)
    rec, _ = _start_recorder(out, ros_env, "--flush-period", str(FLUSH_PERIOD))
    try:
        assert _wait(lambda: pub.get_subscription_count() >= 1, 30)
        time.sleep(0.3)
        k = 0
        sent: list[int] = []  # wall time each message was published
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            pub.publish(String(data=str(k)))
            sent.append(time.time_ns())
            k += 1
            time.sleep(0.005)
        t_kill = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        if rec.poll() is None:
            rec.kill()
        node.destroy_node()
    assert not (out / "metadata.yaml").exists()
    bag = read_bag(out)
    assert bag.truncated
    values = [int(m.data) for m in bag.msgs("/msv/count")]
    assert values == list(range(len(values))) and len(values) > 50  # a gap-free prefix
    lost_s = (t_kill - sent[values[-1]]) * 1e-9  # how long before the kill the last kept one was published
    assert lost_s <= FLUSH_PERIOD + 0.5, f"lost the last {lost_s:.2f} s of messages"
    r = subprocess.run([PY, "-m", "msv_tools.recover", "recover", str(out)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    with AnyReader([out]) as ar:
        assert sum(1 for c, _, _ in ar.messages() if c.topic == "/msv/count") == len(values)
    assert truncation_note(read_bag(out)).startswith("truncated")
