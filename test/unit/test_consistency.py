"""The consistency KPI (msv_tools.consistency) on a linear toy problem where the answer is known.

A constant-velocity target with white acceleration noise, filtered by filterpy's KalmanFilter (not our code):
with the true Q and R the filter is consistent (NEES mean = dim x, NIS mean = dim y) and the KPI must say so; with
Q ten times too small it is over-confident and the KPI must say that. The bands are scipy's chi-square quantiles;
the steady-state covariance is scipy's discrete Riccati solution.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy import linalg, stats

from msv_tools.consistency import (
    ConsistencyRun,
    Quantity,
    chi2_band,
    in_band_fraction,
    nees,
    seed_statistics,
    state_error,
)

DT = 0.1
F = np.array([[1.0, DT], [0.0, 1.0]])
H = np.array([[1.0, 0.0]])
Q_TRUE = 0.5 * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])  # white-noise acceleration, q = 0.5
R_TRUE = np.array([[0.2**2]])


def toy_run(seed: int, q_scale: float = 1.0, steps: int = 600) -> tuple[ConsistencyRun, np.ndarray]:
    rng = np.random.default_rng(seed)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.H, kf.Q, kf.R = F, H, Q_TRUE * q_scale, R_TRUE
    kf.P = np.diag([1.0, 1.0])
    x = rng.multivariate_normal(np.zeros(2), kf.P)
    kf.x = np.zeros(2)
    t, e, P, nis = [], [], [], []
    L = np.linalg.cholesky(Q_TRUE)
    for k in range(steps):
        x = F @ x + L @ rng.standard_normal(2)
        z = H @ x + np.sqrt(R_TRUE[0, 0]) * rng.standard_normal(1)
        kf.predict()
        kf.update(z)
        nis.append(float(kf.y @ np.linalg.solve(kf.S, kf.y)))
        t.append(k * DT)
        e.append(kf.x - x)
        P.append(kf.P.copy())
    tt, ee, PP = np.asarray(t), np.asarray(e), np.asarray(P)
    q = {"nees": Quantity("nees", 2, tt, nees(ee, PP)), "nis": Quantity("nis", 1, tt, np.asarray(nis))}
    return ConsistencyRun(q), PP[-1]


def test_bands_are_scipy_chi2_quantiles():
    assert chi2_band(3) == pytest.approx((stats.chi2.ppf(0.025, 3), stats.chi2.ppf(0.975, 3)))
    lo, hi = chi2_band(3, runs=8)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 24) / 8) and hi == pytest.approx(stats.chi2.ppf(0.975, 24) / 8)
    rng = np.random.default_rng(0)
    assert in_band_fraction(rng.chisquare(3, 200_000), 3) == pytest.approx(0.95, abs=0.003)


def test_nees_of_gaussian_errors_has_mean_dim():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((4, 4))
    P = A @ A.T + 0.1 * np.eye(4)
    e = rng.multivariate_normal(np.zeros(4), P, size=20_000)
    v = nees(e, np.broadcast_to(P, (e.shape[0], 4, 4)))
    assert np.mean(v) == pytest.approx(4.0, rel=0.03)
    assert in_band_fraction(v, 4) == pytest.approx(0.95, abs=0.01)


def test_state_error_wraps_angles():
    e = state_error(np.array([[0.0, 3.1]]), np.array([[0.0, -3.1]]), angles=(1,))
    assert e[0, 1] == pytest.approx(6.2 - 2 * np.pi)


def test_matched_filter_is_consistent_and_mismatched_is_not():
    seeds = range(8)
    good = seed_statistics([toy_run(s)[0] for s in seeds], t_min=5.0)
    for s in good:
        assert s.consistent, s
        assert s.in_band == pytest.approx(0.95, abs=0.02), s
        assert s.anees_in_band > 0.9, s
    bad = seed_statistics([toy_run(s, q_scale=0.1)[0] for s in seeds], t_min=5.0)
    by = {s.name: s for s in bad}
    assert not by["nees"].consistent and by["nees"].mean > 2.5
    assert not by["nis"].consistent and by["nis"].mean > 1.1


def test_filter_covariance_reaches_the_riccati_steady_state():
    _, P_last = toy_run(0)
    P_prior = linalg.solve_discrete_are(F.T, H.T, Q_TRUE, R_TRUE)  # steady-state prior covariance
    K = P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + R_TRUE)
    P_post = (np.eye(2) - K @ H) @ P_prior
    np.testing.assert_allclose(P_last, P_post, rtol=1e-6)
