"""Two graphs on one domain: the launcher refuses a domain in use before anything starts, and a node reports
another node publishing on its own topics (msv_ros.graph.PublisherGuard)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty

from msv_ros import qos
from msv_ros.diagnostics import Diagnostics
from msv_ros.graph import MatchReporter, PublisherGuard
from msv_tools.launch import DomainInUseError, launch_scenario
from msv_tools.launch import main as launch_main


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return False


def test_launcher_refuses_a_domain_with_a_clock_publisher(rclpy_context, ros_domain: int, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    other = Node("other_sim", context=rclpy_context)
    other.create_publisher(Clock, "/clock", qos.CLOCK)
    try:
        with pytest.raises(DomainInUseError, match=rf"^ROS_DOMAIN_ID={ros_domain} is in use by another graph "
                                                   r"\(1 publisher\(s\) on /clock\)"):
            launch_scenario("_smoke", domain_id=ros_domain, log_dir=tmp_path / "logs", record=False, timeout=30)
        assert not (tmp_path / "logs").exists()  # refused before anything started
        rc = launch_main(["_smoke", "--domain-id", str(ros_domain), "--no-record", "--log-dir", str(tmp_path / "l")])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and f"ROS_DOMAIN_ID={ros_domain} is in use" in err[0]
    finally:
        other.destroy_node()


def test_launcher_refuses_a_domain_with_nodes_in_its_namespace(rclpy_context, ros_domain: int,
                                                               tmp_path: Path) -> None:
    other = Node("msv_estimator", namespace="/msv", context=rclpy_context)
    try:
        with pytest.raises(DomainInUseError, match=r"nodes /msv/msv_estimator"):
            launch_scenario("_smoke", domain_id=ros_domain, log_dir=tmp_path / "logs", record=False, timeout=30)
    finally:
        other.destroy_node()


def test_a_second_publisher_on_a_nodes_own_topic_is_reported(rclpy_context) -> None:
    owner = Node("owner", namespace="/msv", context=rclpy_context)
    intruder = Node("intruder", namespace="/other", context=rclpy_context)
    try:
        owner.diag = Diagnostics(owner, period=1.0)
        owner.create_publisher(Empty, "/clock", qos.CLOCK)
        owner.create_publisher(Empty, "sim/ground_truth", qos.COMMAND)
        reporter = MatchReporter(owner)  # every node's reporter brings the guard along
        guard = reporter.guard
        assert isinstance(guard, PublisherGuard)
        guard.check()
        assert guard.conflicts == {}  # our own publishers only; shared topics (/rosout, ...) never count
        intruder.create_publisher(Empty, "/clock", qos.CLOCK)
        intruder.create_publisher(Empty, "/msv/sim/ground_truth", qos.COMMAND)
        assert _wait(lambda: (guard.check(), len(guard.conflicts) == 2)[1])
        assert guard.conflicts == {"/clock": ["/other/intruder"], "/msv/sim/ground_truth": ["/other/intruder"]}
        assert owner.diag.counters["foreign_publisher"] == 2  # once per topic, not at every check
        guard.check()
        assert owner.diag.counters["foreign_publisher"] == 2
        assert "foreign_publisher" in owner.diag._message and "/other/intruder" in owner.diag._message
    finally:
        intruder.destroy_node()
        owner.destroy_node()


def test_launcher_stops_when_a_second_clock_appears_during_the_run(rclpy_context, ros_domain: int,
                                                                    tmp_path: Path) -> None:
    """A graph that appears after the launcher's check: the launcher does not follow its time (it once reported
    'final time reached', rc 0, on another graph's /clock), it stops with rc 2."""
    import threading

    from msv_tools.launch import StopReason

    result: dict[str, object] = {}
    run = threading.Thread(target=lambda: result.setdefault("res", launch_scenario(
        "_smoke", {"sim": {"speed": 2}}, duration=60.0, domain_id=ros_domain, record=False,
        log_dir=tmp_path / "logs", timeout=120)))
    run.start()
    probe = Node("probe", context=rclpy_context)
    try:
        assert _wait(lambda: probe.count_publishers("/clock") == 1, 60.0)  # the run's own sim is up
        time.sleep(1.0)
        probe.create_publisher(Clock, "/clock", qos.CLOCK)
        run.join(60)
    finally:
        probe.destroy_node()
        run.join(60)
    res = result["res"]
    assert res.reason is StopReason.FOREIGN_CLOCK and res.returncode == 2, res
    assert res.sim_time is not None and res.sim_time < 60.0
