"""Offline smoothing of a bag: the re-run reproduces the recorded odometry, the smoother improves on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msv_estimator.config import combined_config, config_from_parameters, lumped_config
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_estimator.synthetic import simulate
from msv_model.cybership2 import CyberShip2
from msv_model.wind import apparent_wind_vector_body
from msv_ros import convert
from msv_ros.convert import Frame
from msv_tools.bag import BagWriter, read_bag
from msv_tools.offline import main, scenario_config, smooth_bag


def test_smooth_bag_reproduces_recorded_odometry(tmp_path, capsys):
    cs = CyberShip2()
    cfg = combined_config(seed=9)
    run = simulate(cs, cfg.x0, cfg.u0, 4.0, seed=90, d_ned=np.array([0.1, 0.0, 0.0]), true_wind=(2.0, -math.pi / 2))
    live = Estimator(cfg)
    path = tmp_path / "run.mcap"
    R = np.eye(3) * 0.05**2
    odom = []
    with BagWriter(path) as w:
        jp = 0
        for k, t in enumerate(run.t):
            ns = int(round(t * 1e9))
            while jp < run.t_pose.size and run.t_pose[jp] <= t:
                tp = float(run.t_pose[jp])
                w.write("/msv/sim/pose_measurement", convert.pose_measurement_msg(tp, run.y_pose[jp], R), ns)
                vec = apparent_wind_vector_body(*run.y_wind[jp])
                w.write("/msv/sim/wind_measurement", convert.vector3_stamped_msg(tp, vec, Frame.BODY), ns)
                live.add_measurement(Channel.POSE, tp, run.y_pose[jp])
                live.add_measurement(Channel.WIND, tp, run.y_wind[jp])
                jp += 1
            live.step(float(t))
            w.write("/msv/estimator/odometry", convert.odometry_msg(float(t), live.x[:3], live.x[3:6], live.P[:6, :6]),
                    ns)
            odom.append(live.x.copy())
            w.write("/msv/sim/ground_truth", convert.odometry_msg(float(t), run.x[k, :3], run.x[k, 3:]), ns)
            w.write("/msv/allocation/actuators", convert.actuators_msg(float(t), run.u[k]), ns)
            live.set_input(run.u[k], float(t))
    res, est, bag = smooth_bag(path, cfg)
    np.testing.assert_allclose(res.t, run.t, atol=1e-9)
    odom = np.asarray(odom)
    np.testing.assert_allclose(res.x_filtered, odom, atol=1e-9)  # the forward pass is the recorded one
    assert est.counters["updates"] == live.counters["updates"] == run.t_pose.size
    err_f = np.sqrt(np.mean((res.x_filtered[100:, :6] - run.x[100:]) ** 2, axis=0))
    err_s = np.sqrt(np.mean((res.x[100:, :6] - run.x[100:]) ** 2, axis=0))
    assert np.all(err_s < err_f)
    # the command line: the bag names no scenario, so the default (lumped) configuration; filtered and smoothed
    # RMS errors against the recorded ground truth, per state
    res_d, _, _ = smooth_bag(path)
    main([str(path)])
    out = capsys.readouterr().out
    assert f"{run.t.size} steps, {run.t_pose.size} updates" in out
    lines = [ln for ln in out.splitlines() if "RMS error" in ln]
    assert [ln.split()[2].rstrip(":") for ln in lines] == ["x", "y", "psi", "u", "v", "r"]
    f_y, s_y = (float(v) for v in lines[1].split("filtered ")[1].split(", smoothed "))
    # over every step: each ground-truth stamp matched to its filter step (ns-rounded stamps; a plain
    # searchsorted dropped some of them)
    assert f_y == pytest.approx(float(np.sqrt(np.mean((res_d.x_filtered[:, 1] - run.x[:, 1]) ** 2))), rel=1e-3)
    assert s_y == pytest.approx(float(np.sqrt(np.mean((res_d.x[:, 1] - run.x[:, 1]) ** 2))), rel=1e-3)


def test_scenario_config_from_the_bag_metadata(tmp_path):
    """The estimator configuration of the scenario the recorder named in the bag (dp_wind: combined model)."""
    path = tmp_path / "meta.mcap"
    with BagWriter(path) as w:
        w.write("/clock", convert.clock_msg(0.0), 1)
        w.add_metadata("msv_record", {"scenario": "dp_wind", "mode": "lockstep"})
    cfg = scenario_config(read_bag(path))
    assert cfg is not None and cfg.model.name == "COMBINED"
    other = tmp_path / "other.mcap"
    with BagWriter(other) as w:
        w.write("/clock", convert.clock_msg(0.0), 1)
        w.add_metadata("msv_record", {"scenario": "no_such_scenario"})
    assert scenario_config(read_bag(other)) is None


def test_config_from_scenario_parameters():
    cfg = config_from_parameters({"vessel": "cybership2", "model": "COMBINED", "x0": [0, 0, 1, 0, 0, 0], "seed": 2,
                                  "diagnostics_period": 1.0})
    assert cfg.model.name == "COMBINED" and cfg.seed == 2 and cfg.x0 == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert cfg.p0_disturbance_std == [5e-4, 5e-4, 5e-4]  # Tab. 9.3 default of the combined model
    base = lumped_config()
    assert config_from_parameters({"n_iekf": 3}, base).n_iekf == 3
    with pytest.raises(ValueError, match="model: 'WIND' is not one of"):
        config_from_parameters({"model": "WIND"})
