"""NED/FRD <-> ENU/FLU conversion facts, both ways."""

from __future__ import annotations

import math

import numpy as np

from msv_model import frames
from msv_model.wind import (
    apparent_wind,
    apparent_wind_from_vector,
    apparent_wind_vector_body,
    true_wind_from_velocity,
    true_wind_velocity,
)


def test_pose_round_trip_and_facts() -> None:
    rng = np.random.default_rng(4)
    for eta in rng.uniform([-100, -100, -np.pi], [100, 100, np.pi], size=(100, 3)):
        back = frames.pose_enu_to_ned(frames.pose_ned_to_enu(eta))
        np.testing.assert_allclose(back[:2], eta[:2], atol=1e-12)
        assert abs(frames.wrap_angle(back[2] - eta[2])) < 1e-12
    # heading north (psi = 0) is yaw = +pi/2 in ENU; heading east (psi = pi/2) is yaw = 0
    np.testing.assert_allclose(frames.pose_ned_to_enu([10.0, 5.0, 0.0]), [5.0, 10.0, math.pi / 2])
    np.testing.assert_allclose(frames.pose_ned_to_enu([0.0, 0.0, math.pi / 2]), [0.0, 0.0, 0.0], atol=1e-15)


def test_body_and_world_vectors() -> None:
    # a starboard turn (r > 0 in FRD) is a negative yaw rate in FLU; sway to starboard is -y in FLU
    np.testing.assert_allclose(frames.body_frd_to_flu([1.0, 0.2, 0.1]), [1.0, -0.2, -0.1])
    np.testing.assert_allclose(frames.body_flu_to_frd(frames.body_frd_to_flu([1.0, 2.0, 3.0])), [1, 2, 3])
    # moving north in NED is +y in ENU
    np.testing.assert_allclose(frames.world_ned_to_enu([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])
    P = np.diag([1.0, 4.0, 9.0])
    np.testing.assert_allclose(frames.cov_world_ned_to_enu(P), np.diag([4.0, 1.0, 9.0]))


def test_quaternion_yaw_round_trip() -> None:
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert abs(frames.quaternion_to_yaw(*frames.yaw_to_quaternion(yaw)) - yaw) < 1e-12


def test_geodetic_round_trip() -> None:
    origin = (54.36658, 10.13914)
    ne = frames.geodetic_to_ned(54.36758, 10.13914, origin)
    assert 110 < ne[0] < 112 and abs(ne[1]) < 1e-6  # 0.001 deg of latitude ~ 111 m north
    ll = frames.ned_to_geodetic(ne[0], ne[1], origin)
    np.testing.assert_allclose(ll, [54.36758, 10.13914], atol=1e-9)


def test_wind_vector_conversions() -> None:
    V, beta = 2.0, -np.pi / 2
    vn, ve = true_wind_velocity(V, beta)  # from the west: air moves east
    np.testing.assert_allclose([vn, ve], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(true_wind_from_velocity(np.array([vn, ve])), [V, beta])
    Va, ga = apparent_wind(np.zeros(3), np.zeros(3), V, beta)
    np.testing.assert_allclose([Va, ga], [2.0, -np.pi / 2])  # at rest, heading north: from port
    vec = apparent_wind_vector_body(Va, ga)
    np.testing.assert_allclose(vec, [0.0, 2.0], atol=1e-12)  # air moves to starboard
    np.testing.assert_allclose(apparent_wind_from_vector(vec), [Va, ga])


def test_vector_maps_are_the_matrices_T_applied():
    """The 3-vector maps (a signed permutation, for speed) give exactly T_WORLD @ v and T_BODY @ v."""
    rng = np.random.default_rng(7)
    for v in (*rng.normal(size=(50, 3)) * 10.0, np.zeros(3), np.array([np.inf, -1.0, np.nan])):
        for f, T in ((frames.world_ned_to_enu, frames.T_WORLD), (frames.world_enu_to_ned, frames.T_WORLD),
                     (frames.body_frd_to_flu, frames.T_BODY), (frames.body_flu_to_frd, frames.T_BODY)):
            if np.isfinite(v).all():
                np.testing.assert_array_equal(f(v), T @ v)
            else:  # NaN/Inf pass through in place (a matrix product would smear them over 0 * Inf)
                np.testing.assert_array_equal(np.isnan(f(v)), np.isnan(v[np.abs(T).argmax(axis=1)]))
