"""Tests of the path-following NMPC (6.74), (10.5)-(10.10) with dual collision avoidance (Tab. 7.1)."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from msv_controller.geometry import signed_distance, transform_points
from msv_controller.nmpc import MPCStatus, NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.obstacles import Obstacle, predict_polygons

# Solves here check what the plan satisfies, not how fast it is found (scripts/bench_mpc.py measures that): a
# budget a loaded 2-core CI machine cannot exhaust, so the iteration limit is what ends a solve.
TEST_BUDGET = 20.0

STRAIGHT = WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]])  # due north
BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])  # 100 m x 20 m hull, FRD


def simulate(mpc: PathFollowingNMPC, x: np.ndarray, t: float, dt: float) -> np.ndarray:
    """The plant: the same Mariner model, integrated over one MPC step with the planned PWL rudder."""
    f = mpc.model.casadi_dynamics()
    sol = solve_ivp(lambda tt, xx: np.asarray(f(xx, mpc.current_command(tt), np.zeros(3))).ravel(),
                    (t, t + dt), x, max_step=0.5, rtol=1e-7)
    return sol.y[:, -1]


@pytest.fixture(scope="module")
def free_run() -> tuple[PathFollowingNMPC, list]:
    """Closed loop without obstacles from a 40 m cross-track offset (no obstacle slots: fast)."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=0, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    x, t = mpc.model.initial_state(north=0.0, east=40.0, psi=0.0), 0.0
    log = []
    for _ in range(80):
        res = mpc.step(t, x)
        log.append((t, x.copy(), res))
        x = simulate(mpc, x, t, mpc.cfg.dt)
        t += mpc.cfg.dt
    return mpc, log


def test_converges_onto_straight_path(free_run) -> None:
    mpc, log = free_run
    assert all(r.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL) for _, _, r in log)
    e = np.array([STRAIGHT.cross_track_error(x[:2]) for _, x, _ in log])
    assert abs(e[0]) == pytest.approx(40.0)
    assert abs(e[-1]) < 10.0  # converging (t = 195 s; the 161 m ship turns slowly)
    assert np.all(e > -1.0)  # no overshoot to the other side
    assert np.all(np.diff(e[5:]) < 0.05)  # monotone approach
    assert abs(log[-1][1][2]) < np.deg2rad(3.0)  # heading along the path


def test_rudder_bounds_and_rate(free_run) -> None:
    mpc, log = free_run
    dt, du_max = mpc.cfg.dt, np.deg2rad(5.0)
    prev = None
    for t, _, r in log:
        assert np.all(np.abs(r.u_plan) <= np.deg2rad(30.0) + 1e-7)
        assert np.all(np.abs(np.diff(r.u_plan[:, 0])) <= du_max * dt + 1e-7)
        if prev is not None:  # u_0 is the command being applied: the commanded rudder stays continuous
            assert r.u_plan[0, 0] == pytest.approx(prev.command(t)[0], abs=1e-9)
        prev = r
    # the rudder was actually used at its bound at the start (40 m offset)
    assert np.max(np.abs(np.concatenate([r.u_plan[:, 0] for _, _, r in log]))) > np.deg2rad(20.0)


def test_theta_strictly_increasing(free_run) -> None:
    _, log = free_run
    th0 = [r.theta_pred[0] for _, _, r in log]
    assert np.all(np.diff(th0) >= 0.0)
    for _, _, r in log:
        assert np.all(np.diff(r.theta_pred) > 0.0)  # (10.9) with sigma = 1: theta_dot > 0
    # near the path theta advances at about u0 per second
    r = log[-1][2]
    assert np.mean(np.diff(r.theta_pred)) / (r.t_plan[1] - r.t_plan[0]) == pytest.approx(7.7175, rel=0.1)


@pytest.mark.parametrize("form", ["indicator", "distance", "signed_distance_unit_norm", "signed_distance"])
def test_obstacle_on_path_kept_at_safe_distance(form: str) -> None:
    """A moored ship partly on the path 300 m ahead: every predicted pose keeps sd >= d_safe (exact geometry)."""
    cfg = NMPCConfig(constraint_form=form, k_max=2, max_cpu_time=TEST_BUDGET)
    mpc = PathFollowingNMPC(cfg)
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 18.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    x = mpc.model.initial_state()
    res = mpc.step(0.0, x, [obs])
    assert res.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL), res.message
    fp = mpc.model.geometry.footprint
    poly = predict_polygons(obs, [0.0])[0]
    sd = [signed_distance(transform_points(fp, res.x_pred[k, :3]), poly) for k in range(1, cfg.N + 1)]
    margin = 1e-3 if form != "indicator" else 1e-2
    assert min(sd) >= cfg.d_safe - margin
    # without the obstacle the vessel would have hit it: it had to deviate to port (west, y < 0)
    assert signed_distance(transform_points(fp, [330.0, 0.0, 0.0]), poly) < 0.0
    assert np.min(res.x_pred[:, 1]) < -3.0
    assert res.n_obstacles_before == 1 and res.n_dual_before > 0
    assert 0 < res.n_dual_after <= res.n_dual_before


@pytest.mark.parametrize("form", ["indicator", "distance", "signed_distance_unit_norm", "signed_distance"])
def test_singleton_vessel_keeps_point_clear(form: str) -> None:
    """Singleton forms (7.13), (7.32), (7.51): the predicted position keeps d_safe from a ship on the path."""
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form=form, k_max=2, full_body=False, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 8.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    res = mpc.step(0.0, mpc.model.initial_state(), [obs])
    assert res.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL), res.message
    poly = predict_polygons(obs, [0.0])[0]
    assert signed_distance(np.array([[330.0, 0.0]]), poly) < 0.0  # the path runs through it
    sd = [signed_distance(res.x_pred[k, None, :2], poly) for k in range(1, mpc.cfg.N + 1)]
    assert min(sd) >= mpc.cfg.d_safe - 1e-2
    assert res.n_dual_lambda_before == 0  # no vessel faces


def test_culling_reduces_dual_variables() -> None:
    cfg = NMPCConfig(constraint_form="signed_distance", k_max=2, max_cpu_time=TEST_BUDGET)
    mpc = PathFollowingNMPC(cfg)
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=7, t_report=0.0, position=np.array([250.0, 60.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    res = mpc.step(0.0, mpc.model.initial_state(), [obs])
    n_st = cfg.N + cfg.terminal_collision_stages  # k = 1..N and the extrapolated terminal poses
    assert res.n_dual_before == n_st * (4 + 5)  # 4 obstacle faces + 5 vessel faces per stage
    # here (one ship 60 m beside the path): 64 of 117 left, the backface rules remove 48, the frustum 5; the
    # 50 % of Tab. 10.3 is an average over a run, checked on the recorded pf_kiel run
    assert res.n_dual_after < 0.6 * res.n_dual_before
    assert res.culled_by["backface_obstacle"] > 0 and res.culled_by["backface_vessel"] > 0
    off = PathFollowingNMPC(
        NMPCConfig(constraint_form="signed_distance", k_max=2, culling=False, max_cpu_time=TEST_BUDGET)
    )
    off.set_path(STRAIGHT)
    res_off = off.step(0.0, off.model.initial_state(), [obs])
    assert res_off.n_dual_after == res_off.n_dual_before
    # about the same plan either way (culling only removes faces that cannot matter; the optimum of the
    # slightly different NLP may differ at the horizon end)
    np.testing.assert_allclose(res.u_plan[:7], res_off.u_plan[:7], atol=np.deg2rad(0.5))
    np.testing.assert_allclose(res.x_pred[:, :2], res_off.x_pred[:, :2], atol=1.0)
    # each rule can be switched off (cull_* of NMPCConfig): without (7.61b) no vessel face is culled, and the
    # other rules cull what they did
    no_vessel = PathFollowingNMPC(replace(cfg, cull_backface_vessel=False))
    no_vessel.set_path(STRAIGHT)
    res_nv = no_vessel.step(0.0, no_vessel.model.initial_state(), [obs])
    assert res_nv.culled_by["backface_vessel"] == 0
    assert res_nv.culled_by["backface_obstacle"] == res.culled_by["backface_obstacle"]
    assert res_nv.n_dual_lambda_after > res.n_dual_lambda_after  # the vessel faces (7.61b) culled


WALL = np.array([[20.0, 1500.0], [20.0, -1500.0], [-20.0, -1500.0], [-20.0, 1500.0]])


def test_impossible_situation_falls_back() -> None:
    """A wall across the path 200 m ahead, distance form (cannot measure penetration, bounded slack): IPOPT
    finds no plan; first rudder hold, after a feasible plan that plan shifted."""
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form="distance", k_max=2, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=9, t_report=0.0, position=np.array([200.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=WALL)
    x = mpc.model.initial_state()
    res = mpc.step(0.0, x, [obs])
    assert res.status is MPCStatus.FALLBACK_HOLD, res.message
    assert res.fallback_used and "holding the rudder" in res.message
    np.testing.assert_allclose(res.u_plan, 0.0)
    mpc.reset()
    ok = mpc.step(0.0, mpc.model.initial_state(east=20.0), [])
    assert ok.status is MPCStatus.OPTIMAL and abs(ok.u_plan[-1, 0]) > 0.0
    res2 = mpc.step(mpc.cfg.dt, x, [obs])
    assert res2.status is MPCStatus.FALLBACK_SHIFTED, res2.message
    assert "previous feasible plan" in res2.message
    np.testing.assert_allclose(res2.command(mpc.cfg.dt * 2), ok.command(mpc.cfg.dt * 2))
    np.testing.assert_allclose(res2.x_pred[0], x)  # predicted from the current estimate, not the old plan


def test_rudder_hold_returns_to_midships() -> None:
    """The hold plan never keeps a hard-over rudder: back to 0 at the rate limit."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=0, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    ok = mpc.step(0.0, mpc.model.initial_state(east=60.0))
    t = ok.t_plan[-1] + 1.0  # the plan has run out
    res = mpc.step(t, np.full(6, np.nan))
    assert res.status is MPCStatus.INVALID_INPUT
    u0 = ok.u_plan[-1, 0]
    assert res.u_plan[0, 0] == pytest.approx(u0)
    np.testing.assert_allclose(np.abs(np.diff(res.u_plan[:, 0])) <= np.deg2rad(5.0) * mpc.cfg.dt + 1e-12, True)
    assert res.u_plan[-1, 0] == 0.0


def test_unavoidable_collision_applies_best_effort_plan() -> None:
    """Signed distance (7.56) measures penetration: with a wall ahead the least-penetration plan is applied,
    flagged as a fallback with a diagnostic."""
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form="signed_distance", k_max=2, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=9, t_report=0.0, position=np.array([200.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=WALL)
    res = mpc.step(0.0, mpc.model.initial_state(), [obs])
    assert res.status is MPCStatus.UNAVOIDABLE
    assert res.fallback_used and "no collision-free plan" in res.message
    assert res.max_slack > mpc.cfg.slack_accept


def test_ipopt_failure_falls_back() -> None:
    mpc = PathFollowingNMPC(NMPCConfig(k_max=0, max_iter=0, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    res = mpc.step(0.0, mpc.model.initial_state(east=30.0))
    assert res.status is MPCStatus.FALLBACK_HOLD
    assert "Maximum_Iterations_Exceeded" in res.message


@pytest.mark.parametrize(
    "x, msg",
    [(np.array([0, 0, np.nan, 7.7, 0, 0]), "NaN"), (np.zeros(5), "shape"), (np.array([0, 0, 0, 0.1, 0, 0]), "surge")],
)
def test_bad_state_gives_invalid_input(x: np.ndarray, msg: str) -> None:
    mpc = PathFollowingNMPC(NMPCConfig(k_max=0, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    res = mpc.step(0.0, x)
    assert res.status is MPCStatus.INVALID_INPUT
    assert msg in res.message
    np.testing.assert_allclose(res.u_plan, 0.0)


def test_no_path_and_bad_obstacle() -> None:
    mpc = PathFollowingNMPC(NMPCConfig(k_max=1, max_cpu_time=TEST_BUDGET))
    res = mpc.step(0.0, mpc.model.initial_state())
    assert res.status is MPCStatus.INVALID_INPUT and "no path" in res.message
    mpc.set_path(STRAIGHT)
    bad = Obstacle(mmsi=3, t_report=0.0, position=np.array([np.nan, 0.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    res = mpc.step(0.0, mpc.model.initial_state(), [bad])  # a NaN target is ignored, not fatal
    assert res.status is MPCStatus.OPTIMAL and res.n_obstacles_before == 0


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="sigma"):
        NMPCConfig(sigma=2.0)
    with pytest.raises(ValueError, match="N >= 1"):
        NMPCConfig(N=0)
    with pytest.raises(ValueError, match="n_seg_window"):
        NMPCConfig(n_seg_window=0)


def test_path_window_plans_like_the_whole_path() -> None:
    """A 12-segment path in an NLP with 2 segment slots: each solve gets the window its horizon reaches, and the
    plans are those of the NLP that carries the whole path; with 1 slot the window falls short and says so."""
    turns = np.deg2rad([0, 25, -20, 30, -35, 15, -10, 40, -30, 20, -25, 10])
    steps = 400.0 * np.column_stack([np.cos(np.cumsum(turns)), np.sin(np.cumsum(turns))])
    path = WaypointPath.from_waypoints(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]))
    runs = {}
    for n_win, margin in ((2, 50.0), (12, 1e5)):  # 12 slots, margin 100 km: the whole path, as before windows
        mpc = PathFollowingNMPC(NMPCConfig(k_max=0, n_seg_window=n_win, path_window_margin=margin,
                                           max_cpu_time=TEST_BUDGET))
        mpc.set_path(path)
        x, t, out = mpc.model.initial_state(north=0.0, east=30.0, psi=0.0), 0.0, []
        for _ in range(32):  # 32 x 2.46 s at ~7.7 m/s: past the corner at 400 m
            res = mpc.step(t, x)
            assert res.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL), res.message
            assert res.path_window_covers
            out.append(res)
            x = simulate(mpc, x, t, mpc.cfg.dt)
            t += mpc.cfg.dt
        runs[n_win] = out
    windows = {r.path_segments for r in runs[2]}
    assert {(0, 0), (0, 1), (1, 2)} <= windows  # the window moved along the path
    assert {r.path_segments for r in runs[12]} == {(0, path.n_seg - 1)}
    for a, b in zip(runs[2], runs[12], strict=True):
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-4)
        np.testing.assert_allclose(a.theta_pred, b.theta_pred, atol=1e-3)
    short = PathFollowingNMPC(NMPCConfig(k_max=0, n_seg_window=1, max_cpu_time=TEST_BUDGET))
    short.set_path(path)
    res = short.step(0.0, short.model.initial_state(north=300.0, east=0.0, psi=0.0))
    assert not res.path_window_covers and res.path_segments == (0, 0)


def test_thousands_of_targets_use_the_closest_slots() -> None:
    """2000 AIS targets at once: the k_max closest within the radar range get the slots, the solve still works."""
    rng = np.random.default_rng(11)
    cfg = NMPCConfig(k_max=3, max_cpu_time=TEST_BUDGET)
    mpc = PathFollowingNMPC(cfg)
    mpc.set_path(STRAIGHT)
    pos = np.column_stack([rng.uniform(-3000, 3000, 2000), rng.uniform(300, 3000, 2000)])  # all east of y = 300
    targets = [Obstacle(mmsi=100 + i, t_report=0.0, position=p, heading=float(rng.uniform(0, 2 * np.pi)),
                        sog=float(rng.uniform(0, 5)), course=0.0, polygon=BOX) for i, p in enumerate(pos)]
    res = mpc.step(0.0, mpc.model.initial_state(), targets)
    assert res.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL), res.message
    assert res.n_obstacles_before == 3
    d = np.linalg.norm(pos, axis=1)
    closest = {100 + int(i) for i in np.argsort(d)[:3]}
    assert set(mpc.obstacle_slots) == closest


@pytest.mark.parametrize("order", [2, 3])
def test_terminal_lyapunov_weight_is_the_integrated_cost(order: int) -> None:
    """z^T P z = integral of e^2 along the assumed return z' = A z with the poles of (s + 1/tau)^order."""
    from scipy.linalg import expm

    from msv_controller.nmpc import terminal_lyapunov_weight

    tau = 30.0
    P = terminal_lyapunov_weight(tau, order)
    A = np.eye(order, k=1)
    A[-1, :] = -np.poly(np.full(order, -1.0 / tau))[1:][::-1]
    rng = np.random.default_rng(5)
    ts = np.linspace(0.0, 40 * tau, 40001)
    Phi = expm(A * (ts[1] - ts[0]))
    for z0 in rng.normal(size=(3, order)) * np.array([20.0, 0.5, 0.01][:order]):
        z, e2 = z0.copy(), []
        for _ in ts:
            e2.append(z[0] ** 2)
            z = Phi @ z
        assert float(z0 @ P @ z0) == pytest.approx(float(np.trapezoid(e2, ts)), rel=1e-4)
    np.testing.assert_allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0.0)


def test_terminal_costs_on_a_straight_path() -> None:
    """From a 40 m offset over 98 s: without a terminal cost (the thesis literally) the 32 s horizon overshoots;
    the default tangent tail (45 s) converges without overshoot and equals the extrapolated tail on a straight
    path; the extrapolated tail of 90 s is slower; the lyapunov tail converges with a small overshoot."""
    runs = {}
    for kind, T in (("none", 0.0), ("tangent", 45.0), ("extrapolated", 45.0), ("extrapolated", 90.0),
                    ("lyapunov", 45.0)):
        mpc = PathFollowingNMPC(NMPCConfig(k_max=0, max_cpu_time=TEST_BUDGET, terminal_cost=kind,
                                           terminal_lookahead=T, terminal_tau=60.0))
        mpc.set_path(STRAIGHT)
        x, t, e = mpc.model.initial_state(north=0.0, east=40.0, psi=0.0), 0.0, []
        for _ in range(40):  # 98 s
            res = mpc.step(t, x)
            assert res.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL), res.message
            x = simulate(mpc, x, t, mpc.cfg.dt)
            t += mpc.cfg.dt
            e.append(STRAIGHT.cross_track_error(x[:2]))
        runs[(kind, T)] = np.array(e)
    assert runs[("none", 0.0)].min() < -10.0  # overshoot (measured -25 m)
    tangent = runs[("tangent", 45.0)]
    assert abs(tangent[-1]) < 2.0 and tangent.min() > -2.0
    np.testing.assert_allclose(tangent, runs[("extrapolated", 45.0)], atol=1e-3)
    assert runs[("extrapolated", 90.0)][-1] > 5.0  # still on its way (measured 11 m)
    lyap = runs[("lyapunov", 45.0)]
    assert abs(lyap[-1]) < 2.0 and lyap.min() > -5.0
    with pytest.raises(ValueError, match="terminal_cost"):
        NMPCConfig(terminal_cost="bogus")


def test_shifted_fallback_is_checked_from_the_current_state() -> None:
    """No collision-free plan: the previous plan is kept only if its inputs, applied from the *current*
    estimate, keep clear (its own stale prediction started elsewhere); here they would not, so the
    least-penetration plan is applied. The fallback's prediction starts at the current estimate."""
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form="signed_distance", k_max=2, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    ok = mpc.step(0.0, mpc.model.initial_state(east=70.0), [])  # plan from 70 m east of the path
    assert ok.status is MPCStatus.OPTIMAL
    block = np.array([[30.0, 14.0], [30.0, -40.0], [-30.0, -40.0], [-30.0, 14.0]])  # east -40 .. 14 m
    obs = Obstacle(mmsi=9, t_report=0.0, position=np.array([260.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=block)
    poly = predict_polygons(obs, [0.0])[0]
    fp = mpc.model.geometry.footprint
    stale = min(signed_distance(transform_points(fp, ok.x_pred[k, :3]), poly) for k in range(1, mpc.cfg.N + 1))
    assert stale >= mpc.cfg.d_safe - mpc.cfg.slack_accept  # the stale prediction alone would pass the check
    x = mpc.model.initial_state(east=0.0)  # but the vessel is on the path, heading into the block
    res = mpc.step(mpc.cfg.dt, x, [obs])
    assert res.status is MPCStatus.UNAVOIDABLE, res.message
    assert "previous plan is no better" in res.message


def test_mpc_times_follow_the_grid_without_drift() -> None:
    """A 0.05 s loop solving whenever t reaches the next MPC time: one solve per t_hor / N on average (the
    first step at or after each t_i = i dt), not one per 2.50 s as with t_solve + dt."""
    from msv_controller.nmpc import next_mpc_time

    dt = 32.0 / 13.0
    solves, nxt = [], 0.0
    for k in range(8000):  # 400 s
        t = k * 0.05
        if t >= nxt - 1e-6:
            solves.append(t)
            nxt = next_mpc_time(t, dt)
    grid = np.arange(len(solves)) * dt
    assert len(solves) == 163  # t_i <= 399.95 s
    assert np.all(np.asarray(solves) >= grid - 1e-6) and np.all(np.asarray(solves) < grid + 0.05)


def test_slot_sized_nlp_has_the_full_nlps_solution() -> None:
    """slot_variants: a ship on the path ahead keeps its slot, one 250 m astern (the closer one: slot 0) is
    culled at every stage and the third slot is empty, so the 1-slot NLP is solved on the kept slot; its
    solution, written back into the full layout, is the full NLP's (every variable of a dropped slot is fixed,
    its rows unbounded)."""
    ahead = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 18.0]), heading=0.0, sog=0.0, course=0.0,
                     polygon=BOX)
    astern = Obstacle(mmsi=2, t_report=0.0, position=np.array([-250.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                      polygon=BOX)
    runs = {}
    for variants in (True, False):
        mpc = PathFollowingNMPC(NMPCConfig(k_max=3, max_cpu_time=TEST_BUDGET, slot_variants=variants))
        mpc.set_path(STRAIGHT)
        x = mpc.model.initial_state()
        results = [mpc.step(0.0, x, [ahead, astern])]
        x = simulate(mpc, x, 0.0, mpc.cfg.dt)
        results.append(mpc.step(mpc.cfg.dt, x, [ahead, astern]))  # warm-started from the expanded solution
        runs[variants] = (mpc, results)
    (mv, rv), (mf, rf) = runs[True], runs[False]
    assert mv.obstacle_slots == {2: 0, 1: 1}  # the kept slot is not the first: the index maps are exercised
    per_slot = (mv.n_w - mv.n_core_w) // (3 * mv._collision.n_stages)
    for a, b in zip(rv, rf, strict=True):
        assert a.status is b.status is MPCStatus.OPTIMAL
        assert a.n_obstacles_before == 2 and a.n_obstacles_after == 1
        assert b.n_nlp_vars == b.n_decision_vars == mf.n_w
        assert a.n_nlp_vars == mv.n_core_w + mv._collision.n_stages * per_slot  # one slot of three
        assert a.n_dual_after == b.n_dual_after and a.n_free_vars == b.n_free_vars
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-5)  # IPOPT's tol is 1e-6: a few 1e-6 rad apart
        np.testing.assert_allclose(a.x_pred, b.x_pred, atol=1e-3)
        assert a.cost == pytest.approx(b.cost, rel=1e-6)
    np.testing.assert_allclose(mv._prev_w, mf._prev_w, atol=1e-4)  # the same full decision vector, duals included


def test_guess_on_culled_faces_is_recertified() -> None:
    """A known pair whose shifted dual guess sits on faces culled in this solve gets the geometric certificate of
    its kept faces (nmpc_collision.CollisionBlock._recertify_culled); a guess on kept faces stays as it is."""
    from msv_controller.collision import dual_certificate, pad_halfspaces

    mpc = PathFollowingNMPC(NMPCConfig(k_max=1, max_cpu_time=TEST_BUDGET))
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 18.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    res = mpc.step(0.0, mpc.model.initial_state(), [obs])
    assert res.status is MPCStatus.OPTIMAL
    cb = mpc._collision
    cb._new_slots = set()  # as in the next solve: slot 0 is known
    etas = res.x_pred[:, :3]
    cases = []
    for k in range(cb.n_stages):
        ws, blk = cb.cs.w_slice(k, 0), cb.cs.blocks[k][0]
        free = cb._ubw[ws][: blk.n_mu] > 0
        if free.any() and not free[: cb.stage_polygons[k][0].n_faces].all():
            cases.append((k, ws, blk, free))
    assert len(cases) >= 2, "the obstacle's backfaces are culled at some stages"
    (k1, ws1, blk1, free1), (_, ws2, _, free2) = cases[0], cases[1]
    guess = np.zeros(cb.n_w)
    guess[ws1][np.flatnonzero(~free1[: cb.stage_polygons[k1][0].n_faces])[0]] = 1.0  # all of it on a culled face
    on_kept = np.zeros(cb.n_w)
    on_kept[ws2.start + int(np.flatnonzero(free2)[0])] = 1.0
    guess[ws2] = on_kept[ws2]
    cb._recertify_culled(guess, etas)
    poly = cb._polys[k1][0]
    A, b = pad_halfspaces(poly.A, poly.b, mpc.cfg.n_faces_max)
    km = free1.copy()
    kl = cb._ubw[ws1][blk1.n_mu:blk1.n_mu + blk1.n_lam] > 0
    want = dual_certificate(cb.form, cb.vessel, etas[k1 + 1], A, b, mpc.cfg.d_safe, cb.ccfg, keep_mu=km,
                            keep_lam=kl)
    np.testing.assert_allclose(guess[ws1], want)
    assert np.all(guess[ws1][: blk1.n_mu][~free1] == 0.0) and guess[ws1][: blk1.n_mu].sum() > 0
    np.testing.assert_array_equal(guess[ws2], on_kept[ws2])  # a guess on kept faces is left alone


@pytest.mark.parametrize("retry", [True, False])
def test_trapped_solve_is_retried_from_fresh_certificates(retry: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A warm-started solve that ends needing collision slack (here: judged so on purpose) is solved once more
    from the same primal guess with geometric dual certificates; a safe second plan is applied. Without the
    retry the same verdict is a fallback."""
    cfg = NMPCConfig(k_max=1, retry_fresh_duals=retry, max_cpu_time=TEST_BUDGET)
    mpc = PathFollowingNMPC(cfg)
    mpc.set_path(STRAIGHT)
    obs = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 18.0]), heading=0.0, sog=0.0, course=0.0,
                   polygon=BOX)
    x = mpc.model.initial_state()
    assert mpc.step(0.0, x, [obs]).status is MPCStatus.OPTIMAL
    x = simulate(mpc, x, 0.0, cfg.dt)
    real, guesses = mpc._solve, []

    def first_trapped(args, sel, lbg, ubg):
        out = real(args, sel, lbg, ubg)
        guesses.append(np.array(args["x0"]))
        if len(guesses) == 1:
            out.safe, out.max_slack = False, 99.0
        return out

    monkeypatch.setattr(mpc, "_solve", first_trapped)
    res = mpc.step(cfg.dt, x, [obs])
    if not retry:
        assert len(guesses) == 1 and res.fallback_used and not res.retried
        return
    assert len(guesses) == 2 and res.retried
    assert res.status is MPCStatus.OPTIMAL and res.max_slack <= cfg.slack_accept, res.message
    core = mpc.n_core_w
    np.testing.assert_array_equal(guesses[0][:core], guesses[1][:core])  # the same primal guess
    assert not np.allclose(guesses[0][core:], guesses[1][core:])  # other duals


def test_shifted_duals_move_each_pair_by_the_shift() -> None:
    """The dual warm start moves every (stage, slot) block `shift` stages earlier, the last stage repeated."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET))
    cb = mpc._collision
    prev_w = np.zeros(mpc.n_w)
    prev_w[cb.w_off:cb.w_off + cb.n_w] = np.arange(cb.n_w, dtype=float)
    N = cb.n_stages
    for shift in (0, 1, 3):
        out = cb.shifted_duals(prev_w, shift)
        for k in range(N):
            for i in range(2):
                src = cb.cs.w_slice(min(k + shift, N - 1), i)
                np.testing.assert_array_equal(out[cb.cs.w_slice(k, i)], prev_w[cb.w_off:][src])


def test_ipopt_multipliers_are_shifted_like_the_primal_warm_start() -> None:
    """warm_start_duals: the previous solve's lam_x / lam_g move `shift` MPC steps earlier, block by block (nodes
    for the bounds, intervals for the defects and rate rows, (stage, slot) blocks for the collision rows)."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, warm_start_duals=True, max_cpu_time=TEST_BUDGET))
    cb, N, n_g = mpc._collision, mpc.cfg.N, mpc._n_core_g + mpc._collision.n_g
    lam_x, lam_g = np.arange(mpc.n_w, dtype=float), 1000.0 + np.arange(n_g, dtype=float)
    mpc._prev_lam, mpc._prev_t = (lam_x, lam_g), 10.0
    assert mpc._shifted_multipliers(10.0 + (N + 1) * mpc.cfg.dt) is None  # beyond the horizon: cold start
    for shift in (0, 1, 3):
        lx, lg = mpc._shifted_multipliers(10.0 + shift * mpc.cfg.dt)
        for k in range(N + 1):
            src = min(k + shift, N)
            np.testing.assert_array_equal(lx[mpc._ix[k]], lam_x[mpc._ix[src]])
            np.testing.assert_array_equal(lx[mpc._iu[k]], lam_x[mpc._iu[src]])
        np.testing.assert_array_equal(lx[cb.w_off:cb.w_off + cb.n_w], cb.shifted_duals(lam_x, shift))
        n_def = N * 7
        for k in range(N):
            src = min(k + shift, N - 1)
            np.testing.assert_array_equal(lg[7 * k:7 * k + 7], lam_g[7 * src:7 * src + 7])  # defects (10.10)
            np.testing.assert_array_equal(lg[n_def + k], lam_g[n_def + src])  # rudder rate (10.2)
            for i in range(2):
                dst_rows, src_rows = cb.cs.g_slice(k, i), cb.cs.g_slice(min(k + shift, cb.n_stages - 1), i)
                np.testing.assert_array_equal(lg[cb.g_off:][dst_rows], lam_g[cb.g_off:][src_rows])


def test_multipliers_warm_start_only_a_collision_free_nlp_of_the_same_window(monkeypatch: pytest.MonkeyPatch) -> None:
    """The rule of warm_start_duals (on by default): IPOPT gets the shifted multipliers only for an NLP without
    obstacle rows whose path window is the previous solve's; the first solve and a solve with a kept obstacle
    start cold, and the warm-started solves plan what cold ones plan."""
    assert NMPCConfig().warm_start_duals
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET))
    cold = PathFollowingNMPC(NMPCConfig(k_max=2, warm_start_duals=False, max_cpu_time=TEST_BUDGET))
    warm_calls: list[bool] = []
    solve = mpc._solve

    def recording(args, sel, lbg, ubg):
        warm_calls.append("lam_g0" in args)
        return solve(args, sel, lbg, ubg)

    monkeypatch.setattr(mpc, "_solve", recording)
    ahead = Obstacle(mmsi=1, t_report=0.0, position=np.array([330.0, 40.0]), heading=0.0, sog=0.0, course=0.0,
                     polygon=BOX)  # off the path to starboard, inside the view frustum: kept, avoidable
    mpc.set_path(STRAIGHT)
    cold.set_path(STRAIGHT)
    x = mpc.model.initial_state(north=0.0, east=-10.0, psi=0.0)
    t, plans = 0.0, []
    for obstacles in ([], [], [], [ahead], [ahead], []):
        res, ref = mpc.step(t, x, obstacles), cold.step(t, x, obstacles)
        assert res.status is ref.status and not res.fallback_used, res.message
        plans.append(np.max(np.abs(res.u_plan - ref.u_plan)))
        x = simulate(mpc, x, t, mpc.cfg.dt)
        t += mpc.cfg.dt
    # with the obstacle kept: cold, also the second time; after it: a different NLP before, cold
    assert warm_calls == [False, True, True, False, False, False]
    assert max(plans) < 1e-5


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler (cc)")
def test_compiled_nlp_plans_like_the_symbolic_one(tmp_path) -> None:
    """compiled_nlp_dir: the NLP's functions compiled to C (nlp_compile.py) give the symbolic NLP's plans; the
    library is cached (a second controller compiles nothing)."""
    x0 = PathFollowingNMPC(NMPCConfig(k_max=0)).model.initial_state(east=40.0)
    plans = {}
    for d in ("", str(tmp_path)):
        mpc = PathFollowingNMPC(NMPCConfig(k_max=0, compiled_nlp_dir=d, compile_flags="-O0",
                                           max_cpu_time=TEST_BUDGET))
        mpc.set_path(STRAIGHT)
        plans[d] = mpc.step(0.0, x0)
        assert plans[d].status is MPCStatus.OPTIMAL
        assert len(mpc.compiled_libraries) == (1 if d else 0)
    np.testing.assert_allclose(plans[str(tmp_path)].u_plan, plans[""].u_plan, atol=1e-8)
    assert plans[str(tmp_path)].iterations == plans[""].iterations
    lib = mpc.compiled_libraries[0]
    mtime = lib.stat().st_mtime_ns
    again = PathFollowingNMPC(NMPCConfig(k_max=0, compiled_nlp_dir=str(tmp_path), compile_flags="-O0"))
    assert again.compiled_libraries == [lib] and lib.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir()) == [lib.name]  # no temporary files left


def test_compiled_nlp_falls_back_without_a_compiler(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No C compiler: the NMPC warns and solves the symbolic NLP, with the same plan."""
    import msv_controller.nlp_compile as nlp_compile

    ref = PathFollowingNMPC(NMPCConfig(k_max=0, max_cpu_time=TEST_BUDGET))
    ref.set_path(STRAIGHT)
    x0 = ref.model.initial_state(east=40.0)
    monkeypatch.setattr(nlp_compile.shutil, "which", lambda _: None)
    other = PathFollowingNMPC(NMPCConfig(k_max=0, compiled_nlp_dir=str(tmp_path), compile_flags="-O0",
                                         max_cpu_time=TEST_BUDGET))
    assert other.compiled_libraries == []
    other.set_path(STRAIGHT)
    np.testing.assert_allclose(other.step(0.0, x0).u_plan, ref.step(0.0, x0).u_plan, atol=1e-8)


def test_obstacle_track_is_the_footprint_posed_at_each_predicted_position() -> None:
    """The NLP's obstacle at each stage: the footprint's hull (body frame) posed with the obstacle's heading at the
    predicted position (7.2)-(7.3), the same polygon as the AIS bridge's predicted footprint."""
    from msv_controller.geometry import ConvexPolygon
    from msv_controller.nmpc_collision import obstacle_track
    from msv_model.obstacles import predict

    rng = np.random.default_rng(4)
    for _ in range(5):
        fp = ConvexPolygon.from_points(rng.normal(0, [40, 8], (12, 2))).vertices
        o = Obstacle(mmsi=7, t_report=3.0, position=rng.normal(0, 300, 2), heading=rng.uniform(-np.pi, np.pi),
                     sog=rng.uniform(0, 6), course=0.0, polygon=fp)
        times = 3.0 + 2.5 * np.arange(6)
        pos, _ = predict(o, times)
        V, A, B = obstacle_track(o, pos, 8)
        world = predict_polygons(o, times)  # (k, n, 2): every footprint point posed
        for k in range(len(times)):
            hull = ConvexPolygon.from_points(world[k])
            np.testing.assert_allclose(np.sort(V[k], axis=0), np.sort(hull.vertices, axis=0), atol=1e-9)
            np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0)
            np.testing.assert_allclose((A @ V[k].T).max(axis=1), B[k], atol=1e-9)  # each face touches the hull
            assert np.all(A @ world[k].T <= B[k][:, None] + 1e-9)  # and contains every footprint point
