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
