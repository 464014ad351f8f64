"""Parameters of the simulator node and the plant they build (pure: no ROS), shared by the node and the
in-process runner of the benchmarks."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from msv_model.registry import make_vessel
from msv_sim.core import Plant, SensorConfig, SimConfig, WindConfig, WindMode


class Mode(enum.Enum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


@dataclass
class SimNodeConfig:
    """Parameters of msv_sim (defaults: Tab. 9.2)."""

    vessel: str = "cybership2"
    mode: Mode = Mode.LOCKSTEP
    dt: float = 0.01
    final_time: float = 35.0
    x0: list[float] = field(default_factory=lambda: [-1.0, -1.0, math.radians(30.0), 0.0, 0.0, 0.0])
    u0: list[float] = field(default_factory=list)
    wind_mode: WindMode = WindMode.CONSTANT
    wind_speed: float = 2.0
    wind_direction: float = -math.pi / 2
    wind_weibull_shape: float = 1.0
    wind_direction_std: float = math.radians(10.0)
    wind_resample_period: float = 1.0
    pose_period: float = 0.05
    pose_std: list[float] = field(default_factory=lambda: [5e-2, 5e-2, 5e-2])
    wind_sensor: bool = False
    wind_sensor_period: float = 0.05
    wind_sensor_std: list[float] = field(default_factory=lambda: [1e-1, 5e-2])
    extra_disturbance_ned: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    extra_disturbance_amplitude: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    extra_disturbance_period: float = 20.0
    seed: int = 0
    realtime_factor: float = 1.0
    lockstep_timeout: float = 0.5  # s (wall) before a step is re-sent
    lockstep_retries: int = 4  # re-sends before the last command is held and the step taken
    startup_timeout: float = 60.0  # s (wall) to wait for the first command of the graph
    wind_truth_period: float = 0.05  # s between sim/wind_force and sim/wind_true samples (slowly varying)
    wait_for_start: bool = False  # hold t = 0 until the launcher's latched launcher/start (every node discovered)


def validate_sim_config(c: SimNodeConfig) -> None:
    if not (c.dt > 0 and c.final_time > 0):
        raise ValueError("dt and final_time must be positive")
    if len(c.x0) != 6:
        raise ValueError(f"x0 needs 6 values [x, y, psi, u, v, r] (NED), got {len(c.x0)}")
    if len(c.pose_std) != 3 or len(c.wind_sensor_std) != 2 or min(c.pose_std + c.wind_sensor_std) < 0:
        raise ValueError("pose_std needs 3 and wind_sensor_std 2 non-negative values")
    _vec3("extra_disturbance_ned", c.extra_disturbance_ned)
    _vec3("extra_disturbance_amplitude", c.extra_disturbance_amplitude)
    if c.realtime_factor <= 0 or c.lockstep_timeout <= 0 or c.lockstep_retries < 0:
        raise ValueError("realtime_factor and lockstep_timeout must be positive, lockstep_retries >= 0")



def build_plant(c: SimNodeConfig) -> Plant:
    """The plant of a simulator configuration."""
    validate_sim_config(c)
    return Plant(make_vessel(c.vessel), SimConfig(
        dt=c.dt, x0=tuple(c.x0), u0=tuple(c.u0), seed=c.seed,
        wind=WindConfig(c.wind_mode, c.wind_speed, c.wind_direction, c.wind_weibull_shape,
                        c.wind_direction_std, c.wind_resample_period),
        sensors=SensorConfig(c.pose_period, _vec3("pose_std", c.pose_std), c.wind_sensor, c.wind_sensor_period,
                             _vec2("wind_sensor_std", c.wind_sensor_std)),
        extra_disturbance_ned=_vec3("extra_disturbance_ned", c.extra_disturbance_ned),
        extra_disturbance_amplitude=_vec3("extra_disturbance_amplitude", c.extra_disturbance_amplitude),
        extra_disturbance_period=c.extra_disturbance_period,
    ))


def _vec3(name: str, values: list[float]) -> tuple[float, float, float]:
    if len(values) != 3:
        raise ValueError(f"{name} needs 3 values (x, y, psi components; NED), got {len(values)}")
    return float(values[0]), float(values[1]), float(values[2])


def _vec2(name: str, values: list[float]) -> tuple[float, float]:
    if len(values) != 2:
        raise ValueError(f"{name} needs 2 values, got {len(values)}")
    return float(values[0]), float(values[1])
