"""Estimator parameters as dataclasses; defaults are the thesis's values (Tab. 9.2, Tab. 9.3, Sec. 10.1.3).

All covariances are given, as in the thesis's tables, in square-root form: standard deviations per
diagonal element, in the unit of the quantity (m, rad, m/s, N, ...). ``Q`` are *continuous-time* process
noise standard deviations (``w ~ N(0, Q_c)`` in (9.4), (9.10), (10.11)); their discretization is described in
:mod:`msv_estimator.models` (``Q_k = G Q_c G^T dt``).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field


class ModelKind(enum.Enum):
    """Observer model of the estimator."""

    LUMPED = "lumped"  # (9.4)-(9.6): x_ext = [eta, nu, d]
    COMBINED = "combined"  # (9.10)-(9.15): x_ext = [eta, nu, d, V_wt, beta_wt]
    MARINER = "mariner"  # (10.11)-(10.12): x = [eta, nu] of the Mariner-class vessel


class FilterKind(enum.Enum):
    """Measurement update of Ch. 8 (the adaptive R is a separate switch, ``adaptive``)."""

    EKF = "ekf"  # (8.3)
    IEKF = "iekf"  # (8.8)-(8.10), N_iekf iterations


def _d(*v: float) -> list[float]:
    return [float(a) for a in v]


#: parameter ranges (field metadata, msv_ros.params: descriptor ranges, checked before a run)
_NON_NEGATIVE = {"range": (0.0, math.inf)}
_AT_LEAST_ONE = {"range": (1.0, math.inf)}
_UNIT_INTERVAL = {"range": (0.0, 1.0)}


@dataclass
class EstimatorConfig:
    """Parameters of the AIEKF (Ch. 8) with an observer model of Sec. 9.1.4 / 10.1.3.

    Defaults: the lumped model of Tab. 9.2. :func:`combined_config` gives Tab. 9.3 and
    :func:`mariner_config` Sec. 10.1.3.

    Attributes
    ----------
    model : observer model: LUMPED (9.4)-(9.6), COMBINED lumped + wind (9.10)-(9.15), MARINER (10.11); the
        defaults of the other parameters are the model's.
    vessel : vessel parameter set of the model (bundled name or YAML path).
    filter : measurement update: EKF (8.3) or IEKF (8.8)-(8.10) with n_iekf iterations.
    """

    model: ModelKind = ModelKind.LUMPED
    vessel: str = "cybership2"
    filter: FilterKind = FilterKind.IEKF
    dt_ekf: float = field(default=1e-2, metadata=_NON_NEGATIVE)  # s, Tab. 9.2 "Discretization time"
    n_iekf: int = field(default=2, metadata=_AT_LEAST_ONE)  # Tab. 9.2 "Number of measurement update iterations"
    adaptive: bool = True  # Tab. 9.2 "Adaptation method: exponentially-weighted moving average" (8.20), (8.26)
    window: float = 1.0  # s, Tab. 9.2 "Adaptation time window" t_s; N = t_s / dt_y, alpha = 2 / (N + 1) (8.21)
    dt_y: float = 5e-2  # s, nominal measurement period (Tab. 9.2: 5 dt_ekf), used for N of the window
    # initial state error std sqrt(P_0,x) [m, m, rad, m/s, m/s, rad/s], Tab. 9.2
    p0_state_std: list[float] = field(default_factory=lambda: _d(1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 5e-3))
    # initial disturbance error std sqrt(P_0,d) [N, N, N m], Tab. 9.2 (Tab. 9.3: 1e-4 diag(5, 5, 5))
    p0_disturbance_std: list[float] = field(default_factory=lambda: _d(5e-3, 5e-3, 5e-3))
    # initial wind error std sqrt(P_0,w) [m/s, rad], Tab. 9.3
    p0_wind_std: list[float] = field(default_factory=lambda: _d(5e-3, 5e-3))
    # process noise std sqrt(Q_c,nu) (enters through G_nu = M^-1, i.e. a force [N, N, N m]), Tab. 9.2
    q_nu_std: list[float] = field(default_factory=lambda: _d(1e-2, 1e-2, 2.5e-2))
    # disturbance process noise std sqrt(Q_c,d) [N/sqrt(s), ...] with G_d = I, Tab. 9.2
    q_d_std: list[float] = field(default_factory=lambda: _d(5e-2, 5e-2, 5e-3))
    # wind process noise std sqrt(Q_c,w) with G_w = I, Tab. 9.3
    q_w_std: list[float] = field(default_factory=lambda: _d(5e-2, 5e-2))
    # Mariner (10.11): eta process noise std sqrt(Q_c,eta) with G_eta = I (no value printed in the thesis)
    q_eta_std: list[float] = field(default_factory=lambda: _d(0.0, 0.0, 0.0))
    # initial pose measurement noise std sqrt(R_c,eta) [m, m, rad] of the estimator, Tab. 9.2 (the simulator's
    # true value is 5e-2; the estimator starts off on purpose to show the adaptation, Sec. 9.1.4)
    r_pose_std: list[float] = field(default_factory=lambda: _d(1e-1, 1e-1, 8.83e-2))
    # initial wind measurement noise std sqrt(R_c,w) [m/s, rad], Tab. 9.3
    r_wind_std: list[float] = field(default_factory=lambda: _d(1e-1, 5e-2))
    # innovation gating: reject a measurement whose NIS exceeds chi2.ppf(gate_probability, n_y). 1 - 1e-6 (30.7 for
    # 3 dof): the NIS of the adaptive filter is heavier-tailed than chi-square (R is itself estimated from ~20
    # residuals), so 0.9999 (21.1) rejects a few valid measurements per minute; a 10 sigma outlier gives NIS ~ 100.
    gating: bool = True
    gate_probability: float = field(default=0.999999, metadata=_UNIT_INTERVAL)
    # after this many consecutive rejections of one channel the gate is opened once (re-acquisition)
    gate_max_consecutive: int = field(default=20, metadata=_AT_LEAST_ONE)
    measurement_timeout: float = field(
        default=2.0, metadata=_NON_NEGATIVE)  # s without a measurement -> coasting flag
    # a measurement stamped further ahead of the filter time is rejected (a bogus future stamp would otherwise
    # make every later, correct stamp look "backwards")
    max_future_stamp: float = 1.0
    # divergence (docs/ESTIMATOR.md, "Divergence and recovery"): the estimate is re-initialised from the next
    # pose measurement when a state is not finite or absurd (|value| beyond divergence_max_abs, a speed beyond
    # divergence_max_speed m/s, a yaw rate beyond divergence_max_yaw_rate rad/s), a standard deviation of P beyond
    # divergence_max_std (in the state's unit; not checked while coasting, where P grows by design), or after
    # divergence_max_failures consecutive numerically failed predictions or updates
    divergence_max_abs: float = 1e7
    divergence_max_speed: float = 50.0
    divergence_max_yaw_rate: float = 5.0
    divergence_max_std: float = 1e3
    divergence_max_failures: int = 10
    # velocity std [m/s, m/s, rad/s] of the re-initialised estimate (mean: the nu of x0); the pose starts at the
    # measurement with the initial R, d and wind at their initial means and P_0 blocks
    reinit_nu_std: list[float] = field(default_factory=lambda: _d(1.0, 1.0, 0.1))
    # a sensor repeating exactly the same values this many times in a row is frozen: its repeats are rejected
    # (counted, frozen_<channel> flag) until the value changes; 0 turns the check off
    frozen_repeats: int = 10
    # x_0 = scenario initial state [x m, y m, psi rad, u, v, r], Tab. 9.2
    x0: list[float] = field(default_factory=lambda: _d(-1.0, -1.0, math.radians(30.0), 0.0, 0.0, 0.0))
    # mean of the initial disturbance estimate d_-1^+ (NED) [N, N, N m]; Tab. 9.3 uses 0
    initial_disturbance: list[float] = field(default_factory=lambda: _d(0.0, 0.0, 0.0))
    # mean of the initial wind estimate [V_wt m/s, beta_wt rad], Tab. 9.3: the true wind [2, -pi/2]
    initial_wind: list[float] = field(default_factory=lambda: _d(2.0, -math.pi / 2.0))
    # the controls applied before the first actuator message arrives, Tab. 9.2 "Initial controls" u_0
    u0: list[float] = field(
        default_factory=lambda: _d(15.0, math.radians(0.1), 15.0, math.radians(0.1), -10.0)
    )
    seed: int = 0  # x_hat_0 ~ N(x_0, P_0) (Tab. 9.2) is drawn with np.random.default_rng(seed)
    sample_initial: bool = True  # draw x_hat_0 ~ N(x_0, P_0); False: x_hat_0 = x_0

    @property
    def alpha(self) -> float:
        """EWMA weight alpha = 2 / (N + 1) (8.21) with N = t_s / dt_y samples in the window."""
        n = max(1.0, self.window / self.dt_y)
        return 2.0 / (n + 1.0)

    @property
    def iterations(self) -> int:
        """Number of measurement-update iterations: N_iekf for the IEKF, 1 for the EKF."""
        return self.n_iekf if self.filter is FilterKind.IEKF else 1


def validate(cfg: EstimatorConfig) -> None:
    """Raise ``ValueError`` with the reason if ``cfg`` is not usable."""
    if not (cfg.dt_ekf > 0.0 and math.isfinite(cfg.dt_ekf)):
        raise ValueError(f"dt_ekf must be > 0, got {cfg.dt_ekf}")
    if not cfg.dt_y >= cfg.dt_ekf:
        raise ValueError(f"dt_y ({cfg.dt_y}) must be >= dt_ekf ({cfg.dt_ekf})")
    if cfg.n_iekf < 1:
        raise ValueError(f"n_iekf must be >= 1, got {cfg.n_iekf}")
    if not cfg.window > 0.0:
        raise ValueError(f"window must be > 0 s, got {cfg.window}")
    if not 0.0 < cfg.gate_probability < 1.0:
        raise ValueError(f"gate_probability must be in (0, 1), got {cfg.gate_probability}")
    if cfg.gate_max_consecutive < 1:
        raise ValueError(f"gate_max_consecutive must be >= 1, got {cfg.gate_max_consecutive}")
    if not cfg.max_future_stamp > 0.0:
        raise ValueError(f"max_future_stamp must be > 0 s, got {cfg.max_future_stamp}")
    if not cfg.measurement_timeout > 0.0:
        raise ValueError(f"measurement_timeout must be > 0 s, got {cfg.measurement_timeout}")
    for name in ("divergence_max_abs", "divergence_max_speed", "divergence_max_yaw_rate", "divergence_max_std"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name} must be a finite value > 0, got {v}")
    if cfg.divergence_max_failures < 1:
        raise ValueError(f"divergence_max_failures must be >= 1, got {cfg.divergence_max_failures}")
    if cfg.frozen_repeats < 0:
        raise ValueError(f"frozen_repeats must be >= 0 (0: off), got {cfg.frozen_repeats}")
    lengths = {
        "p0_state_std": 6,
        "p0_disturbance_std": 3,
        "p0_wind_std": 2,
        "q_nu_std": 3,
        "q_d_std": 3,
        "q_w_std": 2,
        "q_eta_std": 3,
        "r_pose_std": 3,
        "r_wind_std": 2,
        "reinit_nu_std": 3,
        "x0": 6,
        "initial_disturbance": 3,
        "initial_wind": 2,
    }
    for name, n in lengths.items():
        v = getattr(cfg, name)
        if len(v) != n:
            raise ValueError(f"{name} must have {n} values, got {len(v)}")
        if not all(math.isfinite(a) for a in v):
            raise ValueError(f"{name} has a non-finite value: {v}")
        if name.endswith("_std") and any(a < 0.0 for a in v):
            raise ValueError(f"{name} must be >= 0, got {v}")
    for name in ("r_pose_std", "r_wind_std", "p0_state_std", "reinit_nu_std"):
        if any(a <= 0.0 for a in getattr(cfg, name)):
            raise ValueError(f"{name} must be > 0, got {getattr(cfg, name)}")
    if not all(math.isfinite(a) for a in cfg.u0):
        raise ValueError(f"u0 has a non-finite value: {cfg.u0}")


def lumped_config(**overrides: object) -> EstimatorConfig:
    """Tab. 9.2: lumped model (9.4), AIEKF with N_iekf = 2, EWMA window 1 s."""
    cfg = EstimatorConfig(**overrides)  # type: ignore[arg-type]
    validate(cfg)
    return cfg


def combined_config(**overrides: object) -> EstimatorConfig:
    """Tab. 9.3: combined lumped + wind model (9.10); P_0,d = 1e-4 diag(5, 5, 5), d_-1^+ ~ N(0, P_0,d)."""
    kw: dict[str, object] = {
        "model": ModelKind.COMBINED,
        "p0_disturbance_std": _d(5e-4, 5e-4, 5e-4),
        "initial_disturbance": _d(0.0, 0.0, 0.0),
    }
    kw.update(overrides)
    cfg = EstimatorConfig(**kw)  # type: ignore[arg-type]
    validate(cfg)
    return cfg


def mariner_config(**overrides: object) -> EstimatorConfig:
    """Sec. 10.1.3: standard EKF (no adaptation, N_iekf = 1), dt = 0.05 s (Tab. 10.2: Delta t_ekf = Delta t_y), G = I.

    The thesis prints no Q, P_0 for this EKF; the defaults below are own choices (documented in
    docs/ESTIMATOR.md). R = diag(3.87^2, 3.87^2, 0.32^2) is Tab. 10.2's pose noise sqrt(R_c,eta).
    """
    kw: dict[str, object] = {
        "model": ModelKind.MARINER,
        "vessel": "mariner",
        "filter": FilterKind.EKF,
        "n_iekf": 1,
        "adaptive": False,
        "dt_ekf": 5e-2,
        "dt_y": 5e-2,
        "p0_state_std": _d(10.0, 10.0, math.radians(5.0), 0.5, 0.2, math.radians(0.2)),
        "q_eta_std": _d(0.5, 0.5, math.radians(0.1)),
        "q_nu_std": _d(0.05, 0.05, math.radians(0.05)),
        "r_pose_std": _d(3.87, 3.87, 0.32),
        "x0": _d(0.0, 0.0, 0.0, 7.7175, 0.0, 0.0),
        "u0": _d(0.0),
    }
    kw.update(overrides)
    cfg = EstimatorConfig(**kw)  # type: ignore[arg-type]
    validate(cfg)
    return cfg


def config_from_parameters(params: dict[str, object], base: EstimatorConfig | None = None) -> EstimatorConfig:
    """An EstimatorConfig from ROS-style parameters (``ros__parameters`` of a scenario file).

    Enum fields take their member name (``model: COMBINED``) or value (``combined``); unknown keys (other
    node parameters such as ``diagnostics_period``) are ignored. Defaults come from ``base`` (else the model's
    own defaults: :func:`lumped_config`, :func:`combined_config`, :func:`mariner_config`).

    Raises
    ------
    ValueError
        On an unknown enum member or a configuration :func:`validate` rejects.
    """
    enums = {"model": ModelKind, "filter": FilterKind}
    kw: dict[str, object] = {}
    names = set(EstimatorConfig.__dataclass_fields__)
    for k, v in params.items():
        if k not in names:
            continue
        if k in enums:
            cls = enums[k]
            s = str(v)
            try:
                kw[k] = cls[s] if s in cls.__members__ else cls(s)
            except ValueError:
                raise ValueError(f"{k}: {v!r} is not one of {list(cls.__members__)}") from None
        elif isinstance(v, list | tuple):
            kw[k] = [float(a) for a in v]
        elif isinstance(v, int) and not isinstance(v, bool) and isinstance(getattr(EstimatorConfig(), k), float):
            kw[k] = float(v)
        else:
            kw[k] = v
    if base is not None:
        cfg = dataclasses.replace(base, **kw)  # type: ignore[arg-type]
        validate(cfg)
        return cfg
    model = kw.get("model", ModelKind.LUMPED)
    maker = {ModelKind.LUMPED: lumped_config, ModelKind.COMBINED: combined_config, ModelKind.MARINER: mariner_config}
    return maker[model](**kw)  # type: ignore[index]
