"""Bags as rosbag2 Jazzy writes them, checked with readers we did not write (rosbags, mcap).

The layout (directory, ``metadata.yaml``, ``<name>_0.mcap``), QoS in rosbag2's string form per policy,
type hashes, the ``rosbag2`` metadata record; bad and cut bags given to the tools (one-line errors, exit 2,
"truncated at" banners) and ``msv-bag recover``.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.rosbag2 import Reader

from msv_ros import convert as cv
from msv_ros import qos as msv_qos
from msv_tools import bag as bagmod
from msv_tools import recover as recmod
from msv_tools.bag import BagError, BagWriter, read_bag

PY = sys.executable
T0 = 1_700_000_000_000_000_000

# every policy value a publisher can offer, with what rosbags must read it as
_REL = {ReliabilityPolicy.RELIABLE: QosReliability.RELIABLE,
        ReliabilityPolicy.BEST_EFFORT: QosReliability.BEST_EFFORT,
        ReliabilityPolicy.SYSTEM_DEFAULT: QosReliability.SYSTEM_DEFAULT,
        ReliabilityPolicy.BEST_AVAILABLE: QosReliability.BEST_AVAILABLE}
_DUR = {DurabilityPolicy.VOLATILE: QosDurability.VOLATILE,
        DurabilityPolicy.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL,
        DurabilityPolicy.SYSTEM_DEFAULT: QosDurability.SYSTEM_DEFAULT,
        DurabilityPolicy.BEST_AVAILABLE: QosDurability.BEST_AVAILABLE}
_HIST = {HistoryPolicy.KEEP_LAST: QosHistory.KEEP_LAST, HistoryPolicy.KEEP_ALL: QosHistory.KEEP_ALL,
         HistoryPolicy.SYSTEM_DEFAULT: QosHistory.SYSTEM_DEFAULT}
_LIVE = {LivelinessPolicy.AUTOMATIC: QosLiveliness.AUTOMATIC,
         LivelinessPolicy.MANUAL_BY_TOPIC: QosLiveliness.MANUAL_BY_TOPIC,
         LivelinessPolicy.SYSTEM_DEFAULT: QosLiveliness.SYSTEM_DEFAULT}


def _profiles() -> list[QoSProfile]:
    """Profiles that together use every policy value of each kind, in combinations where the integer values of
    different policies coincide (RELIABLE == KEEP_LAST == 1), with finite and infinite durations."""
    rels, durs, hists, lives = list(_REL), list(_DUR), list(_HIST), list(_LIVE)
    out = []
    for k in range(4):
        p = QoSProfile(history=hists[k % 3], depth=3 + k)
        p.reliability, p.durability, p.liveliness = rels[k], durs[(k + 1) % 4], lives[k % 3]
        p.deadline = Duration(seconds=1, nanoseconds=500_000_000 * (k % 2))
        p.lifespan = Duration(nanoseconds=2**63 - 1)  # RMW_DURATION_INFINITE
        p.liveliness_lease_duration = Duration(seconds=k)
        p.avoid_ros_namespace_conventions = k == 3
        out.append(p)
    return out


def _write_run(path: Path, n: int = 200, profiles: list[QoSProfile] | None = None) -> None:
    with BagWriter(path, chunk_size=4096) as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock", [msv_qos.CLOCK])
        w.add_topic("/msv/guidance/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory", [msv_qos.LATCHED])
        w.add_topic("/msv/multi", "std_msgs/msg/String", profiles or _profiles())
        for k in range(n):
            t = 0.05 * k
            wall = T0 + k * 10_000_000
            w.write("/clock", cv.clock_msg(t), wall)
            w.write("/msv/sim/ground_truth", cv.odometry_msg(t, np.array([t, 0.0, 0.0]), np.zeros(3)), wall + 1)
            if k == 0:
                w.write("/msv/guidance/reference", cv.MultiDOFJointTrajectory(), wall + 2)
            from std_msgs.msg import String

            w.write("/msv/multi", String(data=str(k)), wall + 3)


def test_policy_names_do_not_collapse():
    """Each policy has its own name table: RELIABLE, KEEP_LAST, TRANSIENT_LOCAL and AUTOMATIC are all 1."""
    for p in _profiles():
        d = bagmod.qos_dict(p)
        assert d["reliability"] == p.reliability.name.lower()
        assert d["durability"] == p.durability.name.lower()
        assert d["history"] == p.history.name.lower()
        assert d["liveliness"] == p.liveliness.name.lower()
    d = bagmod.qos_dict(msv_qos.LATCHED)
    assert (d["history"], d["depth"], d["reliability"], d["durability"]) == ("keep_last", 1, "reliable",
                                                                              "transient_local")


def test_qos_text_is_rosbag2s_form_and_parses_back():
    """The channel text: a YAML list, keys in rosbag2's order (qos.cpp encode), durations as sec/nsec; our parser
    reads back every policy and duration."""
    profiles = _profiles()
    text = bagmod.qos_yaml(profiles)
    items = yaml.safe_load(text)
    assert [list(i) for i in items] == [["history", "depth", "reliability", "durability", "deadline", "lifespan",
                                         "liveliness", "liveliness_lease_duration",
                                         "avoid_ros_namespace_conventions"]] * 4
    assert items[0]["lifespan"] == {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
    assert items[1]["deadline"] == {"sec": 1, "nsec": 500_000_000}
    back = bagmod.parse_qos_yaml(text)
    for a, b in zip(profiles, back, strict=True):
        assert (a.history, a.depth, a.reliability, a.durability, a.liveliness) == (
            b.history, b.depth, b.reliability, b.durability, b.liveliness)
        assert a.deadline == b.deadline and a.lifespan == b.lifespan
        assert a.liveliness_lease_duration == b.liveliness_lease_duration
        assert a.avoid_ros_namespace_conventions == b.avoid_ros_namespace_conventions
    assert bagmod.qos_yaml([]) == "[]"
    # rosbag2 metadata version <= 8 wrote the enums' integers: read too
    old = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline: {sec: 0, nsec: 0}\n" \
          "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n" \
          "  avoid_ros_namespace_conventions: false"
    (p,) = bagmod.parse_qos_yaml(old)
    assert (p.history, p.reliability, p.durability) == (HistoryPolicy.UNKNOWN, ReliabilityPolicy.RELIABLE,
                                                        DurabilityPolicy.VOLATILE)


def test_layout_is_rosbag2s(tmp_path):
    bag_dir = tmp_path / "dp_x-20261222T110000Z"
    _write_run(bag_dir)
    assert sorted(p.name for p in bag_dir.iterdir()) == ["dp_x-20261222T110000Z_0.mcap", "metadata.yaml"]
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["dp_x-20261222T110000Z_0.mcap"]
    assert meta["message_count"] == 200 * 3 + 1
    assert meta["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert meta["duration"] == {"nanoseconds": 199 * 10_000_000 + 3}
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/clock"]["message_count"] == 200
    assert topics["/clock"]["topic_metadata"]["serialization_format"] == "cdr"
    # the MCAP file: ros2 profile, ros2msg schemas, cdr channels with QoS and hash, the rosbag2 record
    with open(bag_dir / "dp_x-20261222T110000Z_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert ch.metadata["topic_type_hash"] == topics[ch.topic]["topic_metadata"]["type_description_hash"]
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == \
                topics[ch.topic]["topic_metadata"]["offered_qos_profiles"]
        (record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert yaml.safe_load(record.metadata["serialized_metadata"]) == meta


def test_rosbags_reads_every_policy_and_the_hashes(tmp_path):
    """rosbags opens the directory and the .mcap without a warning, reads each QoS policy as written (never
    UNKNOWN) and, for the directory, checks each topic's RIHS01 hash against the one it computes from the
    recorded message definition; the hashes are those of the installed Jazzy types."""
    bag_dir = tmp_path / "run"
    profiles = _profiles()
    _write_run(bag_dir, profiles=profiles)
    expected_hash = {"/clock": "rosgraph_msgs/msg/Clock", "/msv/sim/ground_truth": "nav_msgs/msg/Odometry",
                     "/msv/guidance/reference": "trajectory_msgs/msg/MultiDOFJointTrajectory",
                     "/msv/multi": "std_msgs/msg/String"}
    # hashes as rosidl generated them for Jazzy (share/<pkg>/msg/<Type>.json); two spelt out
    assert bagmod.type_hash("std_msgs/msg/String") == \
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert bagmod.type_hash("rosgraph_msgs/msg/Clock") == \
        "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564"
    for path in (bag_dir, bag_dir / "run_0.mcap"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with AnyReader([path]) as r:
                conns = {c.topic: c for c in r.connections}
                n = sum(1 for _ in r.messages())
                if path.is_dir():  # the directory reader compares metadata hashes with its own computation
                    for topic, type_name in expected_hash.items():
                        assert conns[topic].digest == bagmod.type_hash(type_name)
                        assert r.typestore.hash_rihs01(type_name) == bagmod.type_hash(type_name)
                msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(
                    connections=[conns["/msv/multi"]])]
        assert n == 601 and [m.data for m in msgs] == [str(k) for k in range(200)]
        got = conns["/msv/multi"].ext.offered_qos_profiles
        assert len(got) == len(profiles)
        for p, q in zip(profiles, got, strict=True):
            assert q.reliability == _REL[p.reliability] and q.durability == _DUR[p.durability]
            assert q.history == _HIST[p.history] and q.liveliness == _LIVE[p.liveliness]
            assert q.depth == p.depth
            assert q.deadline.sec * 10**9 + q.deadline.nsec == p.deadline.nanoseconds
            assert q.avoid_ros_namespace_conventions == p.avoid_ros_namespace_conventions
        (latched,) = conns["/msv/guidance/reference"].ext.offered_qos_profiles
        assert (latched.history, latched.depth, latched.reliability, latched.durability) == (
            QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
        for c in conns.values():
            for q in c.ext.offered_qos_profiles:
                assert "UNKNOWN" not in (q.history.name, q.reliability.name, q.durability.name, q.liveliness.name)
        with Reader(path) as r:
            assert r.message_count == 601
            assert r.start_time == T0


def test_read_bag_takes_directory_or_file(tmp_path):
    bag_dir = tmp_path / "run"
    _write_run(bag_dir, n=20)
    a, b = read_bag(bag_dir), read_bag(bag_dir / "run_0.mcap")
    assert a.file == b.file == bag_dir / "run_0.mcap"
    assert {k: v.count for k, v in a.topics.items()} == {k: v.count for k, v in b.topics.items()}
    assert bagmod.content_digest(a) == bagmod.content_digest(b)
    # a directory without metadata.yaml (recorder killed): its one .mcap
    (bag_dir / "metadata.yaml").unlink()
    assert read_bag(bag_dir).count("/clock") == 20
    with pytest.raises(BagError, match="exists and is not an empty directory"):
        BagWriter(bag_dir)


def _cut(src: Path, dst: Path, fraction: float) -> None:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])


def test_bad_bags_get_one_line_errors_rc2(tmp_path):
    """msv-replay / msv-report of a missing, zero-byte or non-MCAP file: one line on stderr, exit 2."""
    empty, text = tmp_path / "empty.mcap", tmp_path / "text.mcap"
    empty.write_bytes(b"")
    text.write_text("not a bag\n" * 20)
    for tool in ("msv_tools.replay", "msv_tools.report", "msv_tools.recover"):
        for path in (tmp_path / "missing.mcap", empty, text, tmp_path):
            args = ["info", str(path)] if tool == "msv_tools.recover" else [str(path)]
            r = subprocess.run([PY, "-m", tool, *args], capture_output=True, text=True, timeout=120)
            assert r.returncode == 2, (tool, path, r.stdout, r.stderr)
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and "Traceback" not in r.stderr, (tool, path, r.stderr)
            assert str(path.name) in lines[0]


def test_cut_bag_banner_and_recover(tmp_path):
    """A bag cut at 50 %: read up to its last complete chunk with a "truncated at t = ... s" note; rosbags
    refuses it; msv-bag recover rewrites it with summary and metadata.yaml (the original kept), after which
    rosbags reads it and our tools still say where it ends."""
    full = tmp_path / "full"
    _write_run(full, n=400)
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    _cut(full / "full_0.mcap", cut_dir / "cut_0.mcap", 0.5)
    bag = read_bag(cut_dir)
    assert bag.truncated
    n = bag.count("/clock")
    assert 50 < n < 400
    t_end = bag.publish_times("/clock")[-1]
    note = recmod.truncation_note(bag)
    assert note.startswith(f"truncated at t = {t_end:.2f} s")
    assert recmod.truncation_note(read_bag(full)) == ""
    with pytest.raises(Exception):  # noqa: B017 (rosbags: no summary, no metadata.yaml)
        with AnyReader([cut_dir]):
            pass
    r = subprocess.run([PY, "-m", "msv_tools.recover", "recover", str(cut_dir)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "truncated at t = " in r.stdout
    assert (cut_dir / "cut_0.mcap.truncated").stat().st_size == (full / "full_0.mcap").stat().st_size // 2
    rec = read_bag(cut_dir)
    assert not rec.truncated and rec.count("/clock") == n
    assert recmod.truncation_note(rec).startswith(f"truncated at t = {t_end:.2f} s (recovered")
    assert bagmod.content_digest(rec) == bagmod.content_digest(bag)
    with AnyReader([cut_dir]) as ar:
        assert sum(1 for _ in ar.messages()) == sum(i.count for i in rec.topics.values())
        (multi,) = [c for c in ar.connections if c.topic == "/msv/multi"]
        assert len(multi.ext.offered_qos_profiles) == 4
    # a complete bag is left alone
    r = subprocess.run([PY, "-m", "msv_tools.recover", "recover", str(full)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "nothing to recover" in r.stderr
