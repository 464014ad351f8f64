"""The culling of an MPC iteration as geometry (msv_controller.culling_view) and as controller/culling markers."""

from __future__ import annotations

import numpy as np
import pytest

from msv_controller.culling_msg import culling_markers, culling_view_from_markers
from msv_controller.culling_view import OBSTACLE_OUTCOMES, VESSEL_OUTCOMES, culling_view
from msv_controller.nmpc import MPCStatus, NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.obstacles import Obstacle, polygon_world
from msv_ros.convert import MessageError

STRAIGHT = WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]])  # due north
BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])  # 100 m x 20 m hull, FRD
BUDGET = 20.0  # s: the iteration limit ends a solve, not the load of the machine


def _obstacle(mmsi: int, north: float, east: float) -> Obstacle:
    return Obstacle(mmsi=mmsi, t_report=0.0, position=np.array([north, east]), heading=0.0, sog=0.0, course=0.0,
                    polygon=BOX)


@pytest.fixture(scope="module")
def iteration() -> tuple[PathFollowingNMPC, object, list[Obstacle], np.ndarray]:
    """One solve among a moored ship 60 m beside the path ahead and one 400 m astern (out of the frustum)."""
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form="signed_distance", k_max=2, max_cpu_time=BUDGET))
    mpc.set_path(STRAIGHT)
    obs = [_obstacle(7, 250.0, 60.0), _obstacle(8, -400.0, 40.0)]
    x = mpc.model.initial_state()
    res = mpc.step(0.0, x, obs)
    assert res.status is MPCStatus.OPTIMAL
    return mpc, res, obs, x


def test_segments_per_outcome_are_the_cullings_counts(iteration) -> None:
    mpc, res, _, _ = iteration
    view = mpc.culling_view(res)
    assert view is not None and view.t == res.t0
    c = view.counts()
    for rule in ("frustum", "occlusion", "backface_obstacle", "backface_vessel"):
        assert c[rule] == res.culled_by[rule], rule
    assert res.culled_by["frustum"] > 0 and res.culled_by["backface_obstacle"] > 0  # the scene uses the rules
    assert c["kept_obstacle_faces"] == res.n_dual_mu_after
    assert c["kept_vessel_faces"] == res.n_dual_lambda_after
    n_st = mpc.cfg.N + mpc.cfg.terminal_collision_stages
    assert sum(view.obstacle_faces[k].shape[0] for k in OBSTACLE_OUTCOMES) == res.n_dual_mu_before == n_st * 2 * 4


def test_obstacle_faces_are_edges_of_the_predicted_polygons(iteration) -> None:
    mpc, res, obs, _ = iteration
    view = mpc.culling_view(res)
    corners = np.vstack([polygon_world(o.position, o.heading, o.polygon) for o in obs])  # moored: fixed
    edges = {10.0, 20.0, 100.0}  # its own edges' lengths, nothing across the polygon
    for k in OBSTACLE_OUTCOMES:
        seg = view.obstacle_faces[k]
        d = np.linalg.norm(seg[:, :, None, :] - corners[None, None], axis=-1).min(axis=-1)
        assert np.all(d < 1e-6), k
        lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
        assert all(min(abs(length - e) for e in edges) < 1e-6 for length in lengths)
    # the ship astern is behind the view frustum's near plane: every one of its faces is culled, by the frustum
    astern = view.obstacle_faces["frustum"]
    assert np.any(astern[:, :, 0] < -300.0)
    assert not np.any(view.obstacle_faces["kept"][:, :, 0] < -300.0)


def test_own_faces_sit_at_the_planned_poses(iteration) -> None:
    mpc, res, _, x = iteration
    view = mpc.culling_view(res)
    hull = np.asarray(mpc.model.geometry.footprint, dtype=float)
    hull_edges = np.linalg.norm(np.roll(hull, -1, axis=0) - hull, axis=1)
    planned = res.x_pred[1:, :2]
    for k in VESSEL_OUTCOMES:
        seg = view.vessel_faces[k]
        lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
        assert np.all(np.min(np.abs(lengths[:, None] - hull_edges[None]), axis=1) < 1e-6), k
        mid = seg.mean(axis=1)  # within a half hull length of a planned position (or a terminal pose beyond)
        reach = 0.5 * np.linalg.norm(hull, axis=1).max() * 2
        d = np.linalg.norm(mid[:, None] - planned[None], axis=-1).min(axis=1)
        assert np.all((d <= reach) | (mid[:, 0] > planned[-1, 0])), k
    np.testing.assert_allclose(view.reference_points, STRAIGHT.point(res.theta_pred), atol=1e-9)
    np.testing.assert_allclose(view.radar_center, x[:2])
    assert view.radar_range == mpc.cfg.radar_range


def test_without_culling_every_face_is_kept() -> None:
    mpc = PathFollowingNMPC(NMPCConfig(constraint_form="signed_distance", k_max=1, culling=False,
                                       max_cpu_time=BUDGET))
    mpc.set_path(STRAIGHT)
    res = mpc.step(0.0, mpc.model.initial_state(), [_obstacle(7, 250.0, 60.0)])
    view = mpc.culling_view(res)
    c = view.counts()
    assert c["frustum"] == c["occlusion"] == c["backface_obstacle"] == c["backface_vessel"] == 0
    assert c["kept_obstacle_faces"] == res.n_dual_mu_before
    assert c["kept_vessel_faces"] == res.n_dual_lambda_before


def test_no_view_for_an_iteration_that_fell_back_before_its_obstacles() -> None:
    mpc = PathFollowingNMPC(NMPCConfig(k_max=1, max_cpu_time=BUDGET))
    mpc.set_path(STRAIGHT)
    x = mpc.model.initial_state()
    mpc.step(0.0, x, [_obstacle(7, 250.0, 60.0)])
    bad = mpc.step(mpc.cfg.dt, np.full(6, np.nan))
    assert bad.status is MPCStatus.INVALID_INPUT
    assert mpc.culling_view(bad) is None
    assert PathFollowingNMPC(NMPCConfig(k_max=0)).culling_view(bad) is None  # no obstacle slots


def test_markers_round_trip(iteration) -> None:
    mpc, res, _, _ = iteration
    view = mpc.culling_view(res)
    msg = culling_markers(view)
    assert msg.markers[0].action == 3  # DELETEALL first: a viewer drops the previous iteration
    assert {m.header.frame_id for m in msg.markers} == {"map"}
    back = culling_view_from_markers(msg)
    assert back.t == pytest.approx(view.t, abs=1e-9)
    for k in OBSTACLE_OUTCOMES:
        np.testing.assert_allclose(back.obstacle_faces[k], view.obstacle_faces[k], atol=1e-9)
    for k in VESSEL_OUTCOMES:
        np.testing.assert_allclose(back.vessel_faces[k], view.vessel_faces[k], atol=1e-9)
    np.testing.assert_allclose(back.reference_points, view.reference_points, atol=1e-9)
    np.testing.assert_allclose(back.radar_center, view.radar_center, atol=1e-6)
    assert back.radar_range == pytest.approx(view.radar_range, rel=1e-9)
    # ENU in the message: x = east, y = north
    kept = next(m for m in msg.markers if m.ns == "obstacle_faces/kept")
    assert kept.points[0].x == pytest.approx(view.obstacle_faces["kept"][0, 0, 1])
    assert kept.points[0].y == pytest.approx(view.obstacle_faces["kept"][0, 0, 0])


def test_non_finite_geometry_is_refused() -> None:
    seg = {"kept": np.array([[[0.0, 0.0], [np.nan, 1.0]]])}
    view = culling_view(1.0, {}, None, None, np.zeros((0, 3)), np.zeros(2))
    view.obstacle_faces = seg
    with pytest.raises(MessageError, match="non-finite"):
        culling_markers(view)
    odd = culling_markers(culling_view(1.0, {}, None, None, np.zeros((0, 3)), np.zeros(2)))
    odd.markers[1].points = odd.markers[1].points + [odd.markers[0].pose.position]  # 1 point: half a face
    with pytest.raises(MessageError, match="odd number"):
        culling_view_from_markers(odd)
    with pytest.raises(ValueError, match="stages"):
        culling_view(1.0, {0: np.zeros((3, 4, 2))}, None, None, np.zeros((2, 3)), np.zeros(2))
