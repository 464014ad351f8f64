"""The plant core: saturation and rate limits, sensor rates and noise statistics, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from msv_model import CyberShip2
from msv_sim.core import Plant, SensorConfig, SimConfig, WindConfig, WindMode


@pytest.fixture(scope="module")
def model() -> CyberShip2:
    return CyberShip2()


def test_rate_limits_and_saturation(model: CyberShip2) -> None:
    plant = Plant(model, SimConfig(seed=1))
    plant.set_command(np.array([100.0, 1.0, -100.0, -1.0, 500.0]))  # far beyond the bounds of Tab. 9.1
    u_prev = plant.u.copy()
    for _ in range(600):  # the rudders need 5 s at 7 deg/s to reach 35 deg
        plant.step()
        du = plant.u - u_prev
        assert np.all(np.abs(du) <= model.u_rate_max * plant.cfg.dt + 1e-12)  # rate limits of Tab. 9.1
        assert np.all(plant.u <= model.u_max + 1e-12) and np.all(plant.u >= model.u_min - 1e-12)
        u_prev = plant.u.copy()
    np.testing.assert_allclose(plant.u, [33.0, np.deg2rad(35), -33.0, -np.deg2rad(35), 83.0])


def test_rejects_bad_commands(model: CyberShip2) -> None:
    plant = Plant(model, SimConfig())
    with pytest.raises(ValueError, match="finite"):
        plant.set_command(np.array([np.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="5 finite"):
        plant.set_command(np.zeros(3))
    with pytest.raises(ValueError, match="integer multiple"):
        Plant(model, SimConfig(sensors=SensorConfig(pose_period=0.033)))


def test_pose_measurements_rate_and_noise(model: CyberShip2) -> None:
    plant = Plant(model, SimConfig(seed=7))
    errs, times = [], []
    for _ in range(20000):
        out = plant.output()
        if out.pose_measurement is not None:
            times.append(out.t)
            e = out.pose_measurement - out.x[:3]
            e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
            errs.append(e)
        plant.step()
    assert np.allclose(np.diff(times), 0.05)  # Delta t_y = 5 Delta t_ekf (Tab. 9.2)
    std = np.std(errs, axis=0)
    np.testing.assert_allclose(std, [5e-2] * 3, rtol=0.05)  # Tab. 9.2 sqrt(R_c,eta), 4000 samples


def test_wind_sensor_and_random_wind(model: CyberShip2) -> None:
    cfg = SimConfig(seed=3, sensors=SensorConfig(wind_enabled=True),
                    wind=WindConfig(mode=WindMode.RANDOM, speed=2.0, direction=np.pi, resample_period=0.5))
    plant = Plant(model, cfg)
    speeds = []
    for _ in range(20000):
        out = plant.output()
        assert out.wind_measurement is None or len(out.wind_measurement) == 2
        speeds.append(out.wind_true[0])
        plant.step()
    # Weibull scale 2, shape 1 has mean 2 (Sec. 10.1.1's W(2, 1)); 400 independent samples
    assert 1.6 < np.mean(speeds) < 2.4


def test_same_seed_same_run(model: CyberShip2) -> None:
    def run(seed: int) -> np.ndarray:
        plant = Plant(model, SimConfig(seed=seed))
        plant.set_command(np.array([15.0, 0.1, 15.0, 0.1, -10.0]))
        ys = []
        for _ in range(300):
            out = plant.output()
            if out.pose_measurement is not None:
                ys.append(out.pose_measurement)
            plant.step()
        return np.array(ys)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_wind_is_the_lumped_disturbance(model: CyberShip2) -> None:
    plant = Plant(model, SimConfig(extra_disturbance_ned=(0.1, -0.2, 0.0)))
    out = plant.output()
    # d = R(psi) tau_w + d_extra: the NED force that (9.4b) models with M^-1 R^T d
    R = np.array([[np.cos(out.x[2]), -np.sin(out.x[2]), 0], [np.sin(out.x[2]), np.cos(out.x[2]), 0], [0, 0, 1]])
    np.testing.assert_allclose(out.d_lumped_ned, R @ out.tau_wind + [0.1, -0.2, 0.0])


@pytest.mark.parametrize("field_name, value", [("extra_disturbance_ned", [1.0, 2.0]),
                                               ("extra_disturbance_amplitude", [0.0] * 4),
                                               ("pose_std", [0.1, 0.1]), ("x0", [0.0] * 5)])
def test_node_config_rejects_wrong_lengths(field_name: str, value: list[float]) -> None:
    from msv_sim.config import SimNodeConfig, build_plant

    with pytest.raises(ValueError, match=field_name):
        build_plant(SimNodeConfig(**{field_name: value}))
    plant = build_plant(SimNodeConfig())  # the defaults (Tab. 9.2) build
    assert plant.cfg.sensors.pose_std == (5e-2, 5e-2, 5e-2)
