"""DP references: set-points (Tab. 9.2, (9.1)) and smooth transitions between timed set-points.

The feedback-linearizing controller (6.11)-(6.12) needs eta*, eta_dot*, eta_ddot* of a reference that is twice
continuously differentiable ((6.13): r_i = 2). A sequence of step set-points is smoothed per DOF by the
third-order reference filter (reference model) of Fossen (Handbook of Marine Craft Hydrodynamics and Motion
Control, 2nd ed., 2021, Sec. 12.1.1; the same form as ``refModel3`` of Fossen's PythonVehicleSimulator,
functions/guidance.py, without its velocity saturation):

    x_d''' + (2 zeta + 1) omega_n x_d'' + (2 zeta + 1) omega_n^2 x_d' + omega_n^3 x_d = omega_n^3 r,

i.e. the low-pass omega_n^3 / ((s + omega_n)(s^2 + 2 zeta omega_n s + omega_n^2)). Its states [x_d, x_d', x_d'']
are continuous, so the output is C2 (the jerk jumps where r jumps); with zeta = 1 it is a triple real pole and
a step response has no overshoot. The filter is solved exactly between set-point changes (matrix exponential).
The heading is filtered unwrapped, its set-point taken along the shortest angle from the current filter heading.

Everything is NED (x north, y east, psi clockwise from north, rad). ``sample_reference`` evaluates the whole
reference on a time grid (the content of ``guidance/reference``); :class:`ReferenceTrajectory` interpolates such
samples again (the controller's side).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.linalg import expm


@dataclass(frozen=True)
class Setpoint:
    """A pose set-point eta* = [x m, y m, psi rad] (NED), active from time ``t`` [s] on."""

    t: float
    eta: np.ndarray


def parse_setpoints(flat: list[float] | tuple[float, ...]) -> list[Setpoint]:
    """Set-points from the flat parameter list ``[t0, x0, y0, psi0_deg, t1, x1, y1, psi1_deg, ...]`` (NED).

    Times in s (>= 0, strictly increasing), positions in m, headings in degrees (converted to rad here).

    Raises
    ------
    ValueError
        If the list is empty, not a multiple of 4 long, holds a non-finite value, or times are negative or
        not strictly increasing.
    """
    a = np.asarray(list(flat), dtype=float)
    if a.size == 0 or a.size % 4 != 0:
        raise ValueError(f"setpoints: expected [t, x, y, psi_deg] groups of 4 values, got {a.size} values")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"setpoints: non-finite value in {a.tolist()}")
    rows = a.reshape(-1, 4)
    if rows[0, 0] < 0 or np.any(np.diff(rows[:, 0]) <= 0):
        raise ValueError(f"setpoints: times {rows[:, 0].tolist()} must be >= 0 and strictly increasing")
    return [Setpoint(float(r[0]), np.array([r[1], r[2], math.radians(r[3])])) for r in rows]


@dataclass(frozen=True)
class ReferenceFilterConfig:
    """Third-order reference filter per DOF [x, y, psi] (Fossen 2021, Sec. 12.1.1).

    Attributes
    ----------
    omega_n : (3,) natural frequencies [rad/s]; keep them below the controller poles (Tab. 9.2: 0.2, 0.6 rad/s)
        so that the vessel can follow the reference (a slower reference than the loop, Fossen Sec. 12.1).
    zeta : (3,) relative damping; 1 gives a step response without overshoot.
    """

    omega_n: tuple[float, float, float] = (0.1, 0.1, 0.3)
    zeta: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("omega_n", "zeta"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name}: expected 3 finite positive values [x, y, psi], got {v.tolist()}")


class ReferenceFilter:
    """Exact-discretized third-order reference filter for [x, y, psi] (NED).

    Parameters
    ----------
    config : ReferenceFilterConfig
    eta0 : (3,) initial (settled) filter output; derivatives start at 0.
    """

    def __init__(self, config: ReferenceFilterConfig, eta0: np.ndarray) -> None:
        self.config = config
        w = np.asarray(config.omega_n, dtype=float)
        z = np.asarray(config.zeta, dtype=float)
        # per-DOF companion form, stacked block-diagonally: state s = [x_d, x_d', x_d''] per DOF
        self._A = np.zeros((9, 9))
        for i in range(3):
            k = 3 * i
            self._A[k, k + 1] = self._A[k + 1, k + 2] = 1.0
            self._A[k + 2, k : k + 3] = [-(w[i] ** 3), -(2 * z[i] + 1) * w[i] ** 2, -(2 * z[i] + 1) * w[i]]
        self._cache: dict[float, np.ndarray] = {}
        self.reset(eta0)

    def reset(self, eta0: np.ndarray) -> None:
        """Settle the filter at ``eta0`` (zero velocity and acceleration)."""
        eta0 = np.asarray(eta0, dtype=float)
        if eta0.shape != (3,) or not np.all(np.isfinite(eta0)):
            raise ValueError(f"eta0: expected 3 finite values, got {eta0.tolist()}")
        self._s = np.zeros(9)
        self._s[0::3] = eta0

    def _discrete(self, dt: float) -> np.ndarray:
        key = round(dt, 12)
        if key not in self._cache:
            self._cache[key] = expm(self._A * dt)
        return self._cache[key]

    def step(self, dt: float, setpoint: np.ndarray) -> None:
        """Advance by ``dt`` [s] with the set-point ``setpoint`` (3,) held; heading along the shortest angle.

        Exact zero-order-hold solution written in the deviation from the set-point's equilibrium
        s_r = [r, 0, 0] (per DOF): s(t + dt) = s_r + expm(A dt) (s(t) - s_r). A settled filter therefore
        stays exactly at its set-point with exactly zero derivatives.
        """
        if dt <= 0:
            return
        r = np.asarray(setpoint, dtype=float).copy()
        psi_d = self._s[6]
        r[2] = psi_d + (r[2] - psi_d + math.pi) % (2 * math.pi) - math.pi
        s_r = np.zeros(9)
        s_r[0::3] = r
        self._s = s_r + self._discrete(dt) @ (self._s - s_r)

    @property
    def output(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta_d, eta_d', eta_d'') each (3,); heading unwrapped."""
        return self._s[0::3].copy(), self._s[1::3].copy(), self._s[2::3].copy()


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Samples of eta*(t), eta_dot*(t), eta_ddot*(t) (NED; heading unwrapped) and their interpolation.

    Attributes
    ----------
    t : (N,) strictly increasing sample times [s].
    eta, eta_dot, eta_ddot : (N, 3) reference and its world-frame time derivatives.
    """

    t: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.t).size
        if n == 0 or np.asarray(self.t).shape != (n,):
            raise ValueError("reference: t must be a non-empty 1-D array")
        if np.any(np.diff(self.t) <= 0):
            raise ValueError("reference: sample times must be strictly increasing")
        for name in ("eta", "eta_dot", "eta_ddot"):
            a = np.asarray(getattr(self, name))
            if a.shape != (n, 3) or not np.all(np.isfinite(a)):
                raise ValueError(f"reference: {name} must be finite with shape ({n}, 3), got {a.shape}")
        if n > 1:
            # eta by cubic Hermite on (eta, eta_dot), eta_dot on (eta_dot, eta_ddot): C1 and consistent; eta_ddot
            # linear. scipy builds the Hermite polynomials; their coefficients and the linear pieces go into one
            # table (4, N - 1, 9) of the columns [eta, eta_dot, eta_ddot] (eta_ddot as cubics with two zero
            # coefficients), evaluated by evaluate() for one t at a time (see there)
            y = np.hstack((self.eta, self.eta_dot))
            dy = np.hstack((self.eta_dot, self.eta_ddot))
            hermite = CubicHermiteSpline(self.t, y, dy, axis=0)
            lin = np.zeros((4, n - 1, 3))  # eta_ddot_i + s (eta_ddot_i+1 - eta_ddot_i) / (t_i+1 - t_i)
            lin[2] = np.diff(self.eta_ddot, axis=0) / np.diff(self.t)[:, None]
            lin[3] = self.eta_ddot[:-1]
            object.__setattr__(self, "_coef", np.ascontiguousarray(np.concatenate((hermite.c, lin), axis=2)))
            object.__setattr__(self, "_breaks", self.t[:-1].tolist())

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta*, eta_dot*, eta_ddot*) at ``t`` [s].

        Inside the samples: cubic Hermite interpolation of eta* (with eta_dot*) and of eta_dot* (with
        eta_ddot*), linear interpolation of eta_ddot*. Before the first sample the first pose is held and
        after the last the last pose is held, both with zero derivatives (a stationary set-point).
        """
        if t <= self.t[0] or self.t.size == 1:
            k = 0 if t <= self.t[0] else -1
            return self.eta[k].copy(), np.zeros(3), np.zeros(3)
        if t >= self.t[-1]:
            return self.eta[-1].copy(), np.zeros(3), np.zeros(3)
        # the piece t_i <= t < t_i+1 and its polynomial in s = t - t_i, summed in the order of scipy's PPoly
        # evaluation (c3 + c2 s + c1 s^2 + c0 s^3; the same numbers as PPoly.__call__, which is made for arrays
        # of t: 23 us per scalar call on a quiet core, ~100 us in the DP container, where it ran every step)
        i = bisect.bisect_right(self._breaks, t) - 1  # type: ignore[attr-defined]
        c = self._coef[:, i]  # type: ignore[attr-defined]
        s = t - self._breaks[i]  # type: ignore[attr-defined]
        s2 = s * s
        y = c[3] + c[2] * s + c[1] * s2 + c[0] * (s2 * s)
        return y[:3], y[3:6], y[6:]


def sample_reference(
    setpoints: list[Setpoint],
    config: ReferenceFilterConfig,
    duration: float,
    sample_period: float,
    eta0: np.ndarray | None = None,
) -> ReferenceTrajectory:
    """The whole reference on the grid 0, dt, ..., duration (the content of ``guidance/reference``).

    Parameters
    ----------
    setpoints : the set-point sequence (:func:`parse_setpoints`); before the first set-point's time the first
        one is held.
    config : filter parameters.
    duration : scenario duration [s] (> 0); the grid ends at the first sample >= duration.
    sample_period : grid spacing [s] (> 0), e.g. 0.05.
    eta0 : initial filter output (3,); default the first set-point (so a single set-point gives a constant
        reference, (9.1)-(9.2)).

    Returns
    -------
    ReferenceTrajectory
        Exact filter values at the grid times (set-point switches inside a grid interval are integrated
        exactly by splitting the interval).
    """
    if not setpoints:
        raise ValueError("setpoints: at least one set-point is required")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration}")
    if not (math.isfinite(sample_period) and 0 < sample_period <= duration):
        raise ValueError(f"sample_period must be in (0, duration], got {sample_period}")
    n = int(math.ceil(duration / sample_period - 1e-9)) + 1
    t = np.arange(n) * sample_period
    filt = ReferenceFilter(config, setpoints[0].eta if eta0 is None else eta0)
    switch = np.array([s.t for s in setpoints])
    eta = np.empty((n, 3))
    eta_dot = np.empty((n, 3))
    eta_ddot = np.empty((n, 3))
    eta[0], eta_dot[0], eta_ddot[0] = filt.output
    for k in range(1, n):
        t_a, t_b = t[k - 1], t[k]
        cuts = [t_a, *switch[(switch > t_a) & (switch < t_b)], t_b]
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
            active = max(int(np.searchsorted(switch, c0, side="right")) - 1, 0)
            filt.step(c1 - c0, setpoints[active].eta)
        eta[k], eta_dot[k], eta_ddot[k] = filt.output
    return ReferenceTrajectory(t=t, eta=eta, eta_dot=eta_dot, eta_ddot=eta_ddot)


class ReferenceGenerator:
    """The reference filter run on line: samples on the grid ``k * sample_period`` as time goes on, with the
    timed set-points and goals received at run time (the content of ``guidance/reference`` windows).

    Without goals the samples are bit for bit those of :func:`sample_reference` (the same filter steps in the
    same order), so a window of them is the same reference as the whole trajectory over the window's times.

    Set-points are *events* ``(t_i, eta_i)``: the active set-point at time t is the latest event at or before t
    (before the first event the first one is held). :meth:`set_goal` adds an event at the time of the goal;
    a timed set-point later than the goal still takes over at its time. The filter is not reset by a goal: it
    continues from its state at the goal's time, so eta*, eta_dot*, eta_ddot* stay continuous.

    Parameters
    ----------
    setpoints : the timed schedule (:func:`parse_setpoints`).
    config : filter parameters.
    sample_period : grid spacing [s] (> 0).
    eta0 : initial filter output (3,); default the set-point active at ``t0`` (the first before it).
    t0 : time of the first sample [s]; the grid is ``t0 + k * sample_period`` (0 in simulation; the clock at
        start-up on a wall clock, where the schedule's times are times of that clock).
    """

    #: a goal closer than this to a grid time [s] is moved onto it (no sample pair closer than a nanosecond stamp)
    SNAP = 1e-6

    def __init__(self, setpoints: list[Setpoint], config: ReferenceFilterConfig, sample_period: float,
                 eta0: np.ndarray | None = None, t0: float = 0.0) -> None:
        if not setpoints:
            raise ValueError("setpoints: at least one set-point is required")
        if not (math.isfinite(sample_period) and sample_period > 0):
            raise ValueError(f"sample_period must be finite and > 0, got {sample_period}")
        self.config = config
        if not math.isfinite(t0):
            raise ValueError(f"t0 must be finite, got {t0}")
        self.dt = float(sample_period)
        self.t0 = float(t0)
        self._ev_t: list[float] = [s.t for s in setpoints]
        self._ev_eta: list[np.ndarray] = [np.asarray(s.eta, dtype=float) for s in setpoints]
        self._filt = ReferenceFilter(config, self.active_setpoint(self.t0) if eta0 is None else eta0)
        eta, eta_dot, eta_ddot = self._filt.output
        self._t: list[float] = [self.t0]
        self._x: list[np.ndarray] = [np.concatenate((eta, eta_dot, eta_ddot))]
        self._k = 0  # grid index of the next grid sample is self._k + 1
        self.goals = 0

    # -- events -------------------------------------------------------------------------------------------
    def active_setpoint(self, t: float) -> np.ndarray:
        """The set-point (3,) NED active at ``t``."""
        i = max(bisect.bisect_right(self._ev_t, t) - 1, 0)
        return self._ev_eta[i].copy()

    def _step_to(self, t_a: float, t_b: float) -> None:
        """Advance the filter from t_a to t_b, split at the events strictly inside (as sample_reference)."""
        lo = bisect.bisect_right(self._ev_t, t_a)
        hi = bisect.bisect_left(self._ev_t, t_b)
        cuts = [t_a, *self._ev_t[lo:hi], t_b]
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
            active = max(bisect.bisect_right(self._ev_t, c0) - 1, 0)
            self._filt.step(c1 - c0, self._ev_eta[active])

    def _append(self, t: float) -> None:
        eta, eta_dot, eta_ddot = self._filt.output
        self._t.append(t)
        self._x.append(np.concatenate((eta, eta_dot, eta_ddot)))

    # -- generation ---------------------------------------------------------------------------------------
    @property
    def t_first(self) -> float:
        """Time of the first sample kept [s]."""
        return self._t[0]

    @property
    def t_last(self) -> float:
        """Time of the last sample generated [s]."""
        return self._t[-1]

    def advance(self, t_end: float) -> None:
        """Generate grid samples up to the first grid time >= ``t_end``."""
        while self._t[-1] < t_end:
            self._k += 1
            t_b = self.t0 + self._k * self.dt
            self._step_to(self._t[-1], t_b)
            self._append(t_b)

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta*, eta_dot*, eta_ddot*) at ``t`` from the filter (exact, not interpolated); t >= first sample."""
        i = bisect.bisect_right(self._t, t) - 1
        if i < 0:
            raise ValueError(f"t = {t} is before the first sample kept ({self._t[0]})")
        self.advance(t)
        saved = self._filt._s.copy()
        x = self._x[i]
        self._filt._s = np.empty(9)
        self._filt._s[0::3], self._filt._s[1::3], self._filt._s[2::3] = x[0:3], x[3:6], x[6:9]
        self._step_to(self._t[i], t)
        out = self._filt.output
        self._filt._s = saved
        return out

    def set_goal(self, t: float, eta: np.ndarray) -> float:
        """Make ``eta`` (3,) NED the set-point from time ``t`` on; returns the time it takes effect (``t``, or the
        grid time within :attr:`SNAP` of it). Samples after it are regenerated at the next :meth:`advance`."""
        eta = np.asarray(eta, dtype=float)
        if eta.shape != (3,) or not np.all(np.isfinite(eta)):
            raise ValueError(f"goal: expected 3 finite values, got {eta.tolist()}")
        if not math.isfinite(t) or t < self._t[0]:
            raise ValueError(f"goal time {t} is before the first sample kept ({self._t[0]})")
        k = round((t - self.t0) / self.dt)
        if abs(self.t0 + k * self.dt - t) < self.SNAP:
            t = self.t0 + k * self.dt
        self.advance(t)
        i = bisect.bisect_right(self._t, t) - 1  # the last sample at or before t
        del self._t[i + 1 :], self._x[i + 1 :]
        x = self._x[i]
        self._filt._s = np.empty(9)
        self._filt._s[0::3], self._filt._s[1::3], self._filt._s[2::3] = x[0:3], x[3:6], x[6:9]
        if self._t[i] < t:  # the exact state at the goal's time, under the set-point active before it
            self._step_to(self._t[i], t)
            self._append(t)
        self._k = int(math.floor((t - self.t0) / self.dt))
        while self.t0 + (self._k + 1) * self.dt <= t:
            self._k += 1
        while self.t0 + self._k * self.dt > t:
            self._k -= 1
        j = bisect.bisect_right(self._ev_t, t)  # after any event at the same time: the goal wins
        self._ev_t.insert(j, t)
        self._ev_eta.insert(j, eta.copy())
        self.goals += 1
        return t

    def window(self, t_from: float, t_to: float) -> ReferenceTrajectory:
        """The samples from the last one at or before ``t_from`` to the first at or after ``t_to``."""
        if t_to < t_from:
            raise ValueError(f"window: need t_from <= t_to, got [{t_from}, {t_to}]")
        self.advance(t_to)
        i0 = max(bisect.bisect_right(self._t, t_from) - 1, 0)
        i1 = bisect.bisect_left(self._t, t_to) + 1
        x = np.asarray(self._x[i0:i1])
        return ReferenceTrajectory(t=np.asarray(self._t[i0:i1]), eta=x[:, 0:3].copy(), eta_dot=x[:, 3:6].copy(),
                                   eta_ddot=x[:, 6:9].copy())

    def forget_before(self, t: float) -> None:
        """Drop samples before the last one at or before ``t`` (and events no longer needed): bounded memory."""
        i = bisect.bisect_right(self._t, t) - 1
        if i > 0:
            del self._t[:i], self._x[:i]
        j = bisect.bisect_right(self._ev_t, self._t[0]) - 1  # keep the event active at the first sample
        if j > 0:
            del self._ev_t[:j], self._ev_eta[:j]


def stitch(windows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> ReferenceTrajectory:
    """One reference from windows received in order (t, eta, eta_dot, eta_ddot each): a window replaces the
    earlier ones from its first sample on. This is what a consumer used over the run (a recorder's view of
    ``guidance/reference``)."""
    if not windows:
        raise ValueError("stitch: no windows")
    parts: list[tuple[np.ndarray, ...]] = []
    for w in windows:
        t0 = float(np.asarray(w[0])[0])
        kept = []
        for p in parts:
            m = np.asarray(p[0]) < t0
            if m.any():
                kept.append(tuple(np.asarray(a)[m] for a in p))
        parts = [*kept, tuple(np.asarray(a) for a in w)]
    t, eta, eta_dot, eta_ddot = (np.concatenate([p[i] for p in parts]) for i in range(4))
    eta = eta.copy()
    eta[:, 2] = np.unwrap(eta[:, 2])
    return ReferenceTrajectory(t=t, eta=eta, eta_dot=eta_dot, eta_ddot=eta_ddot)
