"""The NMPC on fatrop (the stage-wise form of its NLP, ``nmpc_stagewise.py``) against IPOPT on the reference NLP,
and the fallback from one to the other."""

from __future__ import annotations

import numpy as np
import pytest

from msv_controller import nmpc_stagewise
from msv_controller.nmpc import MPCStatus, NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.obstacles import Obstacle

TEST_BUDGET = 20.0  # s: the iteration limit ends a solve, not a loaded CI machine (as in test_nmpc.py)
STRAIGHT = WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]])
BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])
AHEAD = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 18.0]), heading=0.0, sog=0.0, course=0.0,
                 polygon=BOX)
ASTERN = Obstacle(mmsi=2, t_report=0.0, position=np.array([-250.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                  polygon=BOX)
GOOD = (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL)  # SUBOPTIMAL: IPOPT's "acceptable level" (indicator, warm)
FORMS = ["indicator", "distance", "signed_distance_unit_norm", "signed_distance"]
# plans of the two solvers: both stop at tol = 1e-6 on the same optimum, so they agree to a few 1e-6 rad; the
# tolerance leaves room for IPOPT's scaling of that stopping test
U_TOL = 1e-4  # rad
X_TOL = 1e-2  # m (positions) / the state's units


def _run(solver: str, form: str, full_body: bool = True, steps: int = 2) -> tuple[PathFollowingNMPC, list]:
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form=form, full_body=full_body, k_max=2, max_cpu_time=TEST_BUDGET,
                                       solver=solver))
    mpc.set_path(STRAIGHT)
    x = mpc.model.initial_state()
    out = []
    for i in range(steps):  # the second solve is warm-started from the first's (shifted) solution
        out.append(mpc.step(i * mpc.cfg.dt, x, [AHEAD, ASTERN]))
        x = out[-1].x_pred[1].copy()
    return mpc, out


@pytest.mark.parametrize("form", FORMS)
def test_fatrop_plans_like_ipopt_on_every_form(form: str) -> None:
    """A ship on the path ahead (kept) and one astern (culled at every stage): fatrop on the stage-wise NLP reaches
    IPOPT's plan on the reference NLP by itself (no fallback) in the warm-started solve, and in the cold first
    solve for every form but the indicator one (fatrop stops there with its failure flag after ~80 iterations,
    IPOPT needs 77: the fallback solves it, the plan is IPOPT's)."""
    _, ref = _run("ipopt", form)
    mpc, fat = _run("fatrop", form)
    for i, (a, b) in enumerate(zip(fat, ref, strict=True)):
        assert b.status in GOOD and b.solver == "ipopt"
        assert a.status in GOOD, a.message
        if i == 1 or form != "indicator":
            assert a.solver == "fatrop" and not a.solver_fallback
        else:
            assert a.solver == "ipopt" and a.solver_fallback
        assert a.n_obstacles_after == b.n_obstacles_after == 1  # the slot-sized (1-slot) NLP of each solver
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=U_TOL)
        np.testing.assert_allclose(a.x_pred, b.x_pred, atol=X_TOL)
        assert a.cost == pytest.approx(b.cost, rel=1e-4)
        assert a.max_slack <= mpc.cfg.slack_tol


def test_fatrop_singleton_form_plans_like_ipopt() -> None:
    _, ref = _run("ipopt", "signed_distance", full_body=False, steps=1)
    _, fat = _run("fatrop", "signed_distance", full_body=False, steps=1)
    assert fat[0].solver == "fatrop" and fat[0].status is ref[0].status is MPCStatus.OPTIMAL
    np.testing.assert_allclose(fat[0].u_plan, ref[0].u_plan, atol=U_TOL)


def test_fatrop_sees_the_ocp_stages() -> None:
    """CasADi's structure detection finds N stage transitions with 8 states each (X_k, U_k) in the stage-wise NLP,
    not one dense stage; culled and empty slots are not in the NLP that is solved (1 of 2 slots here)."""
    mpc, fat = _run("fatrop", "signed_distance", steps=1)
    solver = mpc._variants[1, "fatrop"]
    st = solver.stats()
    assert st["N"] == mpc.cfg.N
    assert list(st["nx"]) == [8] * (mpc.cfg.N + 1)
    per_stage = 1 + 7 + mpc._collision.cs.block_w  # dU_k, D_k, one slot's duals and slack
    assert list(st["nu"]) == [per_stage] * mpc.cfg.N + [0]
    assert fat[0].n_nlp_vars == mpc.n_core_w + mpc._collision.n_stages * mpc._collision.cs.block_w


def test_stagewise_layout_round_trip() -> None:
    """The stage-wise variables hold the reference ones plus dU_k = U_k+1 - U_k and D_k = X_k+1 - X_k; the
    rudder-rate rows become the bounds of dU_k."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=1, solver="fatrop"))
    solver = mpc._variant(1, which="fatrop")
    rng = np.random.default_rng(3)
    w = rng.normal(size=mpc.n_w)
    v = solver.to_stagewise(w)
    np.testing.assert_array_equal(solver.to_reference(v), w)
    nodes = w[:mpc.n_core_w].reshape(mpc.cfg.N + 1, 8)
    np.testing.assert_allclose(v[solver._idu], np.diff(nodes[:, 7]))
    np.testing.assert_allclose(v[solver._iz].reshape(mpc.cfg.N, 7), np.diff(nodes[:, :7], axis=0))
    lbg, ubg = mpc._lbg.copy(), mpc._ubg.copy()
    lb, ub, _, _ = solver.bounds(mpc._lbx0, mpc._ubx0, lbg, ubg)
    du = mpc.cfg.dt * mpc.model.u_rate_max[0]
    np.testing.assert_allclose(ub[solver._idu], du)
    np.testing.assert_allclose(lb[solver._idu], -du)


def test_fatrop_failure_falls_back_to_ipopt(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fatrop solve that raises (or ends unusable) is solved by IPOPT from the same guess: a regular plan, marked
    as IPOPT's, with the flag set; IPOPT's plan is what IPOPT alone gives."""
    _, ref = _run("ipopt", "signed_distance", steps=1)

    def broken(self, *args, **kwargs):
        raise RuntimeError("fatrop: injected failure")

    monkeypatch.setattr(nmpc_stagewise.StagewiseSolver, "__call__", broken)
    _, res = _run("fatrop", "signed_distance", steps=1)
    assert res[0].status is MPCStatus.OPTIMAL
    assert res[0].solver == "ipopt" and res[0].solver_fallback
    np.testing.assert_allclose(res[0].u_plan, ref[0].u_plan, atol=1e-9)


def test_both_solvers_failing_fall_back_to_the_rudder_hold() -> None:
    """max_iter = 2 (shared by both solvers) ends fatrop and then IPOPT at an infeasible iterate: the controller
    falls back as with IPOPT alone, never presenting an infeasible point as a plan, and says that IPOPT was tried."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET, solver="fatrop", max_iter=2))
    mpc.set_path(STRAIGHT)
    res = mpc.step(0.0, mpc.model.initial_state(east=30.0), [AHEAD])
    assert res.status is MPCStatus.FALLBACK_HOLD
    assert res.solver_fallback
    assert "Maximum_Iterations_Exceeded" in res.message


def test_solver_option_is_validated() -> None:
    with pytest.raises(ValueError, match="solver"):
        NMPCConfig(solver="snopt")
    with pytest.raises(ValueError, match="terminal_collision_stages"):
        NMPCConfig(solver="fatrop", terminal_collision_stages=2)
