"""Pair-sized NLPs of the NMPC (``NMPCConfig.pair_variants``): only the (stage, slot) pairs that culling leaves
enabled are in the NLP; the plans are those of the slot-sized NLP (the reference formulation), for every form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msv_ais_bridge.traffic import DATA_DIR, PF_KIEL_START, PF_KIEL_WAYPOINTS, truth_tracks
from msv_controller.collision import ConstraintForm
from msv_controller.nmpc import MPCStatus, NMPCConfig, PairSelection, PathFollowingNMPC, pair_stage_ranges
from msv_guidance.path import WaypointPath
from msv_model.frames import geodetic_to_ned
from msv_model.obstacles import Obstacle

TEST_BUDGET = 20.0  # s: the iteration limit ends a solve, not the host's load
STRAIGHT = WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]])  # due north
BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])  # 100 m x 20 m hull, FRD


def ship(mmsi: int, north: float, east: float) -> Obstacle:
    return Obstacle(mmsi=mmsi, t_report=0.0, position=np.array([north, east]), heading=0.0, sog=0.0, course=0.0,
                    polygon=BOX)


# a ship on the path ahead (enabled from a few stages on) and one alongside to port (enabled at every stage): two
# kept slots, one with disabled pairs
SHIPS = [ship(1, 330.0, 18.0), ship(3, 120.0, -45.0)]


def test_pair_stage_ranges_hold_every_stage_major_pattern() -> None:
    """Pair j of a stage-major pattern (at most per_stage pairs per stage) lies in pair_stage_ranges' [lo, hi)."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        n_st, K = int(rng.integers(1, 15)), int(rng.integers(1, 5))
        enabled = rng.random((n_st, K)) < rng.random()
        stage, _ = np.nonzero(enabled)
        for j, (lo, hi) in enumerate(pair_stage_ranges(stage.size, n_st, K)):
            assert lo <= stage[j] < hi and 0 <= lo < hi <= n_st


@pytest.mark.parametrize("form", list(ConstraintForm))
def test_pair_nlp_plans_like_the_slot_nlp(form: ConstraintForm) -> None:
    """Two warm-started iterations, pair-sized NLP against slot-sized NLP: the NLP solved holds only the enabled
    pairs (no row or variable of a disabled one) and the plans, costs and full decision vectors agree."""
    runs = {}
    for pairs in (True, False):
        mpc = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET, constraint_form=form,
                                           pair_variants=pairs))
        mpc.set_path(STRAIGHT)
        x = mpc.model.initial_state()
        results, enabled = [], []
        for i in range(2):
            results.append(mpc.step(i * mpc.cfg.dt, x, SHIPS))
            enabled.append(mpc._collision.enabled_pairs())
            x = x + mpc.cfg.dt * np.array([x[3], 0.0, 0.0, 0.0, 0.0, 0.0])  # the next situation: 2.5 s further north
        runs[pairs] = (mpc, results, enabled)
    (mp, rp, ep), (ms, rs, es) = runs[True], runs[False]
    cs = mp._collision.cs
    for a, b, en, en_s in zip(rp, rs, ep, es, strict=True):
        assert a.status is b.status is MPCStatus.OPTIMAL
        np.testing.assert_array_equal(en, en_s)
        kept = np.flatnonzero(en.any(axis=0))
        P = int(en.sum())
        assert kept.size == 2 and 0 < P < kept.size * mp._collision.n_stages  # a kept slot has a disabled pair
        assert b.n_nlp_vars == mp.n_core_w + kept.size * mp._collision.n_stages * cs.block_w  # slot-sized
        assert a.n_nlp_vars == mp.n_core_w + P * (3 + cs.block_w)  # only the enabled pairs, on pose copies
        nlp = mp._pair_nlp(P)
        assert nlp["g"].numel() == mp._n_core_g + P * (3 + cs.block_g)
        assert ((("pairs", P), False)) in mp._variants  # the NLP of P pairs, cached
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-4)
        np.testing.assert_allclose(a.x_pred, b.x_pred, atol=1e-2)
        assert a.cost == pytest.approx(b.cost, rel=1e-5)
        assert a.n_dual_after == b.n_dual_after and a.max_slack == pytest.approx(b.max_slack, abs=1e-4)
    np.testing.assert_allclose(mp._prev_w[: mp.n_core_w], ms._prev_w[: ms.n_core_w], atol=1e-2)


def test_failed_pair_nlp_falls_back_to_the_slot_nlp(monkeypatch: pytest.MonkeyPatch) -> None:
    """A pair-sized NLP whose solve raises: the slot-sized NLP solves the same iteration (solver_fallback), with
    the plan of a controller without pair-sized NLPs."""
    ref = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET))
    ref.set_path(STRAIGHT)
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, max_cpu_time=TEST_BUDGET, pair_variants=True))
    mpc.set_path(STRAIGHT)
    built = mpc._variant

    def broken(k: object, warm: bool = False, which: str = "ipopt") -> object:
        solver = built(k, warm, which)  # type: ignore[arg-type]
        if isinstance(k, tuple):
            def fail(**_: object) -> None:
                raise RuntimeError("injected failure of the pair-sized NLP")
            return fail
        return solver

    monkeypatch.setattr(mpc, "_variant", broken)
    x = mpc.model.initial_state()
    r = mpc.step(0.0, x, SHIPS)
    b = ref.step(0.0, x, SHIPS)
    assert r.status is b.status is MPCStatus.OPTIMAL and r.solver_fallback and not b.solver_fallback
    assert r.n_nlp_vars == b.n_nlp_vars  # the slot-sized NLP's solution
    np.testing.assert_allclose(r.u_plan, b.u_plan, atol=1e-8)


# three consecutive iterations of the pf_kiel closed loop (scripts/bench_mpc.py's reference run at t = 64 s, the
# encounter with four targets in slots; culling leaves 31, 29 and 27 of their 52 pairs enabled): time, state
RECORDED = [
    (63.99999999999997, [187.43371628924768, -434.4814977279378, -1.2971201951981244, 7.149909733262947,
                         0.6536202464614621, -0.013859186796427994]),
    (66.46153846153844, [193.48797801713408, -451.0669673656078, -1.3301645467526289, 7.134422555327394,
                         0.676429768810708, -0.012942102872804503]),
    (68.9230769230769, [199.0402233207648, -467.79405534080064, -1.3606644703139223, 7.121364942053081,
                        0.6845004161350828, -0.011815748943927146]),
]


def pf_kiel_obstacles(tracks: dict, t: float) -> list[Obstacle]:
    """Ideal AIS of every pf_kiel target at t (as scripts/bench_mpc.py records them)."""
    out = []
    for tr in tracks.values():
        p, psi = tr.pose(t)
        v = tr.pose(t + 0.5)[0] - tr.pose(t - 0.5)[0]
        sog = float(np.hypot(*v))
        course = float(math.atan2(v[1], v[0])) if sog > 1e-6 else psi
        out.append(Obstacle(mmsi=tr.mmsi, t_report=t, position=p, heading=psi, sog=sog, course=course,
                            polygon=tr.polygon, name=tr.name))
    return out


@pytest.mark.parametrize("form", [ConstraintForm.SIGNED_DISTANCE, ConstraintForm.INDICATOR])
def test_recorded_encounter_plans_within_tolerance(form: ConstraintForm) -> None:
    """On recorded pf_kiel encounter situations, replayed in order (cold, then warm-started), the pair-sized NLPs
    plan the rudder within 1e-4 rad of the slot-sized NLPs (IPOPT's tol is 1e-6)."""
    origin = (PF_KIEL_START[0], PF_KIEL_START[1])
    path = WaypointPath.from_waypoints(np.array([geodetic_to_ned(lat, lon, origin) for lat, lon in PF_KIEL_WAYPOINTS]))
    tracks = truth_tracks(DATA_DIR / "pf_kiel_traffic_truth.csv")
    ctrls = {}
    for pairs in (True, False):
        ctrls[pairs] = PathFollowingNMPC(NMPCConfig(constraint_form=form, max_cpu_time=TEST_BUDGET,
                                                    pair_variants=pairs))
        ctrls[pairs].set_path(path)
    used = []
    for t, x in RECORDED:
        obs = pf_kiel_obstacles(tracks, t)
        a, b = (ctrls[p].step(t, np.array(x), obs) for p in (True, False))
        used.append(a.n_nlp_vars < b.n_nlp_vars)
        assert a.status is b.status and a.status in (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL)
        np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-4)
        np.testing.assert_allclose(a.x_pred[:, :2], b.x_pred[:, :2], atol=0.05)
    assert all(used)  # every situation solved a pair-sized NLP smaller than the slot-sized one


def test_pair_selection_maps_back_into_the_full_layout() -> None:
    """restrict/expand of a PairSelection: the pair NLP's variables, rows and parameters are the enabled pairs'
    entries of the full NLP (plus pose copies, links and one-hot stage selectors); expand puts them back."""
    mpc = PathFollowingNMPC(NMPCConfig(k_max=2, N=4, t_hor=10.0, pair_variants=True))
    col = mpc._collision
    enabled = np.array([[False, True], [True, True], [False, False], [True, False]])
    poses = np.arange(12.0).reshape(4, 3)
    sel = mpc._pair_selection(enabled, poses)
    assert isinstance(sel, PairSelection) and sel.n_pairs == 4
    nlp = mpc._pair_nlp(4)
    assert (sel.n_w, sel.n_g, sel.n_p) == (nlp["x"].numel(), nlp["g"].numel(), nlp["p"].numel())
    rng = np.random.default_rng(3)
    full = {"x0": rng.random(mpc.n_w), "lbx": -rng.random(mpc.n_w), "ubx": rng.random(mpc.n_w) + 1,
            "p": rng.random(mpc.n_p), "lbg": -rng.random(mpc._g.numel()), "ubg": rng.random(mpc._g.numel())}
    r = sel.restrict(full)
    cs = col.cs
    bw, bg = cs.block_w, cs.block_g
    for j, (k, i) in enumerate([(0, 1), (1, 0), (1, 1), (3, 0)]):
        start = mpc.n_core_w + j * (3 + bw)
        np.testing.assert_array_equal(r["x0"][start:start + 3], poses[k])  # pose copy: the stage pose
        assert np.all(np.isinf(r["lbx"][start:start + 3]))
        blk = cs.w_slice(k, i)
        np.testing.assert_array_equal(r["x0"][start + 3:start + 3 + bw],
                                      full["x0"][col.w_off + blk.start:col.w_off + blk.stop])
        g0 = mpc._n_core_g + j * (3 + bg)
        np.testing.assert_array_equal(r["lbg"][g0:g0 + 3], 0.0)  # link rows: equalities
        np.testing.assert_array_equal(r["lbg"][g0 + 3:g0 + 3 + bg],
                                      full["lbg"][mpc._n_core_g + cs.g_slice(k, i).start:
                                                  mpc._n_core_g + cs.g_slice(k, i).stop])
    np.testing.assert_array_equal(r["x0"][: mpc.n_core_w], full["x0"][: mpc.n_core_w])
    # one-hot stage selectors over each pair's range (stage-major, 2 per stage, 4 stages)
    ranges = pair_stage_ranges(4, 4, 2)
    assert ranges == [(0, 3), (0, 3), (1, 4), (1, 4)]
    np.testing.assert_array_equal(r["p"][sel.s_pos], [1, 0, 0, 0, 1, 0, 1, 0, 0, 0, 0, 1])
    sol = {"x": r["x0"], "f": 1.0, "g": rng.random(sel.n_g), "lam_g": rng.random(sel.n_g),
           "lam_x": rng.random(sel.n_w)}
    lbx = full["lbx"].copy()
    ubx = full["ubx"].copy()
    lbx[-5:] = ubx[-5:] = 0.25  # fixed variables of a dropped pair keep their value
    out = sel.expand(sol, full["x0"], lbx, ubx, mpc.n_w, mpc._g.numel())
    np.testing.assert_array_equal(out["x"][sel.w_src], r["x0"][sel.w_pos])
    dropped = np.setdiff1d(np.arange(mpc.n_w), sel.w_src)
    assert np.all(np.isin(np.arange(mpc.n_w - 5, mpc.n_w), dropped))
    np.testing.assert_array_equal(out["x"][-5:], 0.25)
    np.testing.assert_array_equal(out["g"][np.setdiff1d(np.arange(mpc._g.numel()), sel.g_src)], 0.0)


def test_prebuild_builds_the_pair_sized_nlps_symbolically(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """prebuild() with pair_variants builds one NLP per number of enabled pairs (1 .. N k_max - 1), and never hands
    them to the NLP compiler (up to N k_max of them; the compiled NLPs are the slot-sized ones)."""
    import msv_controller.nmpc as nmpc_mod

    compiled: list[str] = []

    def no_compiler(name: str, *args: object, **kw: object) -> None:
        compiled.append(name)
        raise RuntimeError("no compiler in this test")

    monkeypatch.setattr(nmpc_mod, "compiled_nlpsol", no_compiler)
    mpc = PathFollowingNMPC(NMPCConfig(N=4, t_hor=10.0, k_max=1, pair_variants=True, compiled_nlp_dir=str(tmp_path)))
    mpc.prebuild()
    assert all((("pairs", n), False) in mpc._variants for n in (1, 2, 3))
    assert (("pairs", 4), False) not in mpc._variants  # 4 of 4 enabled: the slot-sized NLP is solved
    assert compiled and not any(name.startswith("nmpc_p") for name in compiled)
