"""ROS_DOMAIN_ID leases: a domain id that no other process on this host holds, by ``flock``'ed lock files.

Two graphs on one ROS domain see each other's topics (two ``/clock`` publishers, commands from the wrong
controller). Every process of the project that starts a graph without a domain id given by hand takes a lease:
an exclusive, non-blocking ``flock`` on ``<lock dir>/<id>`` (default ``/tmp/msv_ros_domain_locks``, or
``$MSV_DOMAIN_LOCK_DIR``) for as long as the graph runs. The kernel drops the lock when the holder closes the
file or dies, so a crashed run never leaves an id taken. The tests (``test/conftest.py``, ids 80..99) and
campaign graph runs (:data:`CAMPAIGN_RANGE`, 40..79 by default) lock in the same directory, so even ranges
configured to overlap never hand one id to two of them.

A per-host lease is enough, on a cluster too: DDS listens on loopback and shared memory only
(:mod:`msv_ros.dds`), so participants on two hosts never discover each other and the same id on two hosts is
two separate domains. With the graph opened to the network (``MSV_DDS_NETWORK=1``) that no longer holds and
campaign graph runs refuse to start. Processes of one host that do not share ``/tmp`` (containers with their
own ``/tmp`` but the host's network) need ``MSV_DOMAIN_LOCK_DIR`` pointing to one shared directory.

Pure Python (no rclpy): the lease is taken before any participant exists.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass
from pathlib import Path

LOCK_DIR_ENV = "MSV_DOMAIN_LOCK_DIR"
#: ids of campaign graph runs (``msv-campaign``, runner ``graph``) unless the campaign or ``$MSV_CAMPAIGN_DOMAIN_IDS``
#: says otherwise; the tests use 80..99
CAMPAIGN_RANGE = (40, 79)
CAMPAIGN_RANGE_ENV = "MSV_CAMPAIGN_DOMAIN_IDS"
#: ids ``msv-launch`` leases when it is given none (``--domain-id``)
LAUNCH_RANGE = (1, 39)
#: the largest ROS_DOMAIN_ID Fast DDS maps to valid UDP ports (7400 + 250 id + offsets < 65536)
MAX_DOMAIN_ID = 232


def lock_dir() -> Path:
    """The directory of the lock files (``$MSV_DOMAIN_LOCK_DIR`` or ``<tmp>/msv_ros_domain_locks``)."""
    return Path(os.environ.get(LOCK_DIR_ENV) or Path(tempfile.gettempdir()) / "msv_ros_domain_locks")


def parse_range(value: str | Iterable[int]) -> tuple[int, int]:
    """``"40-79"``, ``"40..79"`` or ``(40, 79)`` -> (lo, hi), both inclusive, checked against 0..232."""
    try:
        if isinstance(value, str):
            text = value.replace("..", "-")
            lo_s, sep, hi_s = text.partition("-")
            lo, hi = int(lo_s), int(hi_s if sep else lo_s)
        else:
            lo, hi = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"domain id range {value!r}: expected LO-HI, e.g. 40-79") from None
    if not 0 <= lo <= hi <= MAX_DOMAIN_ID:
        raise ValueError(f"domain id range {value!r}: need 0 <= LO <= HI <= {MAX_DOMAIN_ID}")
    return lo, hi


def campaign_range() -> tuple[int, int]:
    """:data:`CAMPAIGN_RANGE`, or ``$MSV_CAMPAIGN_DOMAIN_IDS`` (``LO-HI``) of this host when set."""
    text = os.environ.get(CAMPAIGN_RANGE_ENV)
    return parse_range(text) if text else CAMPAIGN_RANGE


@dataclass
class DomainLease:
    """An exclusive hold on one ROS_DOMAIN_ID of this host until :meth:`release` (or the process ends)."""

    domain: int
    fd: int
    path: Path

    def release(self) -> None:
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)  # closing the file drops the flock
            self.fd = -1

    @property
    def held(self) -> bool:
        return self.fd >= 0

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def try_acquire(domain: int, directory: Path | None = None) -> DomainLease | None:
    """The lease of ``domain`` if no other holder has it now (never waits), else None."""
    d = directory or lock_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / str(int(domain))
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    with contextlib.suppress(OSError):  # the holder, for whoever looks (`cat /tmp/msv_ros_domain_locks/40`)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    return DomainLease(int(domain), fd, path)


def acquire(lo: int, hi: int, timeout: float = 120.0, *, order: Callable[[], Iterable[int]] | None = None,
            exclude: Collection[int] = (), directory: Path | None = None, poll: float = 0.2) -> DomainLease:
    """A lease on a free id in ``lo..hi`` (inclusive); waits up to ``timeout`` s for one to become free.

    Each sweep tries the ids of ``order()`` (default: ``lo`` upwards, so the lowest free id is taken) except
    ``exclude`` (ids found in use by a graph that holds no lease). :class:`TimeoutError` if none is free."""
    lo, hi = parse_range((lo, hi))
    deadline = time.monotonic() + timeout
    while True:
        for domain in (order() if order is not None else range(lo, hi + 1)):
            if domain in exclude or not lo <= domain <= hi:
                continue
            lease = try_acquire(domain, directory)
            if lease is not None:
                return lease
        if time.monotonic() >= deadline:
            raise TimeoutError(f"no free ROS_DOMAIN_ID in {lo}..{hi} for {timeout:g} s (lock files in "
                               f"{directory or lock_dir()})")
        time.sleep(poll)
