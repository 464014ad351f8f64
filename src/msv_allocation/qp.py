"""The allocation QP (6.24) on the successive linearization (6.20)-(6.22), solved by OSQP.

Decision variables w = [u (n_u), s (3)] (Sec. 6.2.1). In OSQP's form min ½ wᵀPw + qᵀw s.t. l <= A w <= u:

    P = blkdiag(W_u, γ W_τ)                        (6.24a)
    q = [−W_u u_ref, 0]                            (6.24a)
    rows 0..2:        B(x) u + s = v*              (6.24b), l = u = v*
    rows 3..3+n_u−1:  max(u⁻, u₋₁ − Δt u̇ᵐᵃˣ) <= u <= min(u⁺, u₋₁ + Δt u̇ᵐᵃˣ)   (6.24c) ∩ (6.24d)

OSQP works on the scaled controls ũ = u / r, r = half the actuator range (a fixed diagonal scaling: ω in
[−33, 33] and δ in [−0.61, 0.61] rad differ by 50×; without it a few per cent of the demands of a DP run
need thousands of ADMM iterations, with it at most a few hundred and the polished solution agrees with an
exact bounded least-squares solve to 1e-9).

The sparsity of A is fixed at set-up (the 3×n_u block of B(x) is stored dense, explicit zeros included), so
every call only updates the numbers (q, l, u, the values of A) and warm-starts from the last solution.

Those numbers, and u*, s* from OSQP's solution, are written once, as casadi expressions
(:meth:`LinearizedQP.data_ca`, :meth:`LinearizedQP.result_ca`): :meth:`LinearizedQP.solve` evaluates them
compiled on their own, and the allocator builds them into its own two functions around :meth:`LinearizedQP.run`
with the linearization and the accuracy checks, so that an allocation is two function calls and the solve
rather than some fifty numpy operations.

Those calls go to the solver object of OSQP's compiled extension (``OSQP._solver``: ``update_data_vec``,
``update_data_mat``, ``warm_start``, ``solve``, ``info``, ``solution``), which ``osqp.OSQP``'s own methods
wrap. The wrapper adds Python work around each call that this QP does not need: ``update`` clamps l and u at
OSQP_INFTY (our bounds are finite) and caches the data for OSQP's derivatives (not used here); ``solve``
copies every field of ``info`` and both certificates into new objects. Measured on the 2000 recorded
dp_lumped demands of ``scripts/bench_allocation.py`` (osqp 1.1.3): update 45 -> 18 µs, solve with reading
the result 85 -> 60 µs per call, the same iterates. If the extension object lacks one of those methods (a
different osqp), the public methods are used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from msv_numeric.fastcall import BufferedFunction

_SOLVED = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_SOLVED_VALUES = frozenset(int(s) for s in _SOLVED)


def allocation_cost(u: np.ndarray, s: np.ndarray, u_ref: np.ndarray, W_u: np.ndarray, W_tau: np.ndarray,
                    gamma: float) -> float:
    """c(u, s) of (6.24a): ½ (u − u_ref)ᵀ W_u (u − u_ref) + ½ γ sᵀ W_τ s (W_u, W_τ as their diagonals)."""
    du = u - u_ref
    return 0.5 * float(du @ (W_u * du)) + 0.5 * gamma * float(s @ (W_tau * s))


@dataclass(frozen=True)
class QPSolution:
    """One OSQP solve of (6.24).

    Attributes
    ----------
    u : ndarray, shape (n_u,)
        u*, clipped into the box (OSQP meets the bounds only to its tolerance); NaN if not solved.
    s : ndarray, shape (3,)
        Slack s* of (6.24b) [N, N, N m], recomputed as v* − B u* after clipping.
    solved : bool
        OSQP reported SOLVED or SOLVED_INACCURATE.
    status : str
        OSQP's status text.
    iterations : int
        ADMM iterations.
    solve_time : float
        OSQP's own solve time [s] (``info.solve_time``, excludes Python).
    update_time : float
        OSQP's data update time (incl. the KKT refactorization for the new A) [s].
    """

    u: np.ndarray
    s: np.ndarray
    solved: bool
    status: str
    iterations: int
    solve_time: float
    update_time: float


class LinearizedQP:
    """OSQP instance of (6.24), set up once for fixed weights; solved repeatedly with new B, v*, box, u_ref.

    Parameters
    ----------
    W_u : ndarray, shape (n_u,)
        Diagonal of W_u (> 0).
    W_tau : ndarray, shape (3,)
        Diagonal of W_τ (> 0).
    gamma : float
        γ of (6.24a).
    u_scale : ndarray, shape (n_u,), optional
        Scaling r of the controls (> 0), e.g. (u⁺ − u⁻)/2; default 1.
    eps_abs, eps_rel : float
        OSQP tolerances.
    max_iter : int
        OSQP iteration limit.
    """

    def __init__(
        self,
        W_u: np.ndarray,
        W_tau: np.ndarray,
        gamma: float,
        u_scale: np.ndarray | None = None,
        eps_abs: float = 1e-6,
        eps_rel: float = 1e-6,
        max_iter: int = 4000,
    ) -> None:
        self.W_u = np.asarray(W_u, dtype=float)
        self.W_tau = np.asarray(W_tau, dtype=float)
        self.gamma = float(gamma)
        n_u = self.n_u = self.W_u.size
        self.r = np.ones(n_u) if u_scale is None else np.asarray(u_scale, dtype=float)
        if self.r.shape != (n_u,) or np.any(self.r <= 0):
            raise ValueError(f"u_scale: expected {n_u} values > 0, got {self.r.tolist()}")
        n = n_u + 3
        m = 3 + n_u
        # P: diagonal (upper triangle as OSQP >= 1.0 expects) in ũ = u / r  (6.24a)
        self.P = sp.csc_matrix(sp.diags(np.r_[self.W_u * self.r**2, self.gamma * self.W_tau]))
        # A in CSC with a fixed pattern: column j < n_u holds rows 0, 1, 2 (B[:, j]) and 3 + j (box);
        # column n_u + i holds row i (slack).
        indptr = np.r_[np.arange(0, 4 * n_u + 1, 4), 4 * n_u + np.arange(1, 4)]
        indices = np.r_[np.concatenate([[0, 1, 2, 3 + j] for j in range(n_u)]), np.arange(3)]
        self.A = sp.csc_matrix((np.ones(4 * n_u + 3), indices, indptr), shape=(m, n))  # values: data_ca
        lo, hi = np.r_[np.zeros(3), -np.ones(n_u)], np.r_[np.zeros(3), np.ones(n_u)]
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self.P, q=np.zeros(n), A=self.A, l=lo, u=hi,
            eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
            polishing=True, warm_starting=True, verbose=False,
        )  # fmt: skip
        self._w_next: np.ndarray | None = None  # OSQP's warm start (scaled) for the next run
        ext = getattr(self._solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in needed) else None
        # the numeric form of data_ca / result_ca for solve()
        Bs, vs = ca.SX.sym("B", 3, n_u), ca.SX.sym("v_star", 3)
        lbs, ubs, urs, ws = ca.SX.sym("lb", n_u), ca.SX.sym("ub", n_u), ca.SX.sym("u_ref", n_u), ca.SX.sym("w", n)
        data_in, result_in = [Bs, vs, lbs, ubs, urs], [ws, Bs, vs, lbs, ubs]
        self._data = BufferedFunction(ca.Function("qp_data", data_in, self.data_ca(*data_in)))
        self._result = BufferedFunction(ca.Function("qp_result", result_in, self.result_ca(*result_in)))

    # ------------------------------------------------------------------ the QP's data and result as expressions
    def data_ca(self, B: Any, v_star: Any, lb: Any, ub: Any, u_ref: Any) -> list[Any]:
        """OSQP's data of (6.24) in ũ = u / r for B(x), v*, the box and u_ref (casadi expressions of the
        arguments of :meth:`solve`): [q, l, u, A's values in its fixed CSC order]. The allocator builds them into
        its own compiled function (:class:`~msv_allocation.core.Allocator`); :meth:`solve` evaluates them alone."""
        r = ca.DM(self.r)
        q = ca.vertcat(-ca.DM(self.W_u) * r * u_ref, ca.DM.zeros(3))  # (6.24a)
        lo = ca.vertcat(v_star, lb / r)  # (6.24b) as l = u = v*; (6.24c) ∩ (6.24d)
        hi = ca.vertcat(v_star, ub / r)
        Ax = ca.vertcat(ca.vec(ca.vertcat(B @ ca.diag(r), ca.DM.ones(1, self.n_u))), ca.DM.ones(3))
        return [q, lo, hi, Ax]

    def result_ca(self, w: Any, B: Any, v_star: Any, lb: Any, ub: Any) -> list[Any]:
        """u*, s* and the next warm start from OSQP's (scaled) solution w (casadi expressions): u* clipped into
        the box (OSQP meets the bounds only to its tolerance), s* = v* − B u* (6.24b) after clipping, and
        [u*/r, s*]."""
        u = ca.fmin(ca.fmax(w[: self.n_u] * ca.DM(self.r), lb), ub)
        s = v_star - B @ u
        return [u, s, ca.vertcat(u / ca.DM(self.r), s)]

    # ------------------------------------------------------------------ solving
    def run(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, Ax: np.ndarray) -> tuple[Any, np.ndarray | None, bool]:
        """One OSQP solve on data from :meth:`data_ca`, warm-started from the last :meth:`keep`: OSQP's info, its
        (scaled) primal solution and whether it solved (SOLVED or SOLVED_INACCURATE with a finite solution)."""
        ext, w0 = self._ext, self._w_next
        if ext is None:
            self._solver.update(q=q, l=lo, u=hi, Ax=Ax)
            if w0 is not None:
                self._solver.warm_start(x=w0)
            res = self._solver.solve(raise_error=False)
            info, x = res.info, res.x
        else:
            ext.update_data_vec(q, lo, hi)
            ext.update_data_mat(None, None, Ax, None)
            if w0 is not None:
                ext.warm_start(w0, None)
            ext.solve()
            info, x = ext.info, ext.solution.x
        solved = info.status_val in _SOLVED_VALUES and x is not None and bool(np.isfinite(x).all())
        return info, x, solved

    def keep(self, w_next: np.ndarray | None) -> None:
        """Warm start of the next :meth:`run` (the third result of :meth:`result_ca`; None: OSQP's own)."""
        self._w_next = None if w_next is None else np.array(w_next, dtype=float)

    def solve(self, B: np.ndarray, v_star: np.ndarray, lb: np.ndarray, ub: np.ndarray, u_ref: np.ndarray) -> QPSolution:
        """Solve (6.24) for one linearization, warm-started from the last solution.

        Parameters
        ----------
        B : ndarray, shape (3, n_u)
            Control effectiveness B(x) = ∂g/∂u(x, u₋₁) (6.20); finite.
        v_star : ndarray, shape (3,)
            Virtual input v* = τ* − g(x, u₋₁) + B u₋₁ (6.22).
        lb, ub : ndarray, shape (n_u,)
            Box of (6.24c) ∩ (6.24d), lb <= ub.
        u_ref : ndarray, shape (n_u,)
            u_ref of (6.24a).
        """
        info, x, solved = self.run(*self._data(B, v_star, lb, ub, u_ref))
        if solved:
            u, s, w_next = (r.copy() for r in self._result(x, B, v_star, lb, ub))
            self.keep(w_next)
        else:
            u, s = np.full(self.n_u, np.nan), np.full(3, np.nan)
            self.keep(None)
        return QPSolution(
            u=u, s=s, solved=solved, status=str(info.status), iterations=int(info.iter),
            solve_time=float(info.solve_time), update_time=float(info.update_time),
        )  # fmt: skip

    def cost(self, u: np.ndarray, s: np.ndarray, u_ref: np.ndarray) -> float:
        """c(u, s) of (6.24a)."""
        return allocation_cost(u, s, u_ref, self.W_u, self.W_tau, self.gamma)
