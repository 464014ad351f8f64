"""Merit-function interior-point SQP line-search solver of thesis Sec. 6.2.2 (Algorithms 1-3).

The NLP (6.25) min c(w) s.t. g(w) = 0, h(w) <= 0 is turned into the barrier problems (6.28) with slacks s > 0;
each barrier problem is solved by Newton steps on the primal-dual system (6.33) with a merit-function line
search, and the barrier parameter μ is reduced between them by (6.29)/(6.30).

Linear algebra
--------------
The symmetric KKT system (6.39) in (d_w, d_s, d_λ, d_σ) is condensed by eliminating the slack rows: with
Z = S⁻¹Σ the (s, σ) block [[Z, I], [I, 0]] has inertia (n_h, n_h, 0), so by Haynsworth's inertia additivity the
full matrix (6.41) has the required inertia (n_w + n_h, n_g + n_h, 0) exactly when the condensed matrix

    K = [[∇²_ww L + ∇h Z ∇hᵀ + δI,  ∇g ],
         [∇gᵀ,                      −γI]]

has inertia (n_w, n_g, 0). Small problems factorize K with LAPACK's symmetric indefinite Bunch-Kaufman
factorization (``dsytrf``, P K Pᵀ = L D Lᵀ with 1×1 and 2×2 blocks in D) and read its inertia from D
(Sylvester's law). Large ones (``linear_solver``, default ``"auto"``: n_w + n_g >= 500 with the exact Hessian)
use the sparse LDLᵀ of :mod:`msv_nlp.kkt`: CasADi's unpivoted sparse ``ldl`` of K plus a static regularization,
iterative refinement on K itself, and the inertia accepted only where refinement converges (the argument
that it is then K's is in that module); a factorization that cannot be verified is redone densely. No
pivoting sparse symmetric-indefinite factorization that reports the inertia is available to the project
(SciPy's ``splu`` pivots asymmetrically, CasADi's ``mumps`` does not report it, HSL and PARDISO are not
installable); docs/NLP.md has the measurements.

Inertia correction follows Nocedal & Wright (2006), Algorithm B.1: try δ = γ = 0; on zero eigenvalues (or
fewer than n_g negative ones, i.e. a rank-deficient ∇g) set γ = 1e-8 μ^¼; then δ = 1e-4 (or half the last
successful δ) growing by 10 until the inertia is right (KKT_SINGULAR beyond δ_max = 1e20). A pivot counts as
zero below 1e-13 · max(1, max|∇g|): the scale of the constraint Jacobian, not of K, whose large entries
(δ, Z, large multipliers) legitimately produce small Schur-complement pivots.

Deviations from the printed algorithms (each for robustness, kept small and named here):

* Merit (6.43) uses the ℓ1 norm, so the dual norm of (6.46)/(6.47) is ℓ∞. If (6.47) still leaves
  Dφ >= 0 with infeasible constraints, ν is raised as in Nocedal & Wright (18.36) so that d_p is a descent
  direction; Algorithm 3's "accept without line search" branch is kept only for Dφ >= 0 at a feasible point.
* The barrier subproblem is solved to E_μ <= κ_ε μ (Waltz et al. 2006, Sec. 3.5) rather than to the final
  tolerance; the final test (6.56)-(6.58) uses μ = 0 in (6.57) and scales the dual and complementarity
  residuals by the multiplier size like IPOPT (s_max = 100), so that large multipliers do not stall it.
* Algorithm 3 skips the line search if min(α_p⁺, α_d⁺) <= 1e-6; here only α_p⁺ is tested (a tiny dual step
  says nothing about the primal merit). A rejected SOC falls back to backtracking along the original d_p,
  and the SOC least-squares multiplier of (6.50) is not used as a dual estimate.
* λ moves with the primal step length α_p, σ with α_d⁺ (Algorithm 2 line 18 uses α_d⁺ for both; with
  α_p ≪ α_d⁺ that lets λ jump to the Newton estimate of a point that was not reached). Option
  ``lam_step_primal=False`` restores the printed rule.
* Up to ``max_soc`` = 4 successive corrections (6.50) per line search (Algorithm 3 has one): on the pendulum
  swing-up one correction leaves 200+ iterations of short steps, four bring it to IPOPT's count.
* Feasibility restoration (not in the thesis, option ``restoration``): when the step stalls on inconsistent
  linearized constraints (α_p < 1e-3 without reducing the violation, a failed line search, or ν > 1e12) a
  Levenberg-Marquardt phase minimizes ½‖[g; max(h + 1e-4, 0)]‖² and the iteration restarts from the
  restored point with fresh slacks and least-squares multipliers. Line-search interior-point methods without
  it can stall at infeasible points (Wächter & Biegler 2000); the long hanging chains started below the floor
  do. A restoration that cannot reduce the violation ends the solve as INFEASIBLE.
* σ is kept within [μ/(κ_Σ s), κ_Σ μ/s] after each step (Wächter & Biegler 2006, (16)), κ_Σ = 1e10.
* Each barrier subproblem takes at least one Newton step before μ is reduced (Algorithm 2 tests its
  stopping criterion after a step); IPOPT may reduce μ several times without a step.
* Least-squares multipliers of Algorithm 1 line 3 with ‖·‖∞ > 1e3 are discarded, and σ_0 >= μ_0/s_0 > 0.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack

from msv_nlp.kkt import SparseKKT
from msv_nlp.problem import NLP, Derivatives, Values


class Status(enum.Enum):
    """Outcome of a solve."""

    SUCCESS = "success"  #: (6.56)-(6.58) fulfilled
    MAX_ITER = "max_iter"  #: iteration limit reached
    LINE_SEARCH_FAILED = "line_search_failed"  #: repeated failure of the Armijo search (6.44)
    KKT_SINGULAR = "kkt_singular"  #: inertia correction (6.41) could not reach the required inertia
    INFEASIBLE = "infeasible"  #: converged to a stationary point of the constraint violation
    NONFINITE = "nonfinite"  #: NaN/inf in the functions or derivatives at an accepted point
    EVALUATION_ERROR = "evaluation_error"  #: CasADi raised during an evaluation


class HessianMode(enum.Enum):
    """Source of ∇²_ww L in (6.39)."""

    EXACT = "exact"  #: CasADi's exact Hessian of the Lagrangian
    BFGS = "bfgs"  #: damped BFGS (6.54)-(6.55)


@dataclass(frozen=True)
class SolverOptions:
    """Parameters of Algorithms 1-3 (defaults are the thesis's values where it gives them).

    Attributes
    ----------
    max_iter : int
        Limit on the total number of inner (Newton) iterations over all barrier problems.
    tol_opt, tol_con : float
        ε_opt of (6.56)/(6.57) and ε_con of (6.58).
    mu0 : float
        Initial barrier parameter μ_0.
    kappa_eps : float
        Barrier subproblem tolerance factor: a subproblem is solved when E_μ <= κ_ε μ.
    mu_fast, mu_slow, fast_iters : float, float, int
        (6.29)/(6.30): μ ← μ/mu_fast if the subproblem took fewer than ``fast_iters`` iterations,
        else μ ← μ/mu_slow.
    min_inner_iters : int
        Newton iterations each barrier subproblem takes before μ may be reduced (Algorithm 2 checks its
        stopping test after a step, so 1; IPOPT allows 0).
    lam_step_primal : bool
        Update λ with α_p (as IPOPT) instead of α_d⁺ (Algorithm 2 line 18); σ always uses α_d⁺.
    s_init_min : float
        Lower bound of the initial slacks, s_0 = max(s_init_min, −h(w_0)) (Algorithm 1 line 2).
    tau : float
        Fraction-to-the-boundary parameter τ of (6.42).
    eta, rho : float
        Armijo constant η of (6.44) and backtracking factor ρ.
    max_backtracks : int
        Maximum number of backtracking steps l in Algorithm 3.
    max_ls_failures : int
        Consecutive line-search failures after which the solve stops with LINE_SEARCH_FAILED.
    nu0, nu_bar : float
        Initial penalty ν_0 and the constant ν̄ of (6.47).
    nu_max : float
        A penalty ν above this with the constraints still violated ends the solve as INFEASIBLE (the
        multipliers of an infeasible linearization grow without bound).
    soc : bool
        Enable the second-order correction (6.50).
    max_soc, kappa_soc : int, float
        Up to ``max_soc`` successive corrections (Algorithm 3 has one; IPOPT's default is 4), continued while
        each reduces the constraint violation by the factor ``kappa_soc`` (Wächter & Biegler 2006, A-5.9).
    hessian : HessianMode
        Exact Hessian or damped BFGS (6.54)-(6.55).
    bfgs_init : numpy.ndarray or None
        User-supplied initial BFGS matrix B_0, shape (n_w, n_w); None → finite differences (Algorithm 2).
    fd_step : float
        Relative finite-difference step of the B_0 approximation.
    delta_first, delta_max, delta_growth, delta_shrink : float
        Inertia-correction δ of (6.41) after Nocedal & Wright Alg. B.1.
    gamma_coef, gamma_exp : float
        γ = gamma_coef · μ^gamma_exp when the KKT matrix has zero eigenvalues.
    zero_pivot_rel : float
        A pivot with |d| <= zero_pivot_rel · max(1, max|∇²L|, max|∇g|) counts as a zero eigenvalue.
    s_max : float
        Multiplier scaling threshold of the stopping test.
    kappa_sigma : float
        Safeguard σ ∈ [μ/(κ_Σ s), κ_Σ μ/s].
    lam_init_max : float
        Least-squares initial multipliers larger than this (∞-norm) are discarded.
    restoration : bool
        Feasibility restoration (an extension; the thesis's algorithm has none, see the module docstring).
    max_restorations : int
        Restoration phases allowed per solve.
    resto_alpha : float
        A primal step α_p below this that leaves the violation nearly unchanged (or a failed line search,
        or ν > nu_max) starts a restoration phase.
    resto_margin : float
        The restoration aims at h(w) <= −resto_margin so that the slacks restart away from zero.
    resto_max_iter : int
        Levenberg-Marquardt iterations per restoration phase.
    resto_target : float
        The restoration stops when the violation fell to resto_target times its initial value (or tol_con).
    resto_accept : float
        A restoration that stops early is accepted if it reduced the violation by this factor.
    infeas_tol : float
        Relative stationarity of the constraint violation that flags a locally infeasible problem.
    infeas_patience : int
        Consecutive iterations the infeasibility test must hold.
    linear_solver : str
        Factorization of the KKT matrix (6.41): ``"dense"`` (LAPACK Bunch-Kaufman), ``"sparse"`` (CasADi's
        sparse LDLᵀ with verified inertia, :mod:`msv_nlp.kkt`; the dense one wherever the sparse one cannot
        be verified), or ``"auto"``: sparse with the exact Hessian when n_w + n_g >= ``sparse_min_size``.
    sparse_min_size : int
        Size of K from which ``"auto"`` factorizes sparsely. Below it the dense factorization is cheap, and its
        pivoting copes with ill-conditioned KKT matrices that the unpivoted sparse one refuses (docs/NLP.md).
    sparse_static_reg, sparse_refine_tol, sparse_accept_tol : float
        The sparse factorization's static regularization ε (relative to max(1, max|K|)), the residual ratio at
        which its iterative refinement stops, and the one up to which a refinement that stopped contracting is
        still accepted (:class:`msv_nlp.kkt.SparseKKT`).
    """

    max_iter: int = 500
    tol_opt: float = 1e-8
    tol_con: float = 1e-8
    mu0: float = 0.01  # 0.1 stops the 50-segment chain in a worse local minimum than IPOPT (bench_nlp)
    kappa_eps: float = 10.0
    mu_fast: float = 100.0
    mu_slow: float = 5.0
    fast_iters: int = 4
    min_inner_iters: int = 1
    lam_step_primal: bool = True
    s_init_min: float = 0.1
    tau: float = 0.995
    eta: float = 1e-4
    rho: float = 0.5
    max_backtracks: int = 25
    max_ls_failures: int = 5
    nu0: float = 1.0
    nu_bar: float = 1.0
    nu_max: float = 1e12
    soc: bool = True
    max_soc: int = 4
    kappa_soc: float = 0.99
    hessian: HessianMode = HessianMode.EXACT
    bfgs_init: np.ndarray | None = field(default=None, compare=False)
    fd_step: float = 1e-6
    delta_first: float = 1e-4
    delta_max: float = 1e20
    delta_growth: float = 10.0
    delta_shrink: float = 0.5
    gamma_coef: float = 1e-8
    gamma_exp: float = 0.25
    zero_pivot_rel: float = 1e-13
    s_max: float = 100.0
    kappa_sigma: float = 1e10
    lam_init_max: float = 1e3
    restoration: bool = True
    max_restorations: int = 5
    resto_alpha: float = 1e-3
    resto_margin: float = 1e-4
    resto_max_iter: int = 200
    resto_accept: float = 0.1
    resto_target: float = 1e-4
    infeas_tol: float = 1e-3
    infeas_patience: int = 5
    linear_solver: str = "auto"
    sparse_min_size: int = 500
    sparse_static_reg: float = 1e-10
    sparse_refine_tol: float = 1e-13
    sparse_accept_tol: float = 1e-10  # IPOPT's residual_ratio_max

    def __post_init__(self) -> None:
        if not 0.0 < self.tau < 1.0:
            raise ValueError(f"tau must lie in (0, 1), got {self.tau}")
        if not 0.0 < self.eta < 1.0:
            raise ValueError(f"eta must lie in (0, 1), got {self.eta}")
        if not 0.0 < self.rho < 1.0:
            raise ValueError(f"rho must lie in (0, 1), got {self.rho}")
        if self.mu0 <= 0.0 or self.tol_opt <= 0.0 or self.tol_con <= 0.0:
            raise ValueError("mu0, tol_opt and tol_con must be positive")
        if self.max_iter < 0:
            raise ValueError("max_iter must be non-negative")
        if self.linear_solver not in ("auto", "dense", "sparse"):
            raise ValueError(f"linear_solver must be 'auto', 'dense' or 'sparse', got {self.linear_solver!r}")
        if not (self.sparse_static_reg > 0.0 and 0.0 < self.sparse_refine_tol <= self.sparse_accept_tol):
            raise ValueError("sparse_static_reg must be > 0 and 0 < sparse_refine_tol <= sparse_accept_tol")


@dataclass(frozen=True)
class IterationRecord:
    """One inner iteration of Algorithm 2, logged after the step."""

    iteration: int
    objective: float  #: c(w) after the step
    infeasibility: float  #: ‖[g; h + s]‖∞ after the step (6.58)
    dual_infeasibility: float  #: ‖∇_w L‖∞ after the step (6.56)
    mu: float  #: barrier parameter used for the step
    alpha_primal: float  #: accepted primal step length α_p
    alpha_dual: float  #: dual step length α_d⁺
    soc: bool  #: the accepted step is a second-order correction (6.50)
    inertia_corrections: int  #: extra factorizations needed by (6.41)
    delta: float  #: Hessian shift δ used
    gamma: float  #: constraint regularization γ used
    nu: float  #: penalty parameter ν after (6.47)
    backtracks: int  #: backtracking steps l of Algorithm 3
    restoration_iterations: int = 0  #: Levenberg-Marquardt iterations of a restoration right before this step


@dataclass(frozen=True)
class Result:
    """Outcome of :meth:`IPSQPSolver.solve`; always complete, whatever the status.

    Attributes
    ----------
    w : numpy.ndarray, shape (n_w,)
        Last accepted primal point (w* on success).
    lam : numpy.ndarray, shape (n_g,)
        Multipliers λ of g(w) = 0.
    sigma : numpy.ndarray, shape (n_h,)
        Multipliers σ >= 0 of h(w) <= 0.
    s : numpy.ndarray, shape (n_h,)
        Slacks, h(w) + s ≈ 0.
    objective : float
        c(w).
    status : Status
    message : str
    iterations : int
        Total inner iterations.
    barrier_updates : int
        Number of μ reductions (6.29)/(6.30).
    restorations, restoration_iterations : int
        Restoration phases and their Levenberg-Marquardt iterations (not included in ``iterations``).
    mu : float
        Final barrier parameter.
    dual_infeasibility, infeasibility, complementarity : float
        ‖∇_w L‖∞ (6.56), ‖[g; h+s]‖∞ (6.58), ‖Sσ‖∞ ((6.57) with μ = 0) at ``w``.
    max_violation : float
        max(‖g‖∞, max(h, 0)) at ``w`` (slack-free constraint violation).
    wall_time : float
        Seconds spent in :meth:`IPSQPSolver.solve`.
    log : tuple of IterationRecord
    linear_solver : str
        ``"dense"`` or ``"sparse"`` (the factorization the solver used for (6.41)).
    dense_fallbacks : int
        KKT factorizations of a sparse solve that were redone densely (refinement did not verify them).
    """

    w: np.ndarray
    lam: np.ndarray
    sigma: np.ndarray
    s: np.ndarray
    objective: float
    status: Status
    message: str
    iterations: int
    barrier_updates: int
    restorations: int
    restoration_iterations: int
    mu: float
    dual_infeasibility: float
    infeasibility: float
    complementarity: float
    max_violation: float
    wall_time: float
    log: tuple[IterationRecord, ...]
    linear_solver: str = "dense"
    dense_fallbacks: int = 0

    @property
    def success(self) -> bool:
        """Whether the stopping test (6.56)-(6.58) was met."""
        return self.status is Status.SUCCESS


class _Stop(Exception):
    """Internal: end the solve with a status (caught in :meth:`IPSQPSolver.solve`)."""

    def __init__(self, status: Status, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass
class _Iterate:
    """Primal-dual point with its function values and derivatives."""

    w: np.ndarray
    s: np.ndarray
    lam: np.ndarray
    sig: np.ndarray
    val: Values
    der: Derivatives
    #: cached (‖∇_w L‖∞, Sσ, ‖[g; h + s]‖∞, s_d, s_c) of this point, filled by ``IPSQPSolver._errors``
    cache: tuple[float, np.ndarray, float, float, float] | None = None


@dataclass
class _Direction:
    dw: np.ndarray
    ds: np.ndarray
    dlam: np.ndarray
    dsig: np.ndarray
    delta: float
    gamma: float
    corrections: int
    whw: float  # d_pᵀ W d_p with the corrected W


def _constraint_matrix(der: Derivatives) -> np.ndarray:
    """B = [[∇gᵀ, 0], [∇hᵀ, I]] (rows g, h; columns w, s), dense: the matrix of the least-squares multipliers
    (Algorithm 1 line 3, Bᵀ) and of the SOC (6.50) (:meth:`msv_nlp.kkt.SparseKKT.constraint_matrix` is the
    sparse one)."""
    n_g, n_w = der.jac_g.shape
    n_h = der.jac_h.shape[0]
    B = np.zeros((n_g + n_h, n_w + n_h))
    B[:n_g, :n_w] = der.jac_g
    B[n_g:, :n_w] = der.jac_h
    B[n_g:, n_w:] = np.eye(n_h)
    return B


def _finite(*arrays: np.ndarray | float) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _fraction_to_boundary(x: np.ndarray, dx: np.ndarray, tau: float) -> float:
    """(6.42): largest α ∈ (0, 1] with x + α dx >= (1 − τ) x, for x > 0."""
    neg = dx < 0.0
    if not np.any(neg):
        return 1.0
    return float(min(1.0, np.min(-tau * x[neg] / dx[neg])))


def _inertia(ldu: np.ndarray, ipiv: np.ndarray, zero_tol: float) -> tuple[int, int, int]:
    """Inertia (positive, negative, zero) from the block-diagonal D of LAPACK ``dsytrf`` (lower)."""
    n = ipiv.size
    pos = neg = zero = 0
    k = 0
    while k < n:
        if ipiv[k] > 0:  # 1×1 pivot
            d = ldu[k, k]
            if abs(d) <= zero_tol:
                zero += 1
            elif d > 0:
                pos += 1
            else:
                neg += 1
            k += 1
        else:  # 2×2 pivot in rows k, k+1
            a, b, c = ldu[k, k], ldu[k + 1, k], ldu[k + 1, k + 1]
            root = math.hypot(0.5 * (a - c), b)
            for ev in (0.5 * (a + c) + root, 0.5 * (a + c) - root):
                if abs(ev) <= zero_tol:
                    zero += 1
                elif ev > 0:
                    pos += 1
                else:
                    neg += 1
            k += 2
    return pos, neg, zero


class IPSQPSolver:
    """Interior-point SQP line-search solver (thesis Sec. 6.2.2, Algorithms 1-3).

    Parameters
    ----------
    nlp : NLP
        The problem; its CasADi functions are reused by every :meth:`solve`.
    options : SolverOptions, optional

    Examples
    --------
    >>> import casadi as ca
    >>> w = ca.SX.sym("w", 2)
    >>> nlp = NLP.from_casadi(w, (w[0] - 1) ** 2 + w[1] ** 2, g=w[0] + w[1] - 1)
    >>> res = IPSQPSolver(nlp).solve([0.0, 0.0])
    >>> res.status is Status.SUCCESS
    True
    """

    def __init__(self, nlp: NLP, options: SolverOptions | None = None) -> None:
        self.nlp = nlp
        self.options = options if options is not None else SolverOptions()
        if self.options.bfgs_init is not None and np.shape(self.options.bfgs_init) != (nlp.n_w, nlp.n_w):
            raise ValueError(f"bfgs_init must have shape ({nlp.n_w}, {nlp.n_w})")
        n = nlp.n_w + nlp.n_g
        self._lwork = int(lapack.dsytrf_lwork(max(n, 1), lower=1)[0]) if n > 0 else 1
        self._delta_last = 0.0
        self._dense_fallbacks = 0
        o = self.options
        exact = o.hessian is HessianMode.EXACT
        sparse = o.linear_solver == "sparse" or (o.linear_solver == "auto" and exact and n >= o.sparse_min_size)
        self._kkt: SparseKKT | None = None
        if sparse and n > 0:
            full = np.indices((nlp.n_w, nlp.n_w)).reshape(2, -1)  # a BFGS matrix is dense
            hess = nlp.hess_pattern if exact else (full[0], full[1])
            self._kkt = SparseKKT(nlp.n_w, nlp.n_g, hess, nlp.jac_g_pattern, nlp.jac_h_pattern,
                                  static_reg=o.sparse_static_reg, refine_tol=o.sparse_refine_tol,
                                  accept_tol=o.sparse_accept_tol)
        self.linear_solver = "sparse" if self._kkt is not None else "dense"

    # ------------------------------------------------------------------------------------------------ public
    def solve(
        self,
        w0: np.ndarray,
        p: np.ndarray | None = None,
        lam0: np.ndarray | None = None,
        sigma0: np.ndarray | None = None,
    ) -> Result:
        """Solve the NLP from ``w0`` for parameters ``p``.

        Parameters
        ----------
        w0 : array_like, shape (n_w,)
            Initial guess (need not be feasible).
        p : array_like, shape (n_p,), optional
            Parameter values (required if the NLP has parameters).
        lam0, sigma0 : array_like, optional
            Warm-start multipliers (e.g. ``Result.lam``/``Result.sigma`` of a previous solve); by default the
            least-squares estimate of Algorithm 1 line 3. ``sigma0`` is clipped to be positive.

        Returns
        -------
        Result
            Always returned; check ``status``. Only malformed input (wrong shapes) raises ``ValueError``.
        """
        t_start = time.perf_counter()
        nlp = self.nlp
        w, pv = nlp.check_point(w0, p)
        if lam0 is not None and np.size(lam0) != nlp.n_g:
            raise ValueError(f"lam0 must have {nlp.n_g} entries, got {np.size(lam0)}")
        if sigma0 is not None and np.size(sigma0) != nlp.n_h:
            raise ValueError(f"sigma0 must have {nlp.n_h} entries, got {np.size(sigma0)}")
        self._log: list[IterationRecord] = []
        self._iters = 0
        self._barrier_updates = 0
        self._restorations = 0
        self._resto_iters = 0
        self._delta_last = 0.0
        self._dense_fallbacks = 0
        self._mu = self.options.mu0
        self._it: _Iterate | None = None
        try:
            status, message = self._run(w, pv, lam0, sigma0)
        except _Stop as stop:
            status, message = stop.status, stop.message
        except RuntimeError as err:  # CasADi evaluation errors
            status, message = Status.EVALUATION_ERROR, f"function evaluation failed: {err}"
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as err:
            status, message = Status.NONFINITE, f"numerical failure: {err}"
        return self._result(w, pv, status, message, time.perf_counter() - t_start)

    # ------------------------------------------------------------------------------------------------ Algorithm 1
    def _run(
        self, w: np.ndarray, p: np.ndarray, lam0: np.ndarray | None, sigma0: np.ndarray | None
    ) -> tuple[Status, str]:
        o, nlp = self.options, self.nlp
        self._p = p
        val = nlp.values(w, p)
        der = nlp.derivatives(w, p)
        if not _finite(val.c, val.g, val.h, *der):
            raise _Stop(Status.NONFINITE, "non-finite cost, constraints or derivatives at the initial point")
        s = np.maximum(o.s_init_min, -val.h)  # Algorithm 1 line 2
        lam, sig = self._initial_multipliers(der, s, lam0, sigma0)
        self._it = _Iterate(w, s, lam, sig, val, der)
        mu_min = min(o.tol_opt, o.tol_con) / 10.0
        B = self._initial_bfgs(self._it) if o.hessian is HessianMode.BFGS else None
        nu = o.nu0
        inner = 0
        ls_failures = 0
        infeas_count = 0
        resto_pending = 0
        while True:
            it = self._it
            err0 = self._errors(it, 0.0)
            if err0[0] <= o.tol_opt and err0[1] <= o.tol_opt and err0[2] <= o.tol_con:  # (6.56)-(6.58)
                return Status.SUCCESS, "optimal solution found"
            err_mu = self._errors(it, self._mu)
            if inner >= o.min_inner_iters and max(err_mu) <= o.kappa_eps * self._mu and self._mu > mu_min:
                # barrier subproblem solved: (6.29) / (6.30)
                factor = o.mu_fast if inner < o.fast_iters else o.mu_slow
                self._mu = max(mu_min, self._mu / factor)
                self._barrier_updates += 1
                inner = 0
                continue
            if self._iters >= o.max_iter:
                return Status.MAX_ITER, f"iteration limit {o.max_iter} reached"
            infeas_count = infeas_count + 1 if self._locally_infeasible(it) else 0
            if infeas_count >= o.infeas_patience:
                return Status.INFEASIBLE, (
                    "converged to a point that minimizes the constraint violation locally without "
                    f"satisfying the constraints (violation {err0[2]:.3e}); the problem is likely infeasible"
                )
            H = nlp.hessian_lagrangian(it.w, p, it.lam, it.sig) if B is None else B
            if not _finite(H):
                raise _Stop(Status.NONFINITE, "non-finite Hessian of the Lagrangian")
            d = self._direction(it, H)
            nu, alpha_p, backtracks, soc_used, trial, ls_ok = self._line_search(it, d, nu)
            ls_failures = 0 if ls_ok else ls_failures + 1
            theta_k = self._violation(it.val, it.s)
            stalled = trial is None or not ls_ok or nu > o.nu_max
            if trial is not None and alpha_p < o.resto_alpha:
                stalled = stalled or self._violation(trial[2], trial[1]) > 0.9 * theta_k
            if o.restoration and stalled and err0[2] > o.tol_con and self._restorations < o.max_restorations:
                resto_pending += self._restore(it)
                nu, ls_failures, inner = o.nu0, 0, 0
                continue
            if nu > o.nu_max and err0[2] > o.tol_con:
                return Status.INFEASIBLE, (
                    f"penalty parameter ν = {nu:.2e} of (6.47) diverged while the constraint violation stays "
                    f"at {err0[2]:.3e}: the constraints are likely infeasible (or degenerate) near this point"
                )
            if trial is None or ls_failures >= o.max_ls_failures:
                return Status.LINE_SEARCH_FAILED, (
                    f"no acceptable step length in Algorithm 3 after {ls_failures} consecutive attempts"
                )
            alpha_d = _fraction_to_boundary(it.sig, d.dsig, o.tau) if nlp.n_h else 1.0
            w_new, s_new, val_new = trial
            der_new = nlp.derivatives(w_new, p)
            if not _finite(*der_new):
                raise _Stop(Status.NONFINITE, "non-finite derivatives at an accepted point")
            lam_new = it.lam + (alpha_p if o.lam_step_primal else alpha_d) * d.dlam  # Algorithm 2 line 18
            sig_new = it.sig + alpha_d * d.dsig
            kap = o.kappa_sigma
            sig_new = np.clip(sig_new, self._mu / (kap * s_new), kap * self._mu / s_new)
            if B is not None:
                B = self._bfgs_update(B, it, w_new, der_new, lam_new, sig_new)
            self._it = _Iterate(w_new, s_new, lam_new, sig_new, val_new, der_new)
            self._iters += 1
            inner += 1
            err_new = self._errors(self._it, 0.0, scaled=False)
            self._log.append(
                IterationRecord(
                    iteration=self._iters,
                    objective=val_new.c,
                    infeasibility=err_new[2],
                    dual_infeasibility=err_new[0],
                    mu=self._mu,
                    alpha_primal=alpha_p,
                    alpha_dual=alpha_d,
                    soc=soc_used,
                    inertia_corrections=d.corrections,
                    delta=d.delta,
                    gamma=d.gamma,
                    nu=nu,
                    backtracks=backtracks,
                    restoration_iterations=resto_pending,
                )
            )
            resto_pending = 0

    def _restore(self, it: _Iterate) -> int:
        """Feasibility restoration (extension): Levenberg-Marquardt on ½‖[g; max(h + m, 0)]‖², m = resto_margin.

        Started when the interior-point step stalls on inconsistent linearized constraints (the Wächter-Biegler
        failure of line-search interior-point methods, Math. Prog. 88 (2000)). On success the iterate is
        replaced by the restored point with s = max(−h, m), least-squares multipliers and ν = ν_0; a stationary
        point of the violation ends the solve as INFEASIBLE. Returns the iterations used.
        """
        o, nlp, p = self.options, self.nlp, self._p
        margin = o.resto_margin

        def residual(val: Values) -> np.ndarray:
            return np.concatenate([val.g, np.maximum(val.h + margin, 0.0)])

        w, val, der = it.w, it.val, it.der
        r = residual(val)
        r0 = float(np.max(np.abs(r), initial=0.0))
        reg = 1e-3
        k = 0
        for k in range(1, o.resto_max_iter + 1):  # noqa: B007
            if float(np.max(np.abs(r), initial=0.0)) <= max(o.tol_con, o.resto_target * r0):
                break
            J = np.vstack([der.jac_g, der.jac_h * (val.h + margin > 0.0)[:, None]])
            JtJ, Jtr = J.T @ J, J.T @ r
            while True:
                step = -np.linalg.solve(JtJ + reg * np.eye(nlp.n_w), Jtr)
                val_t = nlp.values(w + step, p)
                r_t = residual(val_t)
                if _finite(r_t, val_t.c) and float(r_t @ r_t) < float(r @ r):
                    break
                reg *= 10.0
                if reg > 1e12:
                    break
            if reg > 1e12:
                break
            w, val, r = w + step, val_t, r_t
            der = nlp.derivatives(w, p)
            if not _finite(*der):
                raise _Stop(Status.NONFINITE, "non-finite derivatives in the restoration phase")
            reg = max(1e-12, reg / 10.0)
        self._restorations += 1
        self._resto_iters += k
        viol = float(np.max(np.abs(r), initial=0.0))
        if viol > max(o.tol_con, o.resto_accept * r0):
            raise _Stop(Status.INFEASIBLE, (
                f"restoration phase reached a point of locally minimal constraint violation {viol:.3e} "
                "(Levenberg-Marquardt stalled): the problem is likely infeasible"
            ))  # fmt: skip
        s = np.maximum(-val.h, margin)
        lam, sig = self._initial_multipliers(der, s, None, None)
        self._delta_last = 0.0
        self._it = _Iterate(w, s, lam, sig, val, der)
        return k

    def _initial_multipliers(
        self, der: Derivatives, s: np.ndarray, lam0: np.ndarray | None, sigma0: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 1 line 3: (λ_0, σ_0) = argmin ½‖∇L(w_0, s_0, λ, σ)‖², unless warm-started."""
        o, n_g, n_h = self.options, self.nlp.n_g, self.nlp.n_h
        sig_floor = self._mu / s
        if lam0 is not None or sigma0 is not None:
            lam = np.zeros(n_g) if lam0 is None else np.asarray(lam0, dtype=float).reshape(-1).copy()
            sig = sig_floor.copy() if sigma0 is None else np.asarray(sigma0, dtype=float).reshape(-1)
            return lam, np.maximum(sig, sig_floor)
        if n_g + n_h == 0:
            return np.zeros(0), np.zeros(0)
        # rows: ∇_w L (6.32a) and ∇_s L = σ − μ/s (6.32b)
        b = -np.concatenate([der.grad_c, -sig_floor])
        y = None
        if self._kkt is not None:  # normal equations B Bᵀ y = B b of the least-squares problem, sparse
            B = self._kkt.constraint_matrix(der.jac_g, der.jac_h)
            y = self._kkt.normal_solve(B, B @ b)
        if y is None:
            y = np.linalg.lstsq(_constraint_matrix(der).T, b, rcond=None)[0]
        if not _finite(y) or (y.size and np.max(np.abs(y)) > o.lam_init_max):
            return np.zeros(n_g), sig_floor
        return y[:n_g], np.maximum(y[n_g:], sig_floor)

    def _initial_bfgs(self, it: _Iterate) -> np.ndarray:
        """Algorithm 2 lines 2-11: user B_0, or a symmetrized finite-difference Hessian, or I."""
        o, nlp = self.options, self.nlp
        if o.bfgs_init is not None:
            return np.array(o.bfgs_init, dtype=float)
        g0 = nlp.gradient_lagrangian(it.w, self._p, it.lam, it.sig)
        B = np.empty((nlp.n_w, nlp.n_w))
        for i in range(nlp.n_w):
            step = o.fd_step * max(1.0, abs(it.w[i]))
            wp = it.w.copy()
            wp[i] += step
            B[:, i] = (nlp.gradient_lagrangian(wp, self._p, it.lam, it.sig) - g0) / step
        B = 0.5 * (B + B.T)
        try:
            if not _finite(B):
                raise np.linalg.LinAlgError("non-finite")
            np.linalg.cholesky(B)
        except np.linalg.LinAlgError:
            B = np.eye(nlp.n_w)
        return B

    # ------------------------------------------------------------------------------------------------ residuals
    def _errors(self, it: _Iterate, mu: float, scaled: bool = True) -> tuple[float, float, float]:
        """(6.56), (6.57), (6.58): dual infeasibility, complementarity, primal infeasibility (∞-norms)."""
        if it.cache is None:
            o = self.options
            grad_l = it.der.grad_c + it.der.jac_g.T @ it.lam + it.der.jac_h.T @ it.sig
            dual = float(np.abs(grad_l).max()) if grad_l.size else 0.0
            r = np.concatenate([it.val.g, it.val.h + it.s])
            primal = float(np.abs(r).max()) if r.size else 0.0
            m = it.lam.size + it.sig.size
            sum_sig = float(np.abs(it.sig).sum())
            s_d = max(o.s_max, (float(np.abs(it.lam).sum()) + sum_sig) / max(m, 1)) / o.s_max
            s_c = max(o.s_max, sum_sig / max(it.sig.size, 1)) / o.s_max
            it.cache = (dual, it.s * it.sig, primal, s_d, s_c)
        dual, s_sig, primal, s_d, s_c = it.cache
        compl = float(np.abs(s_sig - mu).max()) if s_sig.size else 0.0
        if scaled:
            return dual / s_d, compl / s_c, primal
        return dual, compl, primal

    def _locally_infeasible(self, it: _Iterate) -> bool:
        """Stationary point of θ(w) = ½‖g‖² + ½‖max(h, 0)‖² with θ > 0 (local infeasibility).

        Scale-free test: ‖∇θ‖∞ = ‖∇g g + ∇h h⁺‖∞ <= infeas_tol · ‖[g; h⁺]‖∞ · max(1, ‖[∇g; ∇h]‖max), i.e. the
        violation lies (nearly) in the left null space of the constraint Jacobian.
        """
        o = self.options
        hp = np.maximum(it.val.h, 0.0)
        viol = max(np.max(np.abs(it.val.g), initial=0.0), np.max(hp, initial=0.0))
        if viol <= max(o.tol_con, 1e-6):
            return False
        grad = it.der.jac_g.T @ it.val.g + it.der.jac_h.T @ hp
        jmax = max(
            1.0, float(np.max(np.abs(it.der.jac_g), initial=0.0)), float(np.max(np.abs(it.der.jac_h), initial=0.0))
        )
        return float(np.max(np.abs(grad), initial=0.0)) <= o.infeas_tol * viol * jmax

    # ------------------------------------------------------------------------------------------------ Algorithm 2
    def _factorize(self, K: np.ndarray, zero_tol: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
        ldu, ipiv, info = lapack.dsytrf(K, lower=1, lwork=self._lwork)
        if info < 0:
            raise _Stop(Status.KKT_SINGULAR, f"dsytrf argument error {info}")
        return ldu, ipiv, _inertia(ldu, ipiv, zero_tol)

    def _direction(self, it: _Iterate, H: np.ndarray) -> _Direction:
        """Search direction from the condensed (6.39) with inertia correction (6.41)."""
        o, n_w, n_g = self.options, self.nlp.n_w, self.nlp.n_g
        jg, jh = it.der.jac_g, it.der.jac_h
        z = it.sig / it.s  # Z = S⁻¹Σ
        r_w = it.der.grad_c + jg.T @ it.lam + jh.T @ it.sig  # (6.38) first row
        r_s = it.sig - self._mu / it.s
        r_g = it.val.g
        r_h = it.val.h + it.s
        rhs = np.concatenate([-r_w + jh.T @ (r_s - z * r_h), -r_g])
        n = n_w + n_g
        kkt = self._kkt
        sparse_base = kkt.base_values(H, jg, jh, z) if kkt is not None else None
        dense: dict[str, np.ndarray] = {}  # the dense K, built only if a factorization needs it

        def dense_K() -> np.ndarray:
            if not dense:
                dense["base"] = H + jh.T @ (z[:, None] * jh)
                K = dense["K"] = np.zeros((n, n))
                K[n_w:, :n_w] = jg
                K[:n_w, n_w:] = jg.T
            return dense["K"]

        # zero-pivot threshold on the scale of ∇g only: δ, Z = S⁻¹Σ and large multipliers in ∇²L legitimately
        # produce large pivots and small Schur-complement pivots; it must stay far below γ
        zero_tol = o.zero_pivot_rel * max(1.0, float(np.max(np.abs(jg), initial=0.0)))

        def attempt(delta: float, gamma: float) -> tuple[bool, int, Callable[[], np.ndarray]]:
            """Factorize K(δ, γ): (inertia right, deficit, solver of K x = rhs)."""
            if kkt is not None and sparse_base is not None:
                fac = kkt.factorize(sparse_base, delta, gamma)
                x = kkt.solve(rhs)[0] if fac.verified else None
                if x is not None:  # refinement converged: K is nonsingular with the inertia of M (kkt.py)
                    neg = fac.negative
                    return neg == n_g, max(0, n_g - neg), lambda: x
                self._dense_fallbacks += 1
            K = dense_K()
            K[:n_w, :n_w] = dense["base"]
            K[np.arange(n_w), np.arange(n_w)] += delta
            K[np.arange(n_w, n), np.arange(n_w, n)] = -gamma
            ldu, ipiv, (pos, neg, zero) = self._factorize(K, zero_tol)

            def solve() -> np.ndarray:
                sol, info = lapack.dsytrs(ldu, ipiv, rhs[:, None], lower=1)
                if info != 0:
                    raise _Stop(Status.KKT_SINGULAR, "KKT solve failed")
                return sol.reshape(-1)

            # fewer than n_g negative eigenvalues: ∇g rank deficient (a shift δ cannot fix that, γ does)
            return (pos == n_w and neg == n_g and zero == 0), zero + max(0, n_g - neg), solve

        if not _finite(H, jh, z, rhs):
            raise _Stop(Status.NONFINITE, "non-finite KKT system")
        delta, gamma, corrections = 0.0, 0.0, 0
        ok, zero, solve = attempt(delta, gamma)  # Nocedal & Wright Alg. B.1
        if not ok and zero > 0 and n_g > 0:
            gamma = o.gamma_coef * self._mu**o.gamma_exp
            corrections += 1
            ok, zero, solve = attempt(delta, gamma)
        if not ok:
            delta = o.delta_first if self._delta_last == 0.0 else max(1e-20, o.delta_shrink * self._delta_last)
            while True:
                corrections += 1
                ok, zero, solve = attempt(delta, gamma)
                if ok:
                    break
                if zero > 0 and gamma == 0.0 and n_g > 0:
                    gamma = o.gamma_coef * self._mu**o.gamma_exp
                    continue
                delta *= o.delta_growth
                if delta > o.delta_max:
                    raise _Stop(Status.KKT_SINGULAR, "inertia correction (6.41) failed: δ exceeded its limit")
            self._delta_last = delta
        sol = solve()
        if not _finite(sol):
            raise _Stop(Status.KKT_SINGULAR, "KKT solve failed")
        dw, dlam = sol[:n_w], sol[n_w:]
        ds = -r_h - jh @ dw
        dsig = -r_s - z * ds
        whw = float(dw @ (H @ dw) + delta * (dw @ dw) + ds @ (z * ds))
        return _Direction(dw, ds, dlam, dsig, delta, gamma, corrections, whw)

    # ------------------------------------------------------------------------------------------------ Algorithm 3
    def _barrier(self, c: float, s: np.ndarray) -> float:
        """φ_μ of (6.28a); +inf outside s > 0."""
        if s.size and np.min(s) <= 0.0:
            return math.inf
        return c - self._mu * float(np.sum(np.log(s)))

    @staticmethod
    def _violation(val: Values, s: np.ndarray) -> float:
        """‖g̃(z)‖₁ of (6.43)."""
        return float(np.sum(np.abs(val.g)) + np.sum(np.abs(val.h + s)))

    def _line_search(
        self, it: _Iterate, d: _Direction, nu: float
    ) -> tuple[float, float, int, bool, tuple[np.ndarray, np.ndarray, Values] | None, bool]:
        """Algorithm 3: penalty update, Armijo backtracking with SOC. Returns (ν, α_p, l, soc, trial, ok)."""
        o, nlp, p = self.options, self.nlp, self._p
        alpha_max = _fraction_to_boundary(it.s, d.ds, o.tau) if nlp.n_h else 1.0  # (6.42a)
        theta0 = self._violation(it.val, it.s)
        phi_mu0 = self._barrier(it.val.c, it.s)
        # (6.47) with λ̃_{k+1} = λ̃_k + d_d and the ∞-norm (dual of the ℓ1 norm in (6.43))
        lam_next = np.concatenate([it.lam + d.dlam, it.sig + d.dsig])
        lam_norm = float(np.max(np.abs(lam_next), initial=0.0))
        if nu >= 1.1 * (lam_norm + o.nu_bar):
            nu = 0.5 * (nu + lam_norm)
        elif nu < lam_norm + o.nu_bar:
            nu = max(1.5 * nu, lam_norm + o.nu_bar)
        grad_phi_d = float(it.der.grad_c @ d.dw - self._mu * np.sum(d.ds / it.s))
        if theta0 > 0.0:  # Nocedal & Wright (18.36): make d_p a descent direction of φ_ν
            nu_min = (grad_phi_d + 0.5 * max(d.whw, 0.0)) / ((1.0 - 0.1) * theta0)
            if nu < nu_min:
                nu = nu_min + o.nu_bar
        dphi = grad_phi_d - nu * theta0  # (6.45)
        phi0 = phi_mu0 + nu * theta0  # (6.43)

        def trial_at(step_w: np.ndarray, step_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, Values, float]:
            w_t, s_t = it.w + step_w, it.s + step_s
            val_t = nlp.values(w_t, p)
            if not _finite(val_t.c, val_t.g, val_t.h):
                return w_t, s_t, val_t, math.inf
            return w_t, s_t, val_t, self._barrier(val_t.c, s_t) + nu * self._violation(val_t, s_t)

        if alpha_max <= 1e-6 or dphi >= 0.0:  # Algorithm 3 lines 2/5: no line search
            w_t, s_t, val_t, phi_t = trial_at(alpha_max * d.dw, alpha_max * d.ds)
            ok = math.isfinite(phi_t)
            return nu, alpha_max, 0, False, ((w_t, s_t, val_t) if ok else None), ok
        alpha = alpha_max
        last = None
        for l in range(o.max_backtracks + 1):
            w_t, s_t, val_t, phi_t = trial_at(alpha * d.dw, alpha * d.ds)
            if math.isfinite(phi_t):
                last = (w_t, s_t, val_t)
                if phi0 - phi_t >= -o.eta * alpha * dphi:  # (6.44)
                    return nu, alpha, l, False, last, True
                theta_t = self._violation(val_t, s_t)
                if l == 0 and o.soc and theta_t >= theta0:  # Algorithm 3 line 15
                    cur = (w_t, s_t, val_t, phi_t)
                    for _ in range(o.max_soc):
                        soc = self._second_order_correction(it, *cur, trial_at)
                        if soc is None:
                            break
                        if phi0 - soc[3] >= -o.eta * alpha * dphi:  # (6.44) for the corrected step
                            return nu, alpha, l, True, soc[:3], True
                        theta_c = self._violation(soc[2], soc[1])
                        if theta_c > o.kappa_soc * theta_t:
                            break
                        cur, theta_t = soc, theta_c
            alpha *= o.rho
        # Algorithm 3 line 36: the last trial step is taken even though (6.44) failed
        return nu, alpha / o.rho, o.max_backtracks, False, last, False

    def _second_order_correction(self, it, w_t, s_t, val_t, phi_t, trial_at):
        """(6.50): least-norm d_soc with Ã(z_t) d_soc = −g̃(z_t) at the trial point z_t; the corrected step
        z_t − z_k + d_soc is re-cut by (6.42) and kept only if it lowers the merit below that of z_t."""
        o, nlp = self.options, self.nlp
        der_t = nlp.derivatives(w_t, self._p)
        if not _finite(*der_t):
            return None
        n_w, n_h = nlp.n_w, nlp.n_h
        gt = np.concatenate([val_t.g, val_t.h + s_t])
        d_soc = None
        if self._kkt is not None:  # the same normal equations, sparse
            B = self._kkt.constraint_matrix(der_t.jac_g, der_t.jac_h)
            y_s = self._kkt.normal_solve(B, -gt)
            d_soc = None if y_s is None else B.T @ y_s
        if d_soc is None:
            A = _constraint_matrix(der_t)
            try:  # normal equations of the minimum-norm problem, the Schur complement of (6.50)
                y = sla.cho_solve(sla.cho_factor(A @ A.T), -gt)
                d_soc = A.T @ y
            except (np.linalg.LinAlgError, ValueError):
                d_soc = np.linalg.lstsq(A, -gt, rcond=None)[0]
        step = np.concatenate([w_t - it.w, s_t - it.s]) + d_soc
        beta = _fraction_to_boundary(it.s, step[n_w:], o.tau) if n_h else 1.0
        w_c, s_c, val_c, phi_c = trial_at(beta * step[:n_w], beta * step[n_w:])
        if not (math.isfinite(phi_c) and phi_c < phi_t):  # corrected reduction must beat the uncorrected
            return None
        return w_c, s_c, val_c, phi_c

    # ------------------------------------------------------------------------------------------------ BFGS
    @staticmethod
    def _bfgs_update(
        B: np.ndarray, it: _Iterate, w_new: np.ndarray, der_new: Derivatives, lam: np.ndarray, sig: np.ndarray
    ) -> np.ndarray:
        """Damped BFGS (6.54) with r_k of (6.55) and y_k of (6.52)."""
        dw = w_new - it.w
        y = (der_new.grad_c - it.der.grad_c) + (der_new.jac_g - it.der.jac_g).T @ lam
        y = y + (der_new.jac_h - it.der.jac_h).T @ sig
        Bd = B @ dw
        dBd = float(dw @ Bd)
        if dBd <= 1e-16 * max(1.0, float(dw @ dw)) or not _finite(y):
            return B
        dy = float(dw @ y)
        theta = 1.0 if dy >= 0.2 * dBd else 0.8 * dBd / (dBd - dy)  # (6.55)
        r = theta * y + (1.0 - theta) * Bd
        return B - np.outer(Bd, Bd) / dBd + np.outer(r, r) / float(dw @ r)  # (6.54) with y → r

    # ------------------------------------------------------------------------------------------------ result
    def _result(self, w0: np.ndarray, p: np.ndarray, status: Status, message: str, wall: float) -> Result:
        it = self._it
        nlp = self.nlp
        if it is None:  # failed before the first iterate was formed
            nan_h = np.full(nlp.n_h, np.nan)
            return Result(
                w=w0.copy(), lam=np.full(nlp.n_g, np.nan), sigma=nan_h, s=nan_h.copy(), objective=math.nan,
                status=status, message=message, iterations=0, barrier_updates=0, restorations=0,
                restoration_iterations=0, mu=self._mu,
                dual_infeasibility=math.nan, infeasibility=math.nan, complementarity=math.nan,
                max_violation=math.nan, wall_time=wall, log=tuple(self._log),
                linear_solver=self.linear_solver, dense_fallbacks=self._dense_fallbacks,
            )  # fmt: skip
        dual, compl, primal = self._errors(it, 0.0, scaled=False)
        viol = max(np.max(np.abs(it.val.g), initial=0.0), np.max(it.val.h, initial=0.0), 0.0)
        return Result(
            w=it.w.copy(), lam=it.lam.copy(), sigma=it.sig.copy(), s=it.s.copy(), objective=it.val.c,
            status=status, message=message, iterations=self._iters, barrier_updates=self._barrier_updates,
            restorations=self._restorations, restoration_iterations=self._resto_iters,
            mu=self._mu, dual_infeasibility=dual, infeasibility=primal, complementarity=compl,
            max_violation=float(viol), wall_time=wall, log=tuple(self._log),
            linear_solver=self.linear_solver, dense_fallbacks=self._dense_fallbacks,
        )  # fmt: skip
