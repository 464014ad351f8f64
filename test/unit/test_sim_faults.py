"""Sensor faults of the simulator (dropout, outlier burst, frozen sensor, stamp jitter), from the flat parameters.

Each fault is compared with the same run without it: outside its window the measurements are identical (own
generator for the faults, the noise drawn as always), inside it the measurement is changed exactly as specified.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from msv_sim.config import SimNodeConfig, build_plant, sensor_faults, validate_sim_config

BASE = SimNodeConfig(wind_sensor=True, seed=4)
STEPS = 600  # 6 s


def _samples(cfg: SimNodeConfig) -> list[tuple[float, object, object, object, object]]:
    plant = build_plant(cfg)
    out = []
    for _ in range(STEPS):
        o = plant.output()
        out.append((o.t, o.pose_measurement, o.pose_stamp, o.wind_measurement, o.wind_stamp))
        plant.step()
    out.append(plant.fault_counts)  # type: ignore[arg-type]
    return out


CLEAN = _samples(BASE)


def _with(**faults) -> list:
    return _samples(dataclasses.replace(BASE, **faults))


def _in(t: float, a: float, b: float) -> bool:
    return a <= t < b


def test_no_faults_is_the_run_it_always_was():
    assert CLEAN[-1] == dict.fromkeys(CLEAN[-1], 0)
    for t, pose, stamp, wind, wstamp in CLEAN[:-1]:
        assert (pose is None) == (stamp is None) and (wind is None) == (wstamp is None)
        if pose is not None:
            assert stamp == t


def test_dropout_removes_the_window_and_nothing_else():
    run = _with(fault_pose_dropout=[1.0, 3.0, 4.0, 4.5], fault_wind_dropout=[2.0, 2.5])
    for (t, pose, _, wind, _), (_, pose0, _, wind0, _) in zip(run[:-1], CLEAN[:-1], strict=True):
        if pose0 is not None:
            if _in(t, 1.0, 3.0) or _in(t, 4.0, 4.5):
                assert pose is None
            else:
                np.testing.assert_array_equal(pose, pose0)
        if wind0 is not None:
            assert (wind is None) == _in(t, 2.0, 2.5)
            if wind is not None:
                assert wind == wind0
    assert run[-1]["pose_dropped"] == 40 + 10 and run[-1]["wind_dropped"] == 10


def test_outlier_burst_displaces_by_k_sigma():
    run = _with(fault_pose_outlier=[2.0, 3.0, 10.0])
    std = np.asarray(BASE.pose_std)
    n = 0
    for (t, pose, _, _, _), (_, pose0, _, _, _) in zip(run[:-1], CLEAN[:-1], strict=True):
        if pose0 is None:
            continue
        d = pose - pose0
        if _in(t, 2.0, 3.0):
            np.testing.assert_allclose(np.abs(d), 10.0 * std, rtol=1e-9)
            n += 1
        else:
            np.testing.assert_array_equal(d, 0.0)
    assert n == 20 == run[-1]["pose_outliers"]
    again = _with(fault_pose_outlier=[2.0, 3.0, 10.0])  # seeded: the same burst again
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(run[:-1], again[:-1], strict=True) if a[1] is not None)
    other = _with(fault_pose_outlier=[2.0, 3.0, 10.0], fault_seed=1)
    assert any(not np.array_equal(a[1], b[1]) for a, b in zip(run[:-1], other[:-1], strict=True) if a[1] is not None)


def test_frozen_sensor_repeats_the_last_value_with_advancing_stamps():
    run = _with(fault_pose_frozen=[1.0, 2.0])
    before = next(p for t, p, *_ in reversed(CLEAN[:-1]) if p is not None and t < 1.0)
    for (t, pose, stamp, _, _), (_, pose0, _, _, _) in zip(run[:-1], CLEAN[:-1], strict=True):
        if pose0 is None:
            continue
        assert stamp == t
        np.testing.assert_array_equal(pose, before if _in(t, 1.0, 2.0) else pose0)
    assert run[-1]["pose_frozen"] == 20


def test_stamp_jitter_moves_the_stamps_only():
    run = _with(fault_pose_stamp_jitter=[0.0, 6.0, 0.01])
    dev = []
    for (t, pose, stamp, _, _), (_, pose0, _, _, _) in zip(run[:-1], CLEAN[:-1], strict=True):
        if pose0 is not None:
            np.testing.assert_array_equal(pose, pose0)
            assert stamp >= 0.0
            dev.append(stamp - t)
    dev = np.array(dev[1:])  # the first one (t = 0) is clipped at 0
    assert 0.006 < dev.std() < 0.014 and abs(dev.mean()) < 0.005


@pytest.mark.parametrize("field, value, message", [
    ("fault_pose_dropout", [1.0], "groups of 2"),
    ("fault_pose_outlier", [1.0, 2.0], "groups of 3"),
    ("fault_wind_frozen", [3.0, 2.0], "0 <= start < end"),
    ("fault_pose_stamp_jitter", [0.0, 1.0, -0.1], "must be >= 0"),
])
def test_bad_fault_options_are_refused_with_their_name(field, value, message):
    cfg = dataclasses.replace(BASE, **{field: value})
    with pytest.raises(ValueError, match=f"{field}.*{message}|{message}"):
        validate_sim_config(cfg)
    with pytest.raises(ValueError, match=field):
        validate_sim_config(cfg)


def test_flat_parameters_give_the_windows():
    f = sensor_faults(dataclasses.replace(BASE, fault_pose_dropout=[1.0, 2.0, 5.0, 7.0],
                                          fault_pose_outlier=[3, 4, 10]), "pose")
    assert f.dropout == ((1.0, 2.0), (5.0, 7.0)) and f.outlier == ((3.0, 4.0, 10.0),) and f.any
    assert not sensor_faults(BASE, "wind").any
