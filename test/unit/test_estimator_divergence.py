"""The estimator on input the plant cannot apply, on a diverged estimate, on future stamps and on bad covariances.

- the actuator state the estimator propagates with is, bit for bit, what the simulator's plant applied (the same
  bounds and rate limits, msv_model.actuators), also for commands of +-1e9;
- a diverged estimate (absurd values, a covariance beyond its bound, consecutive numerical failures) is detected,
  said in the diagnostics and re-initialised from the pose measurements, after which it tracks the truth again;
- measurements stamped ahead of the clock do not make the next real ones "backwards";
- a measurement whose covariance is not a covariance is refused, an all-zero one counted.
"""

from __future__ import annotations

import numpy as np
import pytest

from msv_estimator.config import lumped_config, mariner_config
from msv_estimator.estimator import Estimator, MeasurementStatus, covariance_problem
from msv_estimator.models import Channel, build_model
from msv_estimator.synthetic import run_estimator, simulate
from msv_model.cybership2 import CyberShip2
from msv_model.mariner import Mariner
from msv_sim.core import Plant, SimConfig

CS = CyberShip2()
CFG = lumped_config(seed=5)
MODEL = build_model(CFG, CS)
RUN = simulate(CS, CFG.x0, CFG.u0, 10.0, seed=55, d_ned=np.array([0.3, -0.2, 0.02]))


def _est(**kw) -> Estimator:
    return Estimator(lumped_config(seed=5, **kw) if kw else CFG, model=MODEL if not kw else None)


@pytest.mark.parametrize("vessel", ["cybership2", "mariner"])
def test_actuator_state_is_what_the_plant_applies(vessel):
    model = CS if vessel == "cybership2" else Mariner()
    cfg = CFG if vessel == "cybership2" else mariner_config()
    dt = cfg.dt_ekf
    plant = Plant(model, SimConfig(dt=dt, x0=tuple(cfg.x0), u0=tuple(cfg.u0)))
    est = Estimator(cfg)
    rng = np.random.default_rng(3)
    span = model.u_max - model.u_min
    est.step(0.0)
    for k in range(300):
        t = k * dt
        if k in (50, 51, 200):
            u = np.where(rng.random(model.n_u) < 0.5, -1e9, 1e9)  # what no actuator can follow
        elif k % 7 == 0:
            u = model.u_min - 0.5 * span + 2.0 * span * rng.random(model.n_u)  # partly beyond the bounds
        else:
            u = plant.u + 0.3 * span * (rng.random(model.n_u) - 0.5)
        plant.set_command(u)
        assert est.set_input(u, t)
        plant.step()
        est.step(t + dt)
        np.testing.assert_array_equal(est.u_applied, plant.u)  # bit for bit
        assert np.all(np.isfinite(est.x))
    assert est.counters["saturated_inputs"] >= 3
    assert est.counters["numerical_failures"] == 0 and est.counters["divergences"] == 0


def test_a_command_at_or_before_the_last_one_is_ignored_as_the_plant_ignores_it():
    est = _est()
    est.step(0.0)
    assert est.set_input(np.array(CFG.u0), 0.01)
    assert not est.set_input(np.full(5, 1e9), 0.01)  # same stamp: the simulator took the first
    assert not est.set_input(np.full(5, 1e9), 0.0)
    assert est.counters["stale_inputs"] == 2
    np.testing.assert_array_equal(est.u, CFG.u0)


def _run_with(est: Estimator, corrupt_at: float, corrupt) -> tuple[np.ndarray, list[bool]]:
    """Feed RUN; at tick ``corrupt_at`` call ``corrupt(est)``. Returns the estimate per tick and `recovering`."""
    X = np.zeros((RUN.t.size, est.model.n_x))
    rec = []
    jp = 0
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            est.add_measurement(Channel.POSE, float(RUN.t_pose[jp]), RUN.y_pose[jp])
            jp += 1
        if abs(t - corrupt_at) < 1e-9:
            corrupt(est)
        est.step(float(t))
        est.set_input(RUN.u[k], float(t))
        X[k] = est.x
        rec.append(est.recovering)
    return X, rec


def _absurd_speed(est: Estimator) -> None:
    est.filter.x = est.filter.x.copy()
    est.filter.x[3] = 1e3  # m/s


def _huge_covariance(est: Estimator) -> None:
    est.filter.P = est.filter.P * 1e12


@pytest.mark.parametrize("corrupt, why", [(_absurd_speed, "speed"), (_huge_covariance, "std of")])
def test_a_diverged_estimate_is_reinitialised_from_the_pose_measurements(corrupt, why):
    t_bad = 5.0
    est = _est()
    X, rec = _run_with(est, t_bad, corrupt)
    assert est.counters["divergences"] == 1 and est.counters["reinitialisations"] == 1
    assert why in est.last_divergence and "t = 5.000 s" in est.last_divergence
    d = est.diagnostics()
    assert d["divergences"] == 1 and d["recovering"] is False and d["last_divergence"] == est.last_divergence
    k = int(round(t_bad / 0.01))
    assert rec[k]  # recovering from the tick of the detection ...
    assert not any(rec[k + 5 :])  # ... to the next pose measurement (0.05 s later)
    # the pose is right at once (it starts at the measurement), the velocity within 1 s, all of it within 2 s
    k1, k2 = k + 100, k + 200
    assert np.abs(X[k + 1 : k2, :3] - RUN.x[k + 1 : k2, :3]).max() < 0.2
    assert np.abs(X[k1:, :3] - RUN.x[k1:, :3]).max() < 0.1
    assert np.abs(X[k1:, 3:6] - RUN.x[k1:, 3:6]).max() < 0.1
    assert est.counters["numerical_failures"] == 0


def test_consecutive_numerical_failures_are_a_divergence(monkeypatch):
    est = _est()
    fail = {"on": False}

    def corrupt(e: Estimator) -> None:
        fail["on"] = True

    from msv_estimator import ekf

    orig = ekf.ExtendedKalmanFilter.update

    def update(self, y, channels):
        if fail["on"]:
            raise np.linalg.LinAlgError("singular")
        return orig(self, y, channels)

    monkeypatch.setattr(ekf.ExtendedKalmanFilter, "update", update)
    jp = 0
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            est.add_measurement(Channel.POSE, float(RUN.t_pose[jp]), RUN.y_pose[jp])
            jp += 1
        if abs(t - 3.0) < 1e-9:
            corrupt(est)
        if abs(t - 4.0) < 1e-9:
            fail["on"] = False
        est.step(float(t))
        est.set_input(RUN.u[k], float(t))
    # 20 updates failed in [3, 4): the 10th is a divergence, the 20th another one
    assert est.counters["numerical_failures"] == 20
    assert est.counters["divergences"] == 2
    assert "10 consecutive updates failed numerically" in est.last_divergence
    assert np.abs(est.x[:3] - RUN.x[-1, :3]).max() < 0.1


def test_coasting_says_whether_measurements_arrive():
    # outliers of 1 m for 3 s: they arrive, are gated (and every 21st re-acquired), so the filter coasts at most
    # 1 s at a time: no coasting; with the gate re-opening only after 100 rejections it coasts although they arrive
    def shifted(t, y):
        if 3.0 <= t < 6.5:
            y = y.copy()
            y[0] += 1.0
        return y

    est = _est(gate_max_consecutive=100)
    flags, receiving = [], []
    jp = 0
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            est.add_measurement(Channel.POSE, float(RUN.t_pose[jp]), shifted(RUN.t_pose[jp], RUN.y_pose[jp]))
            jp += 1
        rep = est.step(float(t))
        est.set_input(RUN.u[k], float(t))
        flags.append(rep.coasting)
        receiving.append(est.receiving(Channel.POSE))
    flags, receiving = np.array(flags), np.array(receiving)
    coasting = flags & (RUN.t > 5.5) & (RUN.t < 6.5)
    assert coasting.any() and receiving[coasting].all()  # coasting, but measurements arrive
    # a dropout instead: coasting and not receiving
    est = _est()
    run_estimator(est, RUN, lambda t, y: None if t >= 5.0 else y)
    assert est.coasting and not est.receiving(Channel.POSE)


def test_future_stamps_do_not_make_the_next_measurements_backwards():
    """Three pose measurements stamped 0.3 s ahead (inside max_future_stamp) are buffered and fused in their
    turn; the real ones that follow are neither backwards nor lost (only the one of the very same stamp)."""
    est = _est()
    est2 = _est()
    for e in (est, est2):
        e.step(0.0)
    t_inject = 2.0
    jp = 0
    statuses = []
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            tp = float(RUN.t_pose[jp])
            st = est.add_measurement(Channel.POSE, tp, RUN.y_pose[jp])
            est2.add_measurement(Channel.POSE, tp, RUN.y_pose[jp])
            if 2.0 < tp <= 3.0:
                statuses.append(st)
            jp += 1
        if abs(t - t_inject) < 1e-9:
            for i in range(3):
                assert est.add_measurement(Channel.POSE, t + 0.3 + 0.05 * i, RUN.y_pose[jp - 1]) \
                    is MeasurementStatus.BUFFERED
        for e in (est, est2):
            e.step(float(t))
            e.set_input(RUN.u[k], float(t))
    assert est.counters["backwards_stamps"] == 0
    assert statuses.count(MeasurementStatus.DUPLICATE) == 3  # the real ones stamped 2.30, 2.35, 2.40
    assert statuses.count(MeasurementStatus.BUFFERED) == len(statuses) - 3
    assert est.counters["updates"] + est.counters["gate_rejections"] == est2.counters["updates"]
    assert np.abs(est.x[:3] - est2.x[:3]).max() < 0.02


def test_is_ahead_is_relative_to_the_filter_time():
    est = _est()
    assert not est.is_ahead(100.0)  # not started
    est.step(1.0)
    assert not est.is_ahead(1.05) and est.is_ahead(1.0501)


@pytest.mark.parametrize("R, problem", [
    (np.diag([1.0, -1.0, 1.0]), "negative variance"),
    (np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1.0]]), "positive semi-definite"),
    (np.array([[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1.0]]), "not symmetric"),
    (np.diag([1.0, np.nan, 1.0]), "not finite"),
])
def test_a_measurement_with_an_impossible_covariance_is_refused(R, problem):
    assert problem in covariance_problem(R)
    est = _est()
    est.step(0.0)
    assert est.add_measurement(Channel.POSE, 0.05, RUN.y_pose[1], R) is MeasurementStatus.BAD_COVARIANCE
    assert est.counters["bad_covariances"] == 1 and est.diagnostics()["bad_covariances"] == 1


def test_an_all_zero_covariance_is_accepted_and_counted():
    est = _est()
    est.step(0.0)
    assert covariance_problem(np.zeros((3, 3))) is None
    assert est.add_measurement(Channel.POSE, 0.05, RUN.y_pose[1], np.zeros((3, 3))) is MeasurementStatus.BUFFERED
    assert est.add_measurement(Channel.POSE, 0.10, RUN.y_pose[2], 0.0025 * np.eye(3)) is MeasurementStatus.BUFFERED
    assert est.counters["zero_covariances"] == 1
    assert est.step(0.1).fused == 2


def test_a_frozen_sensor_is_refused_after_its_repeats():
    est = _est()
    est.step(0.0)
    y = RUN.y_pose[1]
    statuses = [est.add_measurement(Channel.POSE, 0.05 * (i + 1), y) for i in range(15)]
    assert statuses[:10] == [MeasurementStatus.BUFFERED] * 10  # the value and 9 repeats
    assert statuses[10:] == [MeasurementStatus.FROZEN] * 5  # from the 10th repeat on
    assert est.frozen(Channel.POSE) and est.counters["frozen_measurements"] == 5
    assert est.add_measurement(Channel.POSE, 0.8, y + 1e-3) is MeasurementStatus.BUFFERED
    assert not est.frozen(Channel.POSE)
    off = _est(frozen_repeats=0)
    off.step(0.0)
    assert all(off.add_measurement(Channel.POSE, 0.05 * (i + 1), y) is MeasurementStatus.BUFFERED for i in range(15))
