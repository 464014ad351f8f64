"""The multi-rate estimator core: predict at dt_ekf, update when a measurement arrives (Sec. 8.1, Tab. 9.2).

Pure (no ROS). The node feeds it actuator commands, measurements and clock ticks; an offline re-run feeds it
the arrays of a recorded run (:func:`msv_estimator.smoother.smooth_recorded`). Times are kept as integer
nanoseconds, so that stamps compare exactly.

On each tick t_k (:meth:`Estimator.step`): fuse buffered measurements stamped at the current filter time,
then, in stamp order, propagate (Euler steps of dt_ekf, a shorter last step if a stamp is off the grid) to
each buffered stamp <= t_k and fuse it, and finally propagate to t_k. Measurements of several channels with
the same stamp are fused in one (stacked) update. Bad input never raises: it is rejected and counted in
:attr:`Estimator.counters`.

The input of the propagation is what the plant applies of the commands, not the commands: the actuator state
is stepped with the vessel model's bounds and rate limits (:func:`msv_model.actuators.limited_ca`, the same
expression as the simulator's plant step) at every propagation step, so a command the actuators cannot follow
(a shaft speed of 1e9) moves the estimate exactly as far as it moves the vessel.

Divergence: after each tick the estimate is checked (non-finite or absurd values, a covariance beyond its bound,
``divergence_max_failures`` consecutive numerical failures); a diverged estimate is re-initialised at the last
pose measurement with a wide covariance and the gate opened for the next one (:meth:`Estimator.diagnostics`
says so: ``divergences``, ``reinitialisations``, ``last_divergence``, ``recovering``).

Look-ahead (:meth:`Estimator.prepare`): the first propagation step from the filter time depends only on the
estimate and the input, so it can be computed as soon as the command of the step is in, before the next tick
arrives (in a node: off the closed loop's critical path). The tick then uses it if it propagates from the same
time, over the same dt, from bit-identical x, P and u; otherwise it computes the step again. Either way the
result is the same.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from msv_estimator.config import EstimatorConfig, ModelKind, validate
from msv_estimator.ekf import ExtendedKalmanFilter
from msv_estimator.models import (
    Channel,
    ObserverModel,
    build_model,
    initial_covariance,
    initial_mean,
    measurement_covariance,
)
from msv_model.actuators import ActuatorLimits, out_of_bounds, within_bounds

NS = 1_000_000_000


def to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (rounded)."""
    return round(t * NS)


class MeasurementStatus(enum.Enum):
    """What :meth:`Estimator.add_measurement` did with a measurement."""

    BUFFERED = "buffered"
    NON_FINITE = "non_finite"  # NaN/Inf in the values or the stamp
    MALFORMED = "malformed"  # wrong length, unknown channel
    DUPLICATE = "duplicate_stamp"  # same stamp as the last one of the channel
    BACKWARDS = "backwards_stamp"  # older than the last one of the channel
    LATE = "late"  # older than the filter time: can no longer be fused
    FUTURE = "future_stamp"  # more than max_future_stamp ahead of the filter time
    BAD_COVARIANCE = "bad_covariance"  # the message's covariance is not finite, symmetric, PSD (refused)
    FROZEN = "frozen"  # the sensor repeats exactly the same values (frozen_repeats times in a row): refused


class TickStatus(enum.Enum):
    """What :meth:`Estimator.step` did with a tick."""

    PROPAGATED = "propagated"
    DUPLICATE = "duplicate_tick"  # same time: fused pending measurements at t, did not propagate
    BACKWARDS = "backwards_tick"  # earlier than the filter time: ignored


@dataclass
class History:
    """Forward pass of the filter for the RTS smoother (8.15): one entry per prediction step.

    Entry j holds t_j, x-_j, P-_j, x+_j, P+_j and A_j = dF/dx at (x+_j, u_j), the Jacobian of the step
    j -> j+1 (the last entry's A is unused). At steps without a measurement x+_j = x-_j, P+_j = P-_j: the
    multi-rate proxy of Remark 5. Arrays grow by doubling (no per-step reallocation).
    """

    n: int
    size: int = 0
    t: np.ndarray = field(init=False)
    x_prior: np.ndarray = field(init=False)
    P_prior: np.ndarray = field(init=False)
    x_post: np.ndarray = field(init=False)
    P_post: np.ndarray = field(init=False)
    A: np.ndarray = field(init=False)
    updated: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self._alloc(1024)

    def _alloc(self, cap: int) -> None:
        n, k = self.n, self.size
        old = {name: getattr(self, name) for name in ("t", "x_prior", "P_prior", "x_post", "P_post", "A",
                                                      "updated")} if k else {}
        self.t = np.zeros(cap)
        self.x_prior = np.zeros((cap, n))
        self.P_prior = np.zeros((cap, n, n))
        self.x_post = np.zeros((cap, n))
        self.P_post = np.zeros((cap, n, n))
        self.A = np.tile(np.eye(n), (cap, 1, 1))
        self.updated = np.zeros(cap, dtype=bool)
        for name, a in old.items():
            getattr(self, name)[:k] = a[:k]

    def append(self, t: float, x_prior: np.ndarray, P_prior: np.ndarray) -> None:
        """A new step with its prior (posterior = prior until :meth:`set_posterior`)."""
        if self.size == self.t.size:
            self._alloc(2 * self.size)
        k = self.size
        self.t[k] = t
        self.x_prior[k], self.P_prior[k] = x_prior, P_prior
        self.x_post[k], self.P_post[k] = x_prior, P_prior
        self.size += 1

    def set_jacobian(self, A: np.ndarray) -> None:
        """A of the step from the last entry to the next one."""
        self.A[self.size - 1] = A

    def set_posterior(self, x: np.ndarray, P: np.ndarray) -> None:
        self.x_post[self.size - 1], self.P_post[self.size - 1] = x, P
        self.updated[self.size - 1] = True

    def arrays(self) -> dict[str, np.ndarray]:
        """Views of the filled part."""
        k = self.size
        return {
            "t": self.t[:k],
            "x_prior": self.x_prior[:k],
            "P_prior": self.P_prior[:k],
            "x_post": self.x_post[:k],
            "P_post": self.P_post[:k],
            "A": self.A[:k],
            "updated": self.updated[:k],
        }


@dataclass
class _Ahead:
    """One propagation step computed before its tick (:meth:`Estimator.prepare`) and what it was computed from."""

    t_ns: int  # filter time it starts at
    dt_ns: int
    key: bytes  # x, P, actuator state and command it was computed from, exactly
    u_applied: np.ndarray  # actuator state after the step (what the plant applies over it)
    x: np.ndarray
    P: np.ndarray
    A: np.ndarray
    finite: bool  # x and P finite
    jacobian_fallbacks: int  # finite-difference Jacobians it needed (counted when it is used)


@dataclass
class StepReport:
    """Result of one tick."""

    t: float
    status: TickStatus
    steps: int = 0  # prediction steps taken
    fused: int = 0  # measurement updates accepted
    gated: int = 0  # measurement updates rejected by the chi-square gate
    coasting: bool = False


COUNTER_KEYS = (
    "gate_rejections",
    "non_finite_measurements",
    "malformed_measurements",
    "duplicate_stamps",
    "backwards_stamps",
    "late_measurements",
    "future_stamps",
    "non_finite_inputs",
    "malformed_inputs",
    "duplicate_ticks",
    "backwards_ticks",
    "timeouts",
    "numerical_failures",
    "stale_inputs",
    "saturated_inputs",
    "bad_covariances",
    "zero_covariances",
    "frozen_measurements",
    "divergences",
    "reinitialisations",
    "updates",
)


def covariance_problem(R: np.ndarray) -> str | None:
    """Why a measurement's covariance cannot be a covariance (None if it can): not finite, not symmetric,
    a negative variance or not positive semi-definite. An all-zero matrix is a covariance (counted apart:
    publishers use it for "unknown"); the estimator uses its own (adaptive) R either way."""
    a = np.asarray(R, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        return f"covariance of shape {a.shape} is not square"
    if not np.isfinite(a).all():
        return "covariance is not finite"
    scale = max(1.0, float(np.abs(a).max()))
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-9 * scale):
        return "covariance is not symmetric"
    if np.any(np.diag(a) < 0.0):
        return f"negative variance {np.diag(a).tolist()}"
    if float(np.linalg.eigvalsh(0.5 * (a + a.T)).min()) < -1e-9 * scale:
        return "covariance is not positive semi-definite"
    return None


class Estimator:
    """AIEKF with the observer model of ``cfg`` (lumped, combined or Mariner), multi-rate and fault tolerant.

    Parameters
    ----------
    cfg : EstimatorConfig
    model : ObserverModel, optional (built from ``cfg`` if omitted)
    record_history : keep the forward pass for the RTS smoother
    """

    def __init__(self, cfg: EstimatorConfig, model: ObserverModel | None = None, record_history: bool = False):
        validate(cfg)
        self.cfg = cfg
        self.model = model or build_model(cfg)
        self.channels = tuple(measurement_covariance(cfg, self.model).keys())
        self.filter: ExtendedKalmanFilter | None = None
        self.history: History | None = History(self.model.n_x) if record_history else None
        self.u = np.asarray(cfg.u0, dtype=float)
        if self.u.shape != (self.model.n_u,):
            raise ValueError(f"u0 must have {self.model.n_u} values for {cfg.model.name}")
        vessel = self.model.vessel
        if vessel is None:
            raise ValueError("the observer model has no vessel (its actuator bounds and rate limits are needed)")
        self.vessel = vessel  # the vessel model (its actuator layout names the commands' joints)
        self.limits = ActuatorLimits(vessel)
        # actuator state: what the plant applied over the last step (starts at the initial controls u_0)
        self.u_applied = within_bounds(vessel, self.u)
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_KEYS, 0)
        self._dt_ns = to_ns(cfg.dt_ekf)
        self._timeout_ns = to_ns(cfg.measurement_timeout)
        self._future_ns = to_ns(cfg.max_future_stamp)
        self._t_ns: int | None = None
        self._pending: list[tuple[int, int, Channel, np.ndarray]] = []
        self._last_stamp: dict[Channel, int] = {}
        self._last_fused: dict[Channel, int] = {}
        self._timed_out: dict[Channel, bool] = dict.fromkeys(self.channels, False)
        self._u_ns: int | None = None
        self._u_stamp_ns: int | None = None  # stamp of the last accepted command (older ones: the plant drops them)
        self._lead_ns = to_ns(cfg.dt_y)  # a stamp this far ahead of the filter time is a normal, early arrival
        self._last_processed: dict[Channel, int] = {}
        self._last_value: dict[Channel, tuple[bytes, int]] = {}  # last values of the channel and repeats
        self._frozen: dict[Channel, bool] = dict.fromkeys(self.channels, False)
        self._failed_predictions = 0  # consecutive
        self._failed_updates = 0  # consecutive
        self._recovering = False  # re-initialised: the next pose measurement is fused without the gate
        self._last_pose: np.ndarray | None = None  # last pose measurement that reached the filter
        self._healthy: tuple[np.ndarray, np.ndarray] | None = None  # (x, P) after the last tick that passed
        self.last_divergence = ""
        self._seq = 0
        self._ahead: _Ahead | None = None  # prepare()

    # ----------------------------------------------------------------------- state
    @property
    def started(self) -> bool:
        return self._t_ns is not None

    @property
    def t(self) -> float:
        """Current filter time (s); NaN before :meth:`start`."""
        return float("nan") if self._t_ns is None else self._t_ns / NS

    @property
    def x(self) -> np.ndarray:
        return self._f.x

    @property
    def P(self) -> np.ndarray:
        return self._f.P

    @property
    def _f(self) -> ExtendedKalmanFilter:
        if self.filter is None:
            raise RuntimeError("estimator not started: call start(t0) first")
        return self.filter

    @property
    def disturbance(self) -> np.ndarray | None:
        """d_hat (NED force [N, N, N m]) or None for models without a disturbance state."""
        return self.model.disturbance_of(self._f.x)

    @property
    def wind(self) -> tuple[float, float] | None:
        """(V_wt, beta_wt) estimate or None."""
        s = self.model.idx_wind
        return None if s is None else (float(self._f.x[s][0]), float(self._f.x[s][1]))

    def wind_velocity_ned(self) -> np.ndarray | None:
        """Estimated true wind velocity v_w,t (5.58) (air motion, NED [m/s, m/s]) or None."""
        return self.model.wind_velocity_of(self._f.x)

    @property
    def coasting(self) -> bool:
        """True while no pose measurement has been fused for more than ``measurement_timeout`` (prediction only):
        either none arrived (:meth:`receiving` False) or all that arrived were gated or failed."""
        return self._timed_out.get(Channel.POSE, False)

    def receiving(self, channel: Channel) -> bool:
        """True if measurements of ``channel`` reached the filter within the last ``measurement_timeout`` (fused
        or not): tells a dropout from measurements that arrive but are rejected."""
        if self._t_ns is None:
            return False
        last = self._last_processed.get(channel)
        return last is not None and self._t_ns - last <= self._timeout_ns

    @property
    def recovering(self) -> bool:
        """True from a re-initialisation (divergence) to the next fused pose measurement."""
        return self._recovering

    def frozen(self, channel: Channel) -> bool:
        """True while ``channel`` repeats exactly the same values (``frozen_repeats`` in a row)."""
        return self._frozen.get(channel, False)

    def is_ahead(self, t: float) -> bool:
        """True if a stamp ``t`` is further ahead of the filter time than one measurement period (``dt_y``):
        such a measurement is buffered but does not become the channel's latest stamp (a future stamp must not
        make the next real ones look backwards)."""
        return self._t_ns is not None and to_ns(t) > self._t_ns + self._lead_ns

    def R_std(self, channel: Channel) -> np.ndarray:
        """Standard deviations of the channel's current (adaptive) R."""
        return self._f.R_std(channel)

    def timed_out(self, channel: Channel) -> bool:
        return self._timed_out.get(channel, False)

    def input_stale(self) -> bool:
        """No actuator command for more than ``measurement_timeout`` (or none yet)."""
        if self._t_ns is None:
            return False
        return self._u_ns is None or self._t_ns - self._u_ns > self._timeout_ns

    # ----------------------------------------------------------------------- inputs
    def start(self, t0: float, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> None:
        """Initialize at ``t0``: x_hat_0 ~ N(mean, P0) with ``np.random.default_rng(seed)`` (Tab. 9.2)."""
        cfg = self.cfg
        P0 = initial_covariance(cfg) if P0 is None else np.asarray(P0, dtype=float)
        mean = initial_mean(cfg) if x0 is None else np.asarray(x0, dtype=float)
        if cfg.sample_initial:
            rng = np.random.default_rng(cfg.seed)
            mean = rng.multivariate_normal(mean, P0)
        self.filter = self._new_filter(mean, P0)
        self._t_ns = to_ns(t0)
        for c in self.channels:
            self._last_fused[c] = self._t_ns
        if self.history is not None:
            self.history.append(t0, self.filter.x, self.filter.P)

    def _new_filter(self, mean: np.ndarray, P0: np.ndarray) -> ExtendedKalmanFilter:
        cfg = self.cfg
        return ExtendedKalmanFilter(
            self.model,
            mean,
            P0,
            measurement_covariance(cfg, self.model),
            n_iter=cfg.iterations,
            adaptive=cfg.adaptive,
            alpha=cfg.alpha,
            gate_probability=cfg.gate_probability if cfg.gating else None,
            gate_max_consecutive=cfg.gate_max_consecutive,
        )

    def set_input(self, u: np.ndarray, t: float | None = None) -> bool:
        """Actuator command the propagation steps the actuator state towards from now on (through the bounds
        and rate limits, as the plant does); False (counted) if rejected: wrong length, not finite, or stamped
        at or before the last accepted command (the simulator ignores such a command too). A command beyond
        the actuator bounds is accepted and saturated like in the plant (counted: ``saturated_inputs``)."""
        a = np.asarray(u, dtype=float)
        if a.shape != (self.model.n_u,):
            self.counters["malformed_inputs"] += 1
            return False
        if not np.isfinite(a).all():
            self.counters["non_finite_inputs"] += 1
            return False
        stamp = to_ns(t) if t is not None and math.isfinite(t) else None
        if stamp is not None and self._u_stamp_ns is not None and stamp <= self._u_stamp_ns:
            self.counters["stale_inputs"] += 1
            return False
        if out_of_bounds(self.limits.model, a):
            self.counters["saturated_inputs"] += 1
        self.u = a.copy()
        if stamp is not None:
            self._u_stamp_ns = stamp
        self._u_ns = stamp if stamp is not None else self._t_ns
        return True

    def add_measurement(self, channel: Channel, t: float, y: np.ndarray, R: np.ndarray | None = None
                        ) -> MeasurementStatus:
        """Buffer a measurement for the next :meth:`step`, or reject it (counted).

        ``R`` is the covariance the message carries (optional). The filter uses its own (adaptive) R; a
        covariance that cannot be one (:func:`covariance_problem`) marks a broken publisher, whose measurement
        is refused (``bad_covariances``); an all-zero one ("unknown") is accepted and counted
        (``zero_covariances``).
        """
        if channel not in self.channels:
            self.counters["malformed_measurements"] += 1
            return MeasurementStatus.MALFORMED
        a = np.asarray(y, dtype=float)
        if a.shape != (self.model.channels[channel].size,):
            self.counters["malformed_measurements"] += 1
            return MeasurementStatus.MALFORMED
        if not (math.isfinite(t) and np.isfinite(a).all()):
            self.counters["non_finite_measurements"] += 1
            return MeasurementStatus.NON_FINITE
        if R is not None:
            if covariance_problem(R) is not None:
                self.counters["bad_covariances"] += 1
                return MeasurementStatus.BAD_COVARIANCE
            if not np.any(np.asarray(R)):
                self.counters["zero_covariances"] += 1
        t_ns = to_ns(t)
        if self._t_ns is not None and t_ns > self._t_ns + self._future_ns:
            self.counters["future_stamps"] += 1
            return MeasurementStatus.FUTURE
        last = self._last_stamp.get(channel)
        if (last is not None and t_ns == last) or any(p[0] == t_ns and p[2] is channel for p in self._pending):
            self.counters["duplicate_stamps"] += 1
            return MeasurementStatus.DUPLICATE
        if last is not None and t_ns < last:
            self.counters["backwards_stamps"] += 1
            return MeasurementStatus.BACKWARDS
        if self._t_ns is not None and t_ns < self._t_ns:
            self.counters["late_measurements"] += 1
            return MeasurementStatus.LATE
        if self._is_frozen(channel, a):
            self.counters["frozen_measurements"] += 1
            return MeasurementStatus.FROZEN
        if not self.is_ahead(t):  # a stamp far ahead of the clock is fused in its turn, but is not "latest"
            self._last_stamp[channel] = t_ns
        self._seq += 1
        self._pending.append((t_ns, self._seq, channel, a.copy()))
        return MeasurementStatus.BUFFERED

    def _is_frozen(self, channel: Channel, a: np.ndarray) -> bool:
        """Track exact repeats of the channel's values; True once ``frozen_repeats`` repeats came in a row."""
        n = self.cfg.frozen_repeats
        if n <= 0:
            return False
        key = a.tobytes()
        prev = self._last_value.get(channel)
        repeats = prev[1] + 1 if prev is not None and prev[0] == key else 0
        self._last_value[channel] = (key, repeats)
        self._frozen[channel] = repeats >= n
        return self._frozen[channel]

    # ----------------------------------------------------------------------- tick
    def prepare(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """Compute the propagation step of dt_ekf from the filter time now, for the next :meth:`step` to use.

        Returns ``(t, x-, P-)`` of that step (what the next tick publishes if it fuses nothing), or None if the
        filter has not started or the step cannot be computed (the tick then computes it and counts the failure).
        The step is used only if the tick propagates from the same time, over the same dt, with bit-identical
        x, P and u (module docstring); the results are the same with and without it.
        """
        self._ahead = None
        if self._t_ns is None or self.filter is None:
            return None
        f, model = self.filter, self.model
        n0 = model.jacobian_fallbacks
        dt = self._dt_ns / NS
        u_applied = self.limits(self.u_applied, self.u, dt)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                x, P, A = f.prediction(u_applied, dt)
        except (np.linalg.LinAlgError, RuntimeError, ValueError):
            return None
        finally:
            fallbacks, model.jacobian_fallbacks = model.jacobian_fallbacks - n0, n0
        finite = bool(np.isfinite(x).all() and np.isfinite(P).all())
        self._ahead = _Ahead(self._t_ns, self._dt_ns, self._input_key(), u_applied, x, P, A, finite, fallbacks)
        return (self._t_ns + self._dt_ns) / NS, x, P

    def _input_key(self) -> bytes:
        f = self._f
        return f.x.tobytes() + f.P.tobytes() + self.u_applied.tobytes() + self.u.tobytes()

    def _prepared(self, dt_ns: int) -> _Ahead | None:
        """The prepared step if it is the one from the current time, state and input over ``dt_ns``; consumed."""
        a, self._ahead = self._ahead, None
        if a is None or a.t_ns != self._t_ns or a.dt_ns != dt_ns or a.key != self._input_key():
            return None
        self.model.jacobian_fallbacks += a.jacobian_fallbacks
        return a

    def step(self, t: float) -> StepReport:
        """Advance to the tick ``t``: propagate, fuse buffered measurements stamped <= t (module docstring)."""
        first = self._t_ns is None
        if first:
            self.start(t)
        assert self._t_ns is not None
        t_ns = to_ns(t)
        if t_ns < self._t_ns:
            self.counters["backwards_ticks"] += 1
            return StepReport(t, TickStatus.BACKWARDS, coasting=self.coasting)
        duplicate = t_ns == self._t_ns and not first
        report = StepReport(t, TickStatus.DUPLICATE if duplicate else TickStatus.PROPAGATED)
        if duplicate:
            self.counters["duplicate_ticks"] += 1
        due = sorted(p for p in self._pending if p[0] <= t_ns)
        self._pending = [p for p in self._pending if p[0] > t_ns]
        i = 0
        while i < len(due):
            stamp = due[i][0]
            group = [due[i]]
            while i + len(group) < len(due) and due[i + len(group)][0] == stamp:
                group.append(due[i + len(group)])
            i += len(group)
            if stamp < self._t_ns:  # the filter moved on meanwhile
                self.counters["late_measurements"] += len(group)
                continue
            report.steps += self._propagate_to(stamp)
            self._fuse(group, report)
        report.steps += self._propagate_to(t_ns)
        self._check_divergence()
        self._check_timeouts()
        report.coasting = self.coasting
        return report

    def _propagate_to(self, t_ns: int) -> int:
        f = self._f
        assert self._t_ns is not None
        steps = 0
        with np.errstate(over="ignore", invalid="ignore"):  # a non-finite prediction is checked below
            while self._t_ns < t_ns:
                dt_ns = min(self._dt_ns, t_ns - self._t_ns)
                x_old, P_old = f.x, f.P  # predict() binds new arrays, it does not write into these
                a = self._prepared(dt_ns)
                # what the plant applies over this step: the actuator state moves whether or not the step succeeds
                u_applied = self.limits(self.u_applied, self.u, dt_ns / NS) if a is None else a.u_applied
                try:
                    if a is None:
                        f.predict(u_applied, dt_ns / NS)
                        ok = bool(np.isfinite(f.x).all() and np.isfinite(f.P).all())
                    else:
                        f.apply_prediction(a.x, a.P, a.A)
                        ok = a.finite
                except (np.linalg.LinAlgError, RuntimeError, ValueError):
                    ok = False
                self.u_applied = u_applied
                self._failed_predictions = 0 if ok else self._failed_predictions + 1
                if not ok:  # keep the last finite estimate, let time advance
                    self.counters["numerical_failures"] += 1
                    f.x, f.P = x_old, P_old
                self._t_ns += dt_ns
                steps += 1
                if self.history is not None:
                    self.history.set_jacobian(f.A if ok else np.eye(self.model.n_x))
                    self.history.append(self._t_ns / NS, f.x, f.P)
        return steps

    def _fuse(self, group: list[tuple[int, int, Channel, np.ndarray]], report: StepReport) -> None:
        f = self._f
        order = {c: k for k, c in enumerate(self.channels)}
        group = sorted(group, key=lambda p: order[p[2]])
        channels = tuple(p[2] for p in group)
        if len(set(channels)) != len(channels):  # two of one channel at one stamp cannot happen (dup check)
            channels = channels[:1]
            group = group[:1]
        y = np.concatenate([p[3] for p in group])
        assert self._t_ns is not None
        for c, p in zip(channels, group, strict=True):
            self._last_processed[c] = self._t_ns
            if c is Channel.POSE:
                self._last_pose = p[3]
        if self._recovering and Channel.POSE in channels:  # re-acquisition: this measurement is not gated
            for c in channels:
                f.channels[c].consecutive_rejections = f.gate_max_consecutive
        x_old, P_old = f.x.copy(), f.P.copy()
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                accepted = f.update(y, channels)
        except (np.linalg.LinAlgError, ValueError):
            self._update_failed(x_old, P_old)
            return
        if not (np.isfinite(f.x).all() and np.isfinite(f.P).all()):
            self._update_failed(x_old, P_old)
            return
        self._failed_updates = 0
        if not accepted:
            self.counters["gate_rejections"] += 1
            report.gated += 1
            return
        self.counters["updates"] += 1
        report.fused += 1
        if Channel.POSE in channels:
            self._recovering = False
        for c in channels:
            self._last_fused[c] = self._t_ns
            self._timed_out[c] = False
        if self.history is not None:
            self.history.set_posterior(f.x, f.P)

    def _update_failed(self, x_old: np.ndarray, P_old: np.ndarray) -> None:
        f = self._f
        self.counters["numerical_failures"] += 1
        self._failed_updates += 1
        f.x, f.P = x_old, P_old

    # ----------------------------------------------------------------------- divergence
    def divergence(self) -> str | None:
        """Why the current estimate counts as diverged (None if it does not); module docstring."""
        cfg, f = self.cfg, self._f
        x, P = f.x, f.P
        n = cfg.divergence_max_failures
        if self._failed_predictions >= n:
            return f"{self._failed_predictions} consecutive predictions failed numerically"
        if self._failed_updates >= n:
            return f"{self._failed_updates} consecutive updates failed numerically"
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            return "non-finite estimate"
        big = np.flatnonzero(np.abs(x) > cfg.divergence_max_abs)
        if big.size:
            k = int(big[0])
            return f"{self.model.state_names[k]} = {x[k]:.3g} beyond {cfg.divergence_max_abs:g}"
        speed = float(np.hypot(x[3], x[4]))
        if speed > cfg.divergence_max_speed:
            return f"speed {speed:.3g} m/s beyond {cfg.divergence_max_speed:g} m/s"
        if abs(x[5]) > cfg.divergence_max_yaw_rate:
            return f"yaw rate {x[5]:.3g} rad/s beyond {cfg.divergence_max_yaw_rate:g} rad/s"
        var = np.diag(P)
        if np.any(var < 0.0):
            return "negative variance in P"
        if not self.coasting:  # while coasting P grows by design; checked again once measurements are fused
            k = int(np.argmax(var))
            if var[k] > cfg.divergence_max_std**2:
                return (f"std of {self.model.state_names[k]} {math.sqrt(var[k]):.3g} beyond "
                        f"{cfg.divergence_max_std:g}")
        return None

    def _check_divergence(self) -> None:
        why = self.divergence()
        if why is None:
            f = self._f
            self._healthy = (f.x, f.P)  # the filter binds new arrays on every step: no copy needed
            return
        self.counters["divergences"] += 1
        self.last_divergence = f"t = {self.t:.3f} s: {why}"
        self.reinitialise()

    def reinitialise(self) -> None:
        """Start the filter again: the pose at the last pose measurement (x0's before any) with the initial R
        as its covariance; velocity, disturbance and wind from the last estimate that passed the checks (the
        previous tick's, else the initial means), the velocity with ``reinit_nu_std``, disturbance and wind with
        their covariance widened by P_0; the initial (adaptive) R. The next pose measurement is fused without the
        gate. (Keeping d: a DP vessel restarted at d = 0 drifts until d is learnt again, ~25 s in Tab. 9.2.)"""
        cfg, model = self.cfg, self.model
        mean = initial_mean(cfg)
        P0 = initial_covariance(cfg)
        if self._healthy is not None:
            hx, hP = self._healthy
            mean[3:] = hx[3:]
            P0[6:, 6:] = P0[6:, 6:] + hP[6:, 6:]
        rows = model.channels[Channel.POSE]
        if self._last_pose is not None:
            mean[rows] = self._last_pose
        R0 = measurement_covariance(cfg, model)[Channel.POSE]
        P0[np.ix_(rows, rows)] = R0
        P0[3:6, 3:6] = np.diag(np.square(cfg.reinit_nu_std))
        self.filter = self._new_filter(mean, P0)
        self._failed_predictions = self._failed_updates = 0
        self._recovering = True
        self.counters["reinitialisations"] += 1
        if self.history is not None:  # the smoother must not smooth across the restart: a fresh prior
            self.history.set_jacobian(np.eye(model.n_x))
            self.history.set_posterior(self.filter.x, self.filter.P)

    def _check_timeouts(self) -> None:
        assert self._t_ns is not None
        for c in self.channels:
            if not self._timed_out[c] and self._t_ns - self._last_fused[c] > self._timeout_ns:
                self._timed_out[c] = True
                self.counters["timeouts"] += 1

    # ----------------------------------------------------------------------- diagnostics
    def diagnostics(self) -> dict[str, object]:
        """Numbers for ``estimator/diagnostics``: NIS, adaptive R std, iterations, counters, flags."""
        f = self._f
        out: dict[str, object] = dict(self.counters)
        out["jacobian_fallbacks"] = self.model.jacobian_fallbacks
        out["nis"] = f.nis
        out["iterations"] = f.iterations
        out["coasting"] = self.coasting
        out["input_stale"] = self.input_stale()
        out["recovering"] = self.recovering
        out["last_divergence"] = self.last_divergence
        out["u_applied"] = self.u_applied.tolist()
        for c in self.channels:
            out[f"r_std_{c.value}"] = f.R_std(c).tolist()
            out[f"timed_out_{c.value}"] = self.timed_out(c)
            out[f"receiving_{c.value}"] = self.receiving(c)
            out[f"frozen_{c.value}"] = self.frozen(c)
        out["p_std"] = np.sqrt(np.clip(np.diag(f.P), 0.0, None)).tolist()
        out["model"] = self.cfg.model.value
        if self.cfg.model is ModelKind.MARINER:
            out["u0"] = float(self.vessel.u0)  # type: ignore[attr-defined]
        return out
