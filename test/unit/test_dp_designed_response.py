"""dp_analysis.designed_response: the pose error against the designed linear response of the poles (6.12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from msv_tools.dp_analysis import TAB_9_2_POLES, Series, designed_response

RATE = np.ones(5)


def _truth(t: np.ndarray, offset: np.ndarray) -> Series:
    """Each DOF e(t) solving e'' + p1 e' + p0 e = 0 from e(0) = [-1, -1, 0.5], e'(0) = 0 (solve_ivp, not expm),
    plus a constant ``offset``; heading held near 0 so that eta_dot = nu."""
    x = np.zeros((t.size, 6))
    for i, (a, b) in enumerate(TAB_9_2_POLES):
        p0, p1 = a * b, -(a + b)
        sol = solve_ivp(lambda _s, z, p0=p0, p1=p1: [z[1], -p1 * z[1] - p0 * z[0]], (t[0], t[-1]),
                        [[-1.0, -1.0, 0.5][i], 0.0], t_eval=t, rtol=1e-11, atol=1e-13)
        x[:, i] = sol.y[0] + offset[i]
        x[:, 3 + i] = sol.y[1]
    # yaw 0.5 rad rotates nu into eta_dot: nu = R(psi)^T eta_dot
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    n_dot, e_dot = x[:, 3].copy(), x[:, 4].copy()
    x[:, 3], x[:, 4] = c * n_dot + s * e_dot, -s * n_dot + c * e_dot
    return Series(t, x)


def _commands(t: np.ndarray, limited_until: float) -> Series:
    u = np.zeros((t.size, 5))
    k = t <= limited_until
    u[k, 0] = t[k]  # moving at its rate limit (1 /s) until then, then held
    u[~k, 0] = limited_until
    return Series(t, u)


def test_a_run_on_the_designed_response_deviates_by_nothing_and_an_offset_by_its_share():
    t = np.arange(0.0, 35.0 + 1e-9, 0.01)
    d = designed_response(_truth(t, np.zeros(3)), np.zeros(3), _commands(t, 4.0), RATE)
    assert d is not None
    assert d.phase_end == pytest.approx(4.0, abs=0.011)
    np.testing.assert_allclose(d.whole, 0.0, atol=1e-4)
    np.testing.assert_allclose(d.after_phase, 0.0, atol=1e-4)
    # a 3 cm jump in x from t = 20 s: RMS 3 cm * sqrt(share of the window after 20 s), in % of the 1 m initial error
    tr = _truth(t, np.zeros(3))
    tr.v[t >= 20.0, 0] += 0.03
    j = designed_response(tr, np.zeros(3), _commands(t, 4.0), RATE)
    assert j is not None
    assert j.whole[0] == pytest.approx(3.0 * np.sqrt(np.mean(t >= 20.0)), rel=1e-6)
    after = t[t >= j.phase_end - 1e-9]
    assert j.after_phase[0] == pytest.approx(3.0 * np.sqrt(np.mean(after >= 20.0)), rel=1e-3)
    np.testing.assert_allclose(j.whole[1:], 0.0, atol=1e-4)
