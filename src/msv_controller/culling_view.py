"""What one MPC iteration's culling (Sec. 7.5) kept and removed, as geometry: for viewers and the report.

The culling itself (:func:`msv_controller.culling.cull`) answers per obstacle ``i``, stage ``k`` and face ``j``
whether the dual variable of that face stays in the NLP and, if not, which rule removed it. This module turns
that answer, with the predicted obstacle polygons the NLP was given and the predicted own poses, into line
segments in the ``map`` plane (NED here), one set per outcome:

- obstacle faces (the dual variables mu): ``kept`` or the first rule that culled them, in the order of
  :data:`msv_controller.culling.RULES` (view frustum (7.58), occlusion (7.59)-(7.60), obstacle backface (7.61a));
- own-vessel faces (the dual variables lambda), per obstacle and stage where that obstacle is in the NLP:
  ``kept`` or ``backface_vessel`` (7.61b), at the predicted own pose of the stage;
- the reference path points p(theta_k) (10.7) of the predicted path parameter, and the radar range about the
  vessel (the obstacles farther away are not in the NLP), as in the thesis's snapshots (Fig. 10.4).

The segment counts per outcome equal the culling's counts (``CullingResult.counts``) exactly: every face of
every obstacle in a slot is drawn once per stage, every own face once per (obstacle, stage) pair in the NLP.
No rclpy here; :mod:`msv_controller.culling_msg` writes and reads the ROS message.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msv_controller.culling import RULES, CullingResult
from msv_controller.geometry import transform_points

KEPT = "kept"
OBSTACLE_OUTCOMES: tuple[str, ...] = (KEPT, *RULES)
VESSEL_OUTCOMES: tuple[str, ...] = (KEPT, "backface_vessel")
# RGB per outcome, shared by the markers and the report; the culling rules in the colours of Fig. 10.5b
# (frustum blue, occlusion red, obstacle backface yellow, own backface purple)
OBSTACLE_COLORS: dict[str, tuple[float, float, float]] = {
    KEPT: (0.6, 0.05, 0.05),  # dark red, as the obstacles of Fig. 10.2
    "frustum": (0.12, 0.47, 0.71),
    "occlusion": (0.84, 0.15, 0.16),
    "backface_obstacle": (0.93, 0.75, 0.0),
}
VESSEL_COLORS: dict[str, tuple[float, float, float]] = {
    KEPT: (0.17, 0.63, 0.17),  # green, as the own vessel of Fig. 10.4
    "backface_vessel": (0.58, 0.40, 0.74),
}


def _empty_segments() -> np.ndarray:
    return np.zeros((0, 2, 2))


@dataclass
class CullingView:
    """The geometry of one iteration's culling (module doc), NED [north, east] in m.

    Attributes
    ----------
    t : iteration time (s).
    obstacle_faces : outcome (:data:`OBSTACLE_OUTCOMES`) -> segments (n, 2, 2): [start, end] of each face.
    vessel_faces : outcome (:data:`VESSEL_OUTCOMES`) -> segments (n, 2, 2).
    reference_points : (N + 1, 2) p(theta_k) of the predicted path parameter (empty if unknown).
    radar_center : (2,) the vessel position the radar range is about; radar_range : m (0: not drawn).
    """

    t: float
    obstacle_faces: dict[str, np.ndarray] = field(default_factory=dict)
    vessel_faces: dict[str, np.ndarray] = field(default_factory=dict)
    reference_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radar_center: np.ndarray = field(default_factory=lambda: np.zeros(2))
    radar_range: float = 0.0

    def counts(self) -> dict[str, int]:
        """Segments per outcome, named as the culling's counts: ``frustum``, ``occlusion``,
        ``backface_obstacle``, ``backface_vessel``, ``kept_obstacle_faces``, ``kept_vessel_faces``."""
        out = {k: int(v.shape[0]) for k, v in self.obstacle_faces.items() if k != KEPT}
        out["backface_vessel"] = int(self.vessel_faces.get("backface_vessel", _empty_segments()).shape[0])
        out["kept_obstacle_faces"] = int(self.obstacle_faces.get(KEPT, _empty_segments()).shape[0])
        out["kept_vessel_faces"] = int(self.vessel_faces.get(KEPT, _empty_segments()).shape[0])
        return out


def _polygon_segments(V: np.ndarray) -> np.ndarray:
    """Faces of polygons V (..., m, 2) as segments (..., m, 2, 2): face j from vertex j to vertex j + 1."""
    return np.stack([V, np.roll(V, -1, axis=-2)], axis=-2)


def culling_view(t: float, slot_vertices: dict[int, np.ndarray], culling: CullingResult | None,
                 vessel_vertices: np.ndarray | None, stage_poses: np.ndarray,
                 position: np.ndarray, reference_points: np.ndarray | None = None,
                 radar_range: float = 0.0) -> CullingView:
    """The view of one iteration.

    Parameters
    ----------
    t : iteration time (s).
    slot_vertices : slot -> predicted CCW vertices (n_stages, m, 2) of the obstacle in that slot (NED), as the
        NLP got them.
    culling : the iteration's culling, indexed by slot (``CollisionBlock.last_culling``); None = culling off
        (every face kept).
    vessel_vertices : (L, 2) body-frame vertices of the own hull (x forward, y starboard); None = singleton
        (no own faces).
    stage_poses : (n_stages, 3) predicted own poses [north, east, psi] of the collision stages.
    position : (2,) own position at t (the centre of the radar range).
    reference_points : (N + 1, 2) p(theta_k), optional.
    radar_range : m (0: none).
    """
    poses = np.asarray(stage_poses, dtype=float)
    n_st = poses.shape[0]
    obst: dict[str, list[np.ndarray]] = {k: [] for k in OBSTACLE_OUTCOMES}
    own: dict[str, list[np.ndarray]] = {k: [] for k in VESSEL_OUTCOMES}
    hull = None
    if vessel_vertices is not None and len(vessel_vertices):
        world = np.stack([transform_points(vessel_vertices, pose) for pose in poses]).reshape(n_st, -1, 2)
        hull = _polygon_segments(world)  # (n, L, 2, 2)
    for slot, V in sorted(slot_vertices.items()):
        V = np.asarray(V, dtype=float)
        if V.shape[0] != n_st:
            raise ValueError(f"slot {slot}: {V.shape[0]} stages of vertices for {n_st} stage poses")
        seg = _polygon_segments(V)  # (n, m, 2, 2)
        if culling is None:
            obst[KEPT].append(seg.reshape(-1, 2, 2))
            if hull is not None:
                own[KEPT].append(hull.reshape(-1, 2, 2))
            continue
        code = np.asarray(culling.removed_by[slot])  # (n, m): 0 kept, else 1 + index into RULES
        for r, name in enumerate(OBSTACLE_OUTCOMES):
            obst[name].append(seg[code == r])
        if hull is not None:
            enabled = np.asarray(culling.pair_enabled[slot], dtype=bool)  # (n,)
            keep = np.asarray(culling.keep_lam[slot], dtype=bool)  # (n, L)
            own[KEPT].append(hull[enabled[:, None] & keep])
            own["backface_vessel"].append(hull[enabled[:, None] & ~keep])

    def stack(d: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) if v else _empty_segments() for k, v in d.items()}

    ref = np.zeros((0, 2)) if reference_points is None else np.asarray(reference_points, dtype=float).reshape(-1, 2)
    return CullingView(t=float(t), obstacle_faces=stack(obst), vessel_faces=stack(own), reference_points=ref,
                       radar_center=np.asarray(position, dtype=float).reshape(2).copy(), radar_range=float(radar_range))


__all__ = ["KEPT", "OBSTACLE_COLORS", "OBSTACLE_OUTCOMES", "VESSEL_COLORS", "VESSEL_OUTCOMES", "CullingView",
           "culling_view"]
