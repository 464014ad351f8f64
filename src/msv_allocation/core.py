"""Control allocation of the Cybership II (thesis Sec. 6.2.1, 9.1.3): QP (6.24) on the successive linearization
(6.20)-(6.22), a guard on the linearization's accuracy with a nonlinear fallback, and a pseudo-inverse baseline.

Per call, with the previous command u₋₁ and the state estimate x̂ (g depends on the surge speed):

1. g₀ = g(x̂, u₋₁), B = ∂g/∂u(x̂, u₋₁)                                   (6.20)
2. v* = τ* − g₀ + B u₋₁                                                 (6.22)
3. u*, s* = QP (6.24) by OSQP (:class:`~msv_allocation.qp.LinearizedQP`)
4. accuracy of the linear step (Sec. 9.1.3, Härkegård [67, Sec. 7.2.3]):
   - linearization error e = ‖g(x̂, u*) − (g₀ + B (u* − u₋₁))‖_Wτ / max(‖τ*‖_Wτ, τ_floor)
   - non-monotonic thrust: an actuator moved in the direction its tangent B_j says helps, while the true
     change g(x̂, u₋₁ + Δu_j e_j) − g₀ points the other way (the rudder-lift peak of (5.71), the propeller
     branches of (5.69), the slipstream switch of (5.70))
   - stationary point: B has a (near) zero column for an actuator that could move (|ω|ω at ω = 0) while the
     QP leaves slack: the linearization claims the actuator is useless
5. where 4 fails: the nonlinear allocation (same cost, g itself; IPOPT or IPSQP), accepted if its cost with
   the true g is lower than the linear step's.

Where a √ of the thrust map sits at 0, an entry of B is 0 · ∞ = NaN; its limit is 0. The shared model clips the
slipstream root of (5.70) so that its Jacobian stays finite, but the allocator does not rely on that: non-finite
entries are replaced by 0 and counted (``AllocationResult.nonfinite_jacobian``).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from msv_allocation.config import AllocationConfig, validate
from msv_allocation.nonlinear import NonlinearAllocation
from msv_allocation.qp import LinearizedQP, allocation_cost
from msv_model.capabilities import ForceModel, require_force_model
from msv_model.cybership2 import CyberShip2
from msv_numeric.fastcall import BufferedFunction


class AllocationInputError(ValueError):
    """τ* or x̂ of the wrong shape or with NaN/Inf: nothing was allocated."""


class Status(enum.Enum):
    """Outcome of one allocation."""

    OK = "ok"  #: τ* realized (slack within ``slack_tol``)
    SATURATED = "saturated"  #: τ* beyond what bounds and rate limits allow: the rest is slack
    HELD = "held"  #: every solver failed: the previous command is held


class Solver(enum.Enum):
    """Which solution was applied."""

    QP = "osqp"
    IPOPT = "ipopt"
    IPSQP = "ipsqp"
    PSEUDO_INVERSE = "pseudo_inverse"
    NONE = "none"  #: held


class FallbackReason(enum.Flag):
    """Why the linear step was not trusted (several may hold)."""

    NONE = 0
    LINEARIZATION_ERROR = enum.auto()
    NON_MONOTONIC = enum.auto()
    STATIONARY = enum.auto()
    QP_FAILED = enum.auto()


@dataclass(frozen=True)
class AllocationResult:
    """One allocation.

    Attributes
    ----------
    u : ndarray, shape (5,)
        u* [ω_pr,l, δ_pr,l, ω_pr,r, δ_pr,r, ω_tt] (units of Tab. 9.1, rad), inside bounds and rate limits.
    tau : ndarray, shape (3,)
        Realized τ = g(x̂, u*) [N, N, N m] (FRD).
    tau_star : ndarray, shape (3,)
        Demand τ*.
    slack : ndarray, shape (3,)
        τ* − g(x̂, u*): the part of the demand not realized.
    status : Status
    solver : Solver
        The solution applied.
    fallback_used : bool
        The nonlinear allocation was solved (whether or not its answer was applied).
    fallback_reason : FallbackReason
    linearization_error : float
        Relative error e of the linear step (step 4 of the module doc); NaN if the QP failed.
    qp_status : str
        OSQP status text.
    qp_solve_time : float
        OSQP's own solve time [s].
    nlp_solve_time : float
        Nonlinear solve time [s] (0 if not run).
    total_time : float
        The whole call incl. linearization and checks [s].
    iterations : int
        Iterations of the applied solver.
    nonfinite_jacobian : int
        Entries of B replaced by 0.
    message : str
        Human-readable note of problems (empty if none).
    """

    u: np.ndarray
    tau: np.ndarray
    tau_star: np.ndarray
    slack: np.ndarray
    status: Status
    solver: Solver
    fallback_used: bool
    fallback_reason: FallbackReason
    linearization_error: float
    qp_status: str
    qp_solve_time: float
    nlp_solve_time: float
    total_time: float
    iterations: int
    nonfinite_jacobian: int = 0
    message: str = ""


class _AllocatorBase:
    """Model functions, bounds, reference and the previous command shared by the allocators."""

    def __init__(self, model: ForceModel | None = None, config: AllocationConfig | None = None) -> None:
        # the allocation needs g(x, u) (a force model) and, per actuator, bounds and a rate limit (6.24c)-(6.24d):
        # what every actuator layout holds (msv_model.layout)
        self.model = require_force_model(model if model is not None else CyberShip2(), "the control allocation")
        self.config = config if config is not None else AllocationConfig()
        try:
            validate(self.config, self.model.n_u)
        except ValueError as e:
            raise ValueError(f"allocation for vessel {self.model.name!r} with {self.model.n_u} actuators "
                             f"({self.model.actuators.describe()}): {e}") from None
        cfg, n_u = self.config, self.model.n_u
        self.n_u = n_u
        self.W_u = np.asarray(cfg.W_u, dtype=float)
        self.W_tau = np.asarray(cfg.W_tau, dtype=float)
        self.u_min, self.u_max = self.model.u_min.copy(), self.model.u_max.copy()
        self.rate_step = cfg.dt * self.model.u_rate_max  # Δt u̇ᵐᵃˣ of (6.24d)
        self._track = np.asarray(cfg.ref_tracks_previous, dtype=bool)
        self._ref_fixed = np.asarray(cfg.ref_fixed, dtype=float)
        x = ca.SX.sym("x", 6)
        u = ca.SX.sym("u", n_u)
        # (6.20): g(x, u_prev), B(x) = dg/du(x, u_prev) and B's non-finite entries in one call
        self._lin = BufferedFunction(ca.Function("alloc_lin", [x, u], self._linearize_ca(x, u)))
        self._g = BufferedFunction(ca.Function("alloc_g", [x, u], [self.model.propulsion_ca(x, u)]))
        self._box_fn = BufferedFunction(ca.Function("alloc_box", [u], [*self._box_ca(u), self._u_ref_ca(u)]))
        ts, tau_o, lb, ub = ca.SX.sym("tau_star", 3), ca.SX.sym("tau", 3), ca.SX.sym("lb", n_u), ca.SX.sym("ub", n_u)
        self._status_fn = BufferedFunction(
            ca.Function("alloc_status", [ts, tau_o, u, lb, ub], self._status_ca(ts, tau_o, u, lb, ub))
        )
        self.u_prev = self.clip_to_bounds(np.asarray(cfg.u0, dtype=float))

    # ------------------------------------------------------------------ expressions (casadi), evaluated compiled
    def _linearize_ca(self, x: ca.SX, u_prev: ca.SX) -> list[ca.SX]:
        """[g(x, u₋₁), B(x) (6.20) with its non-finite entries replaced by 0, 1 where an entry was not finite].

        (the module doc: a √ of the thrust map at 0 gives 0 · ∞ = NaN, whose limit is 0)."""
        g0 = self.model.propulsion_ca(x, u_prev)
        B_raw = ca.jacobian(g0, u_prev)
        finite = ca.fabs(B_raw) < ca.inf
        return [g0, ca.if_else(finite, B_raw, 0.0), 1 - finite]

    def _box_ca(self, u_prev: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Bounds (6.24c) ∩ rate limits (6.24d) about u₋₁: lb, ub (inside [u⁻, u⁺]; lb <= ub)."""
        step = ca.DM(self.rate_step)
        return ca.fmax(ca.DM(self.u_min), u_prev - step), ca.fmin(ca.DM(self.u_max), u_prev + step)

    def _u_ref_ca(self, u_prev: ca.SX) -> ca.SX:
        """u_ref,k of Tab. 9.2: the previous value where ``ref_tracks_previous``, else ``ref_fixed``."""
        return ca.vertcat(*[u_prev[i] if self._track[i] else float(self._ref_fixed[i]) for i in range(self.n_u)])

    def _wnorm_ca(self, v: ca.SX) -> ca.SX:
        """‖v‖_Wτ."""
        return ca.sqrt(ca.dot(v, ca.DM(self.W_tau) * v))

    def _scale_ca(self, tau_star: ca.SX) -> ca.SX:
        """max(‖τ*‖_Wτ, τ_floor): the scale of the relative errors."""
        return ca.fmax(self._wnorm_ca(tau_star), self.config.tau_floor)

    def _status_ca(self, tau_star: ca.SX, tau: ca.SX, u: ca.SX, lb: ca.SX, ub: ca.SX) -> list[ca.SX]:
        """[relative slack ‖τ* − τ‖_Wτ / scale, 1 if an actuator is at a limit of its box] (see :meth:`_status`)."""
        margin = 1e-9 * ca.fmax(ub - lb, 1.0)
        at_limit = ca.logic_or(u <= lb + margin, u >= ub - margin)
        return [self._wnorm_ca(tau_star - tau) / self._scale_ca(tau_star), ca.sum1(at_limit) > 0]

    # ------------------------------------------------------------------ helpers
    def reset(self, u0: np.ndarray | None = None) -> None:
        """Set the previous command u₋₁ (default the configured u_0 of Tab. 9.2)."""
        u = np.asarray(self.config.u0 if u0 is None else u0, dtype=float)
        if u.shape != (self.n_u,) or not np.isfinite(u).all():
            raise AllocationInputError(f"u0: expected {self.n_u} finite values, got {u.tolist()}")
        self.u_prev = self.clip_to_bounds(u)

    def clip_to_bounds(self, u: np.ndarray) -> np.ndarray:
        """u clipped into [u⁻, u⁺] (6.24c)."""
        return np.clip(u, self.u_min, self.u_max)

    def box(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (6.24c) ∩ rate limits (6.24d) about ``u_prev`` (inside [u⁻, u⁺]); lb <= ub."""
        lb, ub, _ = self._box_fn(u_prev)
        return lb.copy(), ub.copy()

    def u_ref(self, u_prev: np.ndarray) -> np.ndarray:
        """u_ref,k of Tab. 9.2: [ω_pr,l,k−1, 0, ω_pr,r,k−1, 0, ω_tt,k−1] by default."""
        return self._box_fn(u_prev)[2].copy()

    def linearize(self, x: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """g(x, u₋₁), B(x) (6.20) and the number of non-finite entries of B replaced by 0."""
        g0, B, bad = self._lin(x, u_prev)
        return g0.copy(), B.copy(), int(bad.sum())

    def propulsion(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """g(x, u) (6.17), shape (3,) (a new array)."""
        return self._g(x, u)[0].copy()

    def true_cost(self, x: np.ndarray, u: np.ndarray, tau_star: np.ndarray, u_ref: np.ndarray) -> float:
        """(6.24a) with the slack of the nonlinear model, s = τ* − g(x, u)."""
        return self._cost(u, tau_star - self.propulsion(x, u), u_ref)

    def _cost(self, u: np.ndarray, s: np.ndarray, u_ref: np.ndarray) -> float:
        """(6.24a) for the slack ``s``."""
        return allocation_cost(u, s, u_ref, self.W_u, self.W_tau, self.config.gamma)

    def _wnorm(self, v: np.ndarray) -> float:
        return float(np.sqrt(v @ (self.W_tau * v)))

    def _check_input(self, tau_star: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau_star = np.asarray(tau_star, dtype=float)
        x = np.asarray(x, dtype=float)
        if tau_star.shape != (3,):
            raise AllocationInputError(f"tau_star: expected shape (3,), got {tau_star.shape}")
        if x.shape != (6,):
            raise AllocationInputError(f"x: expected shape (6,), got {x.shape}")
        if not np.isfinite(tau_star.sum() + x.sum()):  # one test on the hot path; any NaN/Inf makes the sum so
            for name, v in (("tau_star", tau_star), ("x", x)):
                if not np.isfinite(v).all():
                    raise AllocationInputError(f"{name}: non-finite value in {v.tolist()}")
        return tau_star, x

    def _status(self, tau_star: np.ndarray, tau: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> Status:
        """Status of realizing τ of τ* with u in [lb, ub] (:meth:`_status_ca`, :meth:`_classify`)."""
        rel, limited = self._status_fn(tau_star, tau, u, lb, ub)
        return self._classify(float(rel[0]), bool(limited[0]))

    def _classify(self, rel: float, limited: bool) -> Status:
        """SATURATED if the relative slack is above ``slack_tol`` with a limit active, or above ``slack_tol_free``."""
        if rel > self.config.slack_tol_free or (limited and rel > self.config.slack_tol):
            return Status.SATURATED
        return Status.OK


class Allocator(_AllocatorBase):
    """QP allocation (6.24) on the successive linearization with the nonlinear fallback of Sec. 9.1.3.

    Stateful: keeps the previous command u₋₁ (initially the configured u_0) and OSQP's warm start.

    Parameters
    ----------
    model : ForceModel, optional
        The shared vessel model (:mod:`msv_model.capabilities`; default CyberShip II, Tab. 9.1).
    config : AllocationConfig, optional
        Weights and settings (default Tab. 9.2).

    Examples
    --------
    >>> alloc = Allocator()
    >>> res = alloc.allocate(np.array([1.63, -0.01, -0.01]), np.zeros(6))  # g(0, u_0) = [1.64, -0.013, -0.009]
    >>> res.status, res.solver
    (<Status.OK: 'ok'>, <Solver.QP: 'osqp'>)
    """

    def __init__(self, model: ForceModel | None = None, config: AllocationConfig | None = None) -> None:
        super().__init__(model, config)
        cfg = self.config
        self.qp = LinearizedQP(
            self.W_u, self.W_tau, cfg.gamma, 0.5 * (self.u_max - self.u_min),
            cfg.osqp_eps_abs, cfg.osqp_eps_rel, cfg.osqp_max_iter,
        )  # fmt: skip
        self.nlp: NonlinearAllocation | None = None
        if cfg.fallback_enabled:
            self.nlp = NonlinearAllocation(
                self.model.g, self.W_u, self.W_tau, cfg.gamma, cfg.fallback_solver,
                cfg.nlp_max_iter, cfg.nlp_tol, cfg.nlp_max_cpu_time,
            )  # fmt: skip
        self._nl_solver = Solver(cfg.fallback_solver.value)
        self._pre, self._post = self._compile()

    def _compile(self) -> tuple[BufferedFunction, BufferedFunction]:
        """Steps 1-2 and 4 of the module doc as two compiled functions, the QP's data and result included
        (:meth:`LinearizedQP.data_ca`, :meth:`LinearizedQP.result_ca`): one call before OSQP and one after
        instead of some fifty numpy operations (0.21-0.26 -> 0.10 ms per allocation on the benchmark's dp_lumped
        demands, ``scripts/bench_allocation.py``).

        pre(x̂, u₋₁, τ*) -> [q, l, u, A values, g₀, B, non-finite entries of B, stationary actuators (1/0),
        lb, ub, u_ref, v*]
        post(x̂, u₋₁, τ*, w, g₀, B, lb, ub, v*) -> [u*, s*, OSQP warm start, g(x̂, u*), e, non-monotonic,
        relative slack, at a limit] for OSQP's solution w."""
        n_u, model = self.n_u, self.model
        x, u_prev, tau_star = ca.SX.sym("x", 6), ca.SX.sym("u_prev", n_u), ca.SX.sym("tau_star", 3)
        g0, B, bad = self._linearize_ca(x, u_prev)  # (6.20)
        lb, ub = self._box_ca(u_prev)
        u_ref = self._u_ref_ca(u_prev)
        v_star = tau_star - g0 + B @ u_prev  # (6.22)
        n_bad = ca.sum1(ca.sum2(bad))
        tol = self.config.stationary_tol
        stationary = ca.logic_and(ca.sum1(B * B).T < tol * tol, ub > lb)  # ‖B_j‖ < tol, free to move
        pre = ca.Function(
            "alloc_pre", [x, u_prev, tau_star],
            [*self.qp.data_ca(B, v_star, lb, ub, u_ref), g0, B, n_bad, stationary, lb, ub, u_ref, v_star],
        )  # fmt: skip
        w = ca.SX.sym("w", n_u + 3)
        g0, B, v_star = ca.SX.sym("g0", 3), ca.SX.sym("B", 3, n_u), ca.SX.sym("v_star", 3)
        lb, ub = ca.SX.sym("lb", n_u), ca.SX.sym("ub", n_u)
        u, s, w_next = self.qp.result_ca(w, B, v_star, lb, ub)
        g_star = model.propulsion_ca(x, u)
        du = u - u_prev
        lin_err = self._wnorm_ca(g_star - (g0 + B @ du)) / self._scale_ca(tau_star)  # step 4: e
        # non-monotonic: the secant change S_j = g(x, u₋₁ + du_j e_j) − g₀ against the tangent's B_j du_j
        S = ca.horzcat(*[
            model.propulsion_ca(x, ca.vertcat(*[u[i] if i == j else u_prev[i] for i in range(n_u)])) - g0
            for j in range(n_u)
        ])  # fmt: skip
        tangent = B @ ca.diag(du)  # column j: B_j du_j
        moved = ca.sum1(tangent * tangent) > 1e-24  # ‖B_j du_j‖ > 1e-12
        against = ca.DM(self.W_tau).T @ (S * tangent) < 0.0  # S_jᵀ W_τ B_j du_j < 0
        non_monotonic = ca.sum2(ca.logic_and(moved, against)) > 0
        post = ca.Function(
            "alloc_post", [x, u_prev, tau_star, w, g0, B, lb, ub, v_star],
            [u, s, w_next, g_star, lin_err, non_monotonic, *self._status_ca(tau_star, g_star, u, lb, ub)],
        )  # fmt: skip
        return BufferedFunction(pre), BufferedFunction(post)

    def allocate(self, tau_star: np.ndarray, x: np.ndarray) -> AllocationResult:
        """Allocate τ* for the state x̂ and make u* the previous command of the next call.

        Parameters
        ----------
        tau_star : ndarray, shape (3,)
            Demand τ*_c = [X N, Y N, N N m] (FRD).
        x : ndarray, shape (6,)
            State estimate x̂ = [η, ν] (NED/FRD); g uses the surge speed x[3].

        Returns
        -------
        AllocationResult
            Status HELD (u* = u₋₁) if every solver failed.

        Raises
        ------
        AllocationInputError
            Wrong shape or non-finite τ* or x̂ (state unchanged).
        """
        t_start = time.perf_counter()
        tau_star, x = self._check_input(tau_star, x)
        cfg = self.config
        u_prev = self.u_prev
        # the pre/post buffers stay valid until the next allocate: nothing below calls those functions again
        q, lo, hi, Ax, g0, B, n_bad_, stationary, lb, ub, u_ref, v_star = self._pre(x, u_prev, tau_star)
        n_bad = int(n_bad_[0])
        notes = []
        if not np.isfinite(g0).all():
            return self._held(x, tau_star, u_prev, t_start, "g(x, u_prev) is not finite", n_bad)
        info, w, qp_solved = self.qp.run(q, lo, hi, Ax)  # (6.24)
        reason = FallbackReason.NONE
        lin_err = float("nan")
        nudged, nudge_tried = None, False  # the stationary nudge of the QP step (_nudge_stationary)
        u_qp = np.full(self.n_u, np.nan)
        rel_qp, limited_qp = float("nan"), False
        if not qp_solved:
            self.qp.keep(None)
            reason |= FallbackReason.QP_FAILED
            notes.append(f"QP failed: {info.status}")
        else:
            u_qp, _, w_next, g_star, e, non_monotonic, rel, limited = self._post(
                x, u_prev, tau_star, w, g0, B, lb, ub, v_star
            )
            self.qp.keep(w_next)
            lin_err, rel_qp, limited_qp = float(e[0]), float(rel[0]), bool(limited[0])
            if lin_err > cfg.linearization_tol:
                reason |= FallbackReason.LINEARIZATION_ERROR
            if non_monotonic[0]:
                reason |= FallbackReason.NON_MONOTONIC
            if rel_qp > cfg.slack_tol:
                nudged = self._nudge_stationary(x, tau_star, u_qp, stationary, lb, ub, u_ref)
                nudge_tried = True
                if nudged is not None:
                    reason |= FallbackReason.STATIONARY
        solver, u_out, iters = Solver.QP, u_qp, int(info.iter)
        nlp_time = 0.0
        fallback_used = False
        if reason and self.nlp is not None:
            fallback_used = True
            best = None
            base = u_qp if qp_solved else u_prev
            if not nudge_tried:  # (a nudge tried above started from u_qp, the base of a solved QP)
                nudged = self._nudge_stationary(x, tau_star, base, stationary, lb, ub, u_ref)
            starts = self._starts(x, base, nudged, lb, ub)
            for i, start in enumerate(starts):
                if i and cfg.nlp_deadline > 0 and time.perf_counter() - t_start > cfg.nlp_deadline:
                    notes.append(f"nlp_deadline {cfg.nlp_deadline * 1e3:g} ms passed: {len(starts) - i} of "
                                 f"{len(starts)} starting points not tried")
                    break
                sol = self.nlp.solve(x, tau_star, u_ref, lb, ub, start)
                nlp_time += sol.solve_time
                if np.isfinite(sol.cost) and (best is None or sol.cost < best.cost):
                    best = sol
                if sol.success and np.isfinite(sol.cost) and not cfg.nlp_all_starts:
                    break
            if best is None:
                notes.append("nonlinear allocation failed")
            else:
                qp_cost = self.true_cost(x, u_qp, tau_star, u_ref) if qp_solved else float("inf")
                if best.cost < qp_cost:
                    solver, u_out, iters = self._nl_solver, best.u, best.iterations
                    if not best.success:
                        notes.append(f"nonlinear allocation: {best.status} (best iterate applied)")
        qp_status, qp_time = str(info.status), float(info.solve_time)
        if solver is Solver.QP and not qp_solved:
            return self._held(x, tau_star, u_prev, t_start, "; ".join(notes), n_bad, reason, fallback_used,
                              qp_status, qp_time, nlp_time)  # fmt: skip
        if solver is Solver.QP:  # g(x̂, u*) and the status: evaluated by post (the same numbers)
            tau = g_star.copy()
            status = self._classify(rel_qp, limited_qp)
        else:
            tau = self.propulsion(x, u_out)
            status = self._status(tau_star, tau, u_out, lb, ub)
        self.u_prev = u_out.copy()
        return AllocationResult(
            u=u_out.copy(), tau=tau, tau_star=tau_star, slack=tau_star - tau, status=status, solver=solver,
            fallback_used=fallback_used, fallback_reason=reason, linearization_error=lin_err,
            qp_status=qp_status, qp_solve_time=qp_time, nlp_solve_time=nlp_time,
            total_time=time.perf_counter() - t_start, iterations=iters, nonfinite_jacobian=n_bad,
            message="; ".join(notes),
        )  # fmt: skip

    def _nudge_stationary(
        self,
        x: np.ndarray,
        tau_star: np.ndarray,
        u_base: np.ndarray,
        stationary: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        u_ref: np.ndarray,
    ) -> np.ndarray | None:
        """Where an actuator sits on a stationary point of its thrust map (a zero column of B, e.g. |ω|ω at
        ω = 0: neither the QP nor a local solver started there would move it), ``u_base`` with that actuator
        moved to the end of its box that lowers the weighted residual ‖τ* − g‖_Wτ, if that move also lowers the
        cost (6.24a) with the nonlinear slack (:meth:`true_cost`); else None (the actuator is ineffective, e.g.
        a rudder without inflow, or moving it costs more than it gains). Without the cost test every tiny
        residual gain counted: on the 3501 recorded demands of a dp_lumped run, 46 allocations went to IPOPT
        (about 6 ms each) for a bow thruster resting at ω = 0 that the optimum keeps there (the move raised
        the cost in 44 of them, and IPOPT lowered it by at most 2.6e-4 relative); from rest with a real
        demand the move pays (Tab. 9.1 vessel at ω = 0, τ* = [0.5, −0.5, 0.1]: cost 14250 -> 14121). Near ω = 0
        the thrust of a move and its W_u penalty both grow with its square, so the full rate step stands for
        the smaller ones. ``stationary`` marks those actuators (1/0, from the allocator's pre function: ‖B_j‖
        below ``stationary_tol`` and a box that is not a point)."""
        movable = np.flatnonzero(stationary)
        if movable.size == 0:
            return None
        nudged = u_base.copy()
        best_s = s0 = tau_star - self.propulsion(x, u_base)  # the slack τ* − g of u_base, then of nudged
        best_res = res0 = self._wnorm(s0)
        for j in movable:
            best_j = nudged[j]
            for end in (lb[j], ub[j]):
                trial = nudged.copy()
                trial[j] = end
                s = tau_star - self.propulsion(x, trial)
                r = self._wnorm(s)
                if r < best_res * (1.0 - 1e-6):
                    best_j, best_res, best_s = end, r, s
            nudged[j] = best_j
        if best_res >= res0 * (1.0 - 1e-6):
            return None
        # the true cost (:meth:`true_cost`) of both from their slacks; with a margin, as the residual: rounding
        # differences of the state must not switch the fallback
        cost, cost0 = self._cost(nudged, best_s, u_ref), self._cost(u_base, s0, u_ref)
        return nudged if cost < cost0 * (1.0 - 1e-6) else None

    def _starts(self, x: np.ndarray, u_base: np.ndarray, nudged: np.ndarray | None, lb: np.ndarray,
                ub: np.ndarray) -> list[np.ndarray]:
        """Starting points of the nonlinear solve: the linear step ``u_base`` and, if there is one, its stationary
        nudge (:meth:`_nudge_stationary`), that one first (from a stationary point a derivative-based solve
        cannot leave it, so under ``nlp_deadline`` it is the start worth the budget); none on a
        non-differentiable point. A start after the first is solved only if the ones before it failed, unless
        ``nlp_all_starts``."""
        starts = [u_base] if nudged is None else [nudged, u_base]
        return [self._regular_point(x, u, lb, ub) for u in starts]

    def _regular_point(self, x: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        """``u`` moved by a tiny step inside the box where B(x, u) has non-finite entries (√ of (5.70) at 0):
        a derivative-based solver cannot start on such a point."""
        bad = self._lin(x, u)[2].any(axis=0)
        if not np.any(bad):
            return u
        out = u.copy()
        eps = 1e-6 * np.maximum(1.0, ub - lb)
        up = out + eps <= ub
        out[bad] = np.where(up, out + eps, out - eps)[bad]
        return out

    def _held(
        self,
        x: np.ndarray,
        tau_star: np.ndarray,
        u_prev: np.ndarray,
        t_start: float,
        message: str,
        n_bad: int = 0,
        reason: FallbackReason = FallbackReason.NONE,
        fallback_used: bool = False,
        qp_status: str = "not run",
        qp_time: float = 0.0,
        nlp_time: float = 0.0,
    ) -> AllocationResult:
        tau = self.propulsion(x, u_prev) if np.isfinite(u_prev).all() else np.full(3, np.nan)
        return AllocationResult(
            u=u_prev.copy(), tau=tau, tau_star=tau_star, slack=tau_star - tau, status=Status.HELD,
            solver=Solver.NONE, fallback_used=fallback_used, fallback_reason=reason,
            linearization_error=float("nan"), qp_status=qp_status, qp_solve_time=qp_time, nlp_solve_time=nlp_time,
            total_time=time.perf_counter() - t_start, iterations=0, nonfinite_jacobian=n_bad, message=message,
        )  # fmt: skip


class PseudoInverseAllocator(_AllocatorBase):
    """Baseline: weighted pseudo-inverse on the same linearization (6.20)-(6.22), then saturation.

    u = u_ref + W_u⁻¹ Bᵀ (B W_u⁻¹ Bᵀ)⁺ (v* − B u_ref), the minimizer of ‖u − u_ref‖²_{W_u} subject to B u = v*
    (no bounds), clipped into (6.24c) ∩ (6.24d). No slack weighting: what clipping removes is lost.
    """

    def allocate(self, tau_star: np.ndarray, x: np.ndarray) -> AllocationResult:
        """Same contract as :meth:`Allocator.allocate`."""
        t_start = time.perf_counter()
        tau_star, x = self._check_input(tau_star, x)
        u_prev = self.u_prev
        lb, ub = self.box(u_prev)
        u_ref = self.u_ref(u_prev)
        g0, B, n_bad = self.linearize(x, u_prev)
        v_star = tau_star - g0 + B @ u_prev  # (6.22)
        t0 = time.perf_counter()
        Winv_Bt = B.T / self.W_u[:, None]
        u = u_ref + Winv_Bt @ (np.linalg.pinv(B @ Winv_Bt) @ (v_star - B @ u_ref))
        u = np.clip(u, lb, ub)
        solve_time = time.perf_counter() - t0
        tau = self.propulsion(x, u)
        slack = tau_star - tau
        self.u_prev = u.copy()
        return AllocationResult(
            u=u, tau=tau, tau_star=tau_star, slack=slack, status=self._status(tau_star, tau, u, lb, ub),
            solver=Solver.PSEUDO_INVERSE, fallback_used=False, fallback_reason=FallbackReason.NONE,
            linearization_error=float("nan"), qp_status="n/a", qp_solve_time=solve_time, nlp_solve_time=0.0,
            total_time=time.perf_counter() - t_start, iterations=1, nonfinite_jacobian=n_bad,
        )  # fmt: skip
