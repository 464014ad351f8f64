"""estimator/updates: one message per measurement update, equal to the core's NIS, innovation and adaptive R."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from scipy import stats
from test_estimator_node import SEED, Harness

from msv_estimator.config import lumped_config
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_estimator.synthetic import simulate
from msv_model.cybership2 import CyberShip2
from msv_ros import convert, qos


@pytest.fixture
def harness(rclpy_context):
    h = Harness(rclpy_context, [Parameter("seed", value=SEED)])
    h.updates = []
    h.peer.create_subscription(DiagnosticArray, "estimator/updates",
                               lambda m: h.updates.extend(convert.from_diagnostics(m)), qos.COMMAND)
    h.spin_until(lambda: h.peer.count_publishers("estimator/updates") > 0)
    yield h
    h.close()


def test_every_update_is_published_with_the_cores_values(harness):
    cs = CyberShip2()
    cfg = lumped_config(seed=SEED)
    run = simulate(cs, cfg.x0, cfg.u0, 1.0, seed=70, d_ned=np.array([0.3, -0.2, 0.0]))
    core = Estimator(cfg)
    expected = []
    jp = 0
    for k, t in enumerate(run.t[:61]):
        while jp < run.t_pose.size and run.t_pose[jp] <= t:
            harness.pub_pose.publish(convert.pose_measurement_msg(run.t_pose[jp], run.y_pose[jp], np.eye(3) * 0.05**2))
            core.add_measurement(Channel.POSE, run.t_pose[jp], run.y_pose[jp])
            jp += 1
        harness.tick(float(t))
        before = core.counters["updates"] + core.counters["gate_rejections"]
        core.step(float(t))
        if core.counters["updates"] + core.counters["gate_rejections"] > before:
            f = core.filter
            expected.append((float(t), f.nis, f.y.copy(), core.R_std(Channel.POSE)))
        harness.pub_u.publish(convert.actuators_msg(float(t), run.u[k]))
        core.set_input(run.u[k], float(t))
        harness.settle(0.02)
    harness.settle(0.2)
    assert len(expected) >= 10  # 20 Hz pose, 0.6 s
    got = harness.updates
    assert [round(r.t, 6) for r in got] == [round(e[0], 6) for e in expected]
    for r, (_, nis, y, r_std) in zip(got, expected, strict=True):
        assert r.name == "msv_estimator/update"
        assert r.values["channels"] == "pose"
        assert r.values["dof"] == 3.0
        assert r.values["nis"] == pytest.approx(nis, rel=1e-8)
        np.testing.assert_allclose(r.values["innovation"], y, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(r.values["R_std_pose"], r_std, rtol=1e-8)
        assert r.values["gate"] == pytest.approx(stats.chi2.ppf(cfg.gate_probability, 3))
        assert r.values["accepted"] == 1.0
