"""Sparse factorization of the condensed KKT matrix of (6.39)-(6.41), with verified inertia.

The solver's condensed KKT matrix (see :mod:`msv_nlp.ipsqp`)

    K(δ, γ) = [[∇²_ww L + ∇h Z ∇hᵀ + δI,  ∇g ],
               [∇gᵀ,                      −γI]]

is factorized with CasADi's sparse ``ldl`` linear solver (approximate-minimum-degree ordering, P M Pᵀ = L D Lᵀ
with a diagonal D), and its inertia is read from the signs of D (Sylvester's law of inertia).

That factorization has no pivoting, so on a KKT matrix it breaks down on the exact zeros of the (2, 2) block
and of the Hessian rows of variables that enter linearly (the pendulum's cart position). It is therefore
applied to M = K + E_s, with a small static regularization E_s = diag(ε I, −ε I) that removes the exact
zeros, and the solution of K x = b (not of M) is obtained by iterative refinement with M as preconditioner:
x ← x + M⁻¹(b − K x). The iteration converges for every b exactly when ρ(M⁻¹(M − K)) < 1, and then
M − t(M − K) = M (I − t M⁻¹(M − K)) is nonsingular for every t in [0, 1]: no eigenvalue crosses zero between M
and K, so **K has the inertia read from M's D**. Each factorization is therefore tested by refining a fixed
random probe right-hand side, which has a component along every eigenvector (the step's own right-hand side
need not: a repeated constraint makes it consistent, with no component in K's null space, and refinement then
converges on a singular K). In floating point this is a test, not a proof, the same kind IPOPT relies on when
it refines its solves. Where the test fails (K singular or nearly so, or the unpivoted factorization
inaccurate), the caller factorizes K densely with pivoting instead (:class:`msv_nlp.ipsqp.IPSQPSolver`,
``linear_solver``), so that the zero eigenvalues are counted exactly as before. The least-squares problems of
the solver (initial multipliers, second-order correction) use the normal matrix B Bᵀ of the constraint
matrix B, factorized by SciPy's sparse LU.

The sparsity pattern of K is fixed per problem (CasADi's structural patterns of ∇²L, ∇g and ∇h), so the
symbolic analysis is done once and every factorization only updates the numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

Pattern = tuple[np.ndarray, np.ndarray]  #: (rows, cols) of the structural nonzeros of a matrix


@dataclass(frozen=True)
class SparseFactorization:
    """One factorization of K(δ, γ)."""

    negative: int  #: negative pivots of M = K + E_s
    verified: bool  #: refinement converged on the probe right-hand side: ``negative`` is K's count


class SparseKKT:
    """Sparse LDLᵀ of K(δ, γ) for one problem's sparsity (see the module docstring).

    Parameters
    ----------
    n_w, n_g : int
        Sizes of the (1, 1) and (2, 2) blocks.
    hess, jac_g, jac_h : Pattern
        Structural nonzeros of ∇²_ww L (n_w × n_w, both triangles), of the Jacobian of g (n_g × n_w) and of
        the Jacobian of h (n_h × n_w).
    static_reg : float
        ε of E_s, relative to max(1, max|K|).
    refine_tol, accept_tol : float
        Residual ratios ‖b − K x‖∞ / (‖K‖∞ ‖x‖∞ + ‖b‖∞) at which refinement stops, and up to which a solve
        whose refinement stopped contracting is still accepted (IPOPT's ``residual_ratio_max`` is 1e-10).
    max_refine : int
        Refinement steps allowed.
    contraction : float
        A refinement step must reduce the residual by at least this factor to count (and to continue).
    """

    def __init__(
        self,
        n_w: int,
        n_g: int,
        hess: Pattern,
        jac_g: Pattern,
        jac_h: Pattern,
        static_reg: float = 1e-10,
        refine_tol: float = 1e-13,
        accept_tol: float = 1e-10,
        max_refine: int = 10,
        contraction: float = 0.75,
    ) -> None:
        self.n_w, self.n_g = n_w, n_g
        n = self.n = n_w + n_g
        self.static_reg, self.refine_tol, self.accept_tol = float(static_reg), float(refine_tol), float(accept_tol)
        self.max_refine, self.contraction = int(max_refine), float(contraction)
        hr, hc = (np.asarray(a, dtype=np.int64) for a in hess)
        gr, gc = (np.asarray(a, dtype=np.int64) for a in jac_g)
        jr, jc = (np.asarray(a, dtype=np.int64) for a in jac_h)
        # ∇h Z ∇hᵀ: every pair of nonzeros (i, j) in one row k of ∇h contributes ∇h_ki z_k ∇h_kj to K_ij
        order = np.argsort(jr, kind="stable")
        jr, jc = jr[order], jc[order]
        bounds = np.flatnonzero(np.diff(jr)) + 1
        pairs = [np.meshgrid(idx, idx, indexing="ij") for idx in np.split(np.arange(jr.size), bounds) if idx.size]
        pa = np.concatenate([a.ravel() for a, _ in pairs]) if pairs else np.zeros(0, dtype=np.int64)
        pb = np.concatenate([b.ravel() for _, b in pairs]) if pairs else np.zeros(0, dtype=np.int64)
        self._jh_rows, self._jh_cols = jr, jc  # nonzeros of ∇h, grouped by row
        self._pair_a, self._pair_b = pa, pb  # indices into those nonzeros
        diag = np.arange(n)
        rows = np.concatenate([hr, jc[pa], diag, n_w + gr, gc])
        cols = np.concatenate([hc, jc[pb], diag, gc, n_w + gr])
        pattern = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        pattern.sum_duplicates()
        pattern.sort_indices()
        self._indptr, self._indices = pattern.indptr, pattern.indices
        keys = np.repeat(np.arange(n), np.diff(pattern.indptr)) * n + pattern.indices  # sorted (col, row)

        def position(r: np.ndarray, c: np.ndarray) -> np.ndarray:
            return np.searchsorted(keys, c * n + r)

        self.nnz = int(keys.size)
        self._hess = (hr, hc, position(hr, hc))
        self._pair_pos = position(jc[pa], jc[pb])
        self._diag_w, self._diag_g = position(diag[:n_w], diag[:n_w]), position(diag[n_w:], diag[n_w:])
        self._jg = (gr, gc, position(n_w + gr, gc), position(gc, n_w + gr))
        self._sparsity = ca.Sparsity(n, n, pattern.indptr.tolist(), pattern.indices.tolist())
        self._solver = ca.Linsol("ipsqp_kkt", "ldl", self._sparsity, {})
        self._solver.sfact(ca.DM(self._sparsity, 1.0))  # symbolic analysis once per problem
        self._K: sp.csc_matrix | None = None  # K(δ, γ) and M of the last factorization
        self._M: ca.DM | None = None
        self._K_norm = 1.0
        # a fixed dense probe right-hand side: it excites every eigenvector of K, where the step's own
        # right-hand side may not (a repeated constraint gives a consistent, null-space-free one)
        self._probe = np.random.default_rng(20261217).standard_normal(n)

    def constraint_matrix(self, jac_g: np.ndarray, jac_h: np.ndarray) -> sp.csr_matrix:
        """B = [[∇gᵀ, 0], [∇hᵀ, I]] (rows g, h; columns w, s) in sparse form, from the dense Jacobians."""
        n_h = jac_h.shape[0]
        gr, gc = self._jg[0], self._jg[1]
        jr, jc = self._jh_rows, self._jh_cols
        rows = np.concatenate([gr, self.n_g + jr, self.n_g + np.arange(n_h)])
        cols = np.concatenate([gc, jc, self.n_w + np.arange(n_h)])
        vals = np.concatenate([jac_g[gr, gc], jac_h[jr, jc], np.ones(n_h)])
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_g + n_h, self.n_w + n_h))

    @staticmethod
    def normal_solve(B: sp.csr_matrix, rhs: np.ndarray) -> np.ndarray | None:
        """y with B Bᵀ y = rhs (sparse LU of the normal matrix); None if it is singular or the result is not
        finite (the caller then uses a dense least-squares solve)."""
        try:
            y = spla.splu((B @ B.T).tocsc()).solve(rhs)
        except RuntimeError:  # "Factor is exactly singular"
            return None
        return y if np.all(np.isfinite(y)) else None

    def base_values(self, H: np.ndarray, jac_g: np.ndarray, jac_h: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Nonzeros of K(0, 0) from the dense blocks ∇²L (H), ∇g, ∇h and Z = S⁻¹Σ (z)."""
        vals = np.zeros(self.nnz)
        hr, hc, hp = self._hess
        vals[hp] = H[hr, hc]
        if self._pair_pos.size:
            jh = jac_h[self._jh_rows, self._jh_cols]
            zk = z[self._jh_rows[self._pair_a]]
            vals += np.bincount(self._pair_pos, weights=jh[self._pair_a] * zk * jh[self._pair_b], minlength=self.nnz)
        gr, gc, lower, upper = self._jg
        vals[lower] = vals[upper] = jac_g[gr, gc]
        return vals

    def factorize(self, base: np.ndarray, delta: float, gamma: float) -> SparseFactorization:
        """Factorize M = K(δ, γ) + E_s and verify it by refinement on a probe right-hand side; returns M's
        negative pivot count, which is K's if ``verified``."""
        vals = base.copy()
        vals[self._diag_w] += delta
        vals[self._diag_g] -= gamma
        eps = self.static_reg * max(1.0, float(np.max(np.abs(vals), initial=0.0)))
        m_vals = vals.copy()
        m_vals[self._diag_w] += eps
        m_vals[self._diag_g] -= eps
        M = ca.DM(self._sparsity, m_vals)
        self._K = sp.csc_matrix((vals, self._indices, self._indptr), shape=(self.n, self.n))
        self._K_norm = float(abs(self._K).sum(axis=1).max()) if self.nnz else 0.0
        try:
            self._solver.nfact(M)
            negative = int(self._solver.neig(M))
        except RuntimeError:  # CasADi refused the factorization: not verified, the caller goes dense
            self._M = None
            return SparseFactorization(-1, False)
        self._M = M
        verified = self.solve(self._probe)[0] is not None
        return SparseFactorization(negative, verified)

    def solve(self, rhs: np.ndarray) -> tuple[np.ndarray | None, int]:
        """Solve K x = rhs for the last :meth:`factorize` by iterative refinement: (x, refinement steps), or
        (None, steps) if refinement did not verify the factorization (then the inertia read from M is not
        known to be that of K).

        Refinement runs until the residual ratio ‖b − K x‖∞ / (‖K‖∞ ‖x‖∞ + ‖b‖∞) is at most ``refine_tol``,
        or a step fails to reduce the residual by the factor ``contraction``. The result is accepted if it
        reached ``refine_tol``, or ``accept_tol`` after at least one contracting step.
        """
        K, M = self._K, self._M
        if K is None:
            raise RuntimeError("factorize first")
        if M is None:  # the last factorization failed
            return None, 0
        b_norm = float(np.max(np.abs(rhs), initial=0.0))

        def m_solve(b: np.ndarray) -> np.ndarray:
            try:
                return np.asarray(self._solver.solve(M, ca.DM(b))).reshape(-1)
            except RuntimeError:
                return np.full(self.n, np.nan)  # refused below like any non-finite solve

        def residual(x: np.ndarray) -> tuple[np.ndarray, float, float]:
            r = rhs - K @ x
            r_norm = float(np.max(np.abs(r), initial=0.0))
            scale = self._K_norm * float(np.max(np.abs(x), initial=0.0)) + b_norm
            return r, r_norm, (r_norm / scale if scale > 0.0 else 0.0)

        x = m_solve(rhs)
        if not np.all(np.isfinite(x)):
            return None, 0
        r, r_norm, ratio = residual(x)
        steps = 0
        while ratio > self.refine_tol and steps < self.max_refine:
            x_new = x + m_solve(r)
            if not np.all(np.isfinite(x_new)):
                break
            r_new, r_new_norm, ratio_new = residual(x_new)
            if r_new_norm > self.contraction * r_norm:
                break
            x, r, r_norm, ratio = x_new, r_new, r_new_norm, ratio_new
            steps += 1
        if ratio <= self.refine_tol or (steps > 0 and ratio <= self.accept_tol):
            return x, steps
        return None, steps
