"""The collision-avoidance part of the path-following NMPC: obstacle slots, predicted polygons, culling, duals.

Glue between :mod:`msv_controller.nmpc` and the dual constraints of :mod:`msv_controller.collision`
(Tab. 7.1) and the culling of :mod:`msv_controller.culling` (Sec. 7.5):

- the NLP holds ``k_max`` obstacle *slots* at every stage ``k = 1..N`` (the initial node is fixed, a constraint
  on it could not be influenced); AIS targets are assigned to slots by MMSI so that an obstacle keeps its slot
  (and its shifted dual warm start) between iterations; more targets than slots: the closest are kept;
- each obstacle is moved along its predicted track (linear prediction, Sec. 10.2:
  :func:`msv_model.obstacles.predict_polygons`) to the stage times ``t_i + k dt``;
- culling (7.57)-(7.61) fixes dual variables at zero through their bounds; the NLP is never rebuilt;
- the collision row of each stage/obstacle pair is softened by a slack ``s >= 0`` (``CollisionConfig.soft``),
  weighted in the cost by ``S`` (10.5) plus an optional exact (L1) penalty.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from functools import cached_property, lru_cache
from typing import Any

import casadi as ca
import numpy as np

from msv_controller.collision import (
    CollisionConfig,
    CollisionConstraintSet,
    ConstraintForm,
    VesselShape,
    dual_certificate,
    obstacle_constraints,
    pad_halfspaces,
)
from msv_controller.culling import FACE_RULES, CullingConfig, CullingResult, cull, input_sequences
from msv_controller.culling_view import CullingView, culling_view
from msv_controller.geometry import ConvexPolygon, rotation
from msv_model.obstacles import Obstacle, predict
from msv_numeric.fastcall import BufferedFunction

log = logging.getLogger(__name__)


def obstacle_polygon(vertices: np.ndarray, n_faces_max: int, heading: float = 0.0) -> ConvexPolygon:
    """A convex polygon with at most ``n_faces_max`` faces that contains ``vertices`` (NED, m).

    The convex hull; if it has too many faces, the bounding rectangle aligned with ``heading`` (conservative).
    """
    poly = ConvexPolygon.from_points(np.asarray(vertices, dtype=float))
    if poly.n_faces <= n_faces_max:
        return poly
    c, s = np.cos(heading), np.sin(heading)
    R = np.array([[c, -s], [s, c]])
    body = poly.vertices @ R
    lo, hi = body.min(axis=0), body.max(axis=0)
    rect = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return ConvexPolygon.from_points(rect @ R.T)


@lru_cache(maxsize=1024)
def _body_polygon(vertices: bytes, n: int, n_faces_max: int) -> ConvexPolygon:
    """:func:`obstacle_polygon` of a footprint in its body frame (cached per footprint; read only)."""
    return obstacle_polygon(np.frombuffer(vertices, dtype=float).reshape(n, 2), n_faces_max)


def obstacle_track(obstacle: Obstacle, positions: np.ndarray, n_faces_max: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The obstacle's convex footprint (:func:`obstacle_polygon`) with its heading at each of ``positions``
    (k, 2) NED: vertices (k, m, 2), the halfspace normals A (m, 2) shared by all (a translation keeps them) and
    offsets B (k, m), so that the footprint at position j is ``A p <= B[j]``.

    The hull is taken in the body frame, once per footprint, and then posed: the same polygon as the hull of the
    posed vertices, without a hull per solve, and with the faces in the same order from one solve to the next
    (the warm start shifts the duals face by face). In halfspace form (7.3): ``C = C~ R^T``, ``d = d~ + C p``.
    """
    body = np.ascontiguousarray(obstacle.polygon, dtype=float)
    poly = _body_polygon(body.tobytes(), body.shape[0], n_faces_max)
    Rt = rotation(obstacle.heading).T
    A = poly.A @ Rt
    return (poly.vertices @ Rt)[None] + positions[:, None], A, poly.b[None] + positions @ A.T


class CollisionBlock:
    """Obstacle slots of the NMPC's NLP (built once) and their per-solve values.

    Parameters
    ----------
    cfg : the NMPC configuration (``NMPCConfig``)
    model : the vessel model (footprint in ``model.geometry.footprint``)
    X : the multiple-shooting state symbols X_0..X_N (augmented, 7 each)
    dt : MPC step (s)
    w_offset : index of the first collision variable in the NLP's decision vector
    n_slots : obstacle slots (default ``cfg.k_max``); a block with fewer slots only provides the NLP's terms (the
        slot-sized NLPs of :class:`~msv_controller.nmpc.PathFollowingNMPC`), the per-solve work is the full one's
    """

    def __init__(self, cfg: Any, model: Any, X: Sequence[ca.SX], dt: float, w_offset: int, g_offset: int,
                 n_slots: int | None = None) -> None:
        self.cfg = cfg
        n_slots = cfg.k_max if n_slots is None else n_slots
        self.dt = dt
        self.form = ConstraintForm(cfg.constraint_form)
        self.vessel = (VesselShape.from_vertices(model.geometry.footprint) if cfg.full_body
                       else VesselShape.singleton())
        self.ccfg = CollisionConfig(soft=True)
        unit = self.ccfg.epsilon / cfg.d_safe if self.form is ConstraintForm.INDICATOR else 1.0
        measures_penetration = self.form in (ConstraintForm.SIGNED_DISTANCE, ConstraintForm.SIGNED_DISTANCE_UNIT_NORM)
        smax = cfg.slack_max if cfg.slack_max >= 0.0 else (np.inf if measures_penetration else cfg.slack_accept)
        self.slack_max = smax * unit
        self.slack_accept = cfg.slack_accept * unit
        # stages k = 1..N, then n_term extrapolated terminal poses (straight on from x_N for T_j s)
        T_c = cfg.terminal_collision_lookahead
        self.t_term = np.array([T_c * (j + 1) / cfg.terminal_collision_stages
                                for j in range(cfg.terminal_collision_stages)]) if T_c > 0 else np.zeros(0)
        self.n_stages = cfg.N + self.t_term.size
        etas = [X[k][0:3] for k in range(1, cfg.N + 1)]
        xN = X[cfg.N]
        cN, sN = ca.cos(xN[2]), ca.sin(xN[2])
        for T in self.t_term:
            etas.append(ca.vertcat(xN[0] + T * (cN * xN[3] - sN * xN[4]), xN[1] + T * (sN * xN[3] + cN * xN[4]),
                                   xN[2]))
        self.etas = etas  # the stage poses (symbolic), for the pair-sized NLPs (pair_terms)
        self.cs = CollisionConstraintSet(self.form, self.vessel, etas, n_slots=n_slots,
                                         n_faces=cfg.n_faces_max, d_safe=cfg.d_safe, config=self.ccfg)
        self.w = [self.cs.w] if self.cs.n_w else []
        self.g = [self.cs.g] if self.cs.n_g else []
        self.params = [self.cs.p] if self.cs.p.numel() else []
        s = self.cs.slacks
        S0 = float(cfg.S_diag[0]) if len(cfg.S_diag) else 0.0
        # (10.5) ||s||_S^2 per stage, quadrature weight dt, plus an exact L1 penalty
        self.cost = dt * (S0 * ca.sumsqr(s) + cfg.slack_l1 * ca.sum1(s)) if s.numel() else 0.0
        self.w_off = w_offset
        self.g_off = g_offset
        self.n_w = self.cs.n_w
        self.n_g = self.cs.n_g
        self._slack_idx = np.array(
            [w_offset + self.cs.w_slice(k, i).stop - 1 for k in range(cfg.N) for i in range(n_slots)],
            dtype=int)
        self._slots: dict[int, int] = {}  # mmsi -> slot
        self._polys: list[list[ConvexPolygon | None]] | None = []
        self._slot_halfspaces: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # slot -> (A (m, 2), b (n_stages, m))
        self._slot_vertices: dict[int, np.ndarray] = {}  # slot -> (n_stages, m, 2) predicted vertices
        self._lbw = self.cs.lbw.copy()
        self._ubw = self.cs.ubw.copy()
        self._new_slots: set[int] = set()
        self.kept_slots = np.zeros(0, dtype=int)  # of the last prepare: slots with a free dual variable
        self.last_culling: CullingResult | None = None
        self._prepared_t: float | None = None  # time of the last prepare (what view() describes)
        # culling guard radius: no obstacle closer than this to a sampled vessel position is left out entirely
        self.cull_guard = 0.5 * model.geometry.L_oa + cfg.d_safe + cfg.cull_guard_margin
        self.cull_cfg = CullingConfig(view_angle=float(np.deg2rad(cfg.view_angle_deg)), far_plane=cfg.far_plane,
                                      side_offset=cfg.side_offset, solid_angle_min=cfg.solid_angle_min,
                                      frustum=cfg.cull_frustum, occlusion=cfg.cull_occlusion,
                                      backface_obstacle=cfg.cull_backface_obstacle,
                                      backface_vessel=cfg.cull_backface_vessel, guard_radius=self.cull_guard)
        self._model = model

    def pair_terms(self, n_pairs: int, stage_range: Sequence[tuple[int, int]], copies: bool = True
                   ) -> tuple[list[Any], list[Any], list[Any], Any]:
        """Variables, rows, parameters and slack cost of ``n_pairs`` (stage, slot) pairs of an NLP that holds only
        the enabled pairs (the pair-sized NLPs of :class:`~msv_controller.nmpc.PathFollowingNMPC`).

        Pair j is the dual block of :func:`~msv_controller.collision.obstacle_constraints` (the same variables and
        rows as a block of the full NLP) on a pose copy ``q_j`` (3 variables) with the linear rows
        ``q_j - sum_k s_jk eta_k = 0``: the one-hot parameter ``s_j`` picks the stage, so one NLP serves every
        pattern with ``n_pairs`` enabled pairs. ``stage_range[j] = (lo, hi)``: the stages pair j can be at (the
        pairs are ordered stage-major, at most ``k_max`` per stage), the only ones in its link rows.
        Layout per pair: variables ``[q_j, block]``, rows ``[link_j, block]``, parameters ``[obstacle, s_j]``.
        ``copies`` False (every range one stage wide: an NLP of one exact pattern): the block on the stage's pose
        itself, no copy, no link, no selector.
        """
        cfg = self.cfg
        nf = cfg.n_faces_max
        S0 = float(cfg.S_diag[0]) if len(cfg.S_diag) else 0.0
        w: list[Any] = []
        g: list[Any] = []
        params: list[Any] = []
        cost: Any = 0.0
        for j in range(n_pairs):
            lo, hi = stage_range[j]
            if not copies and hi - lo != 1:
                raise ValueError("pairs without pose copies need one stage per pair")
            P = ca.SX.sym(f"pair{j}", 3 * nf)
            q = ca.SX.sym(f"q{j}", 3) if copies else self.etas[lo]
            blk = obstacle_constraints(self.form, q, self.vessel, ca.horzcat(P[0:nf], P[nf:2 * nf]), P[2 * nf:],
                                       cfg.d_safe, self.ccfg, name=f"j{j}_")
            if copies:
                s = ca.SX.sym(f"s{j}", hi - lo)
                w += [q, blk.w]
                g += [q - sum((s[k - lo] * self.etas[k] for k in range(lo, hi)), ca.SX.zeros(3)), blk.g]
                params += [P, s]
            else:
                w.append(blk.w)
                g.append(blk.g)
                params.append(P)
            if blk.slack.numel():
                cost += self.dt * (S0 * ca.sumsqr(blk.slack) + cfg.slack_l1 * ca.sum1(blk.slack))
        return w, g, params, cost

    def enabled_pairs(self) -> np.ndarray:
        """(n_stages, k_max) bool of the last prepare: the pairs with a free mu (a disabled pair, and an empty
        slot, has every variable fixed at 0 and its rows unbounded)."""
        cs = self.cs
        if cs.block_w == 0:
            return np.zeros((self.n_stages, self.cfg.k_max), dtype=bool)
        return np.asarray(cs.per_block(self._ubw)[:, :, :cs.block_mu].max(axis=2) > 0.0)

    def stage_poses(self, x_guess: np.ndarray) -> np.ndarray:
        """(n_stages, 3) numeric stage poses of a state guess (N + 1, >= 6), as the NLP's ``etas``."""
        poses = np.asarray(x_guess[1:self.cfg.N + 1, 0:3], dtype=float)
        if self.t_term.size:
            poses = np.concatenate([poses, self._terminal_poses_np(np.asarray(x_guess[self.cfg.N, 0:6]))[:, 0:3]])
        return poses

    @cached_property
    def rollout(self) -> ca.Function:
        """RK4 prediction of an input sequence (7.57); also the NMPC's fallback prediction (built on first use)."""
        return rk4_rollout(self._model, self.cfg.N, self.dt)

    @cached_property
    def _rollout_buffered(self) -> BufferedFunction:
        """The rollout evaluated on preallocated buffers (the culling's three predictions per solve)."""
        return BufferedFunction(self.rollout, copy=True, keep_shape=True)

    def _terminal_poses_np(self, xN: np.ndarray) -> np.ndarray:
        """The terminal stages' states (..., n_term, 6) from states x_N (..., 6), as in the NLP."""
        c, s_ = np.cos(xN[..., 2]), np.sin(xN[..., 2])
        vel = np.stack([c * xN[..., 3] - s_ * xN[..., 4], s_ * xN[..., 3] + c * xN[..., 4]], axis=-1)
        ext = np.repeat(xN[..., None, 0:6], self.t_term.size, axis=-2)
        ext[..., 0:2] += self.t_term[:, None] * vel[..., None, :]
        return ext

    @property
    def lbg(self) -> list[float]:
        return list(self.cs.lbg)

    @property
    def ubg(self) -> list[float]:
        return list(self.cs.ubg)

    def set_default_bounds(self, lbx: np.ndarray, ubx: np.ndarray) -> None:
        sl = slice(self.w_off, self.w_off + self.n_w)
        lbx[sl], ubx[sl] = self.cs.lbw, self.cs.ubw

    # --------------------------------------------------------------------------------------- per solve
    def _assign_slots(self, t: float, p_vessel: np.ndarray, obstacles: Sequence[Obstacle]) -> list[Obstacle | None]:
        """Obstacle per slot: keep the slot of a known MMSI, fill free slots with the closest new ones."""
        k_max = self.cfg.k_max
        chosen = self._closest(p_vessel, obstacles, k_max)
        ids = {o.mmsi for o in chosen}
        slots: list[Obstacle | None] = [None] * k_max
        keep = {m: s for m, s in self._slots.items() if m in ids}
        for o in chosen:
            if o.mmsi in keep:
                slots[keep[o.mmsi]] = o
        free = [s for s in range(k_max) if slots[s] is None]
        self._new_slots = set()
        for o in chosen:
            if o.mmsi not in keep:
                s = free.pop(0)
                slots[s] = o
                keep[o.mmsi] = s
                self._new_slots.add(s)
        self._slots = keep
        return slots

    def _closest(self, p_vessel: np.ndarray, obstacles: Sequence[Obstacle], k: int) -> list[Obstacle]:
        """The ``k`` targets closest to ``p_vessel`` within ``radar_range``, closest first (ties in the given order);
        a target without a finite 2-D position, speed and heading is skipped. On arrays: 1000 targets cost one
        pass to collect their fields instead of a Python loop of checks (docs/MPC.md, "Load")."""
        n = len(obstacles)
        if n == 0 or k == 0:
            return []
        try:
            pos = np.asarray([o.position for o in obstacles], dtype=float)
        except (TypeError, ValueError):  # ragged or non-numeric positions
            pos = np.zeros(0)
        if pos.shape != (n, 2):  # some target's position is not a 2-vector: the checks one by one
            return self._closest_checked(p_vessel, obstacles, k)
        try:
            sog = np.fromiter((o.sog for o in obstacles), dtype=float, count=n)
            hdg = np.fromiter((o.heading for o in obstacles), dtype=float, count=n)
        except (TypeError, ValueError):
            return self._closest_checked(p_vessel, obstacles, k)
        d = np.hypot(pos[:, 0] - float(p_vessel[0]), pos[:, 1] - float(p_vessel[1]))
        ok = np.isfinite(d) & np.isfinite(sog) & np.isfinite(hdg) & (d <= self.cfg.radar_range)
        idx = np.flatnonzero(ok)
        order = idx[np.argsort(d[idx], kind="stable")[:k]]
        return [obstacles[int(j)] for j in order]

    def _closest_checked(self, p_vessel: np.ndarray, obstacles: Sequence[Obstacle], k: int) -> list[Obstacle]:
        """:meth:`_closest` one target at a time (for inputs that do not form arrays)."""
        cand = []
        px, py = float(p_vessel[0]), float(p_vessel[1])
        for o in obstacles:
            try:
                pos = np.asarray(o.position, dtype=float)
                ok = pos.shape == (2,) and all(map(math.isfinite, (pos[0], pos[1], o.sog, o.heading)))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                continue
            d = math.hypot(pos[0] - px, pos[1] - py)
            if d <= self.cfg.radar_range:
                cand.append((d, o))
        cand.sort(key=lambda c: c[0])
        return [o for _, o in cand[:k]]

    def prepare(self, t: float, x_hat: np.ndarray, u_applied: np.ndarray, x_guess: np.ndarray,
                obstacles: Sequence[Obstacle], lbx: np.ndarray, ubx: np.ndarray,
                tau_ext: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Parameters and bounds of the collision part for this solve; writes ``lbx/ubx`` in place.

        Returns ``(p, lbg, ubg, stats)`` with the counts of Tab. 10.3 in ``stats``.
        """
        cfg = self.cfg
        N = self.n_stages
        slots = self._assign_slots(t, x_hat[0:2], obstacles)
        # the terminal stages meet the obstacles where the linear prediction "for the horizon time" (Sec. 10.2)
        # leaves them, unless terminal_obstacle_extrapolation moves them on as far as the own vessel
        t_term = self.t_term if self.cfg.terminal_obstacle_extrapolation else np.zeros_like(self.t_term)
        times = np.concatenate([t + self.dt * np.arange(1, self.cfg.N + 1), t + self.cfg.t_hor + t_term])
        self._slot_vertices.clear()
        self._slot_halfspaces.clear()
        self._polys = None  # built on demand (stage_polygons) from the two above
        halfspaces = self._slot_halfspaces
        for i, o in enumerate(slots):
            if o is None:
                continue
            pos, _ = predict(o, times)  # (N, 2) NED, heading held (Sec. 10.2)
            V, A, B = obstacle_track(o, pos, cfg.n_faces_max)  # translated along the predicted track
            self._slot_vertices[i] = V
            halfspaces[i] = (A, B)
        n_present = sum(o is not None for o in slots)
        n_mu_before = N * sum(A.shape[0] for A, _ in halfspaces.values())
        n_lam_before = self.vessel.n_faces * N * len(halfspaces)
        culling = None
        culled_by: dict[str, int] = {}
        if cfg.culling and n_present:
            culling = self._cull(x_hat, u_applied, slots, tau_ext, x_guess)
            culled_by = {k: int(culling.counts[k]) for k in FACE_RULES}
        self.last_culling = culling
        self._prepared_t = t
        p = self.cs.translated_parameter_values(halfspaces)
        n_faces = np.zeros((N, cfg.k_max), dtype=int)
        for i, (A, _) in halfspaces.items():
            n_faces[:, i] = A.shape[0]
        lbw, ubw, lbg, ubg = self.cs.bounds(culling, n_faces=n_faces)
        if np.isfinite(self.slack_max):
            ubw[self._slack_idx - self.w_off] = np.minimum(ubw[self._slack_idx - self.w_off], self.slack_max)
        self._lbw, self._ubw = lbw, ubw
        sl = slice(self.w_off, self.w_off + self.n_w)
        lbx[sl], ubx[sl] = lbw, ubw
        counts = self.cs.active_counts(lbw, ubw)
        # the slots with a free dual at some stage (an enabled pair always has a free mu; a disabled one, and an
        # empty slot, has every variable fixed): the NLP's obstacles after culling, and the slot-sized NLP's slots
        cs = self.cs
        mu = cs.per_block(ubw)[:, :, :cs.block_mu] if cs.block_w else np.zeros((N, 0, 0))
        self.kept_slots = np.flatnonzero(mu.max(axis=(0, 2), initial=0.0) > 0)
        n_after_obs = int(self.kept_slots.size)
        stats = {
            "n_obstacles_before": n_present,
            "n_obstacles_after": n_after_obs,
            "n_dual_mu_before": n_mu_before,
            "n_dual_lambda_before": n_lam_before,
            "n_dual_before": n_mu_before + n_lam_before,
            "n_dual_mu_after": counts["n_mu"],
            "n_dual_lambda_after": counts["n_lambda"],
            "n_dual_after": counts["n_mu"] + counts["n_lambda"],
            "culled_by": culled_by,
        }
        return p, lbg, ubg, stats

    def view(self, t: float, x_pred: np.ndarray, reference_points: np.ndarray | None = None) -> CullingView | None:
        """The culling of the prepare at ``t`` as geometry (:mod:`msv_controller.culling_view`): the predicted
        obstacle faces the NLP got, kept or culled by rule, and the own faces at the planned poses ``x_pred``
        (N + 1, 6) (stages 1..N, then the terminal stages straight on from x_N, as in the NLP; the radar range about
        x_0 = x_hat). None if the last
        prepare was not at ``t`` (an iteration that fell back before it)."""
        if self._prepared_t is None or self._prepared_t != t:
            return None
        N = self.cfg.N
        x = np.asarray(x_pred, dtype=float)
        poses = x[1:N + 1, 0:3]
        if self.t_term.size:
            poses = np.concatenate([poses, self._terminal_poses_np(x[N, 0:6])[:, 0:3]])
        hull = None if self.vessel.polygon is None else self.vessel.polygon.vertices
        return culling_view(t, self._slot_vertices, self.last_culling, hull, poses, x[0, 0:2], reference_points,
                            self.cfg.radar_range)

    def predicted_states(self, x_hat: np.ndarray, u_applied: np.ndarray,
                         tau_ext: np.ndarray | None = None) -> np.ndarray:
        """States (3, 1 + n_stages, 6) of the three input sequences (7.57) from ``x_hat`` (RK4 per MPC step).

        The terminal collision stages (if any) continue straight from x_N, as in the NLP.
        """
        m = self._model
        seqs = input_sequences(float(u_applied[0]), float(m.u_min[0]), float(m.u_max[0]),
                               float(m.u_rate_max[0]), self.dt, self.cfg.N)
        tau = np.zeros(3) if tau_ext is None else tau_ext
        xs = np.stack([self._rollout_buffered(x_hat, sq, tau)[0].T for sq in seqs])
        if self.t_term.size:  # the terminal stages, as in the NLP
            xs = np.concatenate([xs, self._terminal_poses_np(xs[:, -1, :])], axis=1)
        return xs

    def _cull(self, x_hat: np.ndarray, u_applied: np.ndarray, slots: Sequence[Obstacle | None],
              tau_ext: np.ndarray | None, x_guess: np.ndarray | None = None) -> CullingResult:
        """Culling (7.58)-(7.61) over the states of (7.57) and the warm start, re-indexed by slot.

        Sampled states: the three input sequences of (7.57) plus the warm-start trajectory (the shifted previous
        optimal prediction, which Sec. 7.5 names as an alternative). Safety guard (not in the thesis): a rule
        removes faces, which only makes the dual constraints more conservative, but when it removes *every*
        face of an obstacle at a stage the obstacle is left out there; that is allowed only if the obstacle is
        farther than ``cull_guard`` from every sampled vessel position, else the pair is kept with all faces
        (``CullingConfig.guard_radius``; the frustum's side planes narrow behind the body origin and would drop a
        target alongside the stern of a 161 m hull while the optimized trajectory differs from the samples).
        """
        N = self.n_stages
        xs = self.predicted_states(x_hat, u_applied, tau_ext)[:, 1:, :]  # stages k = 1..N (+ terminal)
        if x_guess is not None and x_guess.shape[0] == self.cfg.N + 1:
            g = x_guess[1:, 0:6]
            if self.t_term.size:
                g = np.concatenate([g, self._terminal_poses_np(x_guess[-1, 0:6])])
            xs = np.concatenate([xs, g[None]], axis=0)
        c, s_ = np.cos(xs[..., 2]), np.sin(xs[..., 2])
        vel = np.stack([c * xs[..., 3] - s_ * xs[..., 4], s_ * xs[..., 3] + c * xs[..., 4]], axis=-1)
        present = [i for i, o in enumerate(slots) if o is not None]
        verts = [self._slot_vertices[i] for i in present]
        res = cull(self.vessel, xs[..., 0:3], vel, verts, self.cull_cfg)
        k_max, L = self.cfg.k_max, self.vessel.n_faces
        keep_mu = [np.zeros((N, 1), dtype=bool)] * k_max  # empty slots
        keep_lam = [np.ones((N, L), dtype=bool)] * k_max
        removed = [np.zeros((N, 1), dtype=np.int8)] * k_max
        enabled = np.zeros((k_max, N), dtype=bool)
        for j, i in enumerate(present):
            keep_mu[i], keep_lam[i], removed[i] = res.keep_mu[j], res.keep_lam[j], res.removed_by[j]
            enabled[i] = res.pair_enabled[j]
        return CullingResult(keep_mu, keep_lam, enabled, removed, dict(res.counts))

    def initial_guess(self, w0: np.ndarray, etas: np.ndarray, shifted: np.ndarray | None) -> None:
        """Dual guess: the shifted previous duals for known slots, a geometric certificate for new ones."""
        cfg = self.cfg
        N = self.n_stages
        sl = slice(self.w_off, self.w_off + self.n_w)
        guess = np.zeros(self.n_w) if shifted is None else shifted.copy()
        for i in range(cfg.k_max):
            if i not in self._slot_vertices:  # empty slot
                continue
            if shifted is not None and i not in self._new_slots:
                continue
            if not cfg.certificate_guess:
                for k in range(N):
                    guess[self.cs.w_slice(k, i)] = self.cs.w0[self.cs.w_slice(k, i)]
                continue
            # certificate at a few stages, copied to the neighbours (each LP pair costs ~1 ms)
            anchors = sorted(set(np.linspace(0, N - 1, min(N, 4)).round().astype(int)))
            certs = {}
            for k in anchors:
                poly = self._stage_polygon(k, i)
                A, b = pad_halfspaces(poly.A, poly.b, cfg.n_faces_max)
                km = np.zeros(cfg.n_faces_max, dtype=bool)
                km[: poly.n_faces] = True
                try:
                    certs[k] = dual_certificate(self.form, self.vessel, etas[k + 1], A, b, cfg.d_safe,
                                                self.ccfg, keep_mu=km)
                except Exception as exc:  # noqa: BLE001 - a guess only
                    log.debug("dual certificate failed: %s", exc)
            for k in range(N):
                if not certs:
                    break
                kk = min(certs, key=lambda a, k=k: abs(a - k))  # type: ignore[misc]
                guess[self.cs.w_slice(k, i)] = certs[kk]
        if shifted is not None and cfg.certificate_guess:
            self._recertify_culled(guess, etas)
        w0[sl] = np.clip(guess, self._lbw, self._ubw)

    def _recertify_culled(self, guess: np.ndarray, etas: np.ndarray) -> None:
        """A pair whose shifted dual guess sits largely on faces culled in this solve (their duals are now fixed
        at 0) gets a geometric certificate on its kept faces instead: clipping would leave a guess far from
        dual feasibility, which cost IPOPT several times its usual iterations (barrier and dual infeasibility
        first blowing up) on the recorded pf_kiel situations."""
        cfg, cs = self.cfg, self.cs
        frac = cfg.recertify_fraction
        if frac >= 1.0 or not self._slot_vertices or cs.block_w == 0:
            return
        # screen every (stage, slot) pair at once: the guess's dual mass on faces fixed at 0 in this solve against
        # its total, for pairs with a free mu
        n_mu, nd = cs.block_mu, cs.block_mu + cs.block_lam
        free = cs.per_block(self._ubw)[:, :, :nd] > 0.0
        g = np.maximum(cs.per_block(guess)[:, :, :nd], 0.0)
        total = g.sum(axis=2)
        fixed_mass = np.where(free, 0.0, g).sum(axis=2)
        redo = free[:, :, :n_mu].any(axis=2) & (total > 0.0) & (fixed_mass > frac * total)
        for k, i in zip(*np.nonzero(redo), strict=True):
            if i not in self._slot_vertices or i in self._new_slots or k + 1 >= len(etas):
                continue
            poly = self._stage_polygon(k, i)
            A, b = pad_halfspaces(poly.A, poly.b, cfg.n_faces_max)
            km = free[k, i, :n_mu].copy()
            kl = free[k, i, n_mu:nd].copy() if cs.block_lam else None
            try:
                guess[cs.w_slice(k, i)] = dual_certificate(self.form, self.vessel, etas[k + 1], A, b, cfg.d_safe,
                                                           self.ccfg, keep_mu=km, keep_lam=kl)
            except Exception as exc:  # noqa: BLE001 - a guess only
                log.debug("dual certificate failed: %s", exc)

    def shifted_duals(self, prev_w: np.ndarray, shift: int) -> np.ndarray:
        """Previous duals moved ``shift`` stages earlier (last stage repeated)."""
        if self.n_w == 0:
            return np.zeros(0)
        return shift_stages(prev_w[self.w_off:self.w_off + self.n_w], self.n_stages, shift)

    def shifted_rows(self, lam_g: np.ndarray, shift: int) -> np.ndarray:
        """The collision rows' entries of a full constraint vector (IPOPT's multipliers) moved ``shift`` stages
        earlier (last stage repeated), as :meth:`shifted_duals` moves the duals."""
        return shift_stages(lam_g[self.g_off:self.g_off + self.n_g], self.n_stages, shift)

    def max_slack(self, w: np.ndarray) -> float:
        if self._slack_idx.size == 0:
            return 0.0
        return float(np.max(w[self._slack_idx]))

    @property
    def slots(self) -> dict[int, int]:
        return dict(self._slots)

    def _stage_polygon(self, k: int, i: int) -> ConvexPolygon:
        """Slot i's obstacle at stage k (the slot must hold one)."""
        A, B = self._slot_halfspaces[i]
        return ConvexPolygon(self._slot_vertices[i][k], A, B[k])

    @property
    def stage_polygons(self) -> list[list[ConvexPolygon | None]]:
        """The predicted obstacle polygons of the last preparation, ``[stage][slot]`` (None: empty slot)."""
        if self._polys is None:
            self._polys = [[self._stage_polygon(k, i) if i in self._slot_vertices else None
                            for i in range(self.cfg.k_max)] for k in range(self.n_stages)]
        return self._polys


def shift_stages(values: np.ndarray, n_stages: int, shift: int) -> np.ndarray:
    """``values`` made of ``n_stages`` equal contiguous blocks, stage-major, moved ``shift`` stages earlier (the
    last stage repeated): the warm start of anything laid out per stage."""
    per_stage = values.reshape(n_stages, -1)
    return per_stage[np.minimum(np.arange(n_stages) + shift, n_stages - 1)].ravel()


def rk4_rollout(model: Any, N: int, dt: float) -> ca.Function:
    """``F(x0[6], u[N+1], tau[3]) -> X[6, N+1]``: RK4 over each MPC step, input linear in between (6.69)."""
    f = model.casadi_dynamics()
    x0 = ca.SX.sym("x0", 6)
    u = ca.SX.sym("u", N + 1)
    tau = ca.SX.sym("tau", 3)
    xs = [x0]
    x = x0
    for k in range(N):
        ua, ub = u[k], u[k + 1]
        um = 0.5 * (ua + ub)
        k1 = f(x, ua, tau)
        k2 = f(x + dt / 2 * k1, um, tau)
        k3 = f(x + dt / 2 * k2, um, tau)
        k4 = f(x + dt * k3, ub, tau)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return ca.Function("rollout", [x0, u, tau], [ca.cse(ca.horzcat(*xs))])  # CSE: 9411 -> 7988 instructions
