"""Dual collision-avoidance constraints of thesis Ch. 7 (Tab. 7.1) as CasADi expressions for an NLP.

How the NMPC uses this module
=============================
The NLP is built once with plain CasADi lists (``w, lbw, ubw, g, lbg, ubg`` and a parameter vector ``p``).
For every stage ``k = 0..N`` and every obstacle *slot* ``i = 0..K_max-1`` one :class:`DualBlock` adds

- decision variables ``w_blk = [mu (n_faces); lambda (L); slack (0 or 1)]`` with bounds and a guess,
- constraint rows ``g_blk`` with ``lbg_blk, ubg_blk`` (the collision row, the consistency rows
  ``A^T mu + C^T(eta) lambda = 0`` for a full-body vessel, and the form's norm/scale row),

all functions of the stage pose ``eta_k`` (a CasADi 3-vector ``[x, y, psi]``, NED) and of the obstacle's
halfspace data ``A (n_faces x 2), b (n_faces)`` which are *parameters* of the NLP, so that the same NLP serves
moving obstacles. :class:`CollisionConstraintSet` does the bookkeeping for all stages and slots at once::

    cs = CollisionConstraintSet(ConstraintForm.SIGNED_DISTANCE, vessel, etas, n_slots=4, n_faces=6,
                                d_safe=3.0)
    w += [cs.w];  lbw += [cs.lbw]; ubw += [cs.ubw]          # append after the NMPC's own variables
    g += [cs.g];  lbg += [cs.lbg]; ubg += [cs.ubg]
    p = ca.vertcat(p_nmpc, cs.p)
    cost += cs.slack_cost(weight)                            # only if CollisionConfig.soft
    solver = ca.nlpsol("mpc", "ipopt", {"x": ca.vertcat(*w), "g": ca.vertcat(*g), "p": p, "f": cost})
    # each solve:
    p_val = np.concatenate([p_nmpc_val, cs.parameter_values(obstacles)])   # obstacles[k][i] or None
    lbw_c, ubw_c, lbg_c, ubg_c = cs.bounds(culling_result, obstacles)      # culling -> bounds, same structure
    w0_c = cs.warm_start(eta_guess, obstacles, culling_result)             # or the shifted previous solution

Disabling without rebuilding (culling, absent obstacles)
--------------------------------------------------------
The NLP structure never changes. A culled face ``j`` of an obstacle gets ``lbw = ubw = 0`` on its ``mu_j``
(likewise a culled vessel face on ``lambda_j``); with every dual of a face fixed at zero the constraint is exactly
the one without that face (Sec. 7.5: "neglect mu_j"). A disabled stage/obstacle pair (obstacle culled
completely, or an empty slot) gets all its variables fixed at 0 and all its rows relaxed to ``(-inf, inf)``.
IPOPT's default ``fixed_variable_treatment = make_parameter`` removes fixed variables from the problem it
factorizes, so culling shrinks the linear systems IPOPT solves even though the CasADi NLP is the same.
Obstacles with fewer faces than ``n_faces`` are padded by repeating their last halfspace (redundant) and the
padded duals are fixed at 0.

Forms (Tab. 7.1), with ``num = -b^T mu - d(eta)^T lambda`` (full body) or ``(A p - b)^T mu`` (singleton)
--------------------------------------------------------------------------------------------------------
- ``INDICATOR`` (7.13)/(7.17): ``num >= eps``, ``mu, lambda >= 0`` (+ consistency). As in Sec. 10.1.2 the
  obstacle is enlarged by ``d_safe`` (``b + d_safe``, unit-norm rows) because the form has no proximity measure.
  The rows are homogeneous in the duals, so they are bounded by ``indicator_dual_bound`` (otherwise the NLP
  has no minimizer at contact); the clearance beyond the inflated obstacle is then ``>= ~eps / bound``.
- ``DISTANCE`` (7.32)/(7.39): ``num >= d_safe``, ``||A^T mu||^2 <= 1`` (squared: same set, smooth).
- ``SIGNED_DISTANCE_UNIT_NORM`` ([161], Zhang et al.): ``num >= d_safe``, ``||A^T mu||^2 = 1``.
- ``SIGNED_DISTANCE`` (7.51)/(7.56), the thesis's form: ``num / ||A^T mu|| >= d_safe``. The fraction is
  invariant to scaling the duals, so the implementation adds the linear row ``1^T mu = sd_scale`` that fixes
  the scale without changing the feasible set of poses (every feasible ``(mu, lambda)`` has ``mu != 0`` and can be
  scaled), and uses ``sqrt(||A^T mu||^2 + delta^2)`` (``delta`` tiny) to keep derivatives finite. Without the
  row the duals drift along the flat scale direction and IPOPT does not terminate.

Solver options
--------------
``IPOPT_OPTIONS`` holds what the tests found necessary: with IPOPT's default ``theta_max_fact = 1e4`` the
filter accepts a first full step of the pose straight into the obstacle, where the dual rows are locally
infeasible (IPOPT then ends in "local infeasibility", most often for the indicator form); ``theta_max_fact = 1``
keeps the iterates near the feasible set. ``bound_relax_factor = 0`` keeps ``mu, lambda >= 0`` exact (the
default relaxation of 1e-8 lets the dual bound overstate the distance by about 1e-6 m).

Obstacle rows of A must have unit norm (``geometry.ConvexPolygon`` guarantees it); then the dual optima of the
DISTANCE and the two signed-distance forms equal the exact distance / signed distance (tested).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import nnls

from msv_controller.geometry import ConvexPolygon, separating_direction, vertices_from_halfspaces

INF = np.inf

IPOPT_OPTIONS: dict[str, float] = {"ipopt.theta_max_fact": 1.0, "ipopt.bound_relax_factor": 0.0}
"""IPOPT options the dual constraints need (see the module docstring); merge into the NLP's options."""


class ConstraintForm(Enum):
    """Dual collision-avoidance constraint forms of Tab. 7.1 (value = parameter string)."""

    INDICATOR = "indicator"  # (7.13) singleton, (7.17) full body
    DISTANCE = "distance"  # (7.32), (7.39)
    SIGNED_DISTANCE_UNIT_NORM = "signed_distance_unit_norm"  # [161]: ||A^T mu||_2 = 1
    SIGNED_DISTANCE = "signed_distance"  # (7.51), (7.56)


@dataclass(frozen=True)
class CollisionConfig:
    """Numerical details of the dual constraints (the thesis gives none of these numbers).

    Attributes
    ----------
    epsilon : float
        ``eps`` of (7.13)/(7.17) that turns the strict inequality into a non-strict one (units of
        ``num``; the duals' scale is free, so eps only sets it).
    inflate_indicator : bool
        Enlarge obstacles by ``d_safe`` for the indicator form (Sec. 10.1.2).
    sd_scale : float
        Value of ``1^T mu`` that fixes the scale of the (7.56) duals.
    norm_regularization : float
        ``delta`` in ``sqrt(||A^T mu||^2 + delta^2)`` of the (7.56) fraction.
    soft : bool
        Add one slack ``s >= 0`` per stage/obstacle pair to the collision row (``... + s >= d_safe``), to be
        penalized by the NMPC (cf. the slack of (10.5)); ``DualBlock.slack`` / ``slack_cost``.
    dual_upper_bound : float
        Upper bound of every dual variable (inf: none).
    indicator_dual_bound : float
        Upper bound of the indicator form's duals. The indicator rows are homogeneous in the duals, so without
        a bound the NLP has no minimizer when the vessel is pressed against an obstacle (the duals grow
        without limit as the clearance goes to 0) and IPOPT does not converge; with the bound the clearance
        beyond the inflated obstacle is at least about ``epsilon / indicator_dual_bound`` (0.1 m).
    """

    epsilon: float = 1.0
    inflate_indicator: bool = True
    sd_scale: float = 1.0
    norm_regularization: float = 1e-6
    soft: bool = False
    dual_upper_bound: float = INF
    indicator_dual_bound: float = 10.0


@dataclass(frozen=True)
class VesselShape:
    """Controlled object of Sec. 7.1: a body-frame convex polygon (7.3), or the singleton ``{0}`` (7.9)."""

    polygon: ConvexPolygon | None = None

    @classmethod
    def singleton(cls) -> VesselShape:
        return cls(None)

    @classmethod
    def from_vertices(cls, vertices: np.ndarray) -> VesselShape:
        """Full body from body-frame vertices (x forward, y starboard), metres."""
        return cls(ConvexPolygon.from_vertices(vertices))

    @classmethod
    def ship(cls, length: float, beam: float, bow_fraction: float = 0.15) -> VesselShape:
        """Pentagon hull: rectangle ``length x beam`` about the body origin with a pointed bow."""
        if length <= 0 or beam <= 0 or not 0.0 <= bow_fraction < 1.0:
            raise ValueError("ship hull needs length > 0, beam > 0 and 0 <= bow_fraction < 1")
        hl, hb = 0.5 * length, 0.5 * beam
        xs = hl - bow_fraction * length
        if bow_fraction == 0.0:
            v = np.array([[-hl, -hb], [hl, -hb], [hl, hb], [-hl, hb]])
        else:
            v = np.array([[-hl, -hb], [xs, -hb], [hl, 0.0], [xs, hb], [-hl, hb]])
        return cls.from_vertices(v)

    @property
    def is_singleton(self) -> bool:
        return self.polygon is None

    @property
    def n_faces(self) -> int:
        """L of (7.3); 0 for the singleton."""
        return 0 if self.polygon is None else self.polygon.n_faces

    def world_vertices(self, eta: np.ndarray) -> np.ndarray:
        """Vertices of V(eta) (7.2), shape (L, 2) (or (1, 2) for the singleton: the position)."""
        eta = np.asarray(eta, dtype=float)
        if self.polygon is None:
            return eta[None, :2].copy()
        return self.polygon.transformed(eta).vertices


def _sym_like(x: Any) -> Any:
    """The CasADi symbol class (SX or MX) of an expression."""
    return ca.MX if isinstance(x, ca.MX) else ca.SX


def _as_col(x: Any, n: int, what: str) -> Any:
    if isinstance(x, np.ndarray | list | tuple | float | int):
        x = ca.DM(np.asarray(x, dtype=float).reshape(-1))
    if x.numel() != n:
        raise ValueError(f"{what} must have {n} entries, got {x.numel()}")
    return ca.reshape(x, n, 1)


def vessel_halfspaces(vessel: VesselShape, eta: Any) -> tuple[Any, Any]:
    """``C(eta) = C~ R(psi)^T`` and ``d(eta) = d~ + C(eta) p`` of (7.3), CasADi expressions (L x 2, L x 1)."""
    if vessel.polygon is None:
        raise ValueError("the singleton vessel has no halfspace form")
    c, s = ca.cos(eta[2]), ca.sin(eta[2])
    Rt = ca.vertcat(ca.horzcat(c, s), ca.horzcat(-s, c))  # R(psi)^T
    C = ca.DM(vessel.polygon.A) @ Rt
    d = ca.DM(vessel.polygon.b) + C @ eta[0:2]
    return C, d


@dataclass
class DualBlock:
    """Variables and rows of one stage/obstacle pair. All numpy arrays are float vectors.

    Attributes
    ----------
    mu, lam, slack : CasADi column vectors (n_faces, L or 0, 1 or 0 entries)
    w : ``vertcat(mu, lam, slack)``; ``lbw, ubw, w0`` its default bounds and guess
    g : rows; ``lbg, ubg`` their bounds; ``collision_row`` the index of the collision row in ``g``
    value : the form's dual bound: ``num`` (INDICATOR, DISTANCE, UNIT_NORM) or ``num/||A^T mu||``
        (SIGNED_DISTANCE); for DISTANCE/SD forms a lower bound of the (signed) distance
    """

    form: ConstraintForm
    vessel: VesselShape
    config: CollisionConfig
    mu: Any
    lam: Any
    slack: Any
    w: Any
    lbw: np.ndarray
    ubw: np.ndarray
    w0: np.ndarray
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    collision_row: int
    value: Any
    d_safe: Any = field(repr=False, default=0.0)

    # sizes of the symbolic vectors, fixed once built (cached: they are read per block on every solve)
    @functools.cached_property
    def n_mu(self) -> int:
        return int(self.mu.numel())

    @functools.cached_property
    def n_lam(self) -> int:
        return int(self.lam.numel())

    @functools.cached_property
    def n_w(self) -> int:
        return int(self.w.numel())

    @functools.cached_property
    def n_g(self) -> int:
        return int(self.g.numel())

    def bounds(self, keep_mu: np.ndarray | None = None, keep_lam: np.ndarray | None = None,
               enabled: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-solve bounds ``(lbw, ubw, lbg, ubg)`` for a culling decision (Sec. 7.5).

        Parameters
        ----------
        keep_mu : (m,) bool, m <= n_mu, or None (all). Faces beyond ``m`` (padding) are dropped.
        keep_lam : (L,) bool or None (all). If no vessel face is kept, all are kept (conservative).
        enabled : False disables the pair: variables fixed at 0, rows relaxed to (-inf, inf).
        """
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        km = np.zeros(self.n_mu, dtype=bool)
        if keep_mu is None:
            km[:] = True
        else:
            keep_mu = np.asarray(keep_mu, dtype=bool).reshape(-1)
            if keep_mu.size > self.n_mu:
                raise ValueError(f"keep_mu has {keep_mu.size} faces, the block has {self.n_mu}")
            km[: keep_mu.size] = keep_mu
        if not enabled or not km.any():
            lbw[:] = 0.0
            ubw[:] = 0.0
            lbg[:] = -INF
            ubg[:] = INF
            return lbw, ubw, lbg, ubg
        ubw[: self.n_mu][~km] = 0.0
        lbw[: self.n_mu][~km] = 0.0
        if self.n_lam:
            kl = np.ones(self.n_lam, dtype=bool) if keep_lam is None else np.asarray(keep_lam, bool).reshape(-1)
            if kl.size != self.n_lam:
                raise ValueError(f"keep_lam has {kl.size} faces, the vessel has {self.n_lam}")
            if not kl.any():
                kl = np.ones(self.n_lam, dtype=bool)
            sl = slice(self.n_mu, self.n_mu + self.n_lam)
            ubw[sl][~kl] = 0.0
            lbw[sl][~kl] = 0.0
        return lbw, ubw, lbg, ubg

    def warm_start(self, eta: np.ndarray, A: np.ndarray, b: np.ndarray, d_safe: float | None = None,
                   keep_mu: np.ndarray | None = None, keep_lam: np.ndarray | None = None) -> np.ndarray:
        """Dual guess from the geometry at a numeric pose (see :func:`dual_certificate`)."""
        ds = float(self.d_safe) if d_safe is None else float(d_safe)
        return dual_certificate(self.form, self.vessel, eta, A, b, ds, self.config, self.n_mu,
                                keep_mu=keep_mu, keep_lam=keep_lam)


def obstacle_constraints(form: ConstraintForm, eta: Any, vessel: VesselShape, A: Any, b: Any,
                         d_safe: Any, config: CollisionConfig | None = None, name: str = "") -> DualBlock:
    """Dual collision-avoidance rows for one stage pose and one obstacle (Tab. 7.1).

    Parameters
    ----------
    form : the constraint form.
    eta : CasADi SX/MX 3-vector ``[x, y, psi]`` (NED, m, rad): the stage's pose decision variable.
    vessel : body shape; singleton -> (7.13)/(7.32)/(7.51), polygon -> (7.17)/(7.39)/(7.56).
    A, b : obstacle halfspaces (7.4), ``(n, 2)`` and ``(n,)``, CasADi parameters (or numbers); unit-norm rows.
    d_safe : safety distance (m), number or CasADi parameter; for the signed-distance forms it may be < 0
        (accepted penetration depth). The indicator form uses it to inflate the obstacle.
    config : numerical details.
    name : prefix of the created symbols.

    Returns
    -------
    DualBlock with the new variables and rows; append ``w, lbw, ubw, g, lbg, ubg`` to the NLP lists.
    """
    cfg = config or CollisionConfig()
    if not isinstance(form, ConstraintForm):
        raise TypeError(f"form must be a ConstraintForm, got {form!r}")
    if (form in (ConstraintForm.INDICATOR, ConstraintForm.DISTANCE) and isinstance(d_safe, int | float)
            and d_safe < 0.0):
        raise ValueError(f"{form.value} needs d_safe >= 0 (Tab. 7.1: d_safe in R+), got {d_safe}")
    sym = _sym_like(eta)
    eta = _as_col(eta, 3, "eta")
    if isinstance(A, np.ndarray | list | tuple):
        A = ca.DM(np.asarray(A, dtype=float))
    n = int(A.shape[0])
    if A.shape[1] != 2:
        raise ValueError(f"A must be (n, 2), got {A.shape}")
    b = _as_col(b, n, "b")
    L = vessel.n_faces
    mu = sym.sym(f"{name}mu", n)
    lam = sym.sym(f"{name}lam", L)
    slack = sym.sym(f"{name}s", 1 if cfg.soft else 0)
    b_eff = b + d_safe if (form is ConstraintForm.INDICATOR and cfg.inflate_indicator) else b

    z = A.T @ mu  # A^T mu, the separating direction
    if vessel.is_singleton:
        num = ca.dot(A @ eta[0:2] - b_eff, mu)  # (A p - b)^T mu, (7.13), (7.32), (7.51)
        consistency = None
    else:
        C, d = vessel_halfspaces(vessel, eta)
        num = -ca.dot(b_eff, mu) - ca.dot(d, lam)  # -b^T mu - d^T lambda, (7.17), (7.39), (7.56)
        consistency = z + C.T @ lam  # A^T mu + C^T lambda = 0

    znorm2 = ca.dot(z, z)
    rows: list[Any] = []
    lbg: list[float] = []
    ubg: list[float] = []
    if form is ConstraintForm.INDICATOR:
        value = num
        coll = num - cfg.epsilon  # (7.13)/(7.17): num >= eps
    elif form in (ConstraintForm.DISTANCE, ConstraintForm.SIGNED_DISTANCE_UNIT_NORM):
        value = num
        coll = num - d_safe  # (7.32)/(7.39)/[161]: num >= d_safe
    else:
        value = num / ca.sqrt(znorm2 + cfg.norm_regularization**2)
        coll = value - d_safe  # (7.51)/(7.56): num / ||A^T mu|| >= d_safe
    if cfg.soft:
        coll = coll + slack
    rows.append(coll)
    lbg.append(0.0)
    ubg.append(INF)
    if consistency is not None:
        rows.append(consistency)
        lbg += [0.0, 0.0]
        ubg += [0.0, 0.0]
    if form is ConstraintForm.DISTANCE:
        rows.append(znorm2)  # ||A^T mu||_2 <= 1
        lbg.append(-INF)
        ubg.append(1.0)
    elif form is ConstraintForm.SIGNED_DISTANCE_UNIT_NORM:
        rows.append(znorm2)  # ||A^T mu||_2 = 1  [161]
        lbg.append(1.0)
        ubg.append(1.0)
    elif form is ConstraintForm.SIGNED_DISTANCE:
        rows.append(ca.sum1(mu))  # scale of the homogeneous fraction: 1^T mu = sd_scale
        lbg.append(cfg.sd_scale)
        ubg.append(cfg.sd_scale)

    w = ca.vertcat(mu, lam, slack)
    nw = n + L + slack.numel()
    lbw = np.zeros(nw)
    ubw = np.full(nw, cfg.dual_upper_bound)
    if form is ConstraintForm.INDICATOR:
        ubw[:] = min(cfg.dual_upper_bound, cfg.indicator_dual_bound)
    if cfg.soft:
        ubw[-1] = INF
    w0 = np.zeros(nw)
    w0[:n] = (cfg.sd_scale if form is ConstraintForm.SIGNED_DISTANCE else 1.0) / n
    return DualBlock(form=form, vessel=vessel, config=cfg, mu=mu, lam=lam, slack=slack, w=w, lbw=lbw, ubw=ubw,
                     w0=w0, g=ca.vertcat(*rows), lbg=np.array(lbg), ubg=np.array(ubg), collision_row=0,
                     value=value, d_safe=d_safe)


def _lp_dual(Amat: np.ndarray, bvec: np.ndarray, z: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """min b^T mu s.t. A^T mu = z, mu >= 0 on the kept rows (LP duality: = max_{A p <= b} z^T p).

    In the plane a basic optimal solution has at most two non-zeros, so the LP is solved exactly by
    enumerating the single rows parallel to z and all pairs of rows (2 x 2 systems), vectorized.
    """
    mu = np.zeros(Amat.shape[0])
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return mu
    Ak, bk = Amat[idx], bvec[idx]
    best, sol = np.inf, None
    nz = float(np.linalg.norm(z))
    # single rows: a_j = t z with t > 0
    cross1 = Ak[:, 0] * z[1] - Ak[:, 1] * z[0]
    dot1 = Ak @ z
    norms = np.linalg.norm(Ak, axis=1)
    par = (np.abs(cross1) <= 1e-12 * norms * max(nz, 1e-300)) & (dot1 > 0)
    for j in np.flatnonzero(par):
        t = nz / norms[j]  # mu_j a_j = z -> mu_j = |z| / |a_j|
        if t * bk[j] < best:
            best, sol = t * bk[j], (np.array([j]), np.array([t]))
    if idx.size >= 2:
        i1, i2 = np.triu_indices(idx.size, k=1)
        a1, a2 = Ak[i1], Ak[i2]
        det = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
        ok = np.abs(det) > 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            m1 = (z[0] * a2[:, 1] - z[1] * a2[:, 0]) / det  # Cramer: m1 a1 + m2 a2 = z
            m2 = (a1[:, 0] * z[1] - a1[:, 1] * z[0]) / det
            ok &= (m1 >= -1e-12) & (m2 >= -1e-12)
            cost = np.where(ok, m1 * bk[i1] + m2 * bk[i2], np.inf)
        if ok.any():
            q = int(np.argmin(cost))
            if cost[q] < best:
                best, sol = float(cost[q]), (np.array([i1[q], i2[q]]), np.array([max(m1[q], 0.0), max(m2[q], 0.0)]))
    if sol is None:  # z not in the cone of the kept normals (culled faces): nearest non-negative combination
        mu[idx] = nnls(Ak.T, z)[0]
    else:
        mu[idx[sol[0]]] = sol[1]
    return mu


def _polygon_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of ``{A p <= b}``; fast path for rows that are the faces of one polygon (padding allowed)."""
    ang = np.arctan2(A[:, 1], A[:, 0])
    order = np.argsort(ang, kind="stable")
    keep: list[int] = []
    for j in order:  # drop repeated normals (padding), keeping the tightest offset
        if keep and abs(ang[j] - ang[keep[-1]]) < 1e-12:
            if b[j] < b[keep[-1]]:
                keep[-1] = int(j)
            continue
        keep.append(int(j))
    if len(keep) >= 3:
        Ak, bk = A[keep], b[keep]
        An, bn = np.roll(Ak, -1, axis=0), np.roll(bk, -1)
        det = Ak[:, 0] * An[:, 1] - Ak[:, 1] * An[:, 0]
        if np.all(det > 1e-12):  # consecutive normals turn left by less than pi
            v = np.column_stack([(bk * An[:, 1] - bn * Ak[:, 1]) / det, (Ak[:, 0] * bn - An[:, 0] * bk) / det])
            scale = max(1.0, float(np.abs(v).max()))
            if np.all(A @ v.T <= b[:, None] + 1e-9 * scale):  # every row holds: no redundant face was kept
                return v
    return vertices_from_halfspaces(A, b)


def dual_certificate(form: ConstraintForm, vessel: VesselShape, eta: np.ndarray, A: np.ndarray, b: np.ndarray,
                     d_safe: float, config: CollisionConfig | None = None, n_mu: int | None = None,
                     keep_mu: np.ndarray | None = None, keep_lam: np.ndarray | None = None) -> np.ndarray:
    """Optimal dual variables ``[mu; lambda; slack]`` from the exact geometry at a numeric pose.

    The optimal direction ``z`` of (7.52)-(7.53) (closest-point direction, or the minimum-penetration axis)
    is split into ``mu`` with ``A^T mu = z`` and ``lambda`` with ``C^T lambda = -z`` by two small LPs, so that
    ``-b^T mu - d^T lambda = sd(V(eta), O)`` with ``||A^T mu|| = 1``; then the scale is adapted to the form
    (``1^T mu = sd_scale`` for (7.56), ``num = 2 eps`` within the dual bound for the indicator). Used as the
    NLP warm start and in the tests as the dual certificate. ``A`` rows must have unit norm.
    """
    cfg = config or CollisionConfig()
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    n = A.shape[0]
    n_mu = n if n_mu is None else n_mu
    km = np.ones(n, dtype=bool) if keep_mu is None else np.asarray(keep_mu, dtype=bool)[:n]
    if km.size < n:
        km = np.concatenate([km, np.zeros(n - km.size, dtype=bool)])
    b_eff = b + d_safe if (form is ConstraintForm.INDICATOR and cfg.inflate_indicator) else b
    O = _polygon_vertices(A, b_eff)
    Vw = vessel.world_vertices(eta)
    _, z = separating_direction(O, Vw)  # from O towards V
    mu = np.zeros(n_mu)
    mu[:n] = _lp_dual(A, b_eff, z, km)
    L = vessel.n_faces
    lam = np.zeros(L)
    if L:
        poly = vessel.polygon.transformed(eta)  # type: ignore[union-attr]
        kl = np.ones(L, dtype=bool) if keep_lam is None else np.asarray(keep_lam, dtype=bool)
        if not kl.any():
            kl = np.ones(L, dtype=bool)
        lam = _lp_dual(poly.A, poly.b, -z, kl)
        num = float(-b_eff @ mu[:n] - poly.b @ lam)
    else:
        num = float((A @ np.asarray(eta, float)[:2] - b_eff) @ mu[:n])
    scale = 1.0
    if form is ConstraintForm.SIGNED_DISTANCE:
        s = float(mu.sum())
        scale = cfg.sd_scale / s if s > 0 else 1.0
    elif form is ConstraintForm.INDICATOR and num > 0:
        top = max(float(mu.max()), float(lam.max()) if lam.size else 0.0)
        bound = min(cfg.dual_upper_bound, cfg.indicator_dual_bound)
        scale = 2.0 * cfg.epsilon / num if top <= 0.0 else min(2.0 * cfg.epsilon / num, 0.9 * bound / top)
    mu *= scale
    lam *= scale
    num *= scale
    out = [mu, lam]
    if cfg.soft:
        if form is ConstraintForm.INDICATOR:
            short = cfg.epsilon - num
        elif form is ConstraintForm.SIGNED_DISTANCE:
            short = d_safe - num / max(float(np.linalg.norm(A.T @ mu[:n])), 1e-12)
        else:
            short = d_safe - num
        out.append(np.array([max(0.0, short)]))
    return np.concatenate(out)


def pad_halfspaces(A: np.ndarray, b: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Pad ``A p <= b`` to ``n_faces`` rows by repeating the last row (a redundant halfspace)."""
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    m = A.shape[0]
    if m > n_faces:
        raise ValueError(f"obstacle has {m} faces, more than the NLP's n_faces = {n_faces}")
    if m == n_faces:
        return A, b
    return np.vstack([A, np.repeat(A[-1:], n_faces - m, axis=0)]), np.concatenate([b, np.repeat(b[-1], n_faces - m)])


@functools.lru_cache(maxsize=64)
def _pad_index(m: int, n_faces: int) -> np.ndarray:
    """Rows of an m-face polygon padded to ``n_faces`` as :func:`pad_halfspaces` does (read only)."""
    idx = np.minimum(np.arange(n_faces), m - 1)
    idx.flags.writeable = False
    return idx


@functools.lru_cache(maxsize=8)
def _dummy_obstacle(n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A unit square 1e6 m away (values of an empty slot; its rows are relaxed anyway). Cached, read-only."""
    sq = ConvexPolygon.rectangle(1.0, 1.0, center=(1e6, 1e6))
    A, b = (np.array(v) for v in pad_halfspaces(sq.A, sq.b, n_faces))
    A.flags.writeable = b.flags.writeable = False
    return A, b


class CollisionConstraintSet:
    """All dual blocks of an NLP: stages ``k = 0..len(etas)-1`` times obstacle slots ``i = 0..n_slots-1``.

    Block ``(k, i)`` is ``self.blocks[k][i]``; its obstacle parameters are ``A_ki, b_ki`` (``self.A[k][i]``,
    ``self.b[k][i]``), packed into ``self.p`` as ``[A[:, 0]; A[:, 1]; b]`` per block in (k, i) order. The
    vectors ``w, g`` stack the blocks in the same order.

    Parameters
    ----------
    form, vessel, d_safe, config : as in :func:`obstacle_constraints`.
    etas : the stage poses (CasADi 3-vectors), typically ``x_k[0:3]`` of the multiple-shooting states.
    n_slots : K_max, the number of obstacles the NLP can hold.
    n_faces : faces per obstacle slot (obstacles with fewer faces are padded).
    """

    def __init__(self, form: ConstraintForm, vessel: VesselShape, etas: Sequence[Any], n_slots: int,
                 n_faces: int, d_safe: Any, config: CollisionConfig | None = None):
        if n_slots < 0 or n_faces < 3:
            raise ValueError("need n_slots >= 0 and n_faces >= 3")
        self.form = form
        self.vessel = vessel
        self.config = config or CollisionConfig()
        self.n_stages = len(etas)
        self.n_slots = n_slots
        self.n_faces = n_faces
        self.d_safe = d_safe
        sym = _sym_like(etas[0]) if etas else ca.SX
        self.A: list[list[Any]] = []
        self.b: list[list[Any]] = []
        self.blocks: list[list[DualBlock]] = []
        params = []
        for k, eta in enumerate(etas):
            rowA, rowb, rowblk = [], [], []
            for i in range(n_slots):
                P = sym.sym(f"obs_k{k}_i{i}", 3 * n_faces)
                A = ca.horzcat(P[0:n_faces], P[n_faces:2 * n_faces])
                bb = P[2 * n_faces:3 * n_faces]
                blk = obstacle_constraints(form, eta, vessel, A, bb, d_safe, self.config, name=f"k{k}_i{i}_")
                params.append(P)
                rowA.append(A)
                rowb.append(bb)
                rowblk.append(blk)
            self.A.append(rowA)
            self.b.append(rowb)
            self.blocks.append(rowblk)
        flat = [blk for row in self.blocks for blk in row]
        shapes = {(blk.n_w, blk.n_g, blk.n_mu, blk.n_lam) for blk in flat}
        if len(shapes) > 1:  # bounds() and the NMPC's slot-sized NLPs rely on it
            raise AssertionError("dual blocks of one constraint set differ in size")
        # variables, rows, mu and lambda of every block (all blocks are equal; 0 without blocks), parameters
        self.block_w, self.block_g, self.block_mu, self.block_lam = next(iter(shapes), (0, 0, 0, 0))
        self.block_p = 3 * n_faces
        self.p = ca.vertcat(*params) if params else sym(0, 1)
        self.w = ca.vertcat(*[blk.w for blk in flat]) if flat else sym(0, 1)
        self.g = ca.vertcat(*[blk.g for blk in flat]) if flat else sym(0, 1)
        self.lbw = np.concatenate([blk.lbw for blk in flat]) if flat else np.zeros(0)
        self.ubw = np.concatenate([blk.ubw for blk in flat]) if flat else np.zeros(0)
        self.lbg = np.concatenate([blk.lbg for blk in flat]) if flat else np.zeros(0)
        self.ubg = np.concatenate([blk.ubg for blk in flat]) if flat else np.zeros(0)
        self.w0 = np.concatenate([blk.w0 for blk in flat]) if flat else np.zeros(0)
        self._w_off = np.cumsum([0] + [blk.n_w for blk in flat])
        self._g_off = np.cumsum([0] + [blk.n_g for blk in flat])
        self._w_slices = [slice(int(a), int(b)) for a, b in zip(self._w_off[:-1], self._w_off[1:], strict=True)]
        self._g_slices = [slice(int(a), int(b)) for a, b in zip(self._g_off[:-1], self._g_off[1:], strict=True)]
        # positions of every mu and every lambda in w (for counting the free ones per solve)
        pairs = list(zip(flat, self._w_slices, strict=True))
        self._mu_idx = np.array([j for blk, sl in pairs for j in range(sl.start, sl.start + blk.n_mu)], dtype=int)
        self._lam_idx = np.array([j for blk, sl in pairs
                                  for j in range(sl.start + blk.n_mu, sl.start + blk.n_mu + blk.n_lam)], dtype=int)
        self.slacks = ca.vertcat(*[blk.slack for blk in flat]) if flat else sym(0, 1)

    @property
    def n_w(self) -> int:
        return int(self.w.numel())

    @property
    def n_g(self) -> int:
        return int(self.g.numel())

    def per_block(self, v: np.ndarray) -> np.ndarray:
        """A vector over the set's variables (``n_w``) as a (n_stages, n_slots, block_w) view: the blocks are
        equal in size and contiguous in stage-major (k, i) order."""
        return v.reshape(self.n_stages, self.n_slots, self.block_w)

    def w_slice(self, k: int, i: int) -> slice:
        return self._w_slices[k * self.n_slots + i]

    def g_slice(self, k: int, i: int) -> slice:
        return self._g_slices[k * self.n_slots + i]

    def slack_cost(self, weight: float) -> Any:
        """``weight * sum(s)`` over the pair slacks (0 if the config is not soft)."""
        return weight * ca.sum1(self.slacks) if self.slacks.numel() else 0.0

    def _obstacle(self, obstacles: Sequence[Sequence[Any]] | None, k: int, i: int) -> ConvexPolygon | None:
        if obstacles is None or k >= len(obstacles) or i >= len(obstacles[k]):
            return None
        return obstacles[k][i]

    def parameter_values(self, obstacles: Sequence[Sequence[ConvexPolygon | None]] | None) -> np.ndarray:
        """Numeric ``p`` of the blocks: ``obstacles[k][i]`` is the world polygon of slot i at stage k, or None."""
        n = self.n_faces
        out = np.empty((self.n_stages * self.n_slots, 3 * n))
        A0, b0 = _dummy_obstacle(n)
        out[:] = np.concatenate([A0[:, 0], A0[:, 1], b0])
        padded: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # id(A) -> (padded A's columns, row index)
        for k in range(self.n_stages):
            for i in range(self.n_slots):
                poly = self._obstacle(obstacles, k, i)
                if poly is None:
                    continue
                # the stages of a slot are translations of one polygon (the same A): pad it once
                key = id(poly.A)
                if key not in padded:
                    A, _ = pad_halfspaces(poly.A, poly.b, n)
                    padded[key] = (np.concatenate([A[:, 0], A[:, 1]]), _pad_index(poly.A.shape[0], n))
                cols, idx = padded[key]
                row = out[k * self.n_slots + i]
                row[:2 * n] = cols
                row[2 * n:] = np.asarray(poly.b, dtype=float)[idx]  # (pad_halfspaces repeats the last row)
        return out.reshape(-1)

    def translated_parameter_values(self, slots: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """:meth:`parameter_values` of slots whose obstacle is one polygon translated over the stages (the
        predicted tracks of Sec. 10.2): ``slots[i] = (A, B)`` with ``A`` (m, 2) and ``B`` (n_stages, m), slot i's
        obstacle at stage k being ``A p <= B[k]``; slots not in the mapping are empty."""
        n = self.n_faces
        out = np.empty((self.n_stages, self.n_slots, 3 * n))
        A0, b0 = _dummy_obstacle(n)
        out[:] = np.concatenate([A0[:, 0], A0[:, 1], b0])
        for i, (A, B) in slots.items():
            if A.shape[0] > n:
                raise ValueError(f"obstacle has {A.shape[0]} faces, more than the NLP's n_faces = {n}")
            idx = _pad_index(A.shape[0], n)  # padding repeats the last row, as pad_halfspaces does
            out[:, i, :2 * n] = np.asarray(A, dtype=float)[idx].T.reshape(-1)
            out[:, i, 2 * n:] = np.asarray(B, dtype=float).reshape(self.n_stages, -1)[:, idx]
        return out.reshape(-1)

    def bounds(self, culling: Any = None, obstacles: Sequence[Sequence[ConvexPolygon | None]] | None = None,
               n_faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-solve ``(lbw, ubw, lbg, ubg)`` of the set.

        Parameters
        ----------
        culling : a ``culling.CullingResult`` over the slots (obstacle i of the culling input = slot i), or
            None (no culling: every present face active).
        obstacles : ``obstacles[k][i]`` as in :meth:`parameter_values`; empty slots (None) are disabled and
            padded faces are inactive. If None, all slots count as present with ``n_faces`` faces
            (only with ``culling`` given).
        n_faces : instead of ``obstacles``, the obstacles' face counts (n_stages, n_slots), 0 for an empty slot.
        """
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        nb = self.n_stages * self.n_slots
        if nb == 0:
            return lbw, ubw, lbg, ubg
        # every block has the layout of DualBlock.bounds: mu (n_mu), lambda (n_lam), then the rest; the blocks are
        # equal in size and contiguous in (k, i) order, so the decisions are made per block and applied at once
        n_mu, n_lam = self.block_mu, self.block_lam
        ns, nsl = self.n_stages, self.n_slots
        keep_mu = np.zeros((ns, nsl, n_mu), dtype=bool)
        keep_lam = np.ones((ns, nsl, n_lam), dtype=bool)
        given = obstacles is not None or n_faces is not None
        if n_faces is None:
            n_faces = np.zeros((ns, nsl), dtype=int)  # 0: empty slot
            for k, row in enumerate((obstacles or ())[:ns]):
                for i, poly in enumerate(row[:nsl]):
                    if poly is not None:
                        n_faces[k, i] = poly.n_faces
        elif np.shape(n_faces) != (ns, nsl):
            raise ValueError(f"n_faces must be ({ns}, {nsl}), got {np.shape(n_faces)}")
        present = n_faces > 0 if given or culling is None else np.ones((ns, nsl), dtype=bool)
        if n_faces.max(initial=0) > n_mu:
            raise ValueError(f"an obstacle has {n_faces.max()} faces, the block has {n_mu}")
        n_culled = 0 if culling is None else min(nsl, len(culling.keep_mu))
        # slots without a culling result: every face of a present obstacle active (none if culling was given)
        keep_mu[:, n_culled:] = np.arange(n_mu)[None, None, :] < n_faces[:, n_culled:, None]
        enabled = present & (culling is None)
        for i in range(n_culled):
            if not present[:, i].any():  # an empty slot stays disabled, whatever its culling entry says
                continue
            km = np.asarray(culling.keep_mu[i], dtype=bool)[:ns].reshape(ns, -1)
            if km.shape[1] > n_mu:
                raise ValueError(f"keep_mu has {km.shape[1]} faces, the block has {n_mu}")
            keep_mu[:, i, :km.shape[1]] = km  # faces beyond (padding) are dropped
            if n_lam:
                kl = np.asarray(culling.keep_lam[i], dtype=bool)[:ns].reshape(ns, -1)
                if kl.shape[1] != n_lam:
                    raise ValueError(f"keep_lam has {kl.shape[1]} faces, the vessel has {n_lam}")
                any_kl = kl.any(axis=1)  # if no vessel face is kept, all are kept (conservative)
                keep_lam[any_kl, i] = kl[any_kl]
            enabled[:, i] = present[:, i] & np.asarray(culling.pair_enabled[i, :ns], dtype=bool)
        mu_on, lam_on, enabled = keep_mu.reshape(nb, n_mu), keep_lam.reshape(nb, n_lam), enabled.reshape(nb)
        enabled &= mu_on.any(axis=1)
        LW, UW = lbw.reshape(nb, -1), ubw.reshape(nb, -1)
        LG, UG = lbg.reshape(nb, -1), ubg.reshape(nb, -1)
        # a disabled pair: variables fixed at 0, rows relaxed to (-inf, inf)
        LW[~enabled], UW[~enabled], LG[~enabled], UG[~enabled] = 0.0, 0.0, -INF, INF
        # an enabled one: the culled faces' duals fixed at 0
        fix = np.zeros(LW.shape, dtype=bool)
        fix[:, :n_mu] = ~mu_on
        fix[:, n_mu:n_mu + n_lam] = ~lam_on
        fix[~enabled] = False
        LW[fix] = 0.0
        UW[fix] = 0.0
        return lbw, ubw, lbg, ubg

    def warm_start(self, etas: np.ndarray, obstacles: Sequence[Sequence[ConvexPolygon | None]] | None,
                   culling: Any = None, d_safe: float | None = None) -> np.ndarray:
        """Geometric dual guess for all blocks at numeric stage poses ``etas`` (n_stages, 3)."""
        etas = np.asarray(etas, dtype=float)
        ds = float(self.d_safe) if d_safe is None else float(d_safe)
        w0 = np.zeros(self.n_w)
        for k in range(self.n_stages):
            for i in range(self.n_slots):
                poly = self._obstacle(obstacles, k, i)
                if poly is None:
                    continue
                keep_mu = keep_lam = None
                if culling is not None and i < len(culling.keep_mu):
                    if not culling.pair_enabled[i, k]:
                        continue
                    keep_mu, keep_lam = culling.keep_mu[i][k], culling.keep_lam[i][k]
                A, b = pad_halfspaces(poly.A, poly.b, self.n_faces)
                km = np.zeros(self.n_faces, dtype=bool)
                km[: poly.n_faces] = True if keep_mu is None else keep_mu
                w0[self.w_slice(k, i)] = dual_certificate(
                    self.form, self.vessel, etas[k], A, b, ds, self.config, keep_mu=km,
                    keep_lam=keep_lam if self.vessel.n_faces else None)
        return w0

    def active_counts(self, lbw: np.ndarray, ubw: np.ndarray) -> dict[str, int]:
        """Numbers of free (not fixed) dual variables ``mu``, ``lambda`` under the bounds (Tab. 10.3)."""
        free = ubw > lbw
        return {"n_mu": int(free[self._mu_idx].sum()), "n_lambda": int(free[self._lam_idx].sum())}
