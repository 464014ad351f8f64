"""msv_allocation core: QP (6.24) on the linearization (6.20)-(6.22), its guard and nonlinear fallback, baseline."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from msv_allocation.config import DEG, AllocationConfig, FallbackSolver, validate
from msv_allocation.core import (
    AllocationInputError,
    Allocator,
    FallbackReason,
    PseudoInverseAllocator,
    Solver,
    Status,
)
from msv_allocation.qp import LinearizedQP
from msv_model.cybership2 import CyberShip2

MODEL = CyberShip2()
X0 = np.zeros(6)  # at rest (DP)
R_SCALE = 0.5 * (MODEL.u_max - MODEL.u_min)


@pytest.fixture(scope="module")
def qp_only() -> Allocator:
    return Allocator(MODEL, AllocationConfig(fallback_enabled=False))


def _random_demands(rng: np.random.Generator, n: int) -> np.ndarray:
    """Slowly varying DP-like demands (random walk) with occasional jumps beyond capacity."""
    tau = np.zeros((n, 3))
    cur = np.array([1.0, -0.2, 0.0])
    for k in range(n):
        cur = cur + rng.normal(0.0, [0.02, 0.01, 0.005])
        if rng.random() < 0.02:
            cur = rng.uniform([-6, -3, -2], [10, 3, 2])
        tau[k] = cur
    return tau


def test_tab92_defaults():
    cfg = AllocationConfig()
    assert cfg.W_tau == (1.0, 10.0, 10.0)  # Tab. 9.2 W_tau
    assert cfg.W_u == (1.0, 4.0, 1.0, 4.0, 2.0)  # Tab. 9.2 W_u
    assert cfg.gamma == 1e4  # Tab. 9.2 gamma
    np.testing.assert_allclose(cfg.u0, [15, 0.1 * np.pi / 180, 15, 0.1 * np.pi / 180, -10])  # Tab. 9.2 u_0
    a = Allocator(MODEL, cfg)
    u_prev = np.array([12.0, 0.1, -3.0, -0.2, 40.0])
    np.testing.assert_array_equal(a.u_ref(u_prev), [12.0, 0.0, -3.0, 0.0, 40.0])  # Tab. 9.2 u_ref,k


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="W_u: weights must be finite and > 0"):
        validate(AllocationConfig(W_u=(1.0, -4.0, 1.0, 4.0, 2.0)))
    with pytest.raises(ValueError, match="W_tau: expected 3 values"):
        validate(AllocationConfig(W_tau=(1.0, 10.0)))
    with pytest.raises(ValueError, match="dt: must be finite and > 0"):
        Allocator(MODEL, AllocationConfig(dt=0.0))


def test_solution_respects_bounds_and_rate_limits():
    rng = np.random.default_rng(7)
    a = Allocator(MODEL, AllocationConfig(fallback_enabled=False))
    u_prev = a.u_prev.copy()
    step = a.config.dt * MODEL.u_rate_max
    for tau in _random_demands(rng, 300):
        x = np.r_[0.0, 0.0, 0.0, rng.uniform(-0.2, 0.4), rng.normal(0, 0.05), rng.normal(0, 0.05)]
        res = a.allocate(tau, x)
        assert res.status is not Status.HELD
        assert np.all(res.u >= MODEL.u_min) and np.all(res.u <= MODEL.u_max)  # (6.24c)
        assert np.all(np.abs(res.u - u_prev) <= step * (1 + 1e-12))  # (6.24d)
        np.testing.assert_allclose(res.tau, MODEL.propulsion(x, res.u), atol=1e-12)  # realized g(x, u*)
        u_prev = res.u


def test_feasible_demand_is_realized(qp_only):
    """A demand reachable within the rate limits is realized by g(x, u*); held, it converges to exact."""
    rng = np.random.default_rng(3)
    x = np.r_[0, 0, 0, 0.1, 0, 0]
    for _ in range(5):
        qp_only.reset()
        u_target = qp_only.u_prev + rng.uniform(-0.5, 0.5, 5) * qp_only.rate_step
        tau_star = MODEL.propulsion(x, u_target)
        g0 = MODEL.propulsion(x, qp_only.u_prev)
        res = qp_only.allocate(tau_star, x)
        # one step: what is left is the γ-weighted trade-off of (6.24a), a small fraction of the change
        assert np.linalg.norm(res.slack) < 0.05 * np.linalg.norm(tau_star - g0)
        for _ in range(100):
            res = qp_only.allocate(tau_star, x)
        assert res.status is Status.OK
        np.testing.assert_allclose(res.tau, tau_star, atol=1e-5)


def test_qp_matches_bounded_least_squares():
    """OSQP's u* of (6.24) equals the exact solution of the same QP, s eliminated (s = v* − B u):
    min ½‖u − u_ref‖²_Wu + γ/2‖v* − B u‖²_Wτ, lb <= u <= ub, by scipy's BVLS."""
    rng = np.random.default_rng(11)
    cfg = AllocationConfig()
    W_u, W_tau = np.array(cfg.W_u), np.array(cfg.W_tau)
    qp = LinearizedQP(W_u, W_tau, cfg.gamma, R_SCALE)
    active = 0
    for _ in range(20):
        u_prev = rng.uniform(MODEL.u_min, MODEL.u_max) * 0.8
        x = np.r_[0, 0, 0, rng.uniform(0, 0.3), 0, 0]
        B = np.nan_to_num(MODEL.propulsion_jacobian(x, u_prev))  # NaN where √ of (5.70) is at 0; limit 0
        step = cfg.dt * MODEL.u_rate_max * rng.uniform(1, 20)
        lb, ub = np.maximum(MODEL.u_min, u_prev - step), np.minimum(MODEL.u_max, u_prev + step)
        u_ref = np.where(cfg.ref_tracks_previous, u_prev, 0.0)
        v_star = B @ u_prev + rng.normal(0, [1.0, 0.5, 0.3])
        sol = qp.solve(B, v_star, lb, ub, u_ref)
        assert sol.solved
        A = np.vstack([np.diag(np.sqrt(W_u)), np.sqrt(cfg.gamma * W_tau)[:, None] * B])
        b = np.r_[np.sqrt(W_u) * u_ref, np.sqrt(cfg.gamma * W_tau) * v_star]
        ref = lsq_linear(A, b, bounds=(lb, ub), method="bvls", tol=1e-14)
        scale = ub - lb
        np.testing.assert_allclose(sol.u / scale, ref.x / scale, atol=1e-5)
        np.testing.assert_allclose(sol.s, v_star - B @ ref.x, rtol=1e-5, atol=1e-6)
        active += int(np.any(np.isclose(ref.x, lb) | np.isclose(ref.x, ub)))
    assert active >= 5  # the comparison covered active bounds, not only interior solutions


def test_rudders_kept_near_zero_by_W_u():
    """Fig. 9.3: with W_u = diag(1, 4, 1, 4, 2) the rudders return to ≈ 0 in station keeping and the sway force
    comes from the bow thruster (ω_tt < 0 for Y < 0); a small rudder weight leaves them deflected."""
    tau = np.array([0.05, -0.3, -0.05])  # wind from the west pushing to starboard, counteracted (Sec. 9.2)
    tails = {}
    for w_rudder in (4.0, 0.04):
        cfg = AllocationConfig(W_u=(1.0, w_rudder, 1.0, w_rudder, 2.0), fallback_enabled=False)
        a = Allocator(MODEL, cfg)
        deltas = np.empty((2000, 2))
        for k in range(2000):  # 20 s at 100 Hz
            res = a.allocate(tau, X0)
            deltas[k] = res.u[[1, 3]]
        assert res.status is Status.OK
        np.testing.assert_allclose(res.tau, tau, atol=1e-4)
        tails[w_rudder] = np.abs(deltas[-200:]).max()
        if w_rudder == 4.0:
            assert res.u[4] < -30.0  # bow thruster carries the sway force
    assert tails[4.0] < 1.5 * DEG
    assert tails[0.04] > 5 * tails[4.0]


def test_demand_beyond_capacity_saturates_with_slack(qp_only):
    qp_only.reset()
    tau = np.array([20.0, 10.0, 5.0])  # X alone: 2 T|n|n ω⁺² ≈ 7.9 N at most
    for _ in range(400):
        res = qp_only.allocate(tau, X0)
    assert res.status is Status.SATURATED
    assert np.linalg.norm(res.slack) > 5.0
    np.testing.assert_allclose(res.slack, tau - res.tau)
    assert np.isclose(res.u[0], MODEL.u_max[0]) and np.isclose(res.u[4], MODEL.u_max[4])
    assert np.all(res.u <= MODEL.u_max) and np.all(res.u >= MODEL.u_min)


def test_fallback_at_stationary_point_omega_zero():
    """All shafts at ω = 0 with zero surge: every column of B is zero (|ω|ω) or vanishing (the rudders see no
    slipstream, (5.70)), so the linear QP never moves and stays saturated forever; the nonlinear allocation
    starts the actuators."""
    cfg = AllocationConfig(dt=0.1, u0=(0.0, 0.0, 0.0, 0.0, 0.0))
    tau = np.array([0.5, -0.5, 0.1])
    stuck = Allocator(MODEL, dataclasses.replace(cfg, fallback_enabled=False))
    for _ in range(30):
        res_lin = stuck.allocate(tau, X0)
    np.testing.assert_allclose(res_lin.u, 0.0, atol=1e-6)
    assert res_lin.status is Status.SATURATED
    assert FallbackReason.STATIONARY in res_lin.fallback_reason and not res_lin.fallback_used
    assert res_lin.nonfinite_jacobian == 0  # the model's Jacobian is finite where the slipstream root is clipped

    a = Allocator(MODEL, cfg)
    u_ref = a.u_ref(a.u_prev)
    first = a.allocate(tau, X0)
    assert first.fallback_used and first.solver is Solver.IPOPT
    assert FallbackReason.STATIONARY in first.fallback_reason
    assert a.true_cost(X0, first.u, tau, u_ref) < a.true_cost(X0, np.zeros(5), tau, u_ref)
    assert first.u[0] > 0 and first.u[2] > 0 and first.u[4] < 0  # surge ahead, sway to port by the bow thruster
    for _ in range(60):
        res = a.allocate(tau, X0)
    assert res.status is Status.OK
    np.testing.assert_allclose(res.tau, tau, atol=1e-3)


def test_nonfinite_jacobian_entries_are_replaced_by_their_limit_zero():
    """A thrust map whose derivative is 0 · ∞ at a point (a √ at 0, as (5.70) has unclipped): B's NaN entries
    are counted and taken as 0, the limit; the QP still allocates, within the box, what the other actuators
    can give."""
    import casadi as ca

    class RootAtZero(CyberShip2):
        def propulsion_ca(self, x, u):
            return super().propulsion_ca(x, u) + ca.sqrt(ca.fabs(u[4])) * ca.DM([0.0, 1e-3, 1e-3])

    model = RootAtZero()
    cfg = AllocationConfig(dt=0.1, u0=(10.0, 0.0, 10.0, 0.0, 0.0), fallback_enabled=False)
    a = Allocator(model, cfg)
    tau = model.propulsion(X0, np.array(cfg.u0)) + np.array([0.05, 0.0, 0.0])
    B_raw = np.asarray(ca.Function("J", [u := ca.SX.sym("u", 5)], [ca.jacobian(model.propulsion_ca(X0, u), u)])(cfg.u0))
    assert np.isnan(B_raw).sum() == 2
    res = a.allocate(tau, X0)
    assert res.nonfinite_jacobian == 2 and res.solver is Solver.QP and res.status is Status.OK
    lb, ub = Allocator(model, cfg).box(np.array(cfg.u0))
    assert np.all(res.u >= lb) and np.all(res.u <= ub) and np.isfinite(res.tau).all()
    np.testing.assert_allclose(res.tau, tau, atol=1e-3)


def test_nlp_deadline_stops_trying_starting_points():
    """At the ω = 0 stationary point the fallback has two starting points (the nudged one first, then the QP
    step, from which IPOPT cannot leave the stationary point). With a deadline that has passed after the first
    solve, the second is not tried and the result says so; the first solve still answers (it is bounded by
    nlp_max_cpu_time, not by the deadline) and starts the actuators as the unbounded fallback does."""
    cfg = AllocationConfig(dt=0.1, u0=(0.0, 0.0, 0.0, 0.0, 0.0), nlp_all_starts=True)
    tau = np.array([0.5, -0.5, 0.1])
    a = Allocator(MODEL, cfg)
    stationary = a._pre(X0, np.zeros(5), tau)[7]
    assert stationary.tolist() == [1, 1, 1, 1, 1]  # from rest at ω = 0: |ω|ω is flat, the rudders have no inflow
    nudged = a._nudge_stationary(X0, tau, np.zeros(5), stationary, *a.box(a.u_prev), a.u_ref(a.u_prev))
    assert len(a._starts(X0, np.zeros(5), nudged, *a.box(a.u_prev))) == 2
    unbounded = a.allocate(tau, X0)
    assert unbounded.fallback_used and "not tried" not in unbounded.message
    tight = Allocator(MODEL, dataclasses.replace(cfg, nlp_deadline=1e-9)).allocate(tau, X0)
    assert tight.fallback_used and tight.solver is Solver.IPOPT
    assert "1 of 2 starting points not tried" in tight.message
    assert np.all(tight.u <= MODEL.u_max) and np.all(tight.u >= MODEL.u_min)
    assert tight.u[0] > 0 and tight.u[2] > 0 and tight.u[4] < 0
    with pytest.raises(ValueError, match="nlp_deadline"):
        validate(dataclasses.replace(cfg, nlp_deadline=-1.0))


def test_later_starting_points_only_after_a_failed_solve(monkeypatch):
    """By default the fallback stops at the first starting point it solves (the nudged one at ω = 0); with
    nlp_all_starts it solves from both and keeps the better; a failed first solve goes on to the next start."""
    from msv_allocation import nonlinear

    cfg = AllocationConfig(dt=0.1, u0=(0.0, 0.0, 0.0, 0.0, 0.0))
    tau = np.array([0.5, -0.5, 0.1])
    solve = nonlinear.NonlinearAllocation.solve
    calls: list[bool] = []

    def counted(self, *args):
        sol = solve(self, *args)
        calls.append(sol.success)
        return sol

    monkeypatch.setattr(nonlinear.NonlinearAllocation, "solve", counted)
    first = Allocator(MODEL, cfg).allocate(tau, X0)
    assert first.fallback_used and first.solver is Solver.IPOPT and calls == [True]
    calls.clear()
    both = Allocator(MODEL, dataclasses.replace(cfg, nlp_all_starts=True)).allocate(tau, X0)
    assert calls == [True, True]
    np.testing.assert_allclose(both.u, first.u, atol=1e-6)  # here the second start ends where the first did

    def failing_first(self, *args):
        sol = solve(self, *args)
        calls.append(sol.success)
        return dataclasses.replace(sol, success=False, cost=float("inf")) if len(calls) == 1 else sol

    calls.clear()
    monkeypatch.setattr(nonlinear.NonlinearAllocation, "solve", failing_first)
    retried = Allocator(MODEL, cfg).allocate(tau, X0)
    assert len(calls) == 2  # the second start was solved (from the QP step it cannot beat the QP here)
    assert retried.solver in (Solver.QP, Solver.IPOPT) and np.isfinite(retried.u).all()


def test_fallback_non_monotonic_rudder_lift():
    """Rudder lift (5.71) L_δ δ − L_|δ|δ |δ| δ peaks at δ = L_δ / (2 L_|δ|δ) ≈ 31.5° < 35°: linearized at δ = 0.5 rad
    the QP turns the rudders to the bound, where the true lift is lower (Härkegård, Sec. 7.2.3). The nonlinear
    fallback stops at the peak and realizes more of the demand."""
    p = MODEL.params.propeller_rudder
    delta_peak = p.L_delta_pos / (2 * p.L_absdelta_delta_pos)
    cfg = AllocationConfig(dt=1.0, u0=(20.0, 0.5, 20.0, 0.5, 10.0))
    g0 = MODEL.propulsion(X0, np.array(cfg.u0))
    tau = g0 + np.array([0.0, 0.5, 0.0])
    lin = Allocator(MODEL, dataclasses.replace(cfg, fallback_enabled=False)).allocate(tau, X0)
    assert np.allclose(lin.u[[1, 3]], MODEL.u_max[1])  # linear step: rudders to the bound
    assert FallbackReason.NON_MONOTONIC in lin.fallback_reason
    assert lin.linearization_error > cfg.linearization_tol
    a = Allocator(MODEL, cfg)
    u_ref = a.u_ref(a.u_prev)
    res = a.allocate(tau, X0)
    assert res.fallback_used and res.solver is Solver.IPOPT
    np.testing.assert_allclose(res.u[[1, 3]], delta_peak, atol=5e-3)
    assert a.true_cost(X0, res.u, tau, u_ref) < 0.9 * a.true_cost(X0, lin.u, tau, u_ref)
    w = np.array(cfg.W_tau)
    assert res.slack @ (w * res.slack) < lin.slack @ (w * lin.slack)


def test_fallback_with_ipsqp_agrees_with_ipopt():
    pytest.importorskip("msv_nlp")
    cfg = AllocationConfig(dt=0.1, u0=(0.0, 0.0, 0.0, 0.0, 0.0))
    tau = np.array([0.5, -0.5, 0.1])
    ipopt = Allocator(MODEL, cfg).allocate(tau, X0)
    sqp_alloc = Allocator(MODEL, dataclasses.replace(cfg, fallback_solver=FallbackSolver.IPSQP))
    sqp = sqp_alloc.allocate(tau, X0)
    assert sqp.fallback_used and sqp.solver is Solver.IPSQP
    u_ref = np.zeros(5)
    c_ipopt = sqp_alloc.true_cost(X0, ipopt.u, tau, u_ref)
    c_sqp = sqp_alloc.true_cost(X0, sqp.u, tau, u_ref)
    assert c_sqp == pytest.approx(c_ipopt, rel=1e-6)
    np.testing.assert_allclose(sqp.u, ipopt.u, atol=1e-4)


def test_qp_failure_holds_last_command_or_falls_back():
    cfg = AllocationConfig(osqp_max_iter=1, osqp_eps_abs=1e-12, osqp_eps_rel=1e-12)
    tau = np.array([1.0, -0.3, 0.1])
    held = Allocator(MODEL, dataclasses.replace(cfg, fallback_enabled=False))
    u_prev = held.u_prev.copy()
    res = held.allocate(tau, X0)
    assert res.status is Status.HELD and res.solver is Solver.NONE
    assert FallbackReason.QP_FAILED in res.fallback_reason
    np.testing.assert_array_equal(res.u, u_prev)
    np.testing.assert_array_equal(held.u_prev, u_prev)
    rescued = Allocator(MODEL, cfg).allocate(tau, X0)
    assert rescued.status is not Status.HELD and rescued.solver is Solver.IPOPT


@pytest.mark.parametrize(
    ("tau", "x", "match"),
    [
        (np.array([np.nan, 0.0, 0.0]), X0, "tau_star: non-finite"),
        (np.array([0.0, np.inf, 0.0]), X0, "tau_star: non-finite"),
        (np.zeros(3), np.r_[0, 0, 0, np.nan, 0, 0], "x: non-finite"),
        (np.zeros(2), X0, r"tau_star: expected shape \(3,\)"),
    ],
)
def test_bad_input_rejected_state_unchanged(qp_only, tau, x, match):
    qp_only.reset()
    u_prev = qp_only.u_prev.copy()
    with pytest.raises(AllocationInputError, match=match):
        qp_only.allocate(tau, x)
    np.testing.assert_array_equal(qp_only.u_prev, u_prev)
    assert qp_only.allocate(np.array([1.6, 0.0, 0.0]), X0).status is not Status.HELD  # still works


def test_pseudo_inverse_baseline():
    """Interior: u_pi is the minimum-‖u − u_ref‖_Wu solution of B u = v* (KKT system). Saturated: clipping
    makes it box-feasible but the QP's linearized cost (6.24a) is never higher (the QP is optimal over the box)."""
    cfg = AllocationConfig(dt=1.0)
    pi = PseudoInverseAllocator(MODEL, cfg)
    x = np.r_[0, 0, 0, 0.1, 0, 0]
    u_prev = pi.u_prev.copy()
    g0, B, _ = pi.linearize(x, u_prev)
    u_ref = pi.u_ref(u_prev)
    tau = g0 + np.array([0.05, -0.02, 0.01])
    res = pi.allocate(tau, x)
    v_star = tau - g0 + B @ u_prev
    W = np.diag(cfg.W_u)
    K = np.block([[W, B.T], [B, np.zeros((3, 3))]])
    u_kkt = np.linalg.solve(K, np.r_[W @ u_ref, v_star])[:5]
    np.testing.assert_allclose(res.u, u_kkt, atol=1e-10)
    assert res.solver is Solver.PSEUDO_INVERSE

    rng = np.random.default_rng(5)
    qp = LinearizedQP(np.array(cfg.W_u), np.array(cfg.W_tau), cfg.gamma, R_SCALE)
    for _ in range(10):
        pi.reset()
        tau = rng.uniform([-8, -3, -2], [12, 3, 2])
        res = pi.allocate(tau, x)
        lb, ub = pi.box(u_prev)
        v_star = tau - g0 + B @ u_prev
        sol = qp.solve(B, v_star, lb, ub, u_ref)
        assert np.all(res.u >= lb) and np.all(res.u <= ub)
        c_pi = qp.cost(res.u, v_star - B @ res.u, u_ref)
        assert qp.cost(sol.u, sol.s, u_ref) <= c_pi * (1 + 1e-6)


def test_resting_bow_thruster_is_started_only_when_that_pays():
    """ω_tt = 0 is a stationary point of |ω|ω: the QP cannot move the bow thruster. A small sway demand the
    rudders meet does not send the allocation to the nonlinear fallback (moving the thruster would cost more
    than it gains); a large one does, and the fallback starts the thruster and lowers the true cost."""
    u0 = (15.0, 0.0, 15.0, 0.0, 0.0)
    g0 = MODEL.propulsion(X0, np.array(u0))
    small = Allocator(MODEL, AllocationConfig(u0=u0)).allocate(g0 + np.array([0.0, 0.01, 0.0]), X0)
    assert not small.fallback_used and small.solver is Solver.QP and small.u[4] == 0.0
    tau = g0 + np.array([0.0, 0.3, 0.0])
    qp_only = Allocator(MODEL, AllocationConfig(u0=u0, fallback_enabled=False))
    lin = qp_only.allocate(tau, X0)
    assert FallbackReason.STATIONARY in lin.fallback_reason and lin.u[4] == 0.0
    a = Allocator(MODEL, AllocationConfig(u0=u0))
    u_ref = a.u_ref(a.u_prev)
    big = a.allocate(tau, X0)
    assert big.fallback_used and big.solver is Solver.IPOPT and FallbackReason.STATIONARY in big.fallback_reason
    assert abs(big.u[4]) > 0.1  # started (the rate limit allows 0.25 per step)
    assert a.true_cost(X0, big.u, tau, u_ref) < a.true_cost(X0, lin.u, tau, u_ref)
