"""Nonlinear control allocation: (6.24) with the propulsion model g(x, u) itself in place of (6.21).

    min_{u, s}  ½ ‖u − u_ref‖²_{W_u} + γ/2 ‖s‖²_{W_τ}          (6.24a)
    s.t.        τ* = g(x, u) + s                                 (6.18) with slack, cf. (6.24b)
                lb <= u <= ub                                   (6.24c) ∩ (6.24d)

The fallback of Sec. 9.1.3 where the successive linearization fails (the thesis used SNOPT). The NLP is built
once with the parameters p = [x (6), τ* (3), u_ref (n_u), lb (n_u), ub (n_u)] and solved by CasADi's IPOPT
(bounds as variable bounds) or by the project's interior-point SQP (:mod:`msv_nlp`, Sec. 6.2.2; the bounds as
h(w) = [lb − u; u − ub] <= 0).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from msv_allocation.config import FallbackSolver
from msv_allocation.qp import allocation_cost


@dataclass(frozen=True)
class NLPSolution:
    """One nonlinear allocation solve.

    Attributes
    ----------
    u : ndarray, shape (n_u,)
        u* (clipped into the box).
    s : ndarray, shape (3,)
        s* = τ* − g(x, u*) [N, N, N m].
    cost : float
        (6.24a) at (u*, s*).
    success : bool
        The solver reported convergence.
    status : str
        Solver status text.
    iterations : int
    solve_time : float
        Wall time of the solver call [s].
    """

    u: np.ndarray
    s: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time: float


def _nan_safe(J: ca.SX) -> ca.SX:
    """J with NaN entries replaced by 0: fmax(J, 0) + fmin(J, 0) (IEEE fmax/fmin return the non-NaN operand)."""
    return ca.fmax(J, 0) + ca.fmin(J, 0)


def _nan_safe_propulsion(propulsion: ca.Function, n_u: int) -> ca.Function:
    """g(x, u) with NaN-free first and second derivatives, for the derivative-based NLP solvers.

    The slipstream (5.70) is √(max(0, 8 T_x / (π ρ d²) + u²)): where the argument is clipped (reverse thrust
    while at rest or moving ahead) AD gives √'(0) · 0 = NaN, although the derivative there is 0 (the rudder
    inflow is then constant). This function's Jacobian, and the Jacobian of that Jacobian (what the exact
    Hessian of the Lagrangian needs), are CasADi's exact ones with those NaN set to 0, supplied as nested
    ``custom_jacobian`` functions. Values are the model's g unchanged.
    """
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", n_u)
    out = ca.SX.sym("out", 3)
    tau = propulsion(x, u)
    Jx, Ju = ca.jacobian(tau, x), ca.jacobian(tau, u)
    o_Jx, o_Ju = ca.SX.sym("out_Jx", *Jx.shape), ca.SX.sym("out_Ju", *Ju.shape)
    no_fwd_rev = {"jac_penalty": 0, "enable_forward": False, "enable_reverse": False}
    # CasADi's naming rule: the custom Jacobian of function "f" is called "jac_f"
    jac2 = ca.Function(
        "jac_jac_alloc_g_safe", [x, u, out, o_Jx, o_Ju],
        [_nan_safe(ca.jacobian(ca.vec(Jx), x)), _nan_safe(ca.jacobian(ca.vec(Jx), u)), ca.SX(Jx.numel(), 3),
         _nan_safe(ca.jacobian(ca.vec(Ju), x)), _nan_safe(ca.jacobian(ca.vec(Ju), u)), ca.SX(Ju.numel(), 3)],
    )  # fmt: skip
    jac1 = ca.Function("jac_alloc_g_safe", [x, u, out], [_nan_safe(Jx), _nan_safe(Ju)],
                       {"custom_jacobian": jac2, **no_fwd_rev})  # fmt: skip
    return ca.Function("alloc_g_safe", [x, u], [tau], {"custom_jacobian": jac1, **no_fwd_rev})


class NonlinearAllocation:
    """The nonlinear allocation NLP, built once, solved by IPOPT or IPSQP.

    Parameters
    ----------
    propulsion : casadi.Function
        g(x, u) -> τ_c (the model's ``g``), x of size 6, u of size n_u.
    W_u, W_tau : ndarray
        Weight diagonals of (6.24a).
    gamma : float
    solver : FallbackSolver
    max_iter : int
    tol : float
    max_cpu_time : float
        IPOPT ``max_cpu_time`` [s].

    Raises
    ------
    ImportError
        ``solver=IPSQP`` while :mod:`msv_nlp` is not importable.
    """

    def __init__(
        self,
        propulsion: ca.Function,
        W_u: np.ndarray,
        W_tau: np.ndarray,
        gamma: float,
        solver: FallbackSolver = FallbackSolver.IPOPT,
        max_iter: int = 100,
        tol: float = 1e-8,
        max_cpu_time: float = 0.05,
    ) -> None:
        self.W_u = np.asarray(W_u, dtype=float)
        self.W_tau = np.asarray(W_tau, dtype=float)
        self.gamma = float(gamma)
        self.solver_kind = solver
        n_u = self.n_u = self.W_u.size
        self._g = propulsion
        self._ipopt: ca.Function | None = None
        self._ipsqp: Any = None
        g_safe = _nan_safe_propulsion(propulsion, n_u)
        u = ca.MX.sym("u", n_u)
        s = ca.MX.sym("s", 3)
        x = ca.MX.sym("x", 6)
        tau = ca.MX.sym("tau", 3)
        u_ref = ca.MX.sym("u_ref", n_u)
        lb = ca.MX.sym("lb", n_u)
        ub = ca.MX.sym("ub", n_u)
        du = u - u_ref
        cost = 0.5 * ca.dot(du, ca.DM(self.W_u) * du) + 0.5 * self.gamma * ca.dot(s, ca.DM(self.W_tau) * s)  # (6.24a)
        eq = tau - g_safe(x, u) - s  # tau* = g(x, u) + s
        w = ca.vertcat(u, s)
        if solver is FallbackSolver.IPOPT:
            p = ca.vertcat(x, tau, u_ref)
            opts: dict[str, Any] = {
                "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0, "ipopt.tol": tol,
                "ipopt.max_iter": max_iter, "ipopt.max_cpu_time": max_cpu_time,
                "error_on_fail": False,
            }  # fmt: skip
            self._ipopt = ca.nlpsol("allocation_ipopt", "ipopt", {"x": w, "f": cost, "g": eq, "p": p}, opts)
        else:
            from msv_nlp import NLP, IPSQPSolver, SolverOptions

            p = ca.vertcat(x, tau, u_ref, lb, ub)
            h = ca.vertcat(lb - u, u - ub)  # (6.24c) ∩ (6.24d) as h(w) <= 0 (6.25c)
            nlp = NLP.from_casadi(w, cost, g=eq, h=h, p=p, name="allocation")
            options = SolverOptions(max_iter=max_iter, tol_opt=tol, tol_con=tol)
            self._ipsqp = IPSQPSolver(nlp, options)

    def cost(self, u: np.ndarray, s: np.ndarray, u_ref: np.ndarray) -> float:
        """(6.24a)."""
        return allocation_cost(u, s, u_ref, self.W_u, self.W_tau, self.gamma)

    def residual(self, x: np.ndarray, u: np.ndarray, tau_star: np.ndarray) -> np.ndarray:
        """τ* − g(x, u)."""
        return tau_star - np.asarray(self._g(x, u)).ravel()

    def solve(
        self,
        x: np.ndarray,
        tau_star: np.ndarray,
        u_ref: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        u_start: np.ndarray,
    ) -> NLPSolution:
        """Solve from ``u_start`` (clipped into the box; s starts at τ* − g(x, u_start))."""
        u0 = np.clip(u_start, lb, ub)
        w0 = np.r_[u0, self.residual(x, u0, tau_star)]
        t0 = time.perf_counter()
        if self._ipopt is not None:
            sol = self._ipopt(
                x0=w0, p=np.r_[x, tau_star, u_ref], lbg=0.0, ubg=0.0,
                lbx=np.r_[lb, np.full(3, -np.inf)], ubx=np.r_[ub, np.full(3, np.inf)],
            )  # fmt: skip
            stats = self._ipopt.stats()
            w = np.asarray(sol["x"]).ravel()
            success, status, iters = bool(stats["success"]), str(stats["return_status"]), int(stats["iter_count"])
        else:
            assert self._ipsqp is not None
            res = self._ipsqp.solve(w0, np.r_[x, tau_star, u_ref, lb, ub])
            w = np.asarray(res.w, dtype=float)
            success, status, iters = res.success, res.status.value, int(res.iterations)
        elapsed = time.perf_counter() - t0
        if not np.all(np.isfinite(w)):
            return NLPSolution(u=u0, s=w0[self.n_u:], cost=float("inf"), success=False,
                               status=f"{status} (non-finite)", iterations=iters, solve_time=elapsed)  # fmt: skip
        u = np.clip(w[: self.n_u], lb, ub)
        s = self.residual(x, u, tau_star)
        return NLPSolution(u=u, s=s, cost=self.cost(u, s, u_ref), success=success, status=status,
                           iterations=iters, solve_time=elapsed)  # fmt: skip
