"""The NMPC under AIS load: 1000 valid targets at once are capped to the NLP's obstacle slots, with culling."""

from __future__ import annotations

import numpy as np
import pytest

from msv_controller.nmpc import USABLE, NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.obstacles import Obstacle

STRAIGHT = WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]])
HULL = np.array([[40.0, 0.0], [30.0, 7.0], [-40.0, 7.0], [-40.0, -7.0], [30.0, -7.0]])


def fleet(n: int, seed: int) -> tuple[list[Obstacle], np.ndarray]:
    """n valid targets 600-1500 m from the origin (all inside the radar range), headings and speeds at random."""
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(600.0, 1500.0, n), rng.uniform(0.0, 2 * np.pi, n)
    pos = np.column_stack([r * np.cos(a), r * np.sin(a)])
    hdg = rng.uniform(-np.pi, np.pi, n)
    return [Obstacle(mmsi=1000 + i, t_report=0.0, position=pos[i], heading=float(hdg[i]),
                     sog=float(rng.uniform(0.0, 8.0)), course=float(hdg[i]), polygon=HULL) for i in range(n)], pos


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_thousand_targets_are_capped_to_the_slots(solver: str) -> None:
    """1000 targets in range, two iterations: the k_max closest to the vessel get the slots, the culling
    and the NLP see only those, and each iteration ends in a plan (a usable solve or a stated fallback)."""
    targets, pos = fleet(1000, seed=18)
    mpc = PathFollowingNMPC(NMPCConfig(k_max=4, max_cpu_time=20.0, solver=solver))
    mpc.set_path(STRAIGHT)
    x = mpc.model.initial_state()
    for i in range(2):
        closest = {1000 + int(j) for j in np.argsort(np.linalg.norm(pos - x[0:2], axis=1))[:4]}
        res = mpc.step(i * mpc.cfg.dt, x, targets)
        assert res.status in USABLE or res.fallback_used, res.message
        assert res.n_obstacles_before == 4
        assert set(mpc.obstacle_slots) == closest
        assert res.n_nlp_vars <= res.n_decision_vars == mpc.n_w  # the NLP does not grow with the targets
        assert len(mpc.last_culling.keep_mu) == 4  # culling ran over the slots only
        x = res.x_pred[1].copy()


def test_closest_targets_on_arrays_match_the_checks_one_by_one() -> None:
    """The array selection of the closest targets (``CollisionBlock._closest``) picks what the per-target checks
    pick, in the same order, with invalid targets (NaN position / speed / heading, a 3-vector position, a speed of
    None) 10 m from the vessel among 1000 valid ones skipped instead of rejecting the iteration."""
    targets, _ = fleet(1000, seed=5)
    bad = [Obstacle(mmsi=1, t_report=0.0, position=np.array([np.nan, -50.0]), heading=0.0, sog=1.0, course=0.0,
                    polygon=HULL),
           Obstacle(mmsi=2, t_report=0.0, position=np.array([110.0, -50.0]), heading=np.inf, sog=1.0, course=0.0,
                    polygon=HULL),
           Obstacle(mmsi=3, t_report=0.0, position=np.array([100.0, -40.0]), heading=0.0, sog=np.nan, course=0.0,
                    polygon=HULL)]
    blk = PathFollowingNMPC(NMPCConfig(k_max=4))._collision
    p = np.array([100.0, -50.0])
    for extra in (bad, bad + [Obstacle(mmsi=4, t_report=0.0, position=np.array([100.0, -45.0, 3.0]), heading=0.0,
                                       sog=1.0, course=0.0, polygon=HULL)],
                  bad + [Obstacle(mmsi=5, t_report=0.0, position=np.array([95.0, -50.0]), heading=0.0,
                                  sog=None, course=0.0, polygon=HULL)]):  # type: ignore[arg-type]
        given = targets[:500] + extra + targets[500:]
        fast = blk._closest(p, given, 6)
        slow = blk._closest_checked(p, given, 6)
        assert [o.mmsi for o in fast] == [o.mmsi for o in slow]
        assert len(fast) == 6 and not {o.mmsi for o in fast} & {1, 2, 3, 4, 5}
