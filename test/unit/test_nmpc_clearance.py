"""The NMPC's check of the previous plan (``PathFollowingNMPC._plan_clearance``) on a rollout that is not finite."""

from __future__ import annotations

import numpy as np
import pytest

from msv_controller.nmpc import NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.obstacles import Obstacle

BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])


def test_plan_with_a_non_finite_rollout_does_not_count_as_clear(monkeypatch: pytest.MonkeyPatch) -> None:
    """A previous plan whose inputs, applied from the current estimate, give non-finite states cannot be checked:
    its clearance is -inf (so the fallback does not keep it) instead of an exception out of step()."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=1, max_cpu_time=20.0))
    mpc.set_path(WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]]))
    x = mpc.model.initial_state()
    ship = Obstacle(mmsi=1, t_report=0.0, position=np.array([400.0, 30.0]), heading=0.0, sog=0.0, course=0.0,
                    polygon=BOX)
    plan = mpc.step(0.0, x, [ship])
    tau = np.zeros(3)
    assert np.isfinite(mpc._plan_clearance(plan, 0.0, x, tau))
    monkeypatch.setattr(mpc, "_rollout", lambda *a: np.full((mpc.cfg.N + 1, 6), np.nan))
    assert mpc._plan_clearance(plan, 0.0, x, tau) == -np.inf
