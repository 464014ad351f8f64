"""Filter consistency: NEES and NIS with their chi-square bands, per run and over seeds (pure, no ROS).

A filter is consistent when its errors are as large as its covariance says (Bar-Shalom, Li, Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, Sec. 5.4):

- NEES  eps_k = e_k^T P_k^-1 e_k, e_k = x_hat_k - x_k (angles wrapped), is chi-square with n = dim e degrees
  of freedom, mean n;
- NIS   nu_k = y~_k^T S_k^-1 y~_k of each measurement update (innovation y~ = y - h(x^-), S = C P^- C^T + R),
  chi-square with m = dim y, mean m.

Checks per quantity (chi-square quantiles from ``scipy.stats.chi2``, t quantiles from ``scipy.stats.t``):

- **per sample**: the fraction of samples inside the two-sided 95 % interval
  [chi2.ppf(0.025, n), chi2.ppf(0.975, n)] (0.95 for a consistent filter);
- **mean of the NEES**: the time mean of a run (t > ``t_min``) is an average of correlated samples (100 Hz
  ticks between 20 Hz updates), so its band is not chi2(K n)/K; over M independent seeds the per-seed means are
  independent and their mean is tested with a Student-t interval: consistent when n lies in
  mean +- t_{0.975, M-1} s / sqrt(M) (:func:`seed_statistics`);
- **mean of the NIS**: the innovations of a consistent filter are white, so the mean of all N samples of all
  seeds is tested against chi2(N m) / N (Bar-Shalom's time-average NIS test).
  The per-time-step average over the M seeds (ANEES, Bar-Shalom's Monte-Carlo test) is chi2(M n) / M; its
  fraction of time steps inside [chi2.ppf(0.025, M n), chi2.ppf(0.975, M n)] / M is reported beside it.

:func:`run_consistency` runs a DP scenario in process (:func:`msv_tools.inprocess.run_inprocess`) and samples the
estimator at every tick (100 Hz) and every measurement update; :func:`campaign` repeats it over seeds as the runs
of a campaign (:mod:`msv_tools.campaign_core`, the rows' NEES / NIS columns come from the same runs), here or on
Dask workers (:mod:`msv_tools.campaign`: the command line's embedded cluster, or ``--scheduler``).

    python -m msv_tools.consistency dp_lumped --seeds 1-8 [--consistent] [--riccati] [--set NODE.PARAM=VALUE]
                                              [--workers N | --scheduler tcp://HOST:8786]

:func:`steady_state_check` compares the filter's covariance at the end of a run with the Riccati steady state
P_inf of the model linearized at the set-point (Sec. 9.2.1: P -> P_inf), from ``scipy.linalg.solve_discrete_are``.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from msv_model.frames import wrap_angle

#: A tuning of the AIEKF whose NEES and NIS are consistent over seeds (docs/DP_RESULTS.md, "Consistency"), per
#: scenario, as overrides (``msv-launch <scenario> --set msv_estimator.<name>=<value>``). The scenarios keep the
#: thesis's Tab. 9.2 / 9.3 tuning; these differ in
#: - ``window`` 5 s instead of 1 s: the adaptive R (8.20) averages ~N = 2/alpha - 1 residuals; the inverse of such
#:   an estimate is biased, E[R_hat^-1] ~ R^-1 N / (N - m - 1), 1.25 for N = 20, m = 3 (NIS 3.64 measured), 1.04
#:   for N = 100;
#: - dp_lumped ``p0_disturbance_std`` [0.5, 0.5, 0.1] instead of 5e-3: the true lumped d at t = 0 is the wind
#:   force of Tab. 9.2's 2 m/s wind, [-0.17, 0.38, 0.07] (N, N, N m), 75 sigma of Tab. 9.2's P_0,d.
CONSISTENT_TUNING: dict[str, dict[str, dict[str, Any]]] = {
    "dp_lumped": {"msv_estimator": {"window": 5.0, "p0_disturbance_std": [0.5, 0.5, 0.1]}},
    # dp_wind: Tab. 9.3's Q_c (nu, d, wind) times 2.5e-3, the size of the plant's real model mismatch (constant
    # wind, d = 0: the Euler step's residual, 3e-6 ... 7e-5 N/sqrt(s)); window 30 s (N = 600) with R_0 at the
    # sensor's true pose std, so the EWMA's inverse bias stays inside the 5-D NIS band (docs/DP_RESULTS.md)
    "dp_wind": {"msv_estimator": {"window": 30.0, "r_pose_std": [0.05, 0.05, 0.05],
                                  "q_nu_std": [2.5e-5, 2.5e-5, 6.25e-5], "q_d_std": [1.25e-4, 1.25e-4, 1.25e-5],
                                  "q_w_std": [1.25e-4, 1.25e-4]}},
}

#: two-sided probability of the bands
BAND_PROBABILITY = 0.95
#: samples before this time (s) are left out (the initial transient of the adaptive R, as the RMS KPI does)
T_MIN = 5.0


def chi2_band(dof: int, runs: int = 1, probability: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided interval of the average of ``runs`` independent chi2(dof) samples: chi2(runs dof) / runs."""
    a = 0.5 * (1.0 - probability)
    n = runs * dof
    return float(stats.chi2.ppf(a, n) / runs), float(stats.chi2.ppf(1.0 - a, n) / runs)


def nees(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """e_k^T P_k^-1 e_k for errors (K, n) and covariances (K, n, n) (NaN where P_k is singular)."""
    e = np.asarray(e, dtype=float)
    P = np.asarray(P, dtype=float)
    try:  # all at once (the same LAPACK solve per k); one by one only if some P_k is singular
        return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])
    except np.linalg.LinAlgError:
        pass
    out = np.full(e.shape[0], np.nan)
    for k in range(e.shape[0]):
        try:
            out[k] = float(e[k] @ np.linalg.solve(P[k], e[k]))
        except np.linalg.LinAlgError:
            continue
    return out


def state_error(x_hat: np.ndarray, x: np.ndarray, angles: Sequence[int] = (2,)) -> np.ndarray:
    """x_hat - x with the given columns wrapped to [-pi, pi)."""
    e = np.asarray(x_hat, dtype=float) - np.asarray(x, dtype=float)
    for i in angles:
        e[:, i] = np.asarray(wrap_angle(e[:, i]))
    return e


def in_band_fraction(values: np.ndarray, dof: int, probability: float = BAND_PROBABILITY) -> float:
    """Fraction of (finite) chi2(dof) samples inside their two-sided band."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    lo, hi = chi2_band(dof, 1, probability)
    return float(np.mean((v >= lo) & (v <= hi)))


@dataclass
class Quantity:
    """One NEES or NIS series of a run."""

    name: str
    dof: int
    t: np.ndarray
    values: np.ndarray
    white: bool = False  # samples independent in time (the innovations of a consistent filter): NIS

    def mean(self, t_min: float = T_MIN) -> float:
        v = self.values[(self.t > t_min) & np.isfinite(self.values)]
        return float(np.mean(v)) if v.size else float("nan")

    def in_band(self, t_min: float = T_MIN) -> float:
        return in_band_fraction(self.values[self.t > t_min], self.dof)


@dataclass
class ConsistencyRun:
    """NEES (at every tick) and NIS, adaptive R and innovation (at every measurement update) of one run."""

    quantities: dict[str, Quantity]
    update_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    innovation: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # y - h(x^-) of the pose rows
    R_std: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # sqrt diag of the adaptive pose R
    P_std: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # sqrt diag P at every tick
    error: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # x_hat - x at every tick
    mismatch: list[Mismatch] = field(default_factory=list)  # the plant against the filter's model, per phase

    def row(self, t_min: float = T_MIN) -> dict[str, float]:
        """``<name>_mean`` and ``<name>_in_band`` of every quantity."""
        out: dict[str, float] = {}
        for q in self.quantities.values():
            out[f"{q.name}_mean"] = q.mean(t_min)
            out[f"{q.name}_in_band"] = q.in_band(t_min)
        return out


@dataclass
class Mismatch:
    """What the filter's process noise has to cover, measured on the true trajectory over one time span.

    One filter step from the TRUE state (with the plant's true lumped d and applied actuators) against the
    plant's next true state: ``w = x_{k+1} - F(x_k, d_k, u_k)``. Expressed as the continuous noise the filter
    assumes (Q_k = G Q_c G^T dt): a force std ``std(M w_nu) / sqrt(dt)`` against ``q_nu_std``, a pose std
    ``std(w_eta) / sqrt(dt)`` against 0 (G has no pose rows), a disturbance std ``std(d_{k+1} - d_k) /
    sqrt(dt)`` against ``q_d_std``. Not white (it follows the manoeuvre), so a magnitude, not a fitted Q.
    """

    t0: float
    t1: float
    force_std: np.ndarray  # (3,) N, N, N m
    pose_std: np.ndarray  # (3,) m, m, rad
    d_std: np.ndarray  # (3,) N, N, N m (per sqrt(s))
    d_range: np.ndarray  # (3,) max - min of the true d over the span


def model_mismatch(s: _Sampler, spans: Sequence[tuple[float, float]]) -> list[Mismatch]:
    """:class:`Mismatch` of a sampled lumped-model run over each ``(t0, t1)`` span."""
    t, x, d, u = np.asarray(s.t), np.asarray(s.x), np.asarray(s.d), np.asarray(s.u)
    model, dt = s.model, s.dt
    M = np.asarray(model.vessel.M, dtype=float)
    w = np.zeros((t.size - 1, 6))
    for k in range(t.size - 1):
        F, _ = model.propagate(np.r_[x[k], d[k]], u[k + 1], dt)
        w[k] = x[k + 1] - F[:6]
    w[:, 2] = np.asarray(wrap_angle(w[:, 2]))
    dd = np.diff(d, axis=0)
    out = []
    for t0, t1 in spans:
        sel = (t[:-1] >= t0) & (t[:-1] < t1)
        out.append(Mismatch(t0, t1, np.std(w[sel, 3:6] @ M.T, axis=0) / math.sqrt(dt),
                            np.std(w[sel, :3], axis=0) / math.sqrt(dt), np.std(dd[sel], axis=0) / math.sqrt(dt),
                            np.ptp(d[:-1][sel], axis=0)))
    return out


class _Sampler:
    """The observer of :func:`msv_tools.inprocess.run_inprocess`: reads truth and estimator after each tick."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.x: list[np.ndarray] = []
        self.d: list[np.ndarray] = []
        self.u: list[np.ndarray] = []
        self.model: Any = None
        self.dt = 0.0
        self.x_hat: list[np.ndarray] = []
        self.P: list[np.ndarray] = []
        self.ut: list[float] = []
        self.nis: list[float] = []
        self.dof: list[int] = []
        self.innov: list[np.ndarray] = []
        self.R: list[np.ndarray] = []
        self._attempts = 0

    def __call__(self, out: Any, est: Any) -> None:
        from msv_estimator.models import Channel

        f = est.filter
        self.t.append(float(out.t))
        self.x.append(np.asarray(out.x, dtype=float).copy())
        self.d.append(np.asarray(out.d_lumped_ned, dtype=float).copy())
        self.u.append(np.asarray(out.u_applied, dtype=float).copy())
        if self.model is None:
            self.model, self.dt = est.model, est.cfg.dt_ekf
        self.x_hat.append(f.x.copy())
        self.P.append(f.P.copy())
        attempts = est.counters["updates"] + est.counters["gate_rejections"]
        if attempts != self._attempts:  # one update (accepted or gated) per tick at most at 100 Hz / 20 Hz
            self._attempts = attempts
            self.ut.append(float(out.t))
            self.nis.append(float(f.nis))
            self.dof.append(int(np.size(f.y)))
            self.innov.append(np.asarray(f.y, dtype=float)[:3].copy())
            self.R.append(est.R_std(Channel.POSE).copy())


def run_consistency(scenario: Any, overrides: Mapping[str, Mapping[str, Any]] | None = None,
                    seed: int | None = None, duration: float | None = None,
                    mismatch_spans: Sequence[tuple[float, float]] = ()) -> ConsistencyRun:
    """Run a DP scenario in process and measure the estimator's consistency.

    ``seed`` (if given) sets the simulator's seed to ``seed`` and the estimator's to ``seed + 1000`` (the
    convention of ``msv-campaign``). Quantities: ``nees_pose`` (3), ``nees_velocity`` (3), ``nees_state``
    ([eta, nu], 6, full P block), ``nees_ext`` (with the lumped d, 9, lumped model only: the true d is the
    plant's R(psi)(tau_wind + tau_extra)), ``nis`` (the stacked update's dimension: 3 pose, 5 pose + wind).
    ``mismatch_spans`` (lumped model only): measure :class:`Mismatch` over these time spans.
    """
    from msv_tools import scenario as scenarios
    from msv_tools.inprocess import run_inprocess

    ov: dict[str, dict[str, Any]] = {k: dict(v) for k, v in (overrides or {}).items()}
    if seed is not None:
        ov.setdefault("msv_sim", {})["seed"] = int(seed)
        ov.setdefault("msv_estimator", {})["seed"] = int(seed) + 1000
    sc = scenarios.load_scenario(scenario, ov, duration=duration)
    s = _Sampler()
    run_inprocess(sc, duration, observer=s)
    return consistency_of(s, mismatch_spans)


def sampler() -> _Sampler:
    """A new observer for :func:`msv_tools.inprocess.run_inprocess`; :func:`consistency_of` turns what it read
    into a :class:`ConsistencyRun` (so a caller that runs the loop itself, e.g. a campaign run, needs no
    second simulation)."""
    return _Sampler()


def consistency_of(s: _Sampler, mismatch_spans: Sequence[tuple[float, float]] = ()) -> ConsistencyRun:
    """The NEES / NIS quantities of a run sampled by ``s`` (see :func:`run_consistency`)."""
    t = np.asarray(s.t)
    x, xh, P = np.asarray(s.x), np.asarray(s.x_hat), np.asarray(s.P)
    e = state_error(xh[:, :6], x)
    q: dict[str, Quantity] = {
        "nees_pose": Quantity("nees_pose", 3, t, nees(e[:, :3], P[:, :3, :3])),
        "nees_velocity": Quantity("nees_velocity", 3, t, nees(e[:, 3:6], P[:, 3:6, 3:6])),
        "nees_state": Quantity("nees_state", 6, t, nees(e, P[:, :6, :6])),
    }
    if xh.shape[1] == 9:  # lumped: [eta, nu, d]
        e9 = np.hstack([e, xh[:, 6:9] - np.asarray(s.d)])
        q["nees_ext"] = Quantity("nees_ext", 9, t, nees(e9, P))
    dofs = set(s.dof)
    dof = dofs.pop() if len(dofs) == 1 else 0
    if dof == 0 and s.dof:  # mixed update dimensions: the pose-only updates
        dof = 3
    keep = np.asarray(s.dof) == dof
    q["nis"] = Quantity("nis", dof, np.asarray(s.ut)[keep], np.asarray(s.nis)[keep], white=True)
    mm = model_mismatch(s, mismatch_spans) if mismatch_spans and xh.shape[1] == 9 else []
    return ConsistencyRun(q, np.asarray(s.ut), np.asarray(s.innov).reshape(-1, 3), np.asarray(s.R).reshape(-1, 3),
                          np.sqrt(np.maximum(np.einsum("kii->ki", P), 0.0)), e, mm)


# ------------------------------------------------------------------------------------------------ Riccati


@dataclass
class SteadyState:
    """The filter's covariance at the end of a run against the Riccati steady state P_inf (Sec. 9.2.1)."""

    t: float  # time of the filter's last update
    P_filter: np.ndarray  # posterior P of that update
    P_inf: np.ndarray  # posterior steady state of the linearized multi-rate system
    R: np.ndarray  # the measurement covariance used

    def std_ratio(self) -> np.ndarray:
        """sqrt(diag P_filter / diag P_inf)."""
        return np.sqrt(np.diag(self.P_filter) / np.diag(self.P_inf))


def riccati_steady_state(model: Any, x: np.ndarray, u: np.ndarray, dt: float, steps_per_update: int,
                         R: np.ndarray) -> np.ndarray:
    """Posterior steady-state covariance of the filter linearized at (x, u): the discrete algebraic Riccati
    equation (``scipy.linalg.solve_discrete_are``) of the map from one update to the next, A_y = A^s,
    Q_y = sum_{i<s} A^i Q_k A^iT (s prediction steps of dt per measurement, Q_k = G Q_c G^T dt), C of (9.4d)."""
    from scipy import linalg

    _, A = model.propagate(np.asarray(x, dtype=float), np.asarray(u, dtype=float), dt)
    Qk = model.Q(dt)
    Ay, Qy = np.eye(A.shape[0]), np.zeros_like(A)
    for _ in range(steps_per_update):
        Qy = A @ Qy @ A.T + Qk
        Ay = A @ Ay
    _, C = model.measure(np.asarray(x, dtype=float))
    C = C[: R.shape[0]]
    P = linalg.solve_discrete_are(Ay.T, C.T, Qy, R)  # prior steady state
    S = C @ P @ C.T + R
    return P - P @ C.T @ np.linalg.solve(S, C @ P)


def steady_state_check(scenario: Any = "dp_lumped", overrides: Mapping[str, Mapping[str, Any]] | None = None,
                       duration: float | None = None) -> SteadyState:
    """Run a DP scenario in process and compare the filter's P after its last update with the Riccati steady
    state at the final true state, the true d and the applied actuators, with the filter's R of that update
    (its adaptive R, or the fixed one with ``adaptive: false``)."""
    from msv_estimator.models import Channel
    from msv_tools import scenario as scenarios
    from msv_tools.inprocess import run_inprocess

    sc = scenarios.load_scenario(scenario, {k: dict(v) for k, v in (overrides or {}).items()}, duration=duration)
    last: dict[str, Any] = {}
    count = [0]

    def obs(out: Any, est: Any) -> None:
        n = est.counters["updates"]
        if n != count[0]:
            count[0] = n
            f = est.filter
            last.update(t=float(out.t), P=f.P.copy(), R=f.channels[Channel.POSE].R.copy(), x=np.asarray(out.x),
                        d=np.asarray(out.d_lumped_ned), u=np.asarray(out.u_applied), model=est.model,
                        dt=est.cfg.dt_ekf, s=int(round(est.cfg.dt_y / est.cfg.dt_ekf)))

    run_inprocess(sc, duration, observer=obs)
    if not last:
        raise ValueError("no measurement update in the run")
    x = np.r_[last["x"], last["d"]] if last["model"].n_x == 9 else last["x"]
    P_inf = riccati_steady_state(last["model"], x, last["u"], last["dt"], last["s"], last["R"])
    return SteadyState(last["t"], last["P"], P_inf, last["R"])


# ------------------------------------------------------------------------------------------------ over seeds


@dataclass
class SeedStatistics:
    """One quantity over M seeds."""

    name: str
    dof: int
    runs: int
    mean: float  # mean over seeds of the per-seed time means
    ci: tuple[float, float]  # Student-t 95 % interval of that mean
    in_band: float  # mean per-sample in-band fraction
    anees_in_band: float  # fraction of common time steps whose average over the seeds is in chi2(M n)/M's band
    anees_band: tuple[float, float]
    white: bool = False
    samples: int = 0  # samples of all seeds after t_min
    mean_band: tuple[float, float] = (float("nan"), float("nan"))  # white quantities: chi2(N dof) / N

    @property
    def consistent(self) -> bool:
        """NEES (correlated in time): dof lies in the seeds' Student-t 95 % interval of the mean. NIS (white for
        a consistent filter): the mean of all N samples lies in chi2(N dof) / N's 95 % band."""
        if self.white:
            return self.mean_band[0] <= self.mean <= self.mean_band[1]
        return self.ci[0] <= self.dof <= self.ci[1]

    def band_text(self) -> str:
        if self.white:
            return f"mean in chi2 band [{self.mean_band[0]:.3f}, {self.mean_band[1]:.3f}]"
        return f"dof in t-CI [{self.ci[0]:.3f}, {self.ci[1]:.3f}]"

    def line(self) -> str:
        return (f"| {self.name} | {self.dof} | {self.runs} | {self.mean:.3f} | {self.band_text()} "
                f"| {'yes' if self.consistent else 'no'} | {100 * self.in_band:.1f} % | "
                f"{100 * self.anees_in_band:.1f} % |")


def seed_statistics(runs: Sequence[ConsistencyRun], t_min: float = T_MIN) -> list[SeedStatistics]:
    """Per quantity: mean over seeds with its t interval, per-sample and ANEES in-band fractions."""
    if len(runs) < 2:
        raise ValueError("seed statistics need at least 2 runs")
    out = []
    for name, q0 in runs[0].quantities.items():
        qs = [r.quantities[name] for r in runs if name in r.quantities]
        means = np.array([q.mean(t_min) for q in qs])
        m = len(qs)
        mu = float(np.mean(means))
        half = float(stats.t.ppf(0.5 + 0.5 * BAND_PROBABILITY, m - 1) * np.std(means, ddof=1) / math.sqrt(m))
        n = min(q.values.size for q in qs)
        stack = np.vstack([q.values[:n] for q in qs])
        tt = qs[0].t[:n]
        avg = np.mean(stack[:, tt > t_min], axis=0)
        band = chi2_band(q0.dof, m)
        frac = float(np.mean((avg >= band[0]) & (avg <= band[1]))) if avg.size else float("nan")
        vals = [q.values[(q.t > t_min) & np.isfinite(q.values)] for q in qs]
        n_all = int(sum(v.size for v in vals))
        mean_all = float(np.mean(np.concatenate(vals))) if n_all else float("nan")
        out.append(SeedStatistics(name, q0.dof, m, mean_all if q0.white else mu, (mu - half, mu + half),
                                  float(np.mean([q.in_band(t_min) for q in qs])), frac, band, q0.white, n_all,
                                  chi2_band(q0.dof, max(n_all, 1))))
    return out


def seed_campaign(scenario: Any, seeds: Sequence[int], overrides: Mapping[str, Mapping[str, Any]] | None = None,
                  duration: float | None = None) -> Any:
    """The campaign (:class:`msv_tools.campaign_core.Campaign`, runner ``inprocess``) of these seeds: run seed
    ``s`` gives the simulator ``s`` and the estimator ``s + 1000``, as :func:`run_consistency` does."""
    import json

    from msv_tools import campaign_core as core

    sets = [f"{node}.{name}={json.dumps(value)}" for node, values in (overrides or {}).items()
            for name, value in values.items()]
    doc: dict[str, Any] = {"name": f"consistency-{Path(str(scenario)).stem}", "scenario": str(scenario),
                           "runner": "inprocess", "seeds": list(seeds), "set": sets}
    if duration is not None:
        doc["duration"] = float(duration)
    return core.load_campaign(doc)


def campaign(scenario: Any, seeds: Sequence[int], overrides: Mapping[str, Mapping[str, Any]] | None = None,
             duration: float | None = None, client: Any = None, out: str | Path | None = None,
             progress: bool = False) -> tuple[list[ConsistencyRun], list[SeedStatistics]]:
    """:func:`run_consistency`'s figures for each seed and their statistics, the seeds run as a campaign
    (:func:`seed_campaign`): one after the other in this process without ``client``, else on the Dask ``client``'s
    workers (:func:`msv_tools.campaign.run_campaign`; rows and tables in ``out``, default a temporary directory).
    Every run executes :func:`msv_tools.campaign_core.execute_run`, which hands the run's NEES / NIS series back.
    A failed run raises :class:`RuntimeError` with its error."""
    import functools
    import tempfile

    from msv_tools import campaign_core as core

    c = seed_campaign(scenario, seeds, overrides, duration)
    task = functools.partial(core.execute_run, payload=True)
    if client is None:
        rows = [task(spec, "") for spec in core.expand(c, "")]
        payloads = {r["key"]: r.pop(core.PAYLOAD) for r in rows}
    else:
        from msv_tools.campaign import run_campaign

        with tempfile.TemporaryDirectory(prefix="consistency-") as tmp:
            res = run_campaign(c, out or tmp, client, fn=task, progress=progress)
        rows, payloads = res.rows, res.payloads
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        raise RuntimeError("; ".join(f"seed {r['seed']}: {r['error']}" for r in failed))
    runs = [payloads[r["key"]]["consistency"] for r in rows]
    return runs, seed_statistics(runs)


TABLE_HEADER = ["| quantity | dof | seeds | mean | 95 % test | consistent | samples in band | "
                "ANEES in band |", "|---|---|---|---|---|---|---|---|"]


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    return [int(v) for v in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    from msv_tools import scenario as scenarios

    ap = argparse.ArgumentParser(prog="python -m msv_tools.consistency", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="dp_lumped")
    ap.add_argument("--seeds", default="1-8", help="seed range a-b or list a,b,c (default 1-8)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="parameter override (as msv-launch --set)")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--riccati", action="store_true",
                    help="also compare the filter's final P with the Riccati steady state (one run, file seeds)")
    ap.add_argument("--consistent", action="store_true",
                    help="apply the scenario's CONSISTENT_TUNING (before the --set values)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="worker processes of the embedded Dask cluster the seeds run on (default: the cores)")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask scheduler (tcp://HOST:8786) instead; see msv-campaign")
    ap.add_argument("--out", metavar="DIR", help="keep the campaign's rows and tables here (default: not kept)")
    a = ap.parse_args(argv)
    if a.workers < 1:
        ap.error("--workers must be >= 1")
    try:
        ov = scenarios.parse_set(a.set)
    except scenarios.ScenarioError as exc:
        print(f"consistency: {exc}")
        return 2
    if a.consistent:
        if a.scenario not in CONSISTENT_TUNING:
            print(f"consistency: no consistent tuning for {a.scenario} (have {', '.join(CONSISTENT_TUNING)})")
            return 2
        merged = {n: dict(v) for n, v in CONSISTENT_TUNING[a.scenario].items()}
        for n, v in ov.items():
            merged.setdefault(n, {}).update(v)
        ov = merged
        a.set = [f"{n}.{k}={v}" for n, kv in merged.items() for k, v in kv.items()]
    from distributed import Client

    from msv_tools import campaign as campaigns
    from msv_tools.campaign_core import CampaignError

    cluster = None if a.scheduler else campaigns.local_cluster(a.workers)
    try:
        with Client(a.scheduler or cluster, timeout="20s") as client:
            campaigns._require_resource(client)
            _, st = campaign(a.scenario, _seeds(a.seeds), ov, a.duration, client=client, out=a.out,
                             progress=True)
    except (CampaignError, RuntimeError) as exc:
        print(f"consistency: {exc}")
        return 2 if isinstance(exc, CampaignError) else 1
    finally:
        if cluster is not None:
            cluster.close()
    print(f"{a.scenario} {' '.join(a.set)} seeds {a.seeds}, t > {T_MIN:g} s")
    for line in TABLE_HEADER:
        print(line)
    for s in st:
        print(s.line())
    if a.riccati:
        ss = steady_state_check(a.scenario, ov, a.duration)
        print(f"P -> P_inf (scipy.linalg.solve_discrete_are at the final state, the R of the last update, "
              f"t = {ss.t:.2f} s): sqrt(diag P / diag P_inf) = " + " ".join(f"{v:.4f}" for v in ss.std_ratio()))
        print("  sqrt(diag P_inf) = " + " ".join(f"{v:.4g}" for v in np.sqrt(np.diag(ss.P_inf))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
