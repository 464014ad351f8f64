"""The MPC's target memory: newest report per MMSI, report delay, timeout, rejects."""

from __future__ import annotations

import numpy as np

from msv_controller.obstacle_memory import HISTORY, ObstacleMemory
from msv_model.obstacles import Obstacle

HULL = np.array([[10.0, 0.0], [-10.0, 4.0], [-10.0, -4.0]])


def ob(mmsi: int, t_report: float, north: float = 0.0, polygon: np.ndarray = HULL) -> Obstacle:
    return Obstacle(mmsi=mmsi, t_report=t_report, position=np.array([north, 0.0]), heading=0.0, sog=1.0,
                    course=0.0, polygon=polygon, name="")


def test_select_with_delay_gives_the_newest_old_enough_report() -> None:
    mem = ObstacleMemory()
    for t in (5.0, 6.0, 7.0):
        mem.add([ob(1, t, north=t)])
    mem.add([ob(1, 7.0, north=70.0)])  # the same report again (republished): replaces, no duplicate
    mem.add([ob(2, 7.0)])
    assert [o.t_report for o in mem._history[1]] == [5.0, 6.0, 7.0]
    assert [(o.mmsi, o.t_report) for o in mem.select(8.0, delay=2.0)] == [(1, 6.0)]  # MMSI 2 is too new
    newest = {o.mmsi: o for o in mem.select(8.0)}
    assert newest[1].position[0] == 70.0 and set(newest) == {1, 2}
    mem.add([ob(1, 4.0)])  # older than the history: ignored there, but it is the latest message
    assert [o.t_report for o in mem._history[1]] == [5.0, 6.0, 7.0]


def test_history_is_bounded_and_targets_expire_and_delete() -> None:
    mem = ObstacleMemory()
    for t in range(3 * HISTORY):
        mem.add([ob(1, float(t))])
    assert len(mem._history[1]) == HISTORY
    mem.add([ob(2, 100.0)])
    assert mem.expire(150.0, timeout=60.0) == 1 and len(mem) == 1  # MMSI 1 last reported at t = 23 s
    mem.delete([2, 99])
    assert len(mem) == 0 and mem.select(200.0) == []


def test_non_finite_or_degenerate_targets_are_rejected() -> None:
    mem = ObstacleMemory()
    inf_hull = HULL.copy()
    inf_hull[0, 0] = np.inf
    bad = [ob(1, 0.0, north=np.nan), ob(2, 0.0, polygon=HULL[:2]), ob(3, 0.0, polygon=inf_hull)]
    assert mem.add(bad + [ob(4, 0.0)]) == 3
    assert [o.mmsi for o in mem.select(1.0)] == [4]
