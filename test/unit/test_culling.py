"""Culling rules of Sec. 7.5 on hand-made scenes whose answer is known."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from msv_controller.collision import CollisionConstraintSet, ConstraintForm, VesselShape
from msv_controller.culling import (
    CullingConfig,
    CullingResult,
    cull,
    input_sequences,
    solid_angle,
    translate_over_horizon,
)
from msv_controller.geometry import ConvexPolygon

N_ST = 5
SHIP = VesselShape.ship(40.0, 10.0)  # body origin at the centre, bow at +20 m
POINT = VesselShape.singleton()


def straight(speed: float = 5.0, psi: float = 0.0, n: int = N_ST) -> tuple[np.ndarray, np.ndarray]:
    """Poses and world velocities of a vessel moving along psi from the origin (dt = 2 s)."""
    d = np.array([np.cos(psi), np.sin(psi)])
    t = 2.0 * np.arange(n)
    pos = t[:, None] * speed * d
    return np.column_stack([pos, np.full(n, psi)]), np.tile(speed * d, (n, 1))


def square(cx: float, cy: float, size: float = 20.0) -> np.ndarray:
    return ConvexPolygon.rectangle(size, size, center=(cx, cy)).vertices  # faces: 0 -y, 1 +x, 2 +y, 3 -x


def only(rule: str, **kw: object) -> CullingConfig:
    flags = {"frustum": False, "occlusion": False, "backface_obstacle": False, "backface_vessel": False}
    flags[rule] = True
    return CullingConfig(**flags, **kw)  # type: ignore[arg-type]


def test_obstacle_behind_is_frustum_culled_and_one_on_the_path_kept() -> None:
    poses, vel = straight()
    behind, on_path = square(-150.0, 0.0), square(120.0, 0.0)
    r = cull(SHIP, poses, vel, [behind, on_path], only("frustum"))
    assert not r.pair_enabled[0].any() and r.counts["n_obstacles_after"] == 1
    assert np.all(r.removed_by[0] == 1)
    assert r.pair_enabled[1].all() and r.keep_mu[1].all()
    assert r.counts["frustum"] == 4 * N_ST
    assert r.counts["n_mu_after"] == 4 * N_ST and r.counts["n_lambda_after"] == 5 * N_ST


def test_frustum_far_side_and_near_planes() -> None:
    poses, vel = straight(speed=1.0, n=1)  # vessel at the origin heading north (+x)
    cfg = only("frustum")
    cases = {
        (250.0, 0.0): False,  # beyond the 200 m far plane
        (150.0, 0.0): True,  # inside
        (0.0, 40.0): True,  # abeam but within the 50 m side offset (face at y = 30)
        (0.0, 90.0): False,  # abeam beyond the side plane (45 deg half angle from y = 50 at x = 0)
        (100.0, 120.0): True,  # ahead-right: the side plane has widened to y = 150 at x = 100
        (-45.0, 0.0): False,  # entirely behind the stern (near plane at x = -20)
        (-25.0, 0.0): True,  # straddles the near plane
    }
    r = cull(SHIP, poses, vel, [square(*c) for c in cases], cfg)
    for i, (c, visible) in enumerate(cases.items()):
        assert bool(r.pair_enabled[i, 0]) == visible, c
    # a face partially culled: the far face of an obstacle that crosses the far plane
    r = cull(SHIP, poses, vel, [square(200.0, 0.0, size=30.0)], cfg)  # x in [185, 215]
    np.testing.assert_array_equal(r.keep_mu[0][0], [True, False, True, True])  # +x face at 215 m culled


def test_frustum_skipped_when_not_moving() -> None:
    poses, vel = straight(speed=0.0, n=1)
    r = cull(SHIP, poses, vel, [square(-150.0, 0.0)], only("frustum"))
    assert r.pair_enabled[0, 0] and r.counts["frustum"] == 0


def test_conservative_over_the_input_sequences() -> None:
    """Culled only if culled for every predicted state: behind in one sequence, ahead in another -> kept."""
    p_n, v_n = straight(psi=0.0)
    p_s, v_s = straight(psi=np.pi)
    obstacle = square(-150.0, 0.0)
    assert not cull(SHIP, p_n, v_n, [obstacle], only("frustum")).pair_enabled.any()
    r = cull(SHIP, np.stack([p_n, p_s]), np.stack([v_n, v_s]), [obstacle], only("frustum"))
    assert r.pair_enabled[0].all()  # sequence 2 (heading south) sees it ahead
    r = cull(SHIP, np.stack([p_n, p_n]), np.stack([v_n, v_n]), [obstacle], only("frustum"))
    assert not r.pair_enabled.any()


def test_solid_angle_head_on_reference() -> None:
    # square side 2 at distance d from the apex, seen head on: chord 2, cos 1, distance d + 1 -> 2 / (d + 1)
    for d in (1.0, 5.0, 20.0):
        omega, chord = solid_angle(square(d + 1.0, 0.0, size=2.0), np.zeros(2))
        assert omega == pytest.approx(2.0 / (d + 1.0))
        np.testing.assert_allclose(np.sort(chord[:, 1]), [-1.0, 1.0])
        np.testing.assert_allclose(chord[:, 0], [d, d])
    assert solid_angle(square(0.0, 0.0), np.zeros(2)) == (0.0, None)  # apex inside: no front face


def test_solid_angle_of_a_hull_peaks_at_twice_its_aspect_ratio() -> None:
    """(7.60) on a rectangle L x B seen from outside is at most L / (B/2 + d), reached at distance d from the
    middle of a long side; so Tab. 10.2's Omega_min = 15 makes no hull with L / B < 7.5 an occluder, at any
    distance (docs/BENCHMARKS.md, section occlusion)."""
    L, B = 160.0, 23.0
    hull = ConvexPolygon.rectangle(L, B).vertices  # x in [-80, 80], y in [-11.5, 11.5]
    for d in (0.01, 0.5, 5.0, 50.0):
        omega, chord = solid_angle(hull, np.array([0.0, B / 2 + d]))
        assert omega == pytest.approx(L / (B / 2 + d))
        np.testing.assert_allclose(np.sort(chord[:, 0]), [-L / 2, L / 2])
    # every apex on a ring 0.5 m outside the hull (faces shifted outwards, corners rounded)
    ang = np.linspace(0.0, 2.0 * np.pi, 721)
    ring = [np.array([x, sy * (B / 2 + 0.5)]) for x in np.linspace(-L / 2, L / 2, 401) for sy in (-1, 1)]
    ring += [np.array([sx * (L / 2 + 0.5), y]) for y in np.linspace(-B / 2, B / 2, 51) for sx in (-1, 1)]
    ring += [np.array([sx * L / 2, sy * B / 2]) + 0.5 * np.array([np.cos(a), np.sin(a)])
             for a in ang for sx in (-1, 1) for sy in (-1, 1) if sx * np.cos(a) >= 0 and sy * np.sin(a) >= 0]
    omegas = np.array([solid_angle(hull, p)[0] for p in ring])
    assert omegas.max() == pytest.approx(L / (B / 2 + 0.5), rel=1e-9)
    assert omegas.max() < 15.0
    # clockwise vertices (e.g. a NED footprint as AIS draws it) are refused, not measured with inward normals
    with pytest.raises(ValueError, match="counter-clockwise"):
        solid_angle(hull[::-1], np.array([0.0, B / 2 + 1.0]))


def test_obstacle_hidden_behind_big_occluder_is_occlusion_culled() -> None:
    poses, vel = straight(speed=1.0, n=1)
    wall = ConvexPolygon.rectangle(4.0, 400.0, center=(12.0, 0.0)).vertices  # x in [10, 14], y in [-200, 200]
    hidden, beside = square(100.0, 0.0), square(0.0, 260.0)
    omega, _ = solid_angle(wall, np.zeros(2))
    assert omega == pytest.approx(400.0 * 12.0 / 12.0**2)  # (7.60): 33 > Omega_min = 15 (Tab. 10.2)
    r = cull(POINT, poses, vel, [wall, hidden, beside], only("occlusion"))
    assert not r.pair_enabled[1, 0] and np.all(r.removed_by[1] == 2)
    assert r.keep_mu[2].all()  # beside the wall, not behind its chord
    # the occluder keeps its visible face (-x, towards the apex); its other faces lie in its own shadow
    np.testing.assert_array_equal(r.keep_mu[0][0], [False, False, False, True])
    assert r.counts["occlusion"] == 4 + 3
    # a threshold above the wall's measure makes it no occluder
    r = cull(POINT, poses, vel, [wall, hidden], only("occlusion", solid_angle_min=40.0))
    assert r.keep_mu[1].all() and r.counts["occlusion"] == 0


def test_partially_hidden_obstacle_keeps_visible_faces() -> None:
    """Square straddling the shadow's edge |y| = 20 x: faces with both vertices in the shadow are culled."""
    poses, vel = straight(speed=1.0, n=1)
    wall = ConvexPolygon.rectangle(4.0, 400.0, center=(12.0, 0.0)).vertices
    straddle = ConvexPolygon.rectangle(40.0, 40.0, center=(40.0, 400.0)).vertices  # x in [20, 60], y in [380, 420]
    r = cull(POINT, poses, vel, [wall, straddle], only("occlusion"))
    # vertex (20, 420) is outside the cone (420 > 20 * 20): faces 2 and 3 touch it and stay; face 1 is culled.
    # Face 0 lies in the shadow too but carries the dual certificate (the closest point is its vertex
    # (20, 380), normal cone of faces 3 and 0), so the certificate guard keeps it
    np.testing.assert_array_equal(r.keep_mu[1][0], [True, False, True, True])
    assert r.counts["occlusion"] == 3 + 1  # the wall's three faces behind its chord, face 1


def test_backface_obstacle_faces() -> None:
    """Point west (-x) of a square: only the face with normal -x faces it (7.61a)."""
    poses = np.array([[-50.0, 0.0, 0.0]])
    vel = np.array([[1.0, 0.0]])
    r = cull(POINT, poses, vel, [square(0.0, 0.0)], only("backface_obstacle"))
    np.testing.assert_array_equal(r.keep_mu[0][0], [False, False, False, True])
    assert r.counts["backface_obstacle"] == 3
    # the ship (beam 10 < 20) stays within the square's y extent: the same answer
    r = cull(SHIP, poses, vel, [square(0.0, 0.0)], only("backface_obstacle"))
    np.testing.assert_array_equal(r.keep_mu[0][0], [False, False, False, True])
    # a ship wider than the obstacle sees its side faces too
    wide = VesselShape.ship(40.0, 30.0)
    r = cull(wide, poses, vel, [square(0.0, 0.0)], only("backface_obstacle"))
    np.testing.assert_array_equal(r.keep_mu[0][0], [True, False, True, True])
    # guard: a vessel inside the obstacle would cull every face; then none is culled
    r = cull(POINT, np.array([[0.0, 0.0, 0.0]]), vel, [square(0.0, 0.0)], only("backface_obstacle"))
    assert r.keep_mu[0].all()


def test_backface_vessel_faces() -> None:
    """Obstacle dead ahead: the ship's bow faces see it, the stern and the sides do not (7.61b)."""
    poses = np.array([[0.0, 0.0, 0.0]])
    vel = np.array([[1.0, 0.0]])
    r = cull(SHIP, poses, vel, [square(100.0, 0.0, size=4.0)], only("backface_vessel"))
    # ship faces (body frame, CCW): 0 starboard side (-y) ... see VesselShape.ship: stern (-x) is the last face
    normals = SHIP.polygon.A  # type: ignore[union-attr]
    expect = normals @ np.array([1.0, 0.0]) > 0.0  # faces with a forward component
    np.testing.assert_array_equal(r.keep_lam[0][0], expect)
    assert r.counts["backface_vessel"] == int((~expect).sum())
    # heading east (psi = 90 deg) with the obstacle to the west: it is astern, only the stern face sees it
    r = cull(SHIP, np.array([[0.0, 0.0, np.pi / 2]]), vel, [square(0.0, -100.0, size=4.0)], only("backface_vessel"))
    world = normals @ np.array([[0.0, -1.0], [1.0, 0.0]]).T  # rows R(pi/2) a~
    np.testing.assert_array_equal(r.keep_lam[0][0], world @ np.array([0.0, -1.0]) > 0.0)


def test_counts_are_consistent_and_match_the_nlp_bounds() -> None:
    rng = np.random.default_rng(5)
    P = np.stack([straight(psi=p)[0] for p in (0.0, -0.2, 0.2)])
    V = np.stack([straight(psi=p)[1] for p in (0.0, -0.2, 0.2)])
    times = 2.0 * np.arange(N_ST)
    obstacles = [translate_over_horizon(ConvexPolygon.from_points(c + rng.normal(0, 8, (6, 2))).vertices,
                                        rng.normal(0, 2, 2), times) for c in rng.uniform(-150, 250, (6, 2))]
    r = cull(SHIP, P, V, obstacles)
    c = r.counts
    n_faces = [o.shape[1] for o in obstacles]
    assert c["n_mu_before"] == N_ST * sum(n_faces) and c["n_lambda_before"] == N_ST * 5 * len(obstacles)
    assert c["n_mu_before"] - c["n_mu_after"] == c["frustum"] + c["occlusion"] + c["backface_obstacle"]
    assert c["n_mu_after"] == sum(int(km[en].sum()) for km, en in zip(r.keep_mu, r.pair_enabled, strict=True))
    assert 0.0 < r.dual_reduction < 1.0
    # the NLP sees exactly these counts as free dual variables
    etas = [ca.SX.sym(f"eta{k}", 3) for k in range(N_ST)]
    cs = CollisionConstraintSet(ConstraintForm.DISTANCE, SHIP, etas, n_slots=len(obstacles), n_faces=8, d_safe=3.0)
    polys = [[ConvexPolygon.from_vertices(o[k]) for o in obstacles] for k in range(N_ST)]
    lbw, ubw, _, _ = cs.bounds(r, polys)
    assert cs.active_counts(lbw, ubw) == {"n_mu": c["n_mu_after"], "n_lambda": c["n_lambda_after"]}
    lbw0, ubw0, _, _ = cs.bounds(None, polys)
    assert cs.active_counts(lbw0, ubw0) == {"n_mu": c["n_mu_before"], "n_lambda": c["n_lambda_before"]}


@pytest.mark.parametrize("form", list(ConstraintForm))
def test_set_bounds_are_the_blocks_bounds(form) -> None:
    """CollisionConstraintSet.bounds (decided per block, applied at once) equals DualBlock.bounds of every
    block, for random culling decisions, an empty slot, a pair that loses every face and one that loses every
    vessel face."""
    rng = np.random.default_rng(11)
    n_st, n_slots, L = 4, 3, SHIP.n_faces
    etas = [ca.SX.sym(f"eta{k}", 3) for k in range(n_st)]
    cs = CollisionConstraintSet(form, SHIP, etas, n_slots=n_slots, n_faces=8, d_safe=3.0)
    faces = [5, 8]  # slots 0 and 1 hold a pentagon and an octagon, slot 2 is empty
    polys = [[ConvexPolygon.from_points(rng.normal(0, 20, (40, 2)) if m == 8 else
                                        np.array([[np.cos(a), np.sin(a)] for a in 2 * np.pi * np.arange(5) / 5]))
              for m in faces] + [None] for _ in range(n_st)]
    faces = [polys[0][0].n_faces, polys[0][1].n_faces]
    keep_mu = [rng.random((n_st, m)) < 0.5 for m in faces]
    keep_lam = [rng.random((n_st, L)) < 0.5 for _ in faces]
    keep_mu[0][1] = False  # slot 0, stage 1: every face culled
    keep_lam[1][2] = False  # slot 1, stage 2: every vessel face culled (all are kept then)
    enabled = rng.random((2, n_st)) < 0.8
    r = CullingResult(keep_mu, keep_lam, enabled, [np.zeros((n_st, m), dtype=np.int8) for m in faces])
    n_faces = np.array([[0 if p is None else p.n_faces for p in row] for row in polys])
    for culling in (r, None):
        lbw, ubw, lbg, ubg = cs.bounds(culling, polys)
        for got, exp in zip(cs.bounds(culling, n_faces=n_faces), (lbw, ubw, lbg, ubg), strict=True):
            np.testing.assert_array_equal(got, exp)  # the face counts instead of the polygons
        for k in range(n_st):
            for i in range(n_slots):
                blk, poly = cs.blocks[k][i], polys[k][i]
                if culling is not None and i < 2:
                    want = blk.bounds(keep_mu[i][k], keep_lam[i][k], bool(enabled[i, k]))
                else:
                    want = blk.bounds(None if poly is None else np.ones(poly.n_faces, bool), None,
                                      poly is not None and culling is None)
                ws, gs = cs.w_slice(k, i), cs.g_slice(k, i)
                for got, exp in zip((lbw[ws], ubw[ws], lbg[gs], ubg[gs]), want, strict=True):
                    np.testing.assert_array_equal(got, exp)


def test_input_sequences_757() -> None:
    u = input_sequences(0.1, -0.5, 0.5, 0.1, 2.0, 4)
    np.testing.assert_allclose(u[0], [0.1] * 5)
    np.testing.assert_allclose(u[1], [0.1, -0.1, -0.3, -0.5, -0.5])
    np.testing.assert_allclose(u[2], [0.1, 0.3, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="u_min <= u_max"):
        input_sequences(0.0, 1.0, -1.0, 0.1, 1.0, 3)


def test_bad_input_raises() -> None:
    poses, vel = straight()
    with pytest.raises(ValueError, match="NaN"):
        cull(SHIP, np.where(poses == poses[1, 0], np.nan, poses), vel, [square(0.0, 0.0)])
    with pytest.raises(ValueError, match="counter-clockwise"):
        cull(SHIP, poses, vel, [square(0.0, 0.0)[::-1]])
    with pytest.raises(ValueError, match=r"velocities \(S, n, 2\)"):
        cull(SHIP, poses, vel[:2], [square(0.0, 0.0)])
    with pytest.raises(ValueError, match="view_angle"):
        CullingConfig(view_angle=2.0)


def test_kept_faces_still_certify_the_exact_signed_distance_at_every_predicted_state() -> None:
    """Certificate guard: after culling, the dual certificate with only the kept faces attains sd exactly.

    Without the guard, partial frustum culling plus vessel backface culling left relaxed (unbounded) polygons
    without any dual certificate, which made the MPC's NLP infeasible (scripts/bench_collision.py).
    """
    from msv_controller.collision import dual_certificate
    from msv_controller.geometry import signed_distance

    rng = np.random.default_rng(7)
    n = 6
    for trial in range(4):
        psis = [(0.0, -0.3, 0.3), (0.2, 0.0, 0.4), (-0.5, -0.8, -0.2), (1.0, 0.7, 1.3)][trial]
        P = np.stack([straight(speed=8.0, psi=p, n=n)[0] for p in psis])
        V = np.stack([straight(speed=8.0, psi=p, n=n)[1] for p in psis])
        obstacles = [translate_over_horizon(ConvexPolygon.from_points(c + rng.normal(0, 15, (7, 2))).vertices,
                                            rng.normal(0, 3, 2), 2.0 * np.arange(n))
                     for c in rng.uniform(-100, 300, (8, 2))]
        r = cull(SHIP, P, V, obstacles)
        assert r.dual_reduction > 0.2
        checked = 0
        for i, ov in enumerate(obstacles):
            for k in np.flatnonzero(r.pair_enabled[i]):
                poly = ConvexPolygon.from_vertices(ov[k])
                for s in range(3):
                    w = dual_certificate(ConstraintForm.DISTANCE, SHIP, P[s, k], poly.A, poly.b, 0.0,
                                         keep_mu=r.keep_mu[i][k], keep_lam=r.keep_lam[i][k])
                    mu, lam = w[: poly.n_faces], w[poly.n_faces:]
                    vp = SHIP.polygon.transformed(P[s, k])  # type: ignore[union-attr]
                    assert np.all(mu[~r.keep_mu[i][k]] == 0) and np.all(lam[~r.keep_lam[i][k]] == 0)
                    np.testing.assert_allclose(poly.A.T @ mu + vp.A.T @ lam, 0.0, atol=1e-9)
                    sd = signed_distance(poly.vertices, vp.vertices)
                    assert -poly.b @ mu - vp.b @ lam == pytest.approx(sd, abs=1e-6)
                    checked += 1
        assert checked > 20


def _random_scene(rng: np.random.Generator, n: int, n_obstacles: int) -> tuple[np.ndarray, np.ndarray, list]:
    """Three predicted states along nearby headings and moving obstacles with 3 to 7 vertices."""
    psis = rng.uniform(-0.5, 0.5) + np.array([0.0, -0.3, 0.3])
    P = np.stack([straight(speed=8.0, psi=p, n=n)[0] for p in psis])
    V = np.stack([straight(speed=8.0, psi=p, n=n)[1] for p in psis])
    obstacles = []
    for c in rng.uniform(-150, 300, (n_obstacles, 2)):
        m = int(rng.integers(3, 8))
        ang = np.sort(rng.uniform(0, 2 * np.pi, m))
        verts = c + rng.uniform(5, 40) * np.column_stack([np.cos(ang), np.sin(ang)])  # convex, CCW
        obstacles.append(translate_over_horizon(verts, rng.normal(0, 3, 2), 2.0 * np.arange(n)))
    return P, V, obstacles


@pytest.mark.parametrize("vessel", [SHIP, POINT], ids=["ship", "singleton"])
def test_obstacles_are_culled_as_if_alone(vessel: VesselShape) -> None:
    """The rules are evaluated on arrays of all obstacles with the same vertex count at once: without occlusion
    (the only rule that couples obstacles), each obstacle's result equals that of culling it alone, and the
    results come back in the input order however the vertex counts are mixed."""
    rng = np.random.default_rng(11)
    cfg = CullingConfig(occlusion=False)
    n_checked = 0
    for _ in range(6):
        P, V, obstacles = _random_scene(rng, 6, 9)
        r = cull(vessel, P, V, obstacles, cfg)
        assert len(r.keep_mu) == len(obstacles) and r.pair_enabled.shape == (len(obstacles), 6)
        total = {k: 0 for k in r.counts}
        for i, ov in enumerate(obstacles):
            alone = cull(vessel, P, V, [ov], cfg)
            assert r.keep_mu[i].shape == (6, ov.shape[1])
            np.testing.assert_array_equal(r.keep_mu[i], alone.keep_mu[0])
            np.testing.assert_array_equal(r.keep_lam[i], alone.keep_lam[0])
            np.testing.assert_array_equal(r.removed_by[i], alone.removed_by[0])
            np.testing.assert_array_equal(r.pair_enabled[i], alone.pair_enabled[0])
            for k, v in alone.counts.items():
                total[k] += v
            n_checked += int(alone.pair_enabled[0].any())
        assert {k: v for k, v in total.items()} == r.counts
    assert n_checked > 10  # obstacles that stay in at some stage, not only frustum-culled ones


def test_occlusion_is_independent_of_the_obstacle_order() -> None:
    """Occlusion couples the obstacles; permuting the input (and so the grouping by vertex count) permutes the
    results and changes nothing else."""
    rng = np.random.default_rng(5)
    P, V, obstacles = _random_scene(rng, 5, 10)
    wall = ConvexPolygon.rectangle(4.0, 3000.0, center=(110.0, 0.0)).vertices  # (7.60) about 27 from the start
    obstacles = [wall, *(ov + [150.0, 0.0] for ov in obstacles)]  # most of them behind the wall
    r = cull(SHIP, P, V, obstacles)
    assert r.counts["occlusion"] > 20
    perm = rng.permutation(len(obstacles))
    rp = cull(SHIP, P, V, [obstacles[j] for j in perm])
    assert rp.counts == r.counts
    for a, j in enumerate(perm):
        np.testing.assert_array_equal(rp.keep_mu[a], r.keep_mu[j])
        np.testing.assert_array_equal(rp.removed_by[a], r.removed_by[j])
        np.testing.assert_array_equal(rp.pair_enabled[a], r.pair_enabled[j])


def test_bad_obstacle_is_named_by_its_index_across_vertex_counts() -> None:
    poses, vel = straight()
    tri = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    bad = square(50.0, 0.0).copy()
    bad[2] = np.nan
    with pytest.raises(ValueError, match="obstacle 2: vertices contain NaN"):
        cull(SHIP, poses, vel, [square(0.0, 0.0), tri, bad, tri[::-1]])
    with pytest.raises(ValueError, match="obstacle 1: vertices must be convex"):
        cull(SHIP, poses, vel, [square(0.0, 0.0), tri[::-1], bad])


def test_translated_parameter_values_are_those_of_the_stage_polygons() -> None:
    """The NMPC passes each slot's obstacle as one polygon translated over the stages (A, B[k]); the parameters
    equal those of the per-stage polygons, with an empty slot and polygons padded to n_faces."""
    rng = np.random.default_rng(3)
    n_st, n_slots = 5, 3
    etas = [ca.SX.sym(f"eta{k}", 3) for k in range(n_st)]
    cs = CollisionConstraintSet(ConstraintForm.SIGNED_DISTANCE, SHIP, etas, n_slots=n_slots, n_faces=6, d_safe=3.0)
    base = {0: ConvexPolygon.from_points(rng.normal(0, 20, (7, 2))), 2: ConvexPolygon.rectangle(30.0, 8.0)}
    assert base[0].n_faces <= 6
    shift = {i: np.cumsum(rng.normal(0, 5, (n_st, 2)), axis=0) for i in base}
    polys = [[None if i not in base else
              ConvexPolygon(base[i].vertices + shift[i][k], base[i].A, base[i].b + base[i].A @ shift[i][k])
              for i in range(n_slots)] for k in range(n_st)]
    slots = {i: (p.A, np.stack([polys[k][i].b for k in range(n_st)])) for i, p in base.items()}
    np.testing.assert_array_equal(cs.translated_parameter_values(slots), cs.parameter_values(polys))


def test_proximity_guard_keeps_an_obstacle_the_rules_would_leave_out() -> None:
    """A target abeam of the stern lies outside the frustum (whose side planes narrow behind the body origin) and
    is left out entirely; with guard_radius it stays with all faces while it is that close, and the faces it
    keeps are not counted as culled."""
    poses, vel = straight(speed=5.0)  # moves 10 m per stage along +x
    abeam = square(-60.0, 45.0, size=10.0)  # 60 m behind the body origin, 45 m to starboard
    off = cull(SHIP, poses, vel, [abeam], only("frustum"))
    assert not off.pair_enabled[0].any() and off.counts["frustum"] == 4 * N_ST
    d = np.linalg.norm(abeam[None] - poses[:, None, :2], axis=-1).min(axis=1)  # per stage, growing
    radius = 0.5 * (d[1] + d[2])  # stages 0, 1 within, 2.. beyond
    on = cull(SHIP, poses, vel, [abeam], only("frustum", guard_radius=radius))
    np.testing.assert_array_equal(on.pair_enabled[0], d < radius)
    assert on.keep_mu[0][:2].all() and on.keep_lam[0][:2].all() and np.all(on.removed_by[0][:2] == 0)
    assert not on.keep_mu[0][2:].any()
    assert on.counts["guard_restored"] == 2 and on.counts["frustum"] == 4 * (N_ST - 2)
    assert on.counts["n_mu_after"] == 2 * 4 and on.counts["n_obstacles_after"] == 1
