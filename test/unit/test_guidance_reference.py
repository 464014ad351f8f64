"""DP set-points and the third-order reference filter (msv_guidance.reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from msv_guidance.reference import (
    ReferenceFilterConfig,
    ReferenceTrajectory,
    Setpoint,
    parse_setpoints,
    sample_reference,
)

CFG = ReferenceFilterConfig(omega_n=(0.3, 0.2, 0.5), zeta=(1.0, 1.0, 1.0))
STEPS = [0.0, 0.0, 0.0, 0.0, 2.0, 3.0, -2.0, 40.0]  # [t, x, y, psi_deg] x 2: a move at t = 2 s


def test_parse_setpoints_converts_degrees_and_validates() -> None:
    sp = parse_setpoints(STEPS)
    assert [s.t for s in sp] == [0.0, 2.0]
    np.testing.assert_allclose(sp[1].eta, [3.0, -2.0, math.radians(40.0)])
    with pytest.raises(ValueError, match="groups of 4"):
        parse_setpoints([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="groups of 4"):
        parse_setpoints([])
    with pytest.raises(ValueError, match="strictly increasing"):
        parse_setpoints([0.0, 0, 0, 0, 0.0, 1, 1, 0])
    with pytest.raises(ValueError, match="non-finite"):
        parse_setpoints([0.0, float("nan"), 0, 0])
    with pytest.raises(ValueError, match="omega_n"):
        ReferenceFilterConfig(omega_n=(0.1, -0.1, 0.2))


def test_constant_setpoint_gives_constant_reference_with_zero_derivatives() -> None:
    """Tab. 9.2 / (9.1)-(9.2): eta* = 0 for all t, all derivatives 0."""
    ref = sample_reference(parse_setpoints([0.0, 0.0, 0.0, 0.0]), CFG, 35.0, 0.05)
    assert ref.t.size == 701 and ref.t[-1] == pytest.approx(35.0)
    assert np.all(ref.eta == 0.0) and np.all(ref.eta_dot == 0.0) and np.all(ref.eta_ddot == 0.0)
    ref2 = sample_reference([Setpoint(0.0, np.array([1.0, -2.0, 0.5]))], CFG, 10.0, 0.05)
    np.testing.assert_array_equal(ref2.eta, np.tile([1.0, -2.0, 0.5], (ref2.t.size, 1)))
    assert np.all(ref2.eta_dot == 0.0) and np.all(ref2.eta_ddot == 0.0)


def test_filter_equals_the_ode_solution() -> None:
    """Exact discretization against an independent integration of the filter ODE (one DOF, step at t = 2 s)."""
    ref = sample_reference(parse_setpoints(STEPS), CFG, 30.0, 0.05)
    w, z, r = 0.3, 1.0, 3.0

    def rhs(t, s):
        rr = r if t >= 2.0 else 0.0
        return [s[1], s[2], w**3 * (rr - s[0]) - (2 * z + 1) * w**2 * s[1] - (2 * z + 1) * w * s[2]]

    sol = solve_ivp(rhs, (0.0, 30.0), [0, 0, 0], t_eval=ref.t, rtol=1e-10, atol=1e-12, max_step=0.01)
    np.testing.assert_allclose(ref.eta[:, 0], sol.y[0], atol=1e-7)
    np.testing.assert_allclose(ref.eta_dot[:, 0], sol.y[1], atol=1e-7)
    np.testing.assert_allclose(ref.eta_ddot[:, 0], sol.y[2], atol=1e-7)


def test_output_is_twice_continuously_differentiable() -> None:
    """Derivatives are consistent and the acceleration has no jump: max |Delta a| shrinks with the grid."""
    sp = parse_setpoints(STEPS)
    jumps = []
    for dt in (0.02, 0.01, 0.005):
        ref = sample_reference(sp, CFG, 30.0, dt)
        np.testing.assert_allclose(np.gradient(ref.eta, dt, axis=0), ref.eta_dot, atol=5 * dt)
        np.testing.assert_allclose(np.gradient(ref.eta_dot, dt, axis=0), ref.eta_ddot, atol=5 * dt)
        jumps.append(np.max(np.abs(np.diff(ref.eta_ddot, axis=0))))
    # continuous acceleration: the largest step-to-step change is jerk * dt, halving with dt
    assert jumps[1] == pytest.approx(jumps[0] / 2, rel=0.1)
    assert jumps[2] == pytest.approx(jumps[1] / 2, rel=0.1)
    # and bounded by the initial jerk omega^3 * step of the fastest DOF (psi: 0.5^3 * 40 deg)
    assert jumps[2] <= 0.5**3 * math.radians(40.0) * 0.005 * 1.01


def test_settles_without_overshoot_for_zeta_one() -> None:
    ref = sample_reference(parse_setpoints(STEPS), CFG, 80.0, 0.05)
    target = np.array([3.0, -2.0, math.radians(40.0)])
    np.testing.assert_allclose(ref.eta[-1], target, atol=1e-3)
    np.testing.assert_allclose(ref.eta_dot[-1], 0.0, atol=1e-3)
    # monotone approach: never beyond the target and never moving backwards
    frac = ref.eta / target
    assert np.all(frac <= 1.0 + 1e-12) and np.all(frac >= -1e-12)
    assert np.all(np.sign(ref.eta_dot) * np.sign(target) >= 0)
    # nothing moves before the set-point time (t = 2 s)
    assert np.all(ref.eta[ref.t <= 2.0] == 0.0)
    # an underdamped filter overshoots (the test tells the two apart)
    under = sample_reference(parse_setpoints(STEPS), ReferenceFilterConfig(zeta=(0.4, 0.4, 0.4)), 80.0, 0.05)
    assert np.max(under.eta[:, 0]) > 3.0 + 1e-3


def test_heading_takes_the_shortest_angle() -> None:
    sp = parse_setpoints([0.0, 0.0, 0.0, 170.0, 1.0, 0.0, 0.0, -170.0])
    ref = sample_reference(sp, CFG, 60.0, 0.05)
    psi = ref.eta[:, 2]
    # 170 -> 190 deg (= -170): +20 deg through 180, not -340 deg
    assert math.degrees(psi[-1]) == pytest.approx(190.0, abs=0.01)
    assert np.all(np.diff(psi) >= -1e-12)
    assert math.degrees(psi.max() - psi.min()) < 20.0 + 1e-6


def test_interpolation_between_samples_and_hold_after_the_end() -> None:
    sp = parse_setpoints(STEPS)
    coarse = sample_reference(sp, CFG, 20.0, 0.05)
    fine = sample_reference(sp, CFG, 20.0, 0.005)
    traj = ReferenceTrajectory(coarse.t, coarse.eta, coarse.eta_dot, coarse.eta_ddot)
    for k in range(3, fine.t.size - 1, 37):
        eta, eta_dot, eta_ddot = traj.evaluate(float(fine.t[k]))
        np.testing.assert_allclose(eta, fine.eta[k], atol=1e-6)
        np.testing.assert_allclose(eta_dot, fine.eta_dot[k], atol=1e-5)
        np.testing.assert_allclose(eta_ddot, fine.eta_ddot[k], atol=2e-3)
    # at a sample time exactly the sample
    eta, eta_dot, eta_ddot = traj.evaluate(float(coarse.t[100]))
    np.testing.assert_allclose(eta, coarse.eta[100], atol=1e-12)
    np.testing.assert_allclose(eta_ddot, coarse.eta_ddot[100], atol=1e-12)
    # after the end: the last pose, stationary
    eta, eta_dot, eta_ddot = traj.evaluate(1e3)
    np.testing.assert_allclose(eta, coarse.eta[-1])
    assert np.all(eta_dot == 0.0) and np.all(eta_ddot == 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        ReferenceTrajectory(np.array([0.0, 0.0]), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)))


def test_evaluation_equals_scipys_hermite_spline_and_linear_interpolation() -> None:
    # evaluate() reads scipy's piecewise-polynomial coefficients itself (one t per call); the numbers must be
    # those of CubicHermiteSpline.__call__ (same summation order: bit-identical) and of np.interp for eta_ddot
    from scipy.interpolate import CubicHermiteSpline

    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.01, 0.2, 60))
    eta, eta_dot, eta_ddot = (rng.normal(size=(60, 3)) for _ in range(3))
    traj = ReferenceTrajectory(t, eta, eta_dot, eta_ddot)
    spline = CubicHermiteSpline(t, np.hstack((eta, eta_dot)), np.hstack((eta_dot, eta_ddot)), axis=0)
    tq = np.r_[t[1:-1], rng.uniform(t[0], t[-1], 400)]  # every inner sample time and points between
    got = np.array([np.concatenate(traj.evaluate(float(x))) for x in tq])
    assert np.array_equal(got[:, :6], spline(tq))
    linear = np.stack([np.interp(tq, t, eta_ddot[:, j]) for j in range(3)], axis=1)
    np.testing.assert_allclose(got[:, 6:], linear, rtol=0, atol=1e-13)
