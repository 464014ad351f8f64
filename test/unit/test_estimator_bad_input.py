"""Bad input to the estimator core (issue 2): NaN/Inf, duplicate/backwards stamps, 10 sigma outlier, 2 s dropout.

Each case is compared with a twin estimator that never saw the bad input: rejection must leave no trace.
"""

from __future__ import annotations

import numpy as np
import pytest

from msv_estimator.config import lumped_config
from msv_estimator.estimator import Estimator, MeasurementStatus, TickStatus
from msv_estimator.models import Channel, build_model
from msv_estimator.synthetic import run_estimator, simulate
from msv_model.cybership2 import CyberShip2

CS = CyberShip2()
CFG = lumped_config(seed=5)
MODEL = build_model(CFG, CS)
RUN = simulate(CS, CFG.x0, CFG.u0, 12.0, seed=55, d_ned=np.array([0.3, -0.2, 0.02]))


def _est() -> Estimator:
    return Estimator(CFG, model=MODEL)


def _baseline():
    est = _est()
    X, _ = run_estimator(est, RUN)
    return est, X


BASE_EST, BASE_X = _baseline()


def test_nan_and_inf_measurements_are_rejected_without_trace():
    bad_t = {2.0: np.nan, 6.0: np.inf}

    def hook(t, y):
        if round(t, 6) in bad_t:
            y[1] = bad_t[round(t, 6)]
        return y

    est = _est()
    X, _ = run_estimator(est, RUN, hook)
    assert est.counters["non_finite_measurements"] == 2
    # the twin without those two measurements
    twin = _est()
    Xt, _ = run_estimator(twin, RUN, lambda t, y: None if round(t, 6) in bad_t else y)
    np.testing.assert_allclose(X, Xt, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(X))


def test_nan_input_keeps_the_last_command():
    est = _est()
    est.step(0.0)
    assert est.set_input(np.array(CFG.u0), 0.0)
    assert not est.set_input(np.array([np.nan, 0, 0, 0, 0]), 0.01)
    assert not est.set_input(np.zeros(3), 0.01)
    assert est.counters["non_finite_inputs"] == 1 and est.counters["malformed_inputs"] == 1
    np.testing.assert_array_equal(est.u, CFG.u0)


def test_duplicate_and_backwards_stamps_are_ignored_and_counted():
    est = _est()
    est.step(0.0)
    y = RUN.y_pose[1]
    assert est.add_measurement(Channel.POSE, 0.05, y) is MeasurementStatus.BUFFERED
    assert est.add_measurement(Channel.POSE, 0.05, y + 1.0) is MeasurementStatus.DUPLICATE
    assert est.add_measurement(Channel.POSE, 0.04, y) is MeasurementStatus.BACKWARDS
    assert est.add_measurement(Channel.POSE, 0.05, np.zeros(2)) is MeasurementStatus.MALFORMED
    rep = est.step(0.05)
    assert rep.fused == 1 and rep.steps == 5
    assert est.add_measurement(Channel.POSE, 0.06, y) is MeasurementStatus.BUFFERED
    assert est.counters["duplicate_stamps"] == 1 and est.counters["backwards_stamps"] == 1
    # a measurement older than the filter time cannot be fused any more
    est.step(0.10)
    assert est.add_measurement(Channel.POSE, 0.07, y) is MeasurementStatus.LATE
    assert est.counters["late_measurements"] == 1


def test_duplicate_tick_republishes_without_propagating_and_backwards_tick_is_ignored():
    est = _est()
    est.step(0.0)
    est.step(0.5)
    x = est.x.copy()
    rep = est.step(0.5)
    assert rep.status is TickStatus.DUPLICATE and rep.steps == 0
    np.testing.assert_array_equal(est.x, x)
    rep = est.step(0.3)
    assert rep.status is TickStatus.BACKWARDS
    np.testing.assert_array_equal(est.x, x)
    assert est.t == pytest.approx(0.5)
    assert est.counters["duplicate_ticks"] == 1 and est.counters["backwards_ticks"] == 1


def test_10_sigma_outlier_is_gated_and_counted():
    t_out = 8.0  # after the adaptive R has converged

    def hook(t, y):
        if abs(t - t_out) < 1e-9:
            y[0] += 10 * 5e-2  # 10 sigma of the true noise
        return y

    est = _est()
    X, RS = run_estimator(est, RUN, hook)
    assert est.counters["gate_rejections"] == 1
    twin = _est()
    Xt, RSt = run_estimator(twin, RUN, lambda t, y: None if abs(t - t_out) < 1e-9 else y)
    np.testing.assert_allclose(X, Xt, rtol=0, atol=1e-12)  # as if it never came
    np.testing.assert_allclose(RS, RSt, rtol=0, atol=1e-12)  # and it did not feed the adaptive R
    # without gating the same outlier moves the estimate and inflates R
    ung = Estimator(lumped_config(seed=5, gating=False), model=MODEL)
    Xu, RSu = run_estimator(ung, RUN, hook)
    k = int(round(t_out / 0.01))
    assert abs(Xu[k, 0] - Xt[k, 0]) > 0.01
    assert RSu[k, 0] > 1.3 * RSt[k, 0]


def test_two_second_dropout_coasts_flags_and_recovers():
    t0, t1 = 5.0, 7.6  # no pose measurement in [t0, t1)

    def hook(t, y):
        return None if t0 <= t < t1 else y

    est = _est()
    flags = np.zeros(RUN.t.size, dtype=bool)
    K = RUN.t.size
    X = np.zeros((K, MODEL.n_x))
    jp = 0
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            y = hook(RUN.t_pose[jp], RUN.y_pose[jp])
            if y is not None:
                est.add_measurement(Channel.POSE, float(RUN.t_pose[jp]), y)
            jp += 1
        rep = est.step(float(t))
        est.set_input(RUN.u[k], float(t))
        flags[k], X[k] = rep.coasting, est.x
    t = RUN.t
    last_fused = t0 - 0.05
    assert not flags[t < last_fused + 2.0 - 1e-9].any()  # not yet after < 2 s
    assert flags[(t > last_fused + 2.0 + 1e-9) & (t < t1)].all()  # flagged after 2 s without measurements
    assert not flags[t >= t1].any()  # recovered with the first measurement
    assert est.counters["timeouts"] == 1
    assert est.counters["gate_rejections"] == 0  # the grown P- accepts the first measurement after the gap
    # P grew while coasting and the estimate stayed usable; one second after the gap it is accurate again
    k_gap, k_after = int(round((t1 - 0.01) / 0.01)), int(round((t1 + 1.0) / 0.01))
    assert np.all(np.abs(X[k_after, :3] - RUN.x[k_after, :3]) < 0.1)
    assert np.abs(X[k_gap, :3] - RUN.x[k_gap, :3]).max() < 0.5


def test_numerical_failure_keeps_last_finite_estimate(monkeypatch):
    est = _est()
    est.step(0.0)
    # a finite command that would overflow the propulsion model is saturated first (as the plant does it) ...
    assert est.set_input(np.full(5, 1e200), 0.0)
    est.step(0.05)
    assert est.counters["numerical_failures"] == 0 and est.counters["saturated_inputs"] == 1
    np.testing.assert_allclose(est.u_applied, np.minimum(np.array(CFG.u0) + 5 * 0.01 * CS.u_rate_max, CS.u_max),
                               rtol=1e-12)
    # ... so a failing step needs a failing model: the step is undone, time goes on
    x = est.x.copy()
    monkeypatch.setattr(MODEL, "propagate", lambda x, u, dt: (np.full(MODEL.n_x, np.nan), np.eye(MODEL.n_x)))
    est.step(0.08)
    assert est.counters["numerical_failures"] == 3
    np.testing.assert_array_equal(est.x, x)
    assert np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P)) and est.t == pytest.approx(0.08)


def test_off_grid_measurement_is_fused_at_its_stamp():
    est = _est()
    est.step(0.0)
    assert est.add_measurement(Channel.POSE, 0.055, RUN.y_pose[1]) is MeasurementStatus.BUFFERED
    rep = est.step(0.06)
    assert rep.fused == 1 and rep.steps == 7  # 5 x 0.01 + 0.005 + 0.005
    assert est.t == pytest.approx(0.06)


def test_baseline_run_is_clean():
    c = BASE_EST.counters
    assert c["updates"] == RUN.t_pose.size
    assert all(v == 0 for k, v in c.items() if k != "updates")


def test_future_stamp_is_rejected_and_does_not_block_the_channel():
    est = _est()
    est.step(0.0)
    assert est.add_measurement(Channel.POSE, 1e6, RUN.y_pose[1]) is MeasurementStatus.FUTURE
    assert est.counters["future_stamps"] == 1
    assert est.add_measurement(Channel.POSE, 0.05, RUN.y_pose[1]) is MeasurementStatus.BUFFERED
    assert est.step(0.05).fused == 1
