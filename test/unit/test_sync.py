"""msv_ros.sync: the lockstep input synchronizer's logic, on a fake wall clock (no rclpy spinning)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from msv_ros.sync import RENAMED, ExactTimeSync, PeriodicSchedule, Release, poll_period, validate_sync


@dataclass
class Cfg:
    sync_timeout: float = 0.5
    sync_give_up: int = 3


class Rig:
    """A node: the latest stamp per input, the answers it gave, the problems it reported; a fake wall clock."""

    def __init__(self, cfg: Cfg | None = None, **kwargs: object) -> None:
        self.cfg = cfg or Cfg()
        self.now = 0.0
        self.stamps: dict[str, float] = {}
        self.answers: list[tuple[float, str, Release]] = []
        self.problems: list[str] = []
        self.sync: ExactTimeSync[str] = ExactTimeSync(
            self.lacking, lambda t, p, why: self.answers.append((t, p, why)), lambda: self.cfg,
            lambda key, text: self.problems.append(key), clock=lambda: self.now, **kwargs)  # type: ignore[arg-type]

    def lacking(self, t: float, _: str) -> list[str]:
        return [n for n, s in self.stamps.items() if s < t]

    def arrive(self, name: str, t: float) -> None:
        self.stamps[name] = t
        self.sync.update()


def test_trigger_waits_for_the_input_of_its_stamp_then_is_answered_once() -> None:
    r = Rig()
    r.stamps = {"d": 0.0}
    assert not r.sync.trigger(0.1, "x1")  # d of 0.1 not here yet
    assert r.answers == []
    r.now = 0.2
    r.sync.poll()  # not yet timed out
    assert r.answers == []
    r.arrive("d", 0.1)
    assert r.answers == [(0.1, "x1", Release.READY)]
    r.sync.poll()
    r.arrive("d", 0.2)
    assert len(r.answers) == 1 and r.problems == [] and r.sync.held is None


def test_an_input_already_there_or_never_seen_does_not_hold_the_trigger() -> None:
    r = Rig()
    assert r.sync.trigger(0.1, "a")  # no input known: nothing to wait for
    r.stamps = {"d": 0.2}
    assert r.sync.trigger(0.2, "b")
    assert [a[2] for a in r.answers] == [Release.READY, Release.READY]


def test_timeout_uses_the_latest_values_and_gives_up_after_consecutive_misses() -> None:
    r = Rig(Cfg(sync_timeout=0.5, sync_give_up=3))
    r.stamps = {"d": 0.0}
    for k in range(3):
        t = 0.1 * (k + 1)
        r.sync.trigger(t, f"x{k}")
        r.now += 0.49
        r.sync.poll()
        assert len(r.answers) == k  # still waiting
        r.now += 0.01
        r.sync.poll()
        assert r.answers[-1] == (t, f"x{k}", Release.TIMEOUT)
        assert r.sync.misses["d"] == k + 1
    assert r.problems == ["sync_timeout_d"] * 3 + ["sync_given_up_d"]
    assert r.sync.trigger(0.4, "x3")  # given up: answered at once
    assert r.sync.waiting_for(0.4, "x3") == []


def test_a_hit_resets_the_misses_and_resume_waits_again() -> None:
    r = Rig(Cfg(sync_give_up=2))
    r.stamps = {"d": 0.0}
    r.sync.trigger(0.1, "a")
    r.now += 1.0
    r.sync.poll()
    assert r.sync.misses["d"] == 1
    r.sync.hit("d")
    assert r.sync.misses["d"] == 0
    for t in (0.2, 0.3):
        r.sync.trigger(t, "b")
        r.now += 1.0
        r.sync.poll()
    assert "d" in r.sync.given_up
    r.sync.hit("d")  # without resume a given-up input stays given up
    assert "d" in r.sync.given_up
    r.sync.hit("d", resume=True)
    assert "d" not in r.sync.given_up and r.sync.misses["d"] == 0
    assert not r.sync.trigger(0.4, "c")


def test_newer_trigger_overtakes_the_waiting_one_first() -> None:
    r = Rig()
    r.stamps = {"d": 0.0}
    r.sync.trigger(0.1, "old")
    r.sync.trigger(0.2, "new")
    assert r.answers == [(0.1, "old", Release.OVERTAKEN)]
    assert r.problems == [] and r.sync.misses == {}  # not counted by default
    r.arrive("d", 0.2)
    assert r.answers[-1] == (0.2, "new", Release.READY)


def test_overtaken_counts_a_miss_when_asked() -> None:
    r = Rig(Cfg(sync_give_up=1), count_overtaken=True)
    r.stamps = {"d": 0.0}
    r.sync.trigger(0.1, "old")
    r.sync.trigger(0.2, "new")  # waits? no: d was given up by the overtaken one
    assert r.problems == ["sync_overtaken_d", "sync_given_up_d"]
    assert r.answers == [(0.1, "old", Release.OVERTAKEN), (0.2, "new", Release.READY)]


def test_zero_timeout_never_waits_and_zero_give_up_never_gives_up() -> None:
    r = Rig(Cfg(sync_timeout=0.0))
    r.stamps = {"d": 0.0}
    assert r.sync.trigger(0.1, "a")
    assert r.answers == [(0.1, "a", Release.READY)] and r.problems == []
    r = Rig(Cfg(sync_give_up=0))
    r.stamps = {"d": 0.0}
    for k in range(10):
        r.sync.trigger(0.1 * (k + 1), "a")
        r.now += 1.0
        r.sync.poll()
    assert r.sync.given_up == set() and r.sync.misses["d"] == 10


def test_per_input_give_up_and_reset() -> None:
    r = Rig(Cfg(sync_give_up=3), give_up_after={"u": 1})
    r.stamps = {"u": 0.0, "d": 0.0}
    r.sync.trigger(0.1, "a")
    r.now += 1.0
    r.sync.poll()
    assert r.sync.given_up == {"u"}
    r.sync.trigger(0.2, "b")
    r.sync.reset()  # a restarted run: the waiting one is released, the history forgotten
    assert r.answers[-1] == (0.2, "b", Release.OVERTAKEN)
    assert r.sync.given_up == set() and r.sync.misses == {}


def test_drop_and_restart() -> None:
    r = Rig()
    r.stamps = {"d": 0.0}
    r.sync.trigger(0.1, "a")
    r.now = 0.4
    r.sync.restart()
    r.now = 0.8  # 0.4 s after the restart: not timed out
    r.sync.poll()
    assert r.answers == []
    held = r.sync.drop()
    assert held is not None and held.payload == "a" and r.sync.held is None
    r.now = 5.0
    r.sync.poll()
    assert r.answers == []  # dropped: never released


def test_periodic_schedule_learns_the_period_and_is_due_on_it() -> None:
    s = PeriodicSchedule(0.05)
    assert s.due(0.0) and s.due(0.1) and not s.due(0.07)  # before the first: every multiple of the period
    assert not s.note(0.0)
    assert not s.due(0.05)  # no period learned yet
    assert not s.note(0.05)  # the first interval: not yet "on schedule"
    assert s.due(0.1) and not s.due(0.15)
    assert s.note(0.1)  # the same interval again
    assert not s.note(0.3)  # a gap: off schedule, new period 0.2
    assert s.due(0.5)


def test_validation_and_the_renamed_parameters() -> None:
    validate_sync(Cfg(0.0, 0))
    with pytest.raises(ValueError, match="sync_timeout"):
        validate_sync(Cfg(-1.0, 3))
    with pytest.raises(ValueError, match="sync_timeout"):
        validate_sync(Cfg(float("nan"), 3))
    with pytest.raises(ValueError, match="> 0"):
        validate_sync(Cfg(0.0, 3), allow_no_wait=False)
    with pytest.raises(ValueError, match="sync_give_up"):
        validate_sync(Cfg(0.5, -1))
    assert {"pair_timeout", "odometry_timeout", "sync_measurements"} <= set(RENAMED)
    assert all(v.startswith("sync_timeout") for v in RENAMED.values())
    assert poll_period(0.05) == pytest.approx(0.005) and poll_period(2.0) == 0.01 and poll_period(0.0) == 0.001
