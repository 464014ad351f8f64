"""The launch plan: built from the scenario before anything runs, printed by ``msv-launch --dry-run``."""

from __future__ import annotations

from pathlib import Path

import pytest

from msv_tools import launch
from msv_tools.scenario import ScenarioError


def test_plan_names_every_process_path_and_starts_nothing(tmp_path: Path) -> None:
    plan = launch.plan_launch("dp_lumped", {"msv_sim": {"seed": 3}}, duration=5.0, domain_id=33,
                              bag_path=tmp_path / "run", log_dir=tmp_path / "logs")
    assert [p.name for p in plan.processes] == [s.name for s in plan.scenario.nodes]
    assert plan.sim_process == "msv_sim"
    assert plan.recorder is not None and "--run-params" in plan.recorder.cmd
    assert str(plan.run_params_file) in plan.recorder.cmd and plan.domain_id == 33
    for p in plan.processes:
        assert str(plan.params_file) in p.cmd and f"__node:={p.name}" in p.cmd
    assert plan.scenario.final_time == 5.0
    assert not (tmp_path / "logs").exists() and not (tmp_path / "run").exists()  # nothing written


def test_composed_plan_has_one_container_and_the_bridge(tmp_path: Path) -> None:
    plan = launch.plan_launch("dp_lumped", compose=True, record=False, foxglove=0, domain_id=34,
                              log_dir=tmp_path)
    names = [p.name for p in plan.processes]
    assert names == [launch.CONTAINER, "msv_foxglove"] and plan.recorder is None and plan.bag is None
    assert plan.processes[0].members == tuple(s.name for s in plan.scenario.nodes)
    assert plan.sim_process == launch.CONTAINER and plan.foxglove_port == 0


def test_bad_input_is_refused_by_the_plan() -> None:
    with pytest.raises(ScenarioError, match="nearest known"):
        launch.plan_launch("dp_lumped", {"msv_sim": {"bogus": 1}})
    with pytest.raises(ScenarioError, match="busy polling"):
        launch.plan_launch("dp_lumped", compose=False, busy_poll=True)


def test_dry_run_prints_the_plan(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc = launch.main(["dp_lumped", "--dry-run", "--domain-id", "35", "--log-dir", str(tmp_path / "l"),
                      "-o", str(tmp_path / "b")])
    out = capsys.readouterr().out
    assert rc == 0 and "ROS_DOMAIN_ID=35" in out and "msv_controller: " in out and "recorder: " in out
    assert not (tmp_path / "l").exists()


def test_without_a_domain_id_the_launch_leases_the_lowest_free_one(tmp_path: Path, monkeypatch) -> None:
    """No --domain-id: the plan leaves it open, execute leases the lowest id of LAUNCH_RANGE no process holds and
    skips one that another graph uses without a lease (no DDS here: the watch is a stand-in)."""
    from msv_ros import domains

    monkeypatch.setenv(domains.LOCK_DIR_ENV, str(tmp_path / "locks"))
    monkeypatch.setattr(domains, "LAUNCH_RANGE", (5, 9))
    seen: list[int] = []

    class Watch:
        def __init__(self, domain: int, _ns: str) -> None:
            self.domain = domain
            seen.append(domain)

        def foreign_graph(self, _wait: float) -> str:
            return "a /clock publisher" if self.domain == 6 else ""

        def close(self) -> None:
            pass

    monkeypatch.setattr(launch, "_ClockWatch", Watch)
    plan = launch.plan_launch("dp_lumped", record=False, log_dir=tmp_path / "l")
    assert plan.domain_id is None and "lowest free id of 5..9" in plan.describe()
    held = domains.try_acquire(5)  # another launcher holds 5
    assert held is not None
    watch, lease = launch._leased_domain(plan)
    try:
        assert seen == [6, 7] and lease.domain == 7 == watch.domain  # 5 held, 6 in use by a foreign graph
        assert domains.try_acquire(7) is None  # held for the run
    finally:
        lease.release()
        held.release()
    assert domains.try_acquire(7) is not None  # released after it
