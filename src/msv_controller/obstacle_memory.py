"""The MPC's memory of AIS targets (no ROS): the latest report per MMSI, a short history for a reproducible
report delay, and the stale-target timeout.

The node (:mod:`msv_controller.mpc_node`) and the in-process runner (:mod:`msv_tools.inprocess_pf`) keep their
targets here, so that both hand the NMPC the same obstacles for the same reports.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from msv_model.obstacles import Obstacle

HISTORY = 8  # reports kept per target for the report delay


def usable(o: Obstacle) -> bool:
    """True when the target has a finite pose and speed and a polygon of at least three finite vertices that
    span an area (not all on one line or point: its convex hull, which the collision constraints need, would
    be flat and fail the whole solve)."""
    if not (np.all(np.isfinite(o.position)) and np.isfinite(o.heading) and np.isfinite(o.sog)
            and o.polygon.ndim == 2 and len(o.polygon) >= 3 and np.all(np.isfinite(o.polygon))):
        return False
    p = o.polygon - o.polygon.mean(axis=0)
    return bool(np.linalg.matrix_rank(p, tol=1e-6 * max(1.0, float(np.abs(p).max()))) == 2)


class ObstacleMemory:
    """Targets by MMSI.

    ``add`` merges a snapshot (a report seen again, e.g. the bridge republishing it, replaces the stored one);
    ``expire`` drops targets not refreshed for ``timeout`` s; ``select(t, delay)`` gives per target its newest
    report stamped <= t - delay (``delay`` = 0: the newest one).
    """

    def __init__(self) -> None:
        self.latest: dict[int, Obstacle] = {}
        self._history: dict[int, list[Obstacle]] = {}

    def __len__(self) -> int:
        return len(self.latest)

    def add(self, obstacles: Iterable[Obstacle]) -> int:
        """Merge reports; returns how many were rejected (non-finite or too small footprints)."""
        bad = 0
        for o in obstacles:
            if not usable(o):
                bad += 1
                continue
            self.latest[o.mmsi] = o
            hist = self._history.setdefault(o.mmsi, [])
            if hist and o.t_report <= hist[-1].t_report:
                if o.t_report == hist[-1].t_report:
                    hist[-1] = o  # same report (the bridge republishes every snapshot)
            else:
                hist.append(o)
                del hist[:-HISTORY]
        return bad

    def delete(self, mmsis: Iterable[int]) -> None:
        for m in mmsis:
            self.latest.pop(m, None)
            self._history.pop(m, None)

    def expire(self, t: float, timeout: float) -> int:
        """Drop targets whose latest report is older than ``timeout`` s at ``t``; returns how many."""
        old = [m for m, o in self.latest.items() if t - o.t_report > timeout]
        self.delete(old)
        return len(old)

    def select(self, t: float, delay: float = 0.0) -> list[Obstacle]:
        """Per target the newest report stamped <= t - delay (targets without one are left out)."""
        if delay <= 0.0:
            return list(self.latest.values())
        out = []
        for m in self.latest:
            o = next((o for o in reversed(self._history.get(m, [])) if o.t_report <= t - delay + 1e-9), None)
            if o is not None:
                out.append(o)
        return out
