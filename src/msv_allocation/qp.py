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

import numpy as np
import osqp
import scipy.sparse as sp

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
        self._Ax = np.ones(4 * n_u + 3)
        self._B_idx = np.concatenate([np.arange(4 * j, 4 * j + 3) for j in range(n_u)])  # B.T.ravel() order
        self._Ax[self._B_idx] = 1.0  # placeholder nonzeros; overwritten by the first update
        self.A = sp.csc_matrix((self._Ax.copy(), indices, indptr), shape=(m, n))
        self._q = np.zeros(n)
        self._l = np.zeros(m)
        self._u = np.zeros(m)
        self._l[3:], self._u[3:] = -1.0, 1.0
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=self.P, q=self._q, A=self.A, l=self._l, u=self._u,
            eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
            polishing=True, warm_starting=True, verbose=False,
        )  # fmt: skip
        self._w_last: np.ndarray | None = None
        ext = getattr(self._solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in needed) else None

    def _run(self, w0: np.ndarray | None) -> tuple[Any, np.ndarray | None]:
        """Update OSQP with the current q, l, u and A values, warm-start from ``w0`` (scaled) and solve;
        OSQP's info and its primal solution."""
        ext = self._ext
        if ext is None:
            self._solver.update(q=self._q, l=self._l, u=self._u, Ax=self._Ax)
            if w0 is not None:
                self._solver.warm_start(x=w0)
            res = self._solver.solve(raise_error=False)
            return res.info, res.x
        ext.update_data_vec(self._q, self._l, self._u)
        ext.update_data_mat(None, None, self._Ax, None)
        if w0 is not None:
            ext.warm_start(w0, None)
        ext.solve()
        return ext.info, ext.solution.x

    def solve(
        self,
        B: np.ndarray,
        v_star: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        u_ref: np.ndarray,
        w_warm: np.ndarray | None = None,
    ) -> QPSolution:
        """Solve (6.24) for one linearization.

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
        w_warm : ndarray, shape (n_u + 3,), optional
            Primal warm start [u, s]; default the last solution.
        """
        r = self.r
        self._q[: self.n_u] = -self.W_u * r * u_ref  # (6.24a) in ũ
        self._l[:3] = self._u[:3] = v_star  # (6.24b)
        self._l[3:], self._u[3:] = lb / r, ub / r  # (6.24c), (6.24d)
        self._Ax[self._B_idx] = (B * r).T.ravel()
        w0 = w_warm if w_warm is not None else self._w_last
        info, x = self._run(None if w0 is None else np.concatenate((w0[: self.n_u] / r, w0[self.n_u :])))
        solved = info.status_val in _SOLVED_VALUES and x is not None and np.isfinite(x).all()
        if solved and x is not None:
            u = np.minimum(np.maximum(x[: self.n_u] * r, lb), ub)
            s = v_star - B @ u
            self._w_last = np.concatenate((u, s))
        else:
            u = np.full(self.n_u, np.nan)
            s = np.full(3, np.nan)
            self._w_last = None
        return QPSolution(
            u=u, s=s, solved=bool(solved), status=str(info.status), iterations=int(info.iter),
            solve_time=float(info.solve_time), update_time=float(info.update_time),
        )  # fmt: skip

    def cost(self, u: np.ndarray, s: np.ndarray, u_ref: np.ndarray) -> float:
        """c(u, s) of (6.24a)."""
        return allocation_cost(u, s, u_ref, self.W_u, self.W_tau, self.gamma)
