"""DDS listens on loopback (and shared memory) only: the sockets of a real node process and of this test's own
participant, read from /proc (the process's socket inodes in /proc/<pid>/fd, their addresses in
/proc/<pid>/net/udp, udp6, tcp, tcp6)."""

from __future__ import annotations

import ipaddress
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from msv_ros import dds

pytestmark = pytest.mark.integration


def bound_addresses(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every IP socket the process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if fields[9] not in inodes:
                continue
            hex_ip, hex_port = fields[1].split(":")
            raw = bytes.fromhex(hex_ip)
            if len(raw) == 4:
                addr = socket.inet_ntoa(struct.pack("<I", int(hex_ip, 16)))
            else:  # four little-endian 32-bit words
                addr = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
            out.append((proto, addr, int(hex_port, 16)))
    return out


def non_loopback(sockets: list[tuple[str, str, int]]) -> list[tuple[str, str, int]]:
    bad = []
    for s in sockets:
        ip = ipaddress.ip_address(s[1])
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        if not ip.is_loopback:
            bad.append(s)
    return bad


def _start_sim(env: dict[str, str]) -> subprocess.Popen[str]:
    exe = Path(sys.executable).parent / "msv-sim"
    return subprocess.Popen([str(exe), "--ros-args", "-r", "__ns:=/msv", "-p", "wait_for_start:=true"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_discovered(ctx: object, name: str, timeout: float = 20.0) -> bool:
    from rclpy.node import Node

    node = Node("socket_probe", context=ctx)  # type: ignore[arg-type]
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if name in {n for n, _ in node.get_node_names_and_namespaces()}:
                return True
            time.sleep(0.2)
        return False
    finally:
        node.destroy_node()


def _user_env(ros_domain: int) -> dict[str, str]:
    """A user's shell as the README sets it (no profile variables): the node sets the profile itself."""
    env = {k: v for k, v in os.environ.items() if k not in (*dds.PROFILE_VARS, dds.NETWORK_ENV)}
    env.update(ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    return env


def test_a_node_and_this_process_listen_on_loopback_only(ros_domain: int, rclpy_context: object) -> None:
    sim = _start_sim(_user_env(ros_domain))
    try:
        assert _wait_discovered(rclpy_context, "msv_sim"), "the node was not discovered over loopback"
        time.sleep(1.0)  # every transport open
        node_sockets = bound_addresses(sim.pid)
        own = bound_addresses(os.getpid())
    finally:
        sim.terminate()
        out, _ = sim.communicate(timeout=20)
    assert node_sockets, "no socket found: the /proc reading is broken"
    assert not non_loopback(node_sockets), f"msv-sim listens beyond loopback: {node_sockets}"
    assert not non_loopback(own), f"the test's own participant listens beyond loopback: {own}"


def test_the_network_switch_opens_the_graph(ros_domain: int) -> None:
    """MSV_DDS_NETWORK=1: the same node listens on every interface (what the check above would catch)."""
    env = {**_user_env(ros_domain), dds.NETWORK_ENV: "1"}
    sim = _start_sim(env)
    try:
        time.sleep(4.0)
        node_sockets = bound_addresses(sim.pid)
    finally:
        sim.terminate()
        sim.communicate(timeout=20)
    assert non_loopback(node_sockets), node_sockets


def test_environment_settings() -> None:
    env = dds.environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"  # the profile, not rmw's own transports
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text() == dds.PROFILE_XML
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    mine = dds.environment({"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my.xml", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert mine["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/my.xml" and mine["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    net = dds.environment({**env, dds.NETWORK_ENV: "1"})
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in net and net["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                kids = Path(f"/proc/{p}/task/{task}/children").read_text().split()
                out += [int(k) for k in kids]
                todo += [int(k) for k in kids]
        except OSError:
            continue
    return out


def test_a_launched_graph_listens_on_loopback_only(ros_domain: int, tmp_path: Path) -> None:
    """msv-launch with the README's environment: the launcher, the recorder and every node process."""
    env = _user_env(ros_domain)
    launcher = subprocess.Popen([sys.executable, "-m", "msv_tools.launch", "_smoke", "--domain-id", str(ros_domain),
                                 "--duration", "30", "-q", "--bag-dir", str(tmp_path), "--log-dir",
                                 str(tmp_path / "logs")], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not (tmp_path / "logs" / "sim.log").exists() or len(_descendants(launcher.pid)) < 3:
            assert time.monotonic() < deadline and launcher.poll() is None, "the graph did not start"
            time.sleep(0.2)
        time.sleep(3.0)  # every participant up and matched
        pids = [launcher.pid, *_descendants(launcher.pid)]
        found = {pid: bound_addresses(pid) for pid in pids}
    finally:
        launcher.send_signal(2)
        launcher.communicate(timeout=60)
    python_pids = [p for p, s in found.items() if s]
    assert len(python_pids) >= 4, found  # launcher, recorder, sim, listener
    bad = {pid: non_loopback(s) for pid, s in found.items() if non_loopback(s)}
    assert not bad, bad
