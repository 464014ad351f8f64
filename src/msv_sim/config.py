"""Parameters of the simulator node and the plant they build (pure: no ROS), shared by the node and the
in-process runner of the benchmarks."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from msv_model.capabilities import require_vessel
from msv_model.registry import make_vessel
from msv_sim.core import Plant, SensorConfig, SensorFaults, SimConfig, WindConfig, WindMode


class Mode(enum.Enum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


#: parameter ranges (field metadata, msv_ros.params: descriptor ranges, checked before a run)
_NON_NEGATIVE = {"range": (0.0, math.inf)}


@dataclass
class SimNodeConfig:
    """Parameters of msv_sim (defaults: Tab. 9.2).

    Attributes
    ----------
    vessel : the vessel (:func:`msv_model.registry.make_vessel`: a registered name such as cybership2 or
        mariner, or a YAML parameter file).
    mode : LOCKSTEP waits for each step's command (reproducible), REALTIME steps at the wall-clock pace
        times realtime_factor.
    dt : integration and publication step [s] of simulated time.
    final_time : simulated time [s] at which the simulation ends (the scenario's final_time).
    x0 : initial state [x_n m, y_e m, psi rad, u m/s, v m/s, r rad/s] (NED / FRD).
    u0 : initial actuator state (one value per actuator of the vessel); empty: zeros.
    wind_mode : CONSTANT (Tab. 9.2 / 9.3) or RANDOM (Sec. 10.1.1: Weibull speed, normal direction, resampled).
    wind_speed : true wind speed [m/s] (RANDOM: the Weibull scale).
    wind_direction : true wind direction beta_w,t [rad], the direction it comes from (RANDOM: the normal mean).
    wind_weibull_shape : shape of the Weibull wind speed distribution (RANDOM).
    wind_direction_std : standard deviation of the wind direction [rad] (RANDOM).
    wind_resample_period : s of simulated time between two random wind draws (RANDOM).
    pose_period : s between two pose measurements (sim/pose_measurement); the estimator's dt_y.
    pose_std : pose measurement noise std sqrt(R_c,eta) [m, m, rad].
    wind_sensor : publish anemometer measurements (sim/wind_measurement).
    wind_sensor_period : s between two wind measurements.
    wind_sensor_std : wind measurement noise std sqrt(R_c,w) [m/s, rad].
    extra_disturbance_ned : constant extra force [X N, Y N, N N m] in NED added to the plant (tests of the
        disturbance estimate).
    extra_disturbance_amplitude : amplitude [N, N, N m] of a sinusoidal extra disturbance in NED.
    extra_disturbance_period : period [s] of the sinusoidal extra disturbance.
    seed : seed of the measurement noise and random wind generator (msv-launch --seed).
    realtime_factor : REALTIME mode: simulated seconds per wall second.
    """

    vessel: str = "cybership2"
    mode: Mode = Mode.LOCKSTEP
    dt: float = field(default=0.01, metadata=_NON_NEGATIVE)
    final_time: float = field(default=35.0, metadata=_NON_NEGATIVE)
    x0: list[float] = field(default_factory=lambda: [-1.0, -1.0, math.radians(30.0), 0.0, 0.0, 0.0])
    u0: list[float] = field(default_factory=list)
    wind_mode: WindMode = WindMode.CONSTANT
    wind_speed: float = field(default=2.0, metadata=_NON_NEGATIVE)
    wind_direction: float = -math.pi / 2
    wind_weibull_shape: float = field(default=1.0, metadata=_NON_NEGATIVE)
    wind_direction_std: float = field(default=math.radians(10.0), metadata=_NON_NEGATIVE)
    wind_resample_period: float = field(default=1.0, metadata=_NON_NEGATIVE)
    pose_period: float = field(default=0.05, metadata=_NON_NEGATIVE)
    pose_std: list[float] = field(default_factory=lambda: [5e-2, 5e-2, 5e-2], metadata=_NON_NEGATIVE)
    wind_sensor: bool = False
    wind_sensor_period: float = field(default=0.05, metadata=_NON_NEGATIVE)
    wind_sensor_std: list[float] = field(default_factory=lambda: [1e-1, 5e-2], metadata=_NON_NEGATIVE)
    extra_disturbance_ned: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    extra_disturbance_amplitude: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    extra_disturbance_period: float = field(default=20.0, metadata=_NON_NEGATIVE)
    seed: int = field(default=0, metadata=_NON_NEGATIVE)
    realtime_factor: float = field(default=1.0, metadata=_NON_NEGATIVE)
    lockstep_timeout: float = field(default=0.5, metadata=_NON_NEGATIVE)  # s (wall) before a step is re-sent
    lockstep_retries: int = field(
        default=4, metadata=_NON_NEGATIVE)  # re-sends before the last command is held and the step taken
    startup_timeout: float = field(
        default=60.0, metadata=_NON_NEGATIVE)  # s (wall) to wait for the first command of the graph
    wind_truth_period: float = field(
        default=0.05, metadata=_NON_NEGATIVE)  # s between sim/wind_force and sim/wind_true samples (slowly varying)
    wait_for_start: bool = False  # hold t = 0 until the launcher's latched launcher/start (every node discovered)
    # sensor faults (docs/RELIABILITY.md, "Fault options of the simulator"): flat lists of windows in s of
    # simulated time, [start, end) each; empty = none. dropout / frozen: [start, end, start, end, ...];
    # outlier: [start, end, k, ...] (each measurement displaced by k sigma of the sensor noise, random signs);
    # stamp_jitter: [start, end, std_s, ...] (stamp + N(0, std_s), clipped at 0). Drawn from their own generator
    # (seed, fault_seed): the measurements outside the windows are those of the run without faults.
    fault_pose_dropout: list[float] = field(default_factory=list)
    fault_pose_outlier: list[float] = field(default_factory=list)
    fault_pose_frozen: list[float] = field(default_factory=list)
    fault_pose_stamp_jitter: list[float] = field(default_factory=list)
    fault_wind_dropout: list[float] = field(default_factory=list)
    fault_wind_outlier: list[float] = field(default_factory=list)
    fault_wind_frozen: list[float] = field(default_factory=list)
    fault_wind_stamp_jitter: list[float] = field(default_factory=list)
    fault_seed: int = 0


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
    sensor_faults(c, "pose")
    sensor_faults(c, "wind")


def _windows(name: str, values: list[float], width: int) -> tuple[tuple[float, ...], ...]:
    if len(values) % width:
        what = "start, end" if width == 2 else "start, end, value"
        raise ValueError(f"{name} needs groups of {width} values ({what}), got {len(values)} values")
    out = tuple(tuple(float(v) for v in values[i : i + width]) for i in range(0, len(values), width))
    for w in out:
        if not (0.0 <= w[0] < w[1]):
            raise ValueError(f"{name}: window [{w[0]}, {w[1]}) must have 0 <= start < end")
        if width == 3 and not w[2] >= 0.0:
            raise ValueError(f"{name}: the value of window [{w[0]}, {w[1]}) must be >= 0, got {w[2]}")
    return out


def sensor_faults(c: SimNodeConfig, sensor: str) -> SensorFaults:
    """The :class:`SensorFaults` of ``sensor`` (``pose`` or ``wind``) from the flat ``fault_<sensor>_*`` lists."""
    def get(kind: str, width: int) -> tuple[tuple[float, ...], ...]:
        name = f"fault_{sensor}_{kind}"
        return _windows(name, getattr(c, name), width)

    return SensorFaults(dropout=get("dropout", 2), outlier=get("outlier", 3),  # type: ignore[arg-type]
                        frozen=get("frozen", 2), stamp_jitter=get("stamp_jitter", 3))  # type: ignore[arg-type]



def build_plant(c: SimNodeConfig) -> Plant:
    """The plant of a simulator configuration."""
    validate_sim_config(c)
    return Plant(require_vessel(make_vessel(c.vessel), "the simulator"), SimConfig(
        dt=c.dt, x0=tuple(c.x0), u0=tuple(c.u0), seed=c.seed,
        wind=WindConfig(c.wind_mode, c.wind_speed, c.wind_direction, c.wind_weibull_shape,
                        c.wind_direction_std, c.wind_resample_period),
        sensors=SensorConfig(c.pose_period, _vec3("pose_std", c.pose_std), c.wind_sensor, c.wind_sensor_period,
                             _vec2("wind_sensor_std", c.wind_sensor_std)),
        extra_disturbance_ned=_vec3("extra_disturbance_ned", c.extra_disturbance_ned),
        extra_disturbance_amplitude=_vec3("extra_disturbance_amplitude", c.extra_disturbance_amplitude),
        extra_disturbance_period=c.extra_disturbance_period,
        pose_faults=sensor_faults(c, "pose"), wind_faults=sensor_faults(c, "wind"), fault_seed=c.fault_seed,
    ))


def _vec3(name: str, values: list[float]) -> tuple[float, float, float]:
    if len(values) != 3:
        raise ValueError(f"{name} needs 3 values (x, y, psi components; NED), got {len(values)}")
    return float(values[0]), float(values[1]), float(values[2])


def _vec2(name: str, values: list[float]) -> tuple[float, float]:
    if len(values) != 2:
        raise ValueError(f"{name} needs 2 values, got {len(values)}")
    return float(values[0]), float(values[1])
