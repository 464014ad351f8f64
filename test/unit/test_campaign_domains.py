"""ROS_DOMAIN_ID leases (msv_ros.domains), what campaign graph runs and the tests take: one holder per id on this
host, across processes; freed when the holder closes it or dies; the lowest free id of the range first."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from msv_ros import domains


def test_leases_are_exclusive_lowest_first_and_freed_on_release(tmp_path: Path) -> None:
    a = domains.acquire(40, 42, timeout=0, directory=tmp_path)
    b = domains.acquire(40, 42, timeout=0, directory=tmp_path)  # a second open file: flock refuses it too
    assert (a.domain, b.domain) == (40, 41)
    assert (tmp_path / "40").read_text().strip().isdigit()  # the holder's pid, for whoever looks
    # 42 is free but excluded (found in use by a graph that holds no lease): nothing left
    with pytest.raises(TimeoutError, match="no free ROS_DOMAIN_ID in 40..42"):
        domains.acquire(40, 42, timeout=0.0, directory=tmp_path, exclude={42})
    a.release()
    assert not a.held
    with domains.acquire(40, 42, timeout=0, directory=tmp_path) as again:
        assert again.domain == 40
    assert domains.try_acquire(40, tmp_path) is not None  # released by the with block
    b.release()


def test_a_lease_of_another_process_is_respected_and_dies_with_it(tmp_path: Path) -> None:
    code = ("import sys, time; from pathlib import Path; from msv_ros import domains; "
            f"lease = domains.acquire(50, 51, timeout=0, directory=Path({str(tmp_path)!r})); "
            "print(lease.domain, flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "50"
        mine = domains.acquire(50, 51, timeout=0, directory=tmp_path)
        assert mine.domain == 51
        with pytest.raises(TimeoutError):
            domains.acquire(50, 51, timeout=0.3, directory=tmp_path, poll=0.05)
        p.kill()  # the holder dies without releasing: the kernel drops its lock
        p.wait(10)
        assert domains.acquire(50, 51, timeout=5, directory=tmp_path, poll=0.05).domain == 50
    finally:
        if p.poll() is None:
            p.kill()


def test_ranges_parse_and_are_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    assert domains.parse_range("40-79") == (40, 79) == domains.parse_range("40..79")
    assert domains.parse_range([80, 99]) == (80, 99) and domains.parse_range("7") == (7, 7)
    for bad in ("79-40", "40-300", "x", "-1-3"):
        with pytest.raises(ValueError, match="domain id range"):
            domains.parse_range(bad)
    monkeypatch.delenv(domains.CAMPAIGN_RANGE_ENV, raising=False)
    assert domains.campaign_range() == domains.CAMPAIGN_RANGE == (40, 79)
    monkeypatch.setenv(domains.CAMPAIGN_RANGE_ENV, "60-69")
    assert domains.campaign_range() == (60, 69)
    # the tests' ids (test/conftest.py) are not the campaigns'
    from conftest import TEST_DOMAIN_MAX, TEST_DOMAIN_MIN

    assert not set(range(TEST_DOMAIN_MIN, TEST_DOMAIN_MAX + 1)) & set(range(40, 80))


def test_graph_run_holds_its_lease_while_it_runs_and_skips_a_domain_found_in_use(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """launch_graph (the campaign's graph runner): the launcher gets the leased id, which nobody else can take
    during the launch; a domain the launcher finds in use by a graph without a lease is left out."""
    from types import SimpleNamespace

    import msv_tools.launch as launch
    from msv_tools import campaign_core as core

    locks = tmp_path / "locks"
    monkeypatch.setenv(domains.LOCK_DIR_ENV, str(locks))
    monkeypatch.delenv("MSV_DDS_NETWORK", raising=False)
    calls: list[tuple[int, Any]] = []

    def fake_launch(name: str, overrides: Any, **kw: Any) -> Any:
        d = kw["domain_id"]
        calls.append((d, domains.try_acquire(d, locks)))  # None: the runner holds it
        if len(calls) == 1:
            raise launch.DomainInUseError(f"ROS_DOMAIN_ID={d} is in use by another graph")
        return SimpleNamespace(returncode=0, bag_path=kw["bag_path"], log_dir=kw["log_dir"], real_time_factor=1.0)

    monkeypatch.setattr(launch, "launch_scenario", fake_launch)
    spec = core.RunSpec(campaign="t", scenario="dp_lumped", runner="graph", seed=3, cell="-", overrides=(),
                        duration=1.0, version="t", out=str(tmp_path / "out"), domain_ids=(60, 62))
    res, domain = core.launch_graph(spec)
    assert [d for d, _ in calls] == [60, 61] and all(held is None for _, held in calls)
    assert domain == 61 and res.bag_path == tmp_path / "out" / "bags" / f"dp_lumped-seed3-{spec.key}"
    with domains.acquire(60, 62, timeout=0) as after:
        assert after.domain == 60  # released after the run
