"""Estimator look-ahead (:meth:`Estimator.prepare`): a step computed before its tick changes nothing.

The node computes the next tick's first propagation step as soon as the step's command is in; the tick uses it
only if it starts from the same time, dt, x, P and u. These tests compare against a twin that never prepares.
"""

from __future__ import annotations

import numpy as np

from msv_estimator.config import lumped_config
from msv_estimator.ekf import ExtendedKalmanFilter
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel, build_model
from msv_estimator.synthetic import simulate
from msv_model.cybership2 import CyberShip2

CS = CyberShip2()
CFG = lumped_config(seed=7)
MODEL = build_model(CFG, CS)
RUN = simulate(CS, CFG.x0, CFG.u0, 4.0, seed=77, d_ned=np.array([0.3, -0.2, 0.02]))


def _run(prepare: bool) -> tuple[Estimator, np.ndarray, np.ndarray]:
    """The lockstep order of ``synthetic.run_estimator``, with prepare() after each command (as the node does)."""
    est = Estimator(CFG, model=MODEL)
    X, P = [], []
    jp = 0
    for k, t in enumerate(RUN.t):
        while jp < RUN.t_pose.size and RUN.t_pose[jp] <= t:
            est.add_measurement(Channel.POSE, float(RUN.t_pose[jp]), RUN.y_pose[jp])
            jp += 1
        est.step(float(t))
        est.set_input(RUN.u[k], float(t))
        if prepare:
            est.prepare()
        X.append(est.x.copy())
        P.append(est.P.copy())
    return est, np.array(X), np.array(P)


def test_prepared_steps_give_bit_identical_estimates_and_are_used(monkeypatch):
    calls = {"predict": 0}
    orig = ExtendedKalmanFilter.predict

    def counting(self, u, dt):
        calls["predict"] += 1
        return orig(self, u, dt)

    monkeypatch.setattr(ExtendedKalmanFilter, "predict", counting)
    twin, X0, P0 = _run(prepare=False)
    n_plain = calls["predict"]
    calls["predict"] = 0
    est, X1, P1 = _run(prepare=True)
    assert np.array_equal(X0, X1) and np.array_equal(P0, P1)  # bit-identical, updates included
    assert est.counters == twin.counters and est.counters["updates"] == RUN.t_pose.size
    assert n_plain == RUN.t.size - 1  # one step per tick after the first
    assert calls["predict"] == 0  # every tick used the step prepared after its command


def test_a_change_after_prepare_discards_the_prepared_step():
    def pair():
        a, b = Estimator(CFG, model=MODEL), Estimator(CFG, model=MODEL)
        for e in (a, b):
            e.step(0.0)
            e.set_input(RUN.u[0], 0.0)
        a.prepare()
        return a, b

    # a new command after prepare
    a, b = pair()
    u = RUN.u[0] + 0.3
    for e in (a, b):
        e.set_input(u, 0.0)
        e.step(0.01)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)
    # a tick off the dt_ekf grid (a shorter step)
    a, b = pair()
    for e in (a, b):
        e.step(0.004)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)
    # a measurement stamped at the next tick: the prepared step is still the first one, the update follows
    a, b = pair()
    for e in (a, b):
        e.add_measurement(Channel.POSE, 0.01, RUN.y_pose[0])
        rep = e.step(0.01)
        assert rep.fused == 1
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)


def test_prepare_reports_the_state_a_tick_without_measurement_publishes():
    est = Estimator(CFG, model=MODEL)
    assert est.prepare() is None  # not started
    est.step(0.0)
    est.set_input(RUN.u[0], 0.0)
    t, x, P = est.prepare()
    est.step(0.01)
    assert t == 0.01 and np.array_equal(est.x, x) and np.array_equal(est.P, P)


def test_a_failing_prepared_step_is_counted_once():
    """A numerical failure of the prepared step counts when the tick meets it, as without prepare."""
    a, b = Estimator(CFG, model=MODEL), Estimator(CFG, model=MODEL)
    for e in (a, b):
        e.step(0.0)
        e.set_input(RUN.u[0], 0.0)
        e.filter.x = e.filter.x.copy()
        e.filter.x[3] = 1e200  # finite but overflows the model (a command cannot: it is saturated first)
    a.prepare()
    for e in (a, b):
        e.step(0.01)
    assert a.counters["numerical_failures"] == b.counters["numerical_failures"] == 1
    assert np.array_equal(a.x, b.x) and np.all(np.isfinite(a.x))


def test_jacobian_fallbacks_count_only_steps_that_are_used(monkeypatch):
    est = Estimator(CFG, model=build_model(CFG, CS))
    model = est.model
    orig = type(model).propagate

    def propagate(self, x, u, dt):
        self.jacobian_fallbacks += 1  # as if every Jacobian needed finite differences
        return orig(self, x, u, dt)

    monkeypatch.setattr(type(model), "propagate", propagate)
    est.step(0.0)
    est.set_input(RUN.u[0], 0.0)
    est.prepare()
    assert model.jacobian_fallbacks == 0  # not yet used
    est.step(0.01)
    assert model.jacobian_fallbacks == 1
    est.set_input(RUN.u[1], 0.01)
    est.prepare()
    est.set_input(RUN.u[2], 0.01)  # the prepared step is stale now
    est.step(0.02)
    assert model.jacobian_fallbacks == 2  # the recomputed step only
