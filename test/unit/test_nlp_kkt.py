"""Sparse KKT factorization of the IP-SQP solver (msv_nlp.kkt): inertia and solutions against dense linear
algebra on KKT matrices with the structure that breaks an unpivoted LDLᵀ (zero (2, 2) block, Hessian rows of
linear variables), refusal on singular matrices, and the solver giving the dense path's results with it."""

from __future__ import annotations

import casadi as ca
import nlp_problems as P
import numpy as np
import pytest
import scipy.sparse as sp

from msv_nlp import NLP, IPSQPSolver, SolverOptions
from msv_nlp.kkt import SparseKKT


def _pattern(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.nonzero(a)


def _random_kkt(rng: np.random.Generator, n_w: int, n_g: int, n_h: int, linear: int, density: float = 0.3):
    """Blocks of a random sparse KKT system: symmetric indefinite H with ``linear`` zero rows, ∇g, ∇h, z > 0."""
    H = rng.standard_normal((n_w, n_w)) * (rng.random((n_w, n_w)) < density)
    H = H + H.T
    H[:linear, :] = 0.0
    H[:, :linear] = 0.0
    jg = rng.standard_normal((n_g, n_w)) * (rng.random((n_g, n_w)) < density)
    jg[np.arange(n_g), rng.permutation(n_w)[:n_g]] = 1.0 + rng.random(n_g)  # full row rank (generically)
    jh = np.zeros((n_h, n_w))
    jh[np.arange(n_h), rng.integers(0, n_w, n_h)] = rng.choice([-1.0, 1.0], n_h)  # bounds-like rows
    z = rng.uniform(0.1, 10.0, n_h)
    return H, jg, jh, z


def _dense(H, jg, jh, z, delta, gamma):
    n_w, n_g = H.shape[0], jg.shape[0]
    K = np.zeros((n_w + n_g, n_w + n_g))
    K[:n_w, :n_w] = H + jh.T @ (z[:, None] * jh) + delta * np.eye(n_w)
    K[n_w:, :n_w], K[:n_w, n_w:] = jg, jg.T
    K[n_w:, n_w:] = -gamma * np.eye(n_g)
    return K


def test_verified_factorizations_have_the_dense_inertia_and_solution() -> None:
    # an unpivoted LDLᵀ can lose its accuracy even on a well-conditioned K (a tiny pivot, large growth); such
    # factorizations must be refused (the solver then factorizes densely), every accepted one must be right
    verified = total = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        n_w, n_g, n_h = 30, 12, 10
        H, jg, jh, z = _random_kkt(rng, n_w, n_g, n_h, linear=4)
        kkt = SparseKKT(n_w, n_g, _pattern(H), _pattern(jg), _pattern(jh))
        base = kkt.base_values(H, jg, jh, z)
        rhs = rng.standard_normal(n_w + n_g)
        for delta in (0.0, 1e-4, 1.0, 100.0):  # the shifts of the inertia correction (6.41)
            K = _dense(H, jg, jh, z, delta, 0.0)
            fac = kkt.factorize(base, delta, 0.0)
            x, _ = kkt.solve(rhs)
            total += 1
            if not fac.verified or x is None:
                continue
            verified += 1
            assert fac.negative == int(np.sum(np.linalg.eigvalsh(K) < 0.0))
            np.testing.assert_allclose(x, np.linalg.solve(K, rhs), rtol=1e-8, atol=1e-10)
    assert verified >= 0.75 * total, f"only {verified} of {total} factorizations verified"


def test_unpivoted_factorization_alone_breaks_down_on_these_matrices() -> None:
    # the reason for the static regularization: without it CasADi's ldl meets exact zero pivots here
    rng = np.random.default_rng(3)
    H, jg, jh, z = _random_kkt(rng, 30, 12, 10, linear=4)
    K = _dense(H, jg, jh, z, 0.0, 0.0)

    Kd = ca.DM(sp.csc_matrix(K))
    solver = ca.Linsol("plain", "ldl", Kd.sparsity(), {})
    solver.sfact(Kd)
    solver.nfact(Kd)
    x = np.asarray(solver.solve(Kd, ca.DM(np.ones(K.shape[0])))).reshape(-1)
    assert not np.all(np.isfinite(x)) or np.max(np.abs(K @ x - 1.0)) > 1e-6
    kkt = SparseKKT(30, 12, _pattern(H), _pattern(jg), _pattern(jh))
    fac = kkt.factorize(kkt.base_values(H, jg, jh, z), 0.0, 0.0)
    assert fac.verified and fac.negative == int(np.sum(np.linalg.eigvalsh(K) < 0.0))
    np.testing.assert_allclose(kkt.solve(np.ones(K.shape[0]))[0], np.linalg.solve(K, np.ones(K.shape[0])), atol=1e-9)


def test_singular_kkt_matrix_is_not_verified() -> None:
    # ∇g with two equal rows: K(δ, 0) is singular, refinement cannot converge, the solver must go dense
    rng = np.random.default_rng(5)
    H, jg, jh, z = _random_kkt(rng, 20, 6, 5, linear=0)
    jg[1] = jg[0]
    kkt = SparseKKT(20, 6, _pattern(H), _pattern(jg), _pattern(jh))
    fac = kkt.factorize(kkt.base_values(H, jg, jh, z), 10.0, 0.0)
    assert not fac.verified


def test_normal_equations_give_the_least_norm_correction() -> None:
    rng = np.random.default_rng(7)
    H, jg, jh, z = _random_kkt(rng, 25, 8, 6, linear=2)
    kkt = SparseKKT(25, 8, _pattern(H), _pattern(jg), _pattern(jh))
    B = kkt.constraint_matrix(jg, jh)
    dense_B = np.block([[jg, np.zeros((8, 6))], [jh, np.eye(6)]])
    np.testing.assert_array_equal(B.toarray(), dense_B)
    r = rng.standard_normal(14)
    y = kkt.normal_solve(B, r)
    assert y is not None
    np.testing.assert_allclose(B.T @ y, np.linalg.lstsq(dense_B, r, rcond=None)[0], atol=1e-10)


# ------------------------------------------------------------------------------------------- in the solver
def test_sparse_solver_reproduces_the_dense_pendulum_solve() -> None:
    pr = P.pendulum_swing_up(t_f=1.0, u_max=10.0, N=30)
    dense = IPSQPSolver(pr.nlp, SolverOptions(linear_solver="dense")).solve(pr.w0)
    sparse = IPSQPSolver(pr.nlp, SolverOptions(linear_solver="sparse")).solve(pr.w0)
    assert dense.linear_solver == "dense" and sparse.linear_solver == "sparse"
    assert dense.success and sparse.success, sparse.message
    assert abs(sparse.iterations - dense.iterations) <= 1  # solves accurate to 1e-13, not to rounding
    assert sparse.objective == pytest.approx(dense.objective, rel=1e-9)
    np.testing.assert_allclose(sparse.w, dense.w, atol=1e-7)
    assert sum(r.inertia_corrections for r in sparse.log) == sum(r.inertia_corrections for r in dense.log)


def test_auto_selects_sparse_only_for_large_exact_hessian_problems() -> None:
    small = P.hs071()
    assert IPSQPSolver(small.nlp).linear_solver == "dense"
    big = P.pendulum_swing_up(N=100)  # K is 913 × 913
    assert IPSQPSolver(big.nlp).linear_solver == "sparse"
    assert IPSQPSolver(big.nlp, SolverOptions(linear_solver="dense")).linear_solver == "dense"
    with pytest.raises(ValueError, match="linear_solver"):
        SolverOptions(linear_solver="mumps")
    with pytest.raises(ValueError, match="sparse_refine_tol"):
        SolverOptions(sparse_refine_tol=1e-8, sparse_accept_tol=1e-10)
    tuned = IPSQPSolver(big.nlp, SolverOptions(sparse_static_reg=1e-9, sparse_accept_tol=1e-9))
    assert tuned._kkt is not None and tuned._kkt.static_reg == 1e-9 and tuned._kkt.accept_tol == 1e-9


def test_sparse_path_falls_back_to_dense_on_rank_deficient_constraints() -> None:
    # the same constraint twice: every K(δ, 0) is singular; the dense factorization counts the zero
    # eigenvalue and γ of (6.41) regularizes, exactly as on the dense path
    w = ca.SX.sym("w", 2)
    nlp = NLP.from_casadi(w, ca.sumsqr(w), g=ca.vertcat(w[0] + w[1] - 1, 2 * (w[0] + w[1] - 1)))
    res = IPSQPSolver(nlp, SolverOptions(linear_solver="sparse")).solve([3.0, -1.0])
    assert res.success, res.message
    assert res.dense_fallbacks > 0
    assert any(rec.gamma > 0.0 for rec in res.log)
    np.testing.assert_allclose(res.w, [0.5, 0.5], atol=1e-7)


@pytest.mark.parametrize("builder", [P.hs071, P.hs100, P.hs043])
def test_sparse_path_reaches_the_literature_optima(builder) -> None:
    pr = builder()
    res = IPSQPSolver(pr.nlp, SolverOptions(linear_solver="sparse")).solve(pr.w0)
    assert res.success, res.message
    assert res.objective == pytest.approx(pr.f_star, rel=1e-6)


def test_a_refused_sparse_factorization_falls_back_to_dense() -> None:
    # CasADi raising in the sparse factorization must not end the solve: that factorization is redone densely
    pr = P.pendulum_swing_up(t_f=1.0, u_max=10.0, N=10)
    solver = IPSQPSolver(pr.nlp, SolverOptions(linear_solver="sparse"))
    assert solver._kkt is not None

    class Refusing:
        def nfact(self, _m):
            raise RuntimeError("refused")

    solver._kkt._solver = Refusing()
    res = solver.solve(pr.w0)
    dense = IPSQPSolver(pr.nlp, SolverOptions(linear_solver="dense")).solve(pr.w0)
    assert res.success, res.message
    assert res.dense_fallbacks >= res.iterations
    assert res.objective == pytest.approx(dense.objective, rel=1e-12)
