"""Culling of obstacle and vessel faces before each MPC solve (thesis Sec. 7.5), pure numpy.

Which dual variables of the collision constraints (``mu_{j,k}`` of obstacle face j, ``lambda_{l,k}`` of vessel
face l, at stage k) can be left out of the NLP:

- view frustum (7.58): the obstacle face lies entirely outside the view frustum of the vessel, i.e. both of
  its vertices lie in one of the frustum's four outer half-spaces (Fig. 7.3a);
- occlusion (7.59): both vertices of the face lie in the shadow frustum of an occluder; occluders are the
  obstacles whose solid-angle measure (7.60) exceeds ``Omega_min``;
- backface, obstacle faces (7.61a): the whole vessel lies in the face's inner half-space ``H^-(a_j, b_j)``;
- backface, vessel faces (7.61b): the whole obstacle lies in ``H^-(c_l, d_l)``.

The predicted vessel states are not known before the solve; Sec. 7.5 evaluates the rules on the states that
follow from the three input sequences of (7.57) (:func:`input_sequences`). A rule culls a face at stage k only
if it holds for *every* one of these predicted states (conservative), and the rules are combined by inclusive
disjunction. If every face of an obstacle is culled at stage k, the obstacle is left out at that stage
(``pair_enabled[i, k] = False``).

Safety guards (not in the thesis): the backface rules are not applied at a predicted state where the vessel
overlaps the obstacle (there "hidden" faces mean nothing, and the faces kept would form a relaxed obstacle that
contains the vessel, so the NLP could become infeasible; in the extreme all faces would be culled and the
obstacle dropped); the occluder's own front faces are never culled by its own shadow; the frustum is skipped at
states slower than ``min_speed`` (its direction is undefined); the faces that carry the exact dual certificate at
any predicted state stay; optionally (``guard_radius``) an obstacle close to a sampled vessel position is never
left out entirely.

Face j of a polygon is the edge from vertex j to vertex j+1 (CCW in the NED (x, y) plane), the same order as
the rows of ``geometry.ConvexPolygon.A`` and therefore of the duals in ``collision.DualBlock``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from msv_controller.collision import VesselShape
from msv_controller.geometry import signed_area

RULES = ("frustum", "occlusion", "backface_obstacle")
"""Codes 1, 2, 3 of ``CullingResult.removed_by`` (0 = kept)."""
FACE_RULES = (*RULES, "backface_vessel")
"""The keys of ``CullingResult.counts`` that count culled faces: the obstacle rules, then own faces (7.61b)."""


@dataclass(frozen=True)
class CullingConfig:
    """Culling parameters; defaults are the thesis's values (Tab. 10.2, Sec. 10.1.2).

    Attributes
    ----------
    view_angle : float
        Angle (rad) between each side clipping plane and the direction of travel: 45 deg (Tab. 10.2 "View
        Frustum Angle"; the thesis defines it "based on the direction of travel", read here as the half
        opening angle).
    far_plane : float
        Distance (m) of the far clipping plane from the vessel's body origin along the direction of travel:
        200 m (Tab. 10.2).
    side_offset : float
        Lateral offset (m) of the side clipping planes from the body origin: 50 m (Tab. 10.2).
    solid_angle_min : float
        Occluder threshold ``Omega_min`` of (7.60): 15 (Tab. 10.2).
    frustum, occlusion, backface_obstacle, backface_vessel : bool
        Switch each rule.
    min_speed : float
        Below this speed (m/s) the direction of travel is undefined and the frustum culls nothing.
    tol : float
        Geometric tolerance (m) in favour of *not* culling.
    guard_radius : float
        Proximity guard (m; 0 = off): an obstacle that the rules would leave out entirely at a stage stays in,
        with all its faces, while one of its vertices is closer than this to a sampled vessel position.
    """

    view_angle: float = float(np.deg2rad(45.0))
    far_plane: float = 200.0
    side_offset: float = 50.0
    solid_angle_min: float = 15.0
    frustum: bool = True
    occlusion: bool = True
    backface_obstacle: bool = True
    backface_vessel: bool = True
    min_speed: float = 0.1
    tol: float = 1e-6
    guard_radius: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.view_angle < 0.5 * np.pi:
            raise ValueError(f"view_angle must be in (0, pi/2) rad, got {self.view_angle}")
        if self.far_plane <= 0.0 or self.side_offset < 0.0:
            raise ValueError("far_plane must be > 0 and side_offset >= 0")


@dataclass
class CullingResult:
    """Which faces remain, per obstacle ``i`` (index of the input list) and stage ``k``.

    Attributes
    ----------
    keep_mu : list of (n_stages, m_i) bool: obstacle face j kept at stage k.
    keep_lam : list of (n_stages, L) bool: vessel face l kept for obstacle i at stage k (L = 0: singleton).
    pair_enabled : (n_obstacles, n_stages) bool: the obstacle is in the NLP at stage k.
    removed_by : list of (n_stages, m_i) int8: 0 kept, else 1 + index into ``RULES`` of the first rule (in the
        order frustum, occlusion, obstacle backface) that culled the face.
    counts : removed faces per rule (``frustum``, ``occlusion``, ``backface_obstacle``, ``backface_vessel``)
        and dual-variable / obstacle counts before and after (Tab. 10.3, Fig. 10.5).
    """

    keep_mu: list[np.ndarray]
    keep_lam: list[np.ndarray]
    pair_enabled: np.ndarray
    removed_by: list[np.ndarray]
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def dual_reduction(self) -> float:
        """Fraction of dual variables (mu and lambda) removed, in [0, 1]."""
        before = self.counts["n_mu_before"] + self.counts["n_lambda_before"]
        after = self.counts["n_mu_after"] + self.counts["n_lambda_after"]
        return 0.0 if before == 0 else 1.0 - after / before

    def diagnostics(self) -> dict[str, float]:
        """Flat numbers for a diagnostics message."""
        d = {k: float(v) for k, v in self.counts.items()}
        d["dual_reduction"] = self.dual_reduction
        return d


def input_sequences(u_prev: float, u_min: float, u_max: float, du_max: float, dt: float,
                    n_steps: int) -> np.ndarray:
    """The three input sequences (7.57) for ``k = 0..n_steps``, shape (3, n_steps + 1).

    Row 0 holds the previous input (7.57a), row 1 moves to the lower bound as fast as the rate allows
    (7.57b), row 2 to the upper bound (7.57c). Units of ``u``; ``du_max`` in units per second, ``dt`` in s.
    """
    if not (u_min <= u_max and du_max >= 0.0 and dt > 0.0 and n_steps >= 0):
        raise ValueError("need u_min <= u_max, du_max >= 0, dt > 0, n_steps >= 0")
    u_prev = float(np.clip(u_prev, u_min, u_max))
    k = np.arange(n_steps + 1)
    return np.vstack([
        np.full(n_steps + 1, u_prev),  # (7.57a)
        np.maximum(u_min, u_prev - k * dt * du_max),  # (7.57b)
        np.minimum(u_max, u_prev + k * dt * du_max),  # (7.57c)
    ])


def translate_over_horizon(vertices: np.ndarray, velocity: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Vertices (m, 2) moved at constant world velocity (2,) to the stage times (n,): shape (n, m, 2)."""
    v = np.asarray(vertices, dtype=float)
    return v[None, :, :] + np.asarray(times, dtype=float)[:, None, None] * np.asarray(velocity, float)[None, None]


def _perp(t: np.ndarray) -> np.ndarray:
    """Rotate 2-vectors (..., 2) by +90 deg in the (x, y) plane."""
    return np.stack([-t[..., 1], t[..., 0]], axis=-1)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Inner product over the last axis (x, y) of broadcast 2-vectors (faster than einsum on these shapes)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _faces(mask_vertices: np.ndarray) -> np.ndarray:
    """Face j true iff vertices j and j+1 both true (last axis = vertices)."""
    return mask_vertices & np.concatenate((mask_vertices[..., 1:], mask_vertices[..., :1]), axis=-1)


def _next_vertex(V: np.ndarray) -> np.ndarray:
    """Vertex j+1 (cyclic) in place of vertex j of vertex arrays (..., m, 2) (``np.roll(V, -1, axis=-2)``)."""
    return np.concatenate((V[..., 1:, :], V[..., :1, :]), axis=-2)


def _edge_halfspaces(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals (..., m, 2) and offsets (..., m) of CCW vertex arrays (..., m, 2)."""
    E = _next_vertex(V) - V
    n = np.stack([E[..., 1], -E[..., 0]], axis=-1)
    n = n / np.maximum(np.sqrt(_dot(n, n)), 1e-12)[..., None]
    return n, _dot(n, V)


def _check_obstacles(obstacles: Sequence[np.ndarray], n_stages: int) -> dict[int, tuple[list[int], np.ndarray]]:
    """Validate the obstacles and stack them by vertex count: ``{m: (indices, (G, n_stages, m, 2))}``."""
    by_m: dict[int, list[tuple[int, np.ndarray]]] = {}
    for i, ov in enumerate(obstacles):
        ov = np.asarray(ov, dtype=float)
        if ov.ndim == 2:
            ov = np.broadcast_to(ov, (n_stages, *ov.shape))
        if ov.ndim != 3 or ov.shape[0] != n_stages or ov.shape[2] != 2 or ov.shape[1] < 3:
            raise ValueError(f"obstacle {i}: vertices must be (m, 2) or ({n_stages}, m, 2) with m >= 3, "
                             f"got {ov.shape}")
        by_m.setdefault(ov.shape[1], []).append((i, ov))
    groups = {}
    bad: dict[int, str] = {}
    for m, members in by_m.items():
        idx = [i for i, _ in members]
        O = np.stack([ov for _, ov in members])  # (G, n, m, 2)
        flat = O.reshape(len(idx), -1)
        finite = np.isfinite(flat).all(axis=1)
        Oc = O if finite.all() else np.where(finite[:, None, None, None], O, 0.0)
        E = _next_vertex(Oc) - Oc
        En = _next_vertex(E)
        cross = (E[..., 0] * En[..., 1] - E[..., 1] * En[..., 0]).reshape(len(idx), -1)
        scale = np.maximum(1.0, np.abs(Oc.reshape(len(idx), -1)).max(axis=1)) ** 2
        convex = (cross >= -1e-9 * scale[:, None]).all(axis=1)
        for g in np.flatnonzero(~(finite & convex)):
            bad[idx[g]] = ("vertices contain NaN or inf" if not finite[g] else
                           "vertices must be convex and counter-clockwise in the (x, y) plane")
        groups[m] = (idx, O)
    if bad:
        i = min(bad)
        raise ValueError(f"obstacle {i}: {bad[i]}")
    return groups


def cull(vessel: VesselShape, poses: np.ndarray, velocities: np.ndarray, obstacles: Sequence[np.ndarray],
         config: CullingConfig | None = None) -> CullingResult:
    """Evaluate the culling rules of Sec. 7.5 over the predicted states.

    Parameters
    ----------
    vessel : the controlled object (body polygon or singleton).
    poses : (S, n_stages, 3) predicted poses ``[x, y, psi]`` (NED, m, rad), one row per input sequence of
        (7.57) (S = 3 in the thesis; any S >= 1), or (n_stages, 3) for a single sequence.
    velocities : (S, n_stages, 2) or (n_stages, 2): world-frame velocity ``p_dot`` (NED, m/s), the direction of
        travel of the frustum.
    obstacles : per obstacle its CCW world vertices, (m_i, 2) (static) or (n_stages, m_i, 2) (predicted).
    config : the rule parameters.

    Returns
    -------
    CullingResult

    The rules are evaluated on arrays over all obstacles with the same number of vertices at once (axis ``g``),
    every predicted state (``s``) and stage (``n``).
    """
    cfg = config or CullingConfig()
    P = np.asarray(poses, dtype=float)
    Vel = np.asarray(velocities, dtype=float)
    if P.ndim == 2:
        P = P[None]
    if Vel.ndim == 2:
        Vel = Vel[None]
    if P.ndim != 3 or P.shape[2] != 3 or Vel.shape != (*P.shape[:2], 2):
        raise ValueError(f"poses must be (S, n, 3) and velocities (S, n, 2), got {P.shape} and {Vel.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Vel))):
        raise ValueError("poses or velocities contain NaN or inf")
    S, n_st = P.shape[:2]
    groups = _check_obstacles(obstacles, n_st)
    K = len(obstacles)
    L = vessel.n_faces

    pos = P[..., :2]  # (S, n, 2)
    if vessel.polygon is None:
        VV = pos[:, :, None, :]  # (S, n, 1, 2)
        Cv = dv = None
    else:
        c, s = np.cos(P[..., 2]), np.sin(P[..., 2])
        R = np.empty((S, n_st, 2, 2))  # (S, n, 2, 2) rotations R(psi)
        R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
        VV = _dot(R[:, :, None], vessel.polygon.vertices[None, None, :, None, :]) + pos[:, :, None, :]
        Cv = _dot(vessel.polygon.A[None, None, :, None, :], R[:, :, None])  # C~ R^T, rows = world normals
        dv = vessel.polygon.b[None, None, :] + _dot(Cv, pos[:, :, None, :])

    speed = np.sqrt(_dot(Vel, Vel))
    moving = speed > cfg.min_speed  # (S, n)
    T = Vel / np.where(moving, speed, 1.0)[..., None]
    Nn = _perp(T)
    sa, ca_ = np.sin(cfg.view_angle), np.cos(cfg.view_angle)
    out_left_n = -sa * T + ca_ * Nn  # outward normals of the side planes
    out_right_n = -sa * T - ca_ * Nn
    near = _dot(T[:, :, None], VV).min(axis=-1)  # t^T s_V(-t), (7.58) near plane
    t_pos = _dot(T, pos)
    far = t_pos + cfg.far_plane
    # corners of F: along-track t from the body origin, half-width w(t) = offset + tan(angle) t
    tan_a = np.tan(cfg.view_angle)
    t0 = np.maximum(near - t_pos, -cfg.side_offset / tan_a)
    tc = np.empty((S, n_st, 4))
    tc[..., 0], tc[..., 1], tc[..., 2:] = t0, t0, cfg.far_plane
    wc = (cfg.side_offset + tan_a * tc) * np.array([1.0, -1.0, 1.0, -1.0])
    corners = pos[:, :, None, :] + tc[..., None] * T[:, :, None, :] + wc[..., None] * Nn[:, :, None, :]
    p_left, p_right = pos + cfg.side_offset * Nn, pos - cfg.side_offset * Nn  # on the side planes
    # outer half-spaces of F as (outward normal, offset) per state, for the bounding-circle fast path
    planes_n = np.stack([-T, T, out_left_n, out_right_n], axis=2)  # (S, n, 4, 2)
    planes_o = np.stack([-near, far, _dot(out_left_n, p_left), _dot(out_right_n, p_right)], axis=2)
    frustum = (moving, T, near, far, p_left, p_right, out_left_n, out_right_n, corners, planes_n, planes_o)

    # per group of obstacles with m vertices: face culls of each rule, shape (G, S, n, m) (vessel faces: L)
    rules: dict[int, dict[str, np.ndarray]] = {m: _group_rules(O, VV, Cv, dv, frustum, cfg) for m, (_, O) in
                                               groups.items()}
    # occlusion: not needed when the frustum culls every obstacle whole (its code wins over occlusion's)
    if cfg.occlusion and K > 1 and any(r["inside"].size for r in rules.values()):
        obs: list[np.ndarray] = [np.empty(0)] * K
        halfspaces: list[tuple[np.ndarray, np.ndarray]] = [(np.empty(0), np.empty(0))] * K
        occl: list[np.ndarray] = [np.empty(0)] * K
        for m, (idx, O) in groups.items():
            for g, i in enumerate(idx):  # views: _occlusion writes into the group's array
                obs[i], halfspaces[i] = O[g], (rules[m]["An"][g], rules[m]["bn"][g])
                occl[i] = rules[m]["occlusion"][g]
        cand = np.zeros((S, n_st, K), dtype=bool)
        for idx, O in groups.values():
            cand[..., idx] = np.moveaxis(_occluder_candidates(O, pos, cfg), 0, -1)
        _occlusion(obs, halfspaces, pos, cfg, occl, cand)

    keep_mu: list[np.ndarray] = [np.empty(0)] * K
    keep_lam: list[np.ndarray] = [np.empty(0)] * K
    removed_by: list[np.ndarray] = [np.empty(0)] * K
    counts = {**dict.fromkeys(FACE_RULES, 0),
              "n_mu_before": 0, "n_mu_after": 0, "n_lambda_before": 0, "n_lambda_after": 0,
              "n_obstacles_before": K, "n_obstacles_after": 0, "guard_restored": 0}
    pair_enabled = np.zeros((K, n_st), dtype=bool)
    for m, (idx, O) in groups.items():
        r = rules[m]
        G = len(idx)
        code = np.zeros((G, n_st, m), dtype=np.int8)  # the first rule that culls (conservative over the S states)
        for r_idx in range(len(RULES) - 1, -1, -1):
            code[np.all(r[RULES[r_idx]], axis=1)] = r_idx + 1
        km = code == 0
        en = km.any(axis=2)  # (G, n)
        kl = ~np.all(r["backface_vessel"], axis=1) if L else np.zeros((G, n_st, 0), dtype=bool)
        # guard: the faces of the exact certificate at any predicted state stay (obstacle still present)
        restore = np.any(r["need_mu"], axis=1) & en[..., None]
        code[restore] = 0
        km |= restore
        if L:
            kl |= np.any(r["need_lam"], axis=1) & en[..., None]
        if cfg.guard_radius > 0.0:  # proximity guard: an obstacle near a sampled position is not left out
            rel = O[:, None] - pos[None, :, :, None, :]  # (G, S, n, m, 2)
            near_stage = np.sqrt(_dot(rel, rel).min(axis=(1, 3))) < cfg.guard_radius  # (G, n)
            keep_all = ~en & near_stage
            code[keep_all] = 0
            km[keep_all] = True
            kl[keep_all] = True
            en |= keep_all
            counts["guard_restored"] += int(keep_all.sum())
        for r_idx, name in enumerate(RULES):
            counts[name] += int((code == r_idx + 1).sum())
        counts["backface_vessel"] += int((~kl & en[..., None]).sum())
        counts["n_mu_before"] += G * n_st * m
        counts["n_lambda_before"] += G * n_st * L
        counts["n_mu_after"] += int((km & en[..., None]).sum())
        counts["n_lambda_after"] += int((kl & en[..., None]).sum())
        counts["n_obstacles_after"] += int(en.any(axis=1).sum())
        pair_enabled[idx] = en
        for g, i in enumerate(idx):
            keep_mu[i], keep_lam[i], removed_by[i] = km[g], kl[g], code[g]
    return CullingResult(keep_mu, keep_lam, pair_enabled, removed_by, counts)


def _group_rules(O: np.ndarray, VV: np.ndarray, Cv: np.ndarray | None, dv: np.ndarray | None,
                 frustum: tuple[np.ndarray, ...], cfg: CullingConfig) -> dict[str, np.ndarray]:
    """Frustum (7.58) and backface (7.61) culls of G obstacles with m vertices, O (G, n, m, 2), at every state.

    Returns arrays (G, S, n, m) ``frustum``, ``backface_obstacle``, ``occlusion`` (zeros, filled later),
    ``need_mu``; (G, S, n, L) ``backface_vessel``, ``need_lam``; the obstacles' half-spaces ``An`` (G, n, m, 2),
    ``bn`` (G, n, m); ``inside``, the obstacles not culled whole by the frustum (indices into G).
    """
    moving, T, near, far, p_left, p_right, out_left_n, out_right_n, corners, planes_n, planes_o = frustum
    G, n_st, m = O.shape[:3]
    S, L = VV.shape[0], (0 if Cv is None else Cv.shape[2])
    tol = cfg.tol
    An, bn = _edge_halfspaces(O)  # (G, n, m, 2), (G, n, m)
    f = np.zeros((G, S, n_st, m), dtype=bool)
    bko = np.zeros((G, S, n_st, m), dtype=bool)
    bkv = np.zeros((G, S, n_st, L), dtype=bool)
    need_mu = np.zeros((G, S, n_st, m), dtype=bool)
    need_lam = np.zeros((G, S, n_st, L), dtype=bool)
    occl = np.zeros((G, S, n_st, m), dtype=bool)
    inside = np.arange(G)
    out = {"frustum": f, "occlusion": occl, "backface_obstacle": bko, "backface_vessel": bkv,
           "need_mu": need_mu, "need_lam": need_lam, "An": An, "bn": bn, "inside": inside}
    if cfg.frustum:  # the bounding circle outside F at every state: the whole obstacle is culled by the frustum
        ctr = O.sum(axis=2) / m  # (G, n, 2): the vertex mean
        dc = O - ctr[:, :, None]
        rad = np.sqrt(_dot(dc, dc)).max(axis=-1)  # (G, n)
        dist = _dot(planes_n[None], ctr[:, None, :, None, :]) - planes_o[None]  # (G, S, n, 4)
        outside = np.all(moving[None] & np.any(dist > (rad + tol)[:, None, :, None], axis=-1), axis=(1, 2))
        f[outside] = True
        inside = out["inside"] = np.flatnonzero(~outside)
        if inside.size == 0:
            return out
    Oi, Ai, bi = O[inside], An[inside], bn[inside]
    if cfg.frustum:
        Ob = Oi[:, None]  # (g, 1, n, m, 2)
        pt = _dot(T[None, :, :, None], Ob)  # (g, S, n, m)
        outs = (pt < near[None, ..., None] - tol, pt > far[None, ..., None] + tol,
                _dot(out_left_n[None, :, :, None], Ob - p_left[None, :, :, None, :]) > tol,
                _dot(out_right_n[None, :, :, None], Ob - p_right[None, :, :, None, :]) > tol)
        fi = _faces(outs[0])
        for o in outs[1:]:  # both vertices in one outer half-space of F (Fig. 7.3a)
            fi |= _faces(o)
        # or the face's own line leaves all corners of F strictly on one side (separating-axis test)
        sc = _dot(Ai[:, None, :, None], corners[None, :, :, :, None]) - bi[:, None, :, None, :]  # (g, S, n, 4, m)
        fi |= np.all(sc > tol, axis=3) | np.all(sc < -tol, axis=3)
        f[inside] = fi & moving[None, ..., None]
    sv = _dot(Ai[:, None, :, :, None], VV[None, :, :, None])  # (g, S, n, m, L): a_j^T v_l of the vessel vertices
    separated = np.any(sv.min(axis=-1) > bi[:, None] + tol, axis=-1)  # (g, S, n): an obstacle face separates
    so = None
    if Cv is not None and dv is not None:
        so = _dot(Cv[None, :, :, :, None], Oi[:, None, :, None])  # (g, S, n, L, m): c_l^T v_j of the obstacle vertices
        separated |= np.any(so.min(axis=-1) > dv[None] + tol, axis=-1)  # a vessel face separates (SAT)
    if cfg.backface_obstacle:  # (7.61a): all vessel vertices in H^-(a_j, b_j); guard: not at overlapping states
        bko[inside] = np.all(sv <= bi[:, None, :, :, None] + tol, axis=-1) & separated[..., None]
    if so is not None and dv is not None and cfg.backface_vessel:  # (7.61b): obstacle in H^-(c_l, d_l)
        bkv[inside] = np.all(so <= dv[None, ..., None] + tol, axis=-1) & separated[..., None]
    need_mu[inside], need_lam[inside] = _certificate_faces(Oi, bi, VV, sv, dv, so)
    return out


def _certificate_faces(O: np.ndarray, bn: np.ndarray, VV: np.ndarray, sv: np.ndarray, dv: np.ndarray | None,
                       so: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Faces that carry the exact dual certificate (7.52)-(7.54) at each predicted state.

    Disjoint: the closest features (vertex-edge pair) give the optimal direction z; the obstacle faces whose
    normal cone contains z and the vessel faces whose normal cone contains -z are needed (the faces at the
    closest feature and their neighbours). Overlapping: the minimum-penetration axis (a face normal of either
    polygon) and the faces at the other polygon's deepest vertex. Culling a needed face would remove the
    certificate, and the relaxed (unbounded) polygons that are left can intersect although the true ones are
    apart, which makes the NLP infeasible. Obstacles O (G, n, m, 2), their offsets bn (G, n, m), vessel vertices
    VV (S, n, L, 2), sv (G, S, n, m, L) and so (G, S, n, L, m) of :func:`_group_rules`. Returns ``need_mu``
    (G, S, n, m) and ``need_lam`` (G, S, n, L).
    """
    G, n, m = O.shape[:3]
    S, L = VV.shape[0], VV.shape[2]
    need_mu = np.zeros((G, S, n, m), dtype=bool)
    need_lam = np.zeros((G, S, n, L), dtype=bool)
    g_i, s_i, k_i = np.indices((G, S, n))
    # separations along the obstacle normals and the vessel normals (SAT); all <= 0: overlap
    sep_o = sv.min(axis=-1) - bn[:, None]  # (G, S, n, m)
    best_o = sep_o.max(axis=-1)
    j_o = sep_o.argmax(axis=-1)
    if so is not None and dv is not None:
        sep_v = so.min(axis=-1) - dv[None]  # (G, S, n, L)
        best_v = sep_v.max(axis=-1)
        l_v = sep_v.argmax(axis=-1)
    else:
        best_v = np.full((G, S, n), -np.inf)
        l_v = np.zeros((G, S, n), dtype=int)
    overlap = (best_o <= 0.0) & (best_v <= 0.0)
    # disjoint: vessel vertices to obstacle edges, shape (G, S, n, L, m)
    Eo = _next_vertex(O) - O
    rel = VV[None, :, :, :, None, :] - O[:, None, :, None, :, :]
    Eo_b = Eo[:, None, :, None]
    t1 = np.clip(_dot(rel, Eo_b) / _dot(Eo, Eo)[:, None, :, None], 0, 1)
    r1 = rel - t1[..., None] * Eo_b
    d1 = np.sqrt(_dot(r1, r1))
    f1 = d1.reshape(G, S, n, -1)
    i1 = f1.argmin(axis=-1)
    dmin1 = f1.min(axis=-1)
    l1, j1 = np.unravel_index(i1, (L, m))
    tt1 = t1.reshape(G, S, n, -1)[g_i, s_i, k_i, i1]
    if L >= 3:  # obstacle vertices to vessel edges, shape (G, S, n, m, L)
        Ev = _next_vertex(VV) - VV
        rel2 = O[:, None, :, :, None, :] - VV[None, :, :, None, :, :]
        Ev_b = Ev[None, :, :, None]
        t2 = np.clip(_dot(rel2, Ev_b) / _dot(Ev, Ev)[None, :, :, None], 0, 1)
        r2 = rel2 - t2[..., None] * Ev_b
        d2 = np.sqrt(_dot(r2, r2))
        f2 = d2.reshape(G, S, n, -1)
        i2 = f2.argmin(axis=-1)
        dmin2 = f2.min(axis=-1)
        j2, l2 = np.unravel_index(i2, (m, L))
        tt2 = t2.reshape(G, S, n, -1)[g_i, s_i, k_i, i2]
    else:
        dmin2 = np.full((G, S, n), np.inf)
        j2 = l2 = np.zeros((G, S, n), dtype=int)
        tt2 = np.full((G, S, n), 0.5)
    case_a = ~overlap & (dmin1 <= dmin2)  # a vessel vertex is closest to an obstacle edge
    case_b = ~overlap & ~case_a  # an obstacle vertex is closest to a vessel edge
    pen_o = overlap & (best_o >= best_v)  # penetration axis is an obstacle normal
    pen_v = overlap & ~pen_o
    deep_l = sv[g_i, s_i, k_i, j_o].argmin(axis=-1)  # (G, S, n): the vessel vertex deepest along j_o
    if so is not None:
        deep_j = so[g_i, s_i, k_i, l_v].argmin(axis=-1)
    else:
        deep_j = np.zeros((G, S, n), dtype=int)
    eps = 1e-9
    # closest point at the start vertex of edge j (t = 0): faces j-1 and j; at its end (t = 1): j and j+1
    a0, a1 = case_a & (tt1 <= eps), case_a & (tt1 >= 1.0 - eps)
    b0, b1 = case_b & (tt2 <= eps), case_b & (tt2 >= 1.0 - eps)
    for mask, j in ((case_a, j1), (a0, j1 - 1), (a1, j1 + 1), (case_b, j2 - 1), (case_b, j2), (pen_o, j_o),
                    (pen_v, deep_j - 1), (pen_v, deep_j)):
        need_mu[g_i[mask], s_i[mask], k_i[mask], j[mask] % m] = True
    if L >= 3:
        for mask, ll in ((case_a, l1 - 1), (case_a, l1), (case_b, l2), (b0, l2 - 1), (b1, l2 + 1),
                         (pen_o, deep_l - 1), (pen_o, deep_l), (pen_v, l_v)):
            need_lam[g_i[mask], s_i[mask], k_i[mask], ll[mask] % L] = True
    return need_mu, need_lam


def solid_angle(vertices: np.ndarray, apex: np.ndarray) -> tuple[float, np.ndarray | None]:
    """Solid-angle measure (7.60) of an obstacle seen from ``apex`` and its near-plane chord.

    The chord joins the two vertices furthest apart among those of the faces facing the apex; ``a_k`` is its
    length and ``n_k`` its unit normal pointing away from the apex; ``p^O`` is the obstacle's vertex mean.
    Returns ``(Omega, chord)`` with chord (2, 2) = [v_a, v_b], or ``(0, None)`` if no face faces the apex.
    Raises ValueError for clockwise vertices (the faces' normals would point inwards and the chord be wrong).
    """
    v = np.asarray(vertices, dtype=float)
    apex = np.asarray(apex, dtype=float)
    if signed_area(v) <= 0.0:
        raise ValueError("solid_angle: vertices must be counter-clockwise in the (x, y) plane")
    A, b = _edge_halfspaces(v)
    front = A @ apex > b + 1e-9
    if not front.any():
        return 0.0, None
    vm = front | np.roll(front, 1)  # vertices of front faces: j and j+1
    idx = np.flatnonzero(vm)
    cand = v[idx]
    dd = np.linalg.norm(cand[:, None] - cand[None], axis=-1)
    a_i, b_i = np.unravel_index(np.argmax(dd), dd.shape)
    va, vb = cand[a_i], cand[b_i]
    chord = vb - va
    a_k = float(np.linalg.norm(chord))
    if a_k <= 1e-12:
        return 0.0, None
    n_k = _perp(chord) / a_k
    if n_k @ (va - apex) < 0.0:
        n_k = -n_k
    rel = v.mean(axis=0) - apex
    dist2 = float(rel @ rel)
    if dist2 <= 1e-12:
        return 0.0, None
    return a_k * float(n_k @ rel) / dist2, np.vstack([va, vb])  # (7.60)


def _in_shadow(points: np.ndarray, apex: np.ndarray, chord: np.ndarray, tol: float) -> np.ndarray:
    """Points (m, 2) inside the closed shadow frustum SF of (7.59) (behind the chord, inside the cone)."""
    va, vb = chord
    ea, eb = va - apex, vb - apex
    cr = ea[0] * eb[1] - ea[1] * eb[0]
    if abs(cr) <= 1e-12:
        return np.zeros(points.shape[0], dtype=bool)
    sg = np.sign(cr)
    r = points - apex
    c1 = sg * (ea[0] * r[:, 1] - ea[1] * r[:, 0])  # left clipping plane
    c2 = sg * (r[:, 0] * eb[1] - r[:, 1] * eb[0])  # right clipping plane
    n = _perp(vb - va)
    n = n / np.linalg.norm(n)
    if n @ ea < 0.0:
        n = -n
    behind = (points - va) @ n  # near clipping plane
    return (c1 >= -tol) & (c2 >= -tol) & (behind >= -tol)


def _occluder_candidates(O: np.ndarray, pos: np.ndarray, cfg: CullingConfig) -> np.ndarray:
    """Obstacles O (G, n, m, 2) that may be occluders at the states ``pos`` (S, n, 2): (G, S, n) bool.

    A cheap bound on (7.60): Omega <= a_k / ||p^O - p^V|| <= diameter / distance of the vertex mean.
    """
    D = O[:, :, :, None] - O[:, :, None]
    diam = np.sqrt(_dot(D, D)).max(axis=(2, 3))  # (G, n)
    rel = (O.sum(axis=2) / O.shape[2])[:, None] - pos[None]  # (G, S, n, 2): from the vertex mean
    return diam[:, None] / np.maximum(np.sqrt(_dot(rel, rel)), 1e-12) > cfg.solid_angle_min


def _occlusion(obs: list[np.ndarray], halfspaces: list[tuple[np.ndarray, np.ndarray]], pos: np.ndarray,
               cfg: CullingConfig, occl: list[np.ndarray], cand: np.ndarray) -> None:
    """Fill ``occl[i][s, k, j]`` with (7.59) for occluders chosen by (7.60) > Omega_min among the candidates
    ``cand`` (S, n, K) of :func:`_occluder_candidates`."""
    for s, k in zip(*np.nonzero(cand.any(axis=-1)), strict=True):
        apex = pos[s, k]
        for io, ov in enumerate(obs):
            if cand[s, k, io]:
                omega, chord = solid_angle(ov[k], apex)
                if chord is None or omega <= cfg.solid_angle_min:
                    continue
                An, bn = halfspaces[io]
                front_o = An[k] @ apex > bn[k] + 1e-9
                for it, ot in enumerate(obs):
                    inside = _in_shadow(ot[k], apex, chord, cfg.tol)
                    faces = _faces(inside)
                    if it == io:
                        faces &= ~front_o  # the occluder's own visible faces stay
                    occl[it][s, k] |= faces
