"""Shared test fixtures: ROS environment, one ROS_DOMAIN_ID per test, an rclpy context.

DDS stays on this host (the loopback + shared memory Fast DDS profile of msv_ros.dds) and every test that
starts ROS gets its own domain id in 80..99 (teammates use 61-79 by hand), locked against every other test
process on the machine (flock), so tests running in parallel - in one session (pytest-xdist) or by several
engineers at once - never see each other's topics.
"""

from __future__ import annotations

import itertools
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_DOMAIN_MIN, TEST_DOMAIN_MAX = 80, 99

# Applied at import, before any test imports rclpy: message packages and rmw are found via AMENT_PREFIX_PATH.
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# DDS on loopback + shared memory only (the project's Fast DDS profile; MSV_DDS_NETWORK is never set in tests)
os.environ.pop("MSV_DDS_NETWORK", None)
from msv_ros import dds as _dds  # noqa: E402
from msv_ros import domains as _domains  # noqa: E402

_dds.apply()

_span = TEST_DOMAIN_MAX - TEST_DOMAIN_MIN + 1
_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
_offset = (os.getpid() + 7 * int("".join(c for c in _worker if c.isdigit()) or 0)) % _span
_counter = itertools.count()


def next_domain_id() -> int:
    """A domain id in 80..99, different for consecutive calls of this process (cycles after 20)."""
    return TEST_DOMAIN_MIN + (_offset + next(_counter)) % _span


def acquire_domain_id(timeout: float = 120.0) -> tuple[int, int]:
    """A domain id in 80..99 that no other test process on this machine holds: (id, lock fd).

    Every test process (every engineer's) takes an exclusive ``flock`` on ``/tmp/msv_ros_domain_locks/<id>``
    (:mod:`msv_ros.domains`, as campaign graph runs do) for the duration of a test, so concurrent test runs
    never share a domain. Close the fd to release.
    """
    lease = _domains.acquire(TEST_DOMAIN_MIN, TEST_DOMAIN_MAX, timeout,
                             order=lambda: [next_domain_id() for _ in range(_span)])
    return lease.domain, lease.fd


# A default for code that calls rclpy.init() without the fixture (never domain 0).
os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """This test's own ROS_DOMAIN_ID (also set in os.environ for child processes and rclpy.init), held
    exclusively against other test processes on this machine for the duration of the test."""
    domain, fd = acquire_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    for var, value in _dds.environment().items():  # the loopback profile, in case a test changed it
        if var in (*_dds.PROFILE_VARS, _dds.RANGE_VAR):
            monkeypatch.setenv(var, value)
    try:
        yield domain
    finally:
        os.close(fd)


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """Environment for child processes (launcher, recorder, test nodes) of this test."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(ros_domain)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def rclpy_context(ros_domain: int) -> Iterator[object]:
    """An initialized rclpy Context on this test's domain, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
