"""Interior-point SQP solver (msv_nlp, thesis Sec. 6.2.2): literature optima, independent KKT checks,
agreement with IPOPT, and each safeguard of Algorithms 1-3 exercised.

Literature values: Hock & Schittkowski, "Test Examples for Nonlinear Programming Codes", LNEMS 187 (1981).
"""

from __future__ import annotations

import casadi as ca
import nlp_problems as P
import numpy as np
import pytest

from msv_nlp import NLP, HessianMode, IpoptReference, IPSQPSolver, SolverOptions, Status


# ------------------------------------------------------------------------------------------- literature optima
def test_hs71_optimum_and_solution() -> None:
    pr = P.hs071()
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    assert res.status is Status.SUCCESS, res.message
    assert res.objective == pytest.approx(17.0140173, abs=1e-6)  # HS71 f*
    np.testing.assert_allclose(res.w, [1.0, 4.7429994, 3.8211503, 1.3794082], atol=1e-6)
    assert len(res.log) == res.iterations > 0


@pytest.mark.parametrize("builder", [P.hs006, P.hs007, P.hs035, P.hs039, P.hs040, P.hs043, P.hs100])
def test_hock_schittkowski_optima(builder) -> None:
    pr = builder()
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    assert res.status is Status.SUCCESS, res.message
    assert res.objective == pytest.approx(pr.f_star, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(res.w, pr.w_star, atol=2e-5)
    assert res.max_violation <= 1e-8


# ------------------------------------------------------------------------------------------- independent KKT
def _hs71_numpy(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """HS71 written again in plain numpy (not CasADi): f, g (1), h (9) with h <= 0."""
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]
    g = np.array([x @ x - 40.0])
    h = np.concatenate([[25.0 - np.prod(x)], 1.0 - x, x - 5.0])
    return f, g, h


def _fd_jacobian(fun, x: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """Central finite differences, independent of CasADi's derivatives."""
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = step
        cols.append((np.atleast_1d(fun(x + e)) - np.atleast_1d(fun(x - e))) / (2 * step))
    return np.stack(cols, axis=1)


def test_kkt_conditions_hold_at_returned_point_hs71() -> None:
    pr = P.hs071()
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    x, lam, sig = res.w, res.lam, res.sigma
    f, g, h = _hs71_numpy(x)
    grad_f = _fd_jacobian(lambda z: _hs71_numpy(z)[0], x).ravel()
    jac_g = _fd_jacobian(lambda z: _hs71_numpy(z)[1], x)
    jac_h = _fd_jacobian(lambda z: _hs71_numpy(z)[2], x)
    stationarity = grad_f + jac_g.T @ lam + jac_h.T @ sig  # (6.26a)
    assert np.max(np.abs(stationarity)) < 1e-5
    assert np.all(sig >= 0.0)  # (6.26c)
    assert np.max(np.abs(sig * h)) < 1e-7  # (6.26b), per constraint
    assert abs(g[0]) < 1e-8 and np.max(h) < 1e-8  # (6.26d)
    assert f == pytest.approx(res.objective, abs=1e-12)
    # active set of HS71 at w*: the product constraint and x1 >= 1
    assert sig[0] > 1e-3 and sig[1] > 1e-3 and np.all(sig[2:] < 1e-6)


# ------------------------------------------------------------------------------------------- vs IPOPT
@pytest.mark.parametrize("builder", [P.hs043, P.hs100, lambda: P.hanging_chain(5, with_floor=False)])
def test_agrees_with_ipopt(builder) -> None:
    pr = builder()
    res = IPSQPSolver(pr.nlp).solve(pr.w0, pr.p)
    ref = IpoptReference(pr.nlp).solve(pr.w0, pr.p)
    assert res.success and ref.success
    assert res.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-8)
    np.testing.assert_allclose(res.w, ref.w, atol=1e-5)
    np.testing.assert_allclose(res.lam, ref.lam, rtol=1e-4, atol=1e-5)


def test_pendulum_swing_up_small_grid_agrees_with_ipopt() -> None:
    pr = P.pendulum_swing_up(t_f=1.0, u_max=10.0, N=20)
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    ref = IpoptReference(pr.nlp).solve(pr.w0)
    assert res.success and ref.success, res.message
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)
    X, U = P.pendulum_trajectories(pr, res.w)
    np.testing.assert_allclose(X[-1], [-1.0, 0.0, np.pi, 0.0], atol=1e-8)  # x_f of (A.8)
    assert np.max(np.abs(U)) <= 10.0 + 1e-8
    defects = res.lam[pr.info["defect_slice"]].reshape(pr.info["N"], 4)
    assert np.all(np.isfinite(defects)) and np.max(np.abs(defects)) > 0.0


def test_parametric_allocation_repeated_solves_match_ipopt() -> None:
    base = P.cybership_allocation(nonlinear=True)
    solver, ref = IPSQPSolver(base.nlp), IpoptReference(base.nlp)
    for p in P.allocation_cases(3, seed=11):
        pr = P.allocation_instance(base, p)
        assert pr.nlp is base.nlp  # built once, solved with new parameters
        res, r_ip = solver.solve(pr.w0, pr.p), ref.solve(pr.w0, pr.p)
        assert res.success, res.message
        assert res.objective == pytest.approx(r_ip.objective, rel=1e-6)
        np.testing.assert_allclose(res.w[:5], r_ip.w[:5], atol=1e-5)


def test_parameters_enter_the_solution() -> None:
    w, p = ca.SX.sym("w", 2), ca.SX.sym("p", 2)
    nlp = NLP.from_casadi(w, ca.sumsqr(w - p), h=w[0] - 1.0, p=p)  # min |w − p|² s.t. w0 <= 1
    solver = IPSQPSolver(nlp)
    for pv, expected in (([0.5, 2.0], [0.5, 2.0]), ([3.0, -1.0], [1.0, -1.0])):
        res = solver.solve(np.zeros(2), pv)
        assert res.success
        np.testing.assert_allclose(res.w, expected, atol=1e-7)


# ------------------------------------------------------------------------------------------- safeguards
def test_inertia_correction_on_nonconvex_problem() -> None:
    # min x⁴ − 2x² + y² from x = 0.1: ∇²c = diag(12x² − 4, 2) is indefinite, δ of (6.41) is needed
    w = ca.SX.sym("w", 2)
    nlp = NLP.from_casadi(w, w[0] ** 4 - 2 * w[0] ** 2 + w[1] ** 2)
    res = IPSQPSolver(nlp).solve([0.1, 0.3])
    assert res.success
    assert res.log[0].inertia_corrections > 0 and res.log[0].delta > 0.0
    assert res.objective == pytest.approx(-1.0, abs=1e-10)
    assert abs(res.w[0]) == pytest.approx(1.0, abs=1e-6)


def test_rank_deficient_constraints_use_gamma_regularization() -> None:
    # the same constraint twice: ∇g has rank 1, the KKT matrix is singular without γ of (6.41)
    w = ca.SX.sym("w", 2)
    nlp = NLP.from_casadi(w, ca.sumsqr(w), g=ca.vertcat(w[0] + w[1] - 1, 2 * (w[0] + w[1] - 1)))
    res = IPSQPSolver(nlp).solve([3.0, -1.0])
    assert res.success, res.message
    assert any(rec.gamma > 0.0 for rec in res.log)
    np.testing.assert_allclose(res.w, [0.5, 0.5], atol=1e-7)


def test_second_order_correction_is_taken_on_maratos_example() -> None:
    # Nocedal & Wright (2006) Example 15.4: min 2(x1² + x2² − 1) − x1 s.t. x1² + x2² = 1; x* = (1, 0)
    w = ca.SX.sym("w", 2)
    circle = w[0] ** 2 + w[1] ** 2 - 1
    nlp = NLP.from_casadi(w, 2 * circle - w[0], g=circle)
    theta = 0.3
    res = IPSQPSolver(nlp).solve([np.cos(theta), np.sin(theta)])
    assert res.success
    assert any(rec.soc for rec in res.log)
    np.testing.assert_allclose(res.w, [1.0, 0.0], atol=1e-7)
    off = IPSQPSolver(nlp, SolverOptions(soc=False)).solve([np.cos(theta), np.sin(theta)])
    assert not any(rec.soc for rec in off.log)
    assert off.iterations > res.iterations  # without SOC the Maratos effect costs iterations


def test_infeasible_problem_ends_with_clear_status() -> None:
    w = ca.SX.sym("w")
    nlp = NLP.from_casadi(w, w, h=ca.vertcat(w + 1.0, 1.0 - w))  # w <= −1 and w >= 1
    res = IPSQPSolver(nlp).solve([0.3])
    assert res.status is Status.INFEASIBLE
    assert "infeasible" in res.message
    assert not res.success and np.all(np.isfinite(res.w)) and res.max_violation > 0.5


def test_nonfinite_initial_point_returns_status() -> None:
    w = ca.SX.sym("w")
    nlp = NLP.from_casadi(w, ca.log(w) + w**2)
    res = IPSQPSolver(nlp).solve([-1.0])
    assert res.status is Status.NONFINITE
    assert "initial point" in res.message
    np.testing.assert_array_equal(res.w, [-1.0])
    nan_start = IPSQPSolver(nlp).solve([np.nan])
    assert nan_start.status is Status.NONFINITE


def test_nonfinite_trial_points_are_backtracked() -> None:
    # min w − 2√w: the Newton step from w = 4 lands at w < 0 where √w is NaN; backtracking recovers
    w = ca.SX.sym("w")
    nlp = NLP.from_casadi(w, w - 2 * ca.sqrt(w))
    res = IPSQPSolver(nlp).solve([4.0])
    assert res.success
    assert res.log[0].backtracks > 0
    assert res.w[0] == pytest.approx(1.0, abs=1e-8)


def test_iteration_limit_returns_complete_result() -> None:
    pr = P.hs071()
    res = IPSQPSolver(pr.nlp, SolverOptions(max_iter=2)).solve(pr.w0)
    assert res.status is Status.MAX_ITER and "iteration limit" in res.message
    assert res.iterations == 2 and len(res.log) == 2
    assert np.all(np.isfinite(res.w)) and res.lam.shape == (1,) and res.sigma.shape == (9,)


@pytest.mark.parametrize("builder", [P.hs071, P.hs043, P.hs035])
def test_damped_bfgs_converges(builder) -> None:
    pr = builder()
    res = IPSQPSolver(pr.nlp, SolverOptions(hessian=HessianMode.BFGS, max_iter=200)).solve(pr.w0)
    assert res.success, res.message
    assert res.objective == pytest.approx(pr.f_star, rel=1e-6, abs=1e-7)


def test_bfgs_with_user_initial_matrix() -> None:
    pr = P.hs035()
    opts = SolverOptions(hessian=HessianMode.BFGS, bfgs_init=np.eye(3) * 4.0)
    res = IPSQPSolver(pr.nlp, opts).solve(pr.w0)
    assert res.success
    assert res.objective == pytest.approx(1.0 / 9.0, rel=1e-6)
    with pytest.raises(ValueError, match="bfgs_init must have shape"):
        IPSQPSolver(pr.nlp, SolverOptions(hessian=HessianMode.BFGS, bfgs_init=np.eye(2)))


def test_barrier_parameter_decreases_per_6_29_6_30() -> None:
    pr = P.hs071()
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    mus = [rec.mu for rec in res.log]
    assert mus[0] == pytest.approx(SolverOptions().mu0)  # Algorithm 1 starts at the configured mu_0
    o = SolverOptions()
    mu_min = min(o.tol_opt, o.tol_con) / 10.0  # the last decrease may be cut at this floor
    ratios = {round(a / b) for a, b in zip(mus[:-1], mus[1:], strict=True) if a != b and b > mu_min * (1 + 1e-9)}
    assert ratios <= {5, 100}  # (6.29) μ/100 or (6.30) μ/5
    assert res.barrier_updates >= 4


# ------------------------------------------------------------------------------------------- input errors
def test_malformed_input_raises() -> None:
    pr = P.hs071()
    solver = IPSQPSolver(pr.nlp)
    with pytest.raises(ValueError, match="w must have 4 entries"):
        solver.solve(np.zeros(3))
    with pytest.raises(ValueError, match="p must have 0 entries"):
        solver.solve(pr.w0, p=[1.0])
    with pytest.raises(ValueError, match="tau must lie"):
        SolverOptions(tau=1.0)
    w, q = ca.SX.sym("w"), ca.SX.sym("q")
    with pytest.raises(ValueError, match="other than w and p"):
        NLP.from_casadi(w, w * q)
    with pytest.raises(ValueError, match="must be scalar"):
        NLP.from_casadi(w, ca.vertcat(w, w))


def test_restoration_recovers_chain_started_below_the_floor() -> None:
    # (A.1)-(A.4), n_s = 5: the start violates floor and lengths; the interior-point step stalls, the
    # restoration phase recovers feasibility and the solve reaches IPOPT's optimum
    pr = P.hanging_chain(5)
    res = IPSQPSolver(pr.nlp).solve(pr.w0)
    ref = IpoptReference(pr.nlp).solve(pr.w0)
    assert res.success, res.message
    assert res.restorations >= 1 and res.restoration_iterations > 0
    assert any(rec.restoration_iterations > 0 for rec in res.log)
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)
    plain = IPSQPSolver(pr.nlp, SolverOptions(restoration=False)).solve(pr.w0)
    assert plain.restorations == 0


def test_infeasible_equality_ends_with_clear_status() -> None:
    w = ca.SX.sym("w")
    nlp = NLP.from_casadi(w, w**2, g=w**2 + 1.0)  # w² = −1 has no real solution
    res = IPSQPSolver(nlp).solve([0.5])
    assert res.status is Status.INFEASIBLE
    assert "infeasible" in res.message


def test_inertia_correction_limit_ends_with_kkt_singular() -> None:
    # the same nonconvex problem needs δ ≈ 4; with δ_max = 1e-3 the correction (6.41) cannot succeed
    w = ca.SX.sym("w", 2)
    nlp = NLP.from_casadi(w, w[0] ** 4 - 2 * w[0] ** 2 + w[1] ** 2)
    res = IPSQPSolver(nlp, SolverOptions(delta_max=1e-3)).solve([0.1, 0.3])
    assert res.status is Status.KKT_SINGULAR
    assert "inertia correction" in res.message
    np.testing.assert_allclose(res.w, [0.1, 0.3])  # the last accepted iterate, complete result
    assert res.iterations == 0 and np.isfinite(res.objective)


def test_warm_start_from_previous_result_saves_iterations() -> None:
    base = P.cybership_allocation(nonlinear=True)
    solver = IPSQPSolver(base.nlp)
    p = P.allocation_cases(1, seed=5)[0]
    first = solver.solve(P.allocation_instance(base, p).w0, p)
    p_next = p.copy()
    p_next[6:9] += np.array([0.02, -0.01, 0.01])  # the next τ*
    cold = solver.solve(P.allocation_instance(base, p_next).w0, p_next)
    warm = solver.solve(first.w, p_next, lam0=first.lam, sigma0=first.sigma)
    assert first.success and cold.success and warm.success
    assert warm.iterations < cold.iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-8)
    with pytest.raises(ValueError, match="lam0 must have 3 entries"):
        solver.solve(first.w, p_next, lam0=np.zeros(2))


def test_from_functions_matches_from_casadi() -> None:
    x = ca.MX.sym("x", 4)
    f = ca.Function("f", [x], [x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]])
    g = ca.Function("g", [x], [ca.sumsqr(x) - 40])
    h = ca.Function("h", [x], [ca.vertcat(25 - x[0] * x[1] * x[2] * x[3], 1 - x, x - 5)])
    nlp = NLP.from_functions(4, f, g, h, name="hs071_fun")
    res = IPSQPSolver(nlp).solve([1.0, 5.0, 5.0, 1.0])
    ref = IPSQPSolver(P.hs071().nlp).solve([1.0, 5.0, 5.0, 1.0])
    assert res.success and res.iterations == ref.iterations
    np.testing.assert_allclose(res.w, ref.w, atol=1e-10)
