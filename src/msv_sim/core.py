"""The plant: a vessel model integrated with RK4, actuator saturation and rate limits, wind, an optional
extra disturbance and noisy sensors. Pure (no ROS); ``msv_sim.node`` wraps it.

Equations: plant (5.72)-(5.75) with tau = g(x, u) + tau_w + R(psi)^T d_extra; wind (5.56)-(5.62); pose
measurement y = eta + v_eta (9.4d); apparent-wind measurement y_w = h_w(x) + v_w (9.10f)-(9.11).

Sensor faults (:class:`SensorFaults`, per sensor, in windows of simulated time [start, end)): dropout (no
measurement), outlier burst (each measurement displaced by k sigma, random sign per component), frozen sensor
(the last value before the window repeated, stamps advancing) and stamp jitter (the stamp moved by N(0, std)).
They draw from their own generator (seeded from ``seed`` and ``fault_seed``), and the sensor noise is drawn for
a dropped or frozen sample too, so a run with faults has, outside the faults, the measurements of the same run
without them; a run without faults is the run it always was.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from msv_model.actuators import limited_ca, within_bounds
from msv_model.base import VesselModel, rotation_ca
from msv_model.frames import wrap_angle
from msv_model.integrators import rk4_step
from msv_model.wind import apparent_wind
from msv_numeric.fastcall import BufferedFunction


class WindMode(enum.Enum):
    """How the true wind evolves."""

    CONSTANT = "constant"  # Tab. 9.2 / 9.3: fixed speed and direction
    RANDOM = "random"  # Sec. 10.1.1: V ~ Weibull(scale, shape), beta ~ N(mean, std), resampled periodically


@dataclass
class WindConfig:
    mode: WindMode = WindMode.CONSTANT
    speed: float = 2.0  # m/s, Tab. 9.2 V_w,t (CONSTANT) / Weibull scale (RANDOM)
    direction: float = -np.pi / 2  # rad, Tab. 9.2 beta_w,t (CONSTANT) / normal mean (RANDOM)
    weibull_shape: float = 1.0  # Sec. 10.1.1 W(2, 1) read as scale 2, shape 1 (Wikipedia's W(lambda, k) order)
    direction_std: float = np.deg2rad(10.0)  # Sec. 10.1.1 N(pi, 10 deg)
    resample_period: float = 1.0  # s, RANDOM only (the thesis leaves the correlation time open)


@dataclass
class SensorConfig:
    pose_period: float = 0.05  # s, Delta t_y = 5 Delta t_ekf (Tab. 9.2)
    pose_std: tuple[float, float, float] = (5e-2, 5e-2, 5e-2)  # Tab. 9.2 sqrt(R_c,eta) (x, y, psi; NED)
    wind_enabled: bool = False  # Tab. 9.3 adds the anemometer
    wind_period: float = 0.05
    wind_std: tuple[float, float] = (1e-1, 5e-2)  # Tab. 9.3 sqrt(R_c,w): speed (m/s), angle (rad)


Window2 = tuple[float, float]  # (start, end) s
Window3 = tuple[float, float, float]  # (start, end, value)


@dataclass
class SensorFaults:
    """Faults of one sensor (module docstring); windows [start, end) in s of simulated time."""

    dropout: tuple[Window2, ...] = ()
    outlier: tuple[Window3, ...] = ()  # (start, end, k): each measurement displaced by k sigma of the sensor noise
    frozen: tuple[Window2, ...] = ()
    stamp_jitter: tuple[Window3, ...] = ()  # (start, end, std [s]) of the stamp

    @property
    def any(self) -> bool:
        return bool(self.dropout or self.outlier or self.frozen or self.stamp_jitter)


def _active(windows: tuple[tuple[float, ...], ...], t: float) -> tuple[float, ...] | None:
    for w in windows:
        if w[0] <= t < w[1]:
            return w
    return None


FAULT_COUNTERS = ("dropped", "outliers", "frozen", "jittered")


@dataclass
class SimConfig:
    dt: float = 0.01  # s, integration step (100 Hz)
    x0: tuple[float, ...] = (-1.0, -1.0, np.deg2rad(30.0), 0.0, 0.0, 0.0)  # Tab. 9.2 initial state
    u0: tuple[float, ...] = ()  # initial actuator state; empty = zeros
    wind: WindConfig = field(default_factory=WindConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    extra_disturbance_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, N, N m in NED (constant part)
    extra_disturbance_amplitude: tuple[float, float, float] = (0.0, 0.0, 0.0)  # sinusoidal part
    extra_disturbance_period: float = 20.0  # s
    seed: int = 0
    pose_faults: SensorFaults = field(default_factory=SensorFaults)
    wind_faults: SensorFaults = field(default_factory=SensorFaults)
    fault_seed: int = 0


@dataclass
class StepOutput:
    """Everything the plant knows about one sample time t_k."""

    t: float
    x: np.ndarray  # true state [eta, nu]
    u_applied: np.ndarray  # actuators after saturation / rate limits
    tau_wind: np.ndarray  # (5.56), body FRD
    d_lumped_ned: np.ndarray  # R(psi)(tau_wind + tau_extra) = the lumped d of (9.4) in NED
    wind_true: tuple[float, float]  # (V_w,t, beta_w,t)
    pose_measurement: np.ndarray | None  # y = eta + v (9.4d), when due
    wind_measurement: tuple[float, float] | None  # (V_w,a, gamma_w,a) + noise (9.10f), when due
    pose_stamp: float | None = None  # stamp of the pose measurement (t unless a stamp-jitter fault moves it)
    wind_stamp: float | None = None


class Plant:
    """Integrates one vessel; the caller sets commands and steps."""

    def __init__(self, model: VesselModel, config: SimConfig) -> None:
        self.model = model
        self.cfg = config
        self.rng = np.random.default_rng(config.seed)
        self.k = 0
        self.x = np.asarray(config.x0, dtype=float).copy()
        if self.x.shape != (6,):
            raise ValueError(f"x0 must have 6 elements [x, y, psi, u, v, r], got {self.x.shape}")
        self.u = np.asarray(config.u0, dtype=float).copy() if len(config.u0) else np.zeros(model.n_u)
        if self.u.shape != (model.n_u,):
            raise ValueError(f"u0 must have {model.n_u} elements for {model.name}, got {self.u.shape}")
        self.u = within_bounds(model, self.u)
        self.u_cmd = self.u.copy()
        self._forces_fn, self._step_fn = self._compile()
        self._forces_cache: tuple[int, tuple[np.ndarray, ...]] = (-1, ())
        self._pose_every = self._ratio(config.sensors.pose_period)
        self._wind_every = self._ratio(config.sensors.wind_period)
        self._wind_every_resample = self._ratio(config.wind.resample_period)
        self.wind_true = (config.wind.speed, config.wind.direction)
        if config.wind.mode is WindMode.RANDOM:
            self.wind_true = self._sample_wind()
        self.fault_rng = np.random.default_rng([config.seed, 0xFA, config.fault_seed])
        self.fault_counts = {f"{s}_{c}": 0 for s in ("pose", "wind") for c in FAULT_COUNTERS}
        self._held: dict[str, np.ndarray] = {}  # last value before a frozen window, per sensor

    def _compile(self) -> tuple[BufferedFunction, BufferedFunction]:
        """The forces at a state and one step as compiled casadi functions (one call each per step):

        forces(x, V_wt, beta_wt, t) -> [tau_w (5.56) body, d = R(psi) tau_w + tau_extra,NED (the lumped d of
        (9.4), NED), tau_w + R(psi)^T tau_extra,NED (the external force of the dynamics, body)]
        step(x, u, u_cmd, tau_ext) -> [u applied (rate limit, then saturation), x after RK4 with zero-order hold]
        """
        m, c = self.model, self.cfg
        x, V_w, beta_w, t = ca.SX.sym("x", 6), ca.SX.sym("V_wt"), ca.SX.sym("beta_wt"), ca.SX.sym("t")
        tau_w = m.wind_force_ca(x, V_w, beta_w)
        extra = ca.DM(c.extra_disturbance_ned) + ca.DM(c.extra_disturbance_amplitude) * ca.sin(
            2 * np.pi * t / c.extra_disturbance_period
        )
        R = rotation_ca(x[2])
        forces = ca.Function("plant_forces", [x, V_w, beta_w, t], [tau_w, R @ tau_w + extra, tau_w + R.T @ extra])
        u, u_cmd, tau = ca.SX.sym("u", m.n_u), ca.SX.sym("u_cmd", m.n_u), ca.SX.sym("tau_ext", 3)
        u_new = limited_ca(m, u, u_cmd, c.dt)  # the estimator propagates with the same (msv_model.actuators)
        rk4 = rk4_step(m.casadi_dynamics(), c.dt)
        step = ca.Function("plant_step", [x, u, u_cmd, tau], [u_new, rk4(x, u_new, tau)])
        return BufferedFunction(forces, copy=True), BufferedFunction(step)

    def _forces(self) -> tuple[np.ndarray, ...]:
        """(tau_w, d_NED, tau_ext) at the current state (computed once per step)."""
        if self._forces_cache[0] != self.k:
            self._forces_cache = (self.k, tuple(self._forces_fn(self.x, *self.wind_true, self.t)))
        return self._forces_cache[1]

    def _ratio(self, period: float) -> int:
        n = int(round(period / self.cfg.dt))
        if n < 1 or abs(n * self.cfg.dt - period) > 1e-9:
            raise ValueError(f"period {period} s must be a positive integer multiple of dt = {self.cfg.dt} s")
        return n

    @property
    def t(self) -> float:
        return self.k * self.cfg.dt

    def _sample_wind(self) -> tuple[float, float]:
        w = self.cfg.wind
        speed = w.speed * self.rng.weibull(w.weibull_shape)
        return float(speed), float(wrap_angle(self.rng.normal(w.direction, w.direction_std)))

    def set_command(self, u_cmd: np.ndarray) -> None:
        """Commanded actuators; applied through saturation and rate limits at the next step."""
        u_cmd = np.asarray(u_cmd, dtype=float)
        if u_cmd.shape != (self.model.n_u,) or not np.isfinite(u_cmd).all():
            raise ValueError(f"command must be {self.model.n_u} finite values, got {u_cmd!r}")
        self.u_cmd = u_cmd

    def tau_wind(self) -> np.ndarray:
        """Wind force (5.56) at the current state (computed once per step)."""
        return self._forces()[0]

    def output(self) -> StepOutput:
        """The sample at the current time t_k (draws sensor noise when a measurement is due)."""
        x = self.x
        tau_w, d_ned, _ = self._forces()
        pose = wind = None
        s = self.cfg.sensors
        t = self.t
        pose_stamp = wind_stamp = None
        if self.k % self._pose_every == 0:
            pose = x[:3] + self.rng.normal(0.0, s.pose_std)
            pose[2] = wrap_angle(pose[2])
            pose, pose_stamp = self._faulty("pose", self.cfg.pose_faults, pose, np.asarray(s.pose_std), (2,))
        if s.wind_enabled and self.k % self._wind_every == 0:
            V_wa, g_wa = apparent_wind(x[:3], x[3:], *self.wind_true)
            w = np.array([float(V_wa) + self.rng.normal(0.0, s.wind_std[0]),
                          float(wrap_angle(float(g_wa) + self.rng.normal(0.0, s.wind_std[1])))])
            w_f, wind_stamp = self._faulty("wind", self.cfg.wind_faults, w, np.asarray(s.wind_std), (1,))
            wind = None if w_f is None else (float(w_f[0]), float(w_f[1]))
        return StepOutput(t, x.copy(), self.u.copy(), tau_w, d_ned, self.wind_true, pose, wind, pose_stamp,
                          wind_stamp)

    def _faulty(self, name: str, f: SensorFaults, y: np.ndarray, std: np.ndarray, angles: tuple[int, ...]
                ) -> tuple[np.ndarray | None, float | None]:
        """The measurement ``y`` of sensor ``name`` at the current time and its stamp, after its faults."""
        t = self.t
        if not f.any:
            return y, t
        counts = self.fault_counts
        if _active(f.dropout, t) is not None:
            counts[f"{name}_dropped"] += 1
            return None, None
        if _active(f.frozen, t) is not None:
            counts[f"{name}_frozen"] += 1
            y = self._held.setdefault(name, y).copy()
        else:
            self._held[name] = y.copy()
        w = _active(f.outlier, t)
        if w is not None:
            counts[f"{name}_outliers"] += 1
            y = y + w[2] * std * self.fault_rng.choice((-1.0, 1.0), size=y.size)
            for i in angles:
                y[i] = wrap_angle(y[i])
        stamp = t
        w = _active(f.stamp_jitter, t)
        if w is not None:
            counts[f"{name}_jittered"] += 1
            stamp = max(0.0, t + float(self.fault_rng.normal(0.0, w[2])))
        return y, stamp

    def step(self) -> None:
        """Advance one dt: rate-limit and saturate the command, then RK4 with zero-order-hold inputs."""
        u, x_next = (a.copy() for a in self._step_fn(self.x, self.u, self.u_cmd, self._forces()[2]))
        self.u = u
        if not np.isfinite(x_next).all():
            raise FloatingPointError(f"plant state became non-finite at t = {self.t:.3f} s: {x_next}")
        x_next[2] = wrap_angle(x_next[2])
        self.x = x_next
        self.k += 1
        if self.cfg.wind.mode is WindMode.RANDOM and self.k % self._wind_every_resample == 0:
            self.wind_true = self._sample_wind()
