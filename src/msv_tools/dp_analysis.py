"""A dynamic-positioning run read back from its bag, and the KPIs the thesis reports (Sec. 9.2).

Used by the launcher's summary, the report script and the integration tests, so all three measure the same
thing the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from msv_model.frames import wrap_angle
from msv_ros import convert
from msv_ros.convert import Frame
from msv_tools.bag import Bag, read_bag


@dataclass
class Series:
    """Time series: t (N,), values (N, ...)."""

    t: np.ndarray
    v: np.ndarray

    @staticmethod
    def empty(width: int) -> Series:
        return Series(np.zeros(0), np.zeros((0, width)))

    def at(self, t: np.ndarray) -> np.ndarray:
        """Zero-order-hold sample at times ``t`` (last value at or before each time)."""
        idx = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1)
        return self.v[idx]


@dataclass
class DPRun:
    bag: Bag
    truth: Series  # x = [eta, nu] (NED/FRD)
    measurement: Series  # y = eta + noise
    estimate: Series  # x_hat
    estimate_std: Series  # sqrt(diag P) of [eta, nu]
    disturbance_true: Series  # d (NED)
    disturbance_est: Series  # d_hat (NED)
    tau_cmd: Series  # tau*_c
    tau_fb: Series
    tau_realized: Series
    u_cmd: Series  # allocation/actuators
    u_applied: Series  # sim/actuators_applied
    wind_true: Series  # v_w,t (NED) [n, e]
    wind_est: Series
    diagnostics: dict[str, list[convert.DiagnosticsReading]] = field(default_factory=dict)
    estimate_cov: Series = field(default_factory=lambda: Series(np.zeros(0), np.zeros((0, 6, 6))))  # P blocks
    updates: list[convert.DiagnosticsReading] = field(default_factory=list)  # estimator/updates, one per update

    def update_series(self, key: str) -> Series:
        """A numeric (or list) value of the per-update topic ``estimator/updates`` (empty if not recorded)."""
        rows = [(d.t, d.values[key]) for d in self.updates if key in d.values and not isinstance(d.values[key], str)]
        if not rows:
            return Series(np.zeros(0), np.zeros((0,)))
        return Series(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float))

    def diag_series(self, node: str, key: str) -> Series:
        """A numeric (or list) value of one node's diagnostics over time."""
        rows = [(d.t, d.values[key]) for d in self.diagnostics.get(node, []) if key in d.values]
        rows = [(t, v) for t, v in rows if not isinstance(v, str)]
        if not rows:
            return Series(np.zeros(0), np.zeros((0,)))
        return Series(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float))


def _series(bag: Bag, topic: str, fn: Any, width: int | tuple[int, ...]) -> Series:
    shape = (width,) if isinstance(width, int) else width
    try:
        name = bag.resolve(topic)
    except KeyError:
        return Series(np.zeros(0), np.zeros((0, *shape)))
    if bag.count(name) == 0:
        return Series(np.zeros(0), np.zeros((0, *shape)))
    ts, vs = [], []
    for m in bag.msgs(name):
        try:
            t, v = fn(m)
        except convert.MessageError:
            continue  # recorded bad input (tests inject it) is not data
        ts.append(t)
        vs.append(v)
    t = np.asarray(ts)
    v = np.asarray(vs, dtype=float).reshape(len(ts), *((width,) if isinstance(width, int) else width))
    # one sample per stamp: the simulator re-sends its first step while the graph starts (lockstep
    # protocol) and the estimator answers each copy; the copies are identical, keep the first
    _, first = np.unique(t, return_index=True)
    first.sort()
    return Series(t[first], v[first])


def _odom(m: Any) -> tuple[float, np.ndarray]:
    t, eta, nu, _ = convert.from_odometry(m)
    return t, np.r_[eta, nu]


def _odom_cov(m: Any) -> tuple[float, np.ndarray]:
    t, _, _, P = convert.from_odometry(m)
    return t, P


def _odom_std(m: Any) -> tuple[float, np.ndarray]:
    t, _, _, P = convert.from_odometry(m)
    return t, np.sqrt(np.maximum(np.diag(P), 0.0))


def _pose(m: Any) -> tuple[float, np.ndarray]:
    t, eta, _ = convert.from_pose_measurement(m)
    return t, eta


def _wrench(frame: Frame) -> Any:
    def f(m: Any) -> tuple[float, np.ndarray]:
        t, tau, _ = convert.from_wrench(m, frame)
        return t, tau

    return f


def _vec2(m: Any) -> tuple[float, np.ndarray]:
    t, v, _ = convert.from_vector3_stamped(m, Frame.WORLD)
    return t, v[:2]


def _actuators(m: Any) -> tuple[float, np.ndarray]:
    return convert.from_actuators(m)


def load_diagnostics(bag: Bag) -> dict[str, list[convert.DiagnosticsReading]]:
    """Every ``<node>/diagnostics`` topic of a bag, by node name, one reading per stamp, in time order.

    A re-sent lockstep step can repeat a message; the repetition is dropped.
    """
    diags: dict[str, list[convert.DiagnosticsReading]] = {}
    for topic in bag.topics:
        if topic.endswith("/diagnostics"):
            node = topic.rsplit("/", 2)[-2]
            seen: dict[float, convert.DiagnosticsReading] = {}
            for m in bag.msgs(topic):
                for r in convert.from_diagnostics(m):
                    seen.setdefault(r.t, r)
            diags[node] = [seen[t] for t in sorted(seen)]
    return diags


def load_updates(bag: Bag) -> list[convert.DiagnosticsReading]:
    """The per-update readings of ``estimator/updates`` (one per stamp, in time order; [] if not recorded)."""
    try:
        name = bag.resolve("estimator/updates")
    except KeyError:
        return []
    seen: dict[float, convert.DiagnosticsReading] = {}
    for m in bag.msgs(name):
        try:
            for r in convert.from_diagnostics(m):
                seen.setdefault(r.t, r)
        except convert.MessageError:
            continue
    return [seen[t] for t in sorted(seen)]


def load_dp_run(path: str | Path) -> DPRun:
    """Read a DP bag (``dp_lumped`` / ``dp_wind`` or any run of the same graph)."""
    bag = read_bag(path)
    diags = load_diagnostics(bag)
    return DPRun(
        bag=bag,
        truth=_series(bag, "sim/ground_truth", _odom, 6),
        measurement=_series(bag, "sim/pose_measurement", _pose, 3),
        estimate=_series(bag, "estimator/odometry", _odom, 6),
        estimate_std=_series(bag, "estimator/odometry", _odom_std, 6),
        disturbance_true=_series(bag, "sim/disturbance", _wrench(Frame.WORLD), 3),
        disturbance_est=_series(bag, "estimator/disturbance", _wrench(Frame.WORLD), 3),
        tau_cmd=_series(bag, "controller/tau", _wrench(Frame.BODY), 3),
        tau_fb=_series(bag, "controller/tau_feedback", _wrench(Frame.BODY), 3),
        tau_realized=_series(bag, "allocation/tau_realized", _wrench(Frame.BODY), 3),
        u_cmd=_series(bag, "allocation/actuators", _actuators, 5),
        u_applied=_series(bag, "sim/actuators_applied", _actuators, 5),
        wind_true=_series(bag, "sim/wind_true", _vec2, 2),
        wind_est=_series(bag, "estimator/wind", _vec2, 2),
        diagnostics=diags,
        estimate_cov=_series(bag, "estimator/odometry", _odom_cov, (6, 6)),
        updates=load_updates(bag),
    )


# ------------------------------------------------------------------------------------------------ KPIs


@dataclass
class BagConsistency:
    """NEES from the published estimate against the ground truth, NIS from ``estimator/updates`` (t > t_min).

    The Odometry carries the pose and twist covariance blocks only (no cross-covariance), so the 6-D NEES is
    that of the block-diagonal P (the in-process analysis, :mod:`msv_tools.consistency`, has the full P).
    """

    t: np.ndarray
    nees_pose: np.ndarray
    nees_velocity: np.ndarray
    nees_state: np.ndarray  # block-diagonal P
    nis_t: np.ndarray
    nis: np.ndarray
    nis_dof: int

    def lines(self, t_min: float = 5.0) -> list[str]:
        from msv_tools.consistency import chi2_band, in_band_fraction

        keep = self.t > t_min
        out = []
        for name, v, n in (("pose", self.nees_pose, 3), ("velocity", self.nees_velocity, 3),
                           ("[eta, nu] (block-diagonal P)", self.nees_state, 6)):
            if keep.any():
                lo, hi = chi2_band(n)
                out.append(f"NEES {name} (t > {t_min:g} s): mean {np.nanmean(v[keep]):.3f} (dof {n}), "
                           f"{100 * in_band_fraction(v[keep], n):.1f} % of samples in [{lo:.3f}, {hi:.3f}]")
        k = self.nis_t > t_min
        if k.any():
            lo, hi = chi2_band(self.nis_dof)
            out.append(f"NIS (per update, t > {t_min:g} s): mean {np.mean(self.nis[k]):.3f} (dof {self.nis_dof}), "
                       f"{100 * in_band_fraction(self.nis[k], self.nis_dof):.1f} % in [{lo:.3f}, {hi:.3f}]")
        else:
            out.append("NIS per update: no estimator/updates recorded")
        return out


def bag_consistency(run: DPRun) -> BagConsistency | None:
    """NEES and NIS of a recorded run (None without estimate, covariance or ground truth)."""
    from msv_tools.consistency import nees, state_error

    if run.estimate.t.size == 0 or run.truth.t.size == 0 or run.estimate_cov.t.size != run.estimate.t.size:
        return None
    t = run.estimate.t
    e = state_error(run.estimate.v, run.truth.at(t))
    P = run.estimate_cov.v
    nis = run.update_series("nis")
    dof = run.update_series("dof")
    d = int(dof.v[0]) if dof.v.size else 3
    keep = dof.v == d if dof.v.size == nis.v.size else np.ones(nis.v.size, dtype=bool)
    return BagConsistency(t, nees(e[:, :3], P[:, :3, :3]), nees(e[:, 3:], P[:, 3:, 3:]), nees(e, P),
                          nis.t[keep], nis.v[keep], d)



@dataclass
class DPKpis:
    final_position_error: float  # m, |(x, y) - (x*, y*)| at the end
    final_heading_error: float  # rad
    position_convergence_time: float  # s, from then on |position error| <= position_tol (nan: never)
    heading_convergence_time: float  # s, from then on |heading error| <= heading_tol
    position_tol: float
    heading_tol: float
    rms_estimation_error: np.ndarray  # (6,) RMS of x_hat - x over the run after 5 s
    max_bound_violation: float  # max over actuators of how far u_cmd leaves [u_min, u_max] (0 = never)
    max_rate_ratio: float  # max |du/dt| / rate_max of u_cmd (<= 1 inside the rate limits)
    sim_time: float
    real_time_factor: float  # from the simulator's diagnostics (nan if absent)
    designed: DesignedResponse | None = None  # deviation from Tab. 9.2's designed error response

    def lines(self) -> list[str]:
        def fmt(t: float) -> str:
            return "never" if not np.isfinite(t) else f"{t:.2f} s"

        return [
            f"final pose error: position {self.final_position_error:.4f} m, heading "
            f"{np.degrees(self.final_heading_error):.3f} deg",
            f"convergence: heading within {np.degrees(self.heading_tol):.2f} deg after "
            f"{fmt(self.heading_convergence_time)}, position within {self.position_tol:.3f} m after "
            f"{fmt(self.position_convergence_time)} (thesis Sec. 9.2)",
            "RMS estimation error (t > 5 s) [x y psi u v r]: "
            + " ".join(f"{e:.4f}" for e in self.rms_estimation_error),
            f"actuators: max bound violation {self.max_bound_violation:.3g}, max rate / limit "
            f"{self.max_rate_ratio:.3f}",
            f"simulated {self.sim_time:.2f} s, real-time factor {self.real_time_factor:.2f}",
            *([] if self.designed is None else self.designed.lines()),
        ]


#: closed-loop poles of the x, y, psi error dynamics (Tab. 9.2), as msv_controller's defaults
TAB_9_2_POLES = ((-0.2, -0.2), (-0.2, -0.2), (-0.6, -0.7))


@dataclass
class DesignedResponse:
    """The pose error against the designed linear error response e_ddot + p1 e_dot + p0 e = 0 (6.12) of the
    poles, per DOF [x, y, psi]: RMS of (e - e_designed) in % of the run's initial error |e_i(0)|, with the designed
    response started from the true e, e_dot (NED) at t = 0 (whole run) and again at the end of the first
    actuator-rate-limited phase (the first contiguous stretch from the start in which some actuator command moves
    at its rate limit), where the linear design can first be followed."""

    phase_end: float  # s
    whole: np.ndarray  # (3,) %
    after_phase: np.ndarray  # (3,) %

    def lines(self) -> list[str]:
        return [f"designed error response (Tab. 9.2 poles), RMS deviation in % of the initial error [x y psi]: "
                f"whole run {' / '.join(f'{v:.2f}' for v in self.whole)} %, from the end of the first "
                f"rate-limited phase (t = {self.phase_end:.2f} s) {' / '.join(f'{v:.2f}' for v in self.after_phase)} %"]


def designed_response(truth: Series, target: np.ndarray, u_cmd: Series, u_rate_max: np.ndarray,
                      poles: Sequence[tuple[float, float]] = TAB_9_2_POLES) -> DesignedResponse | None:
    """:class:`DesignedResponse` of a run (None without ground truth or commands)."""
    from scipy.linalg import expm

    if truth.t.size < 3 or u_cmd.t.size < 3:
        return None
    t, x = truth.t, truth.v
    e = x[:, :3] - np.asarray(target, dtype=float)
    e[:, 2] = np.asarray(wrap_angle(e[:, 2]))
    c, s_ = np.cos(x[:, 2]), np.sin(x[:, 2])
    edot = np.column_stack([c * x[:, 3] - s_ * x[:, 4], s_ * x[:, 3] + c * x[:, 4], x[:, 5]])  # eta_dot = R nu
    dt = np.diff(u_cmd.t)
    ok = dt > 0
    rates = np.zeros((u_cmd.t.size - 1, u_cmd.v.shape[1]))
    rates[ok] = np.abs(np.diff(u_cmd.v, axis=0))[ok] / dt[ok, None]
    limited = np.any(rates >= 0.999 * np.asarray(u_rate_max), axis=1)
    k = int(np.argmax(limited)) if limited.any() else 0
    while k < limited.size and limited[k]:
        k += 1
    phase_end = float(u_cmd.t[min(k, u_cmd.t.size - 1)])
    k_truth = int(np.searchsorted(t, phase_end))

    def deviation(k0: int) -> np.ndarray:
        out = np.full(3, np.nan)
        if k0 >= t.size - 1:
            return out
        tt = t[k0:] - t[k0]
        for i, p in enumerate(poles):
            p0, p1 = float(p[0] * p[1]), float(-(p[0] + p[1]))
            A = np.array([[0.0, 1.0], [-p0, -p1]])
            h_last, Phi = float("nan"), np.eye(2)
            z = np.array([e[k0, i], edot[k0, i]])
            des = np.empty(tt.size)
            des[0] = z[0]
            for j in range(1, tt.size):  # exact on any grid: z(t_j) = expm(A (t_j - t_{j-1})) z(t_{j-1})
                h = round(float(tt[j] - tt[j - 1]), 9)  # the grid's float noise must not recompute expm
                if h != h_last:
                    Phi, h_last = expm(A * h), h
                z = Phi @ z
                des[j] = z[0]
            scale = abs(e[0, i])
            out[i] = 100.0 * float(np.sqrt(np.mean((e[k0:, i] - des) ** 2))) / scale if scale > 0 else np.nan
        return out

    return DesignedResponse(phase_end, deviation(0), deviation(k_truth))


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """First time from which ``|err| <= tol`` holds until the end (nan if it does not hold at the end)."""
    outside = np.nonzero(np.abs(err) > tol)[0]
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == t.size - 1:
        return float("nan")
    return float(t[outside[-1] + 1])


def compute_kpis(run: DPRun, target: np.ndarray | None = None, u_min: np.ndarray | None = None,
                 u_max: np.ndarray | None = None, u_rate_max: np.ndarray | None = None,
                 position_tol: float = 0.05, heading_tol: float = np.radians(1.0)) -> DPKpis:
    """KPIs of a DP run against the set-point ``target`` (NED pose, default eta* = 0)."""
    target = np.zeros(3) if target is None else np.asarray(target, dtype=float)
    t, x = run.truth.t, run.truth.v
    if t.size == 0:
        raise ValueError(f"{run.bag.path}: no ground truth recorded")
    pos_err = np.hypot(x[:, 0] - target[0], x[:, 1] - target[1])
    head_err = np.asarray(wrap_angle(x[:, 2] - target[2]))
    rms = np.full(6, np.nan)
    if run.estimate.t.size:
        xe = run.estimate.v
        xt = run.truth.at(run.estimate.t)
        e = xe - xt
        e[:, 2] = np.asarray(wrap_angle(e[:, 2]))
        keep = run.estimate.t > 5.0
        if keep.any():
            rms = np.sqrt(np.mean(e[keep] ** 2, axis=0))
    viol, rate_ratio = 0.0, 0.0
    if run.u_cmd.t.size and u_min is not None and u_max is not None:
        u = run.u_cmd.v
        viol = float(max(np.max(u - u_max), np.max(u_min - u), 0.0))
        if u_rate_max is not None and u.shape[0] > 1:
            dt = np.diff(run.u_cmd.t)
            ok = dt > 0
            rates = np.abs(np.diff(u, axis=0))[ok] / dt[ok, None]
            rate_ratio = float(np.max(rates / u_rate_max)) if rates.size else 0.0
    rtf = run.diag_series("msv_sim", "real_time_factor")
    designed = designed_response(run.truth, target, run.u_cmd, np.asarray(u_rate_max)) \
        if u_rate_max is not None else None
    return DPKpis(
        final_position_error=float(pos_err[-1]),
        final_heading_error=float(abs(head_err[-1])),
        position_convergence_time=convergence_time(t, pos_err, position_tol),
        heading_convergence_time=convergence_time(t, head_err, heading_tol),
        position_tol=position_tol,
        heading_tol=heading_tol,
        rms_estimation_error=rms,
        max_bound_violation=viol,
        max_rate_ratio=rate_ratio,
        sim_time=float(t[-1]),
        real_time_factor=float(rtf.v[-1]) if rtf.v.size else float("nan"),
        designed=designed,
    )
