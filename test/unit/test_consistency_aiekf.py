"""The AIEKF's consistency in the DP scenarios, in process over 8 seeds (msv_tools.consistency).

The consistent tuning (CONSISTENT_TUNING) must keep every NEES and the NIS inside their 95 % tests; the thesis's
Tab. 9.2 / 9.3 tuning (the scenario default) must fail them where the tuning corrects it. The same check is what
says "consistent" on the linear toy problem (test_consistency.py) where the answer is known.

Runs: dp_lumped over seeds 1-8 for the scenario's 35 s, as docs/DP_RESULTS.md's table. dp_wind over seeds 1-8 for
20 s only (CI time: the 35 s runs cost ~30 s here); the bands are those of what runs (t-CI of the 8 per-seed
means over 5-20 s, chi2(N m)/N of its N NIS samples). Measured: NEES pose 3.70, velocity 4.06, [eta, nu] 6.67,
NIS 5.04 in [4.87, 5.13]; the same with Tab. 9.3's Q_c fails (velocity 1.13, t-CI [0.90, 1.37]; NIS 4.72).
"""

from __future__ import annotations

import numpy as np
import pytest

from msv_tools.consistency import CONSISTENT_TUNING, campaign

SEEDS = range(1, 9)
#: (seeds, final time or None for the scenario's) of each scenario's check of its consistent tuning
RUNS = {"dp_lumped": (SEEDS, None), "dp_wind": (SEEDS, 20.0)}


def test_every_consistent_tuning_is_checked():
    assert set(RUNS) == set(CONSISTENT_TUNING)


@pytest.mark.parametrize("scenario", sorted(CONSISTENT_TUNING))
def test_consistent_tuning_holds_nees_and_nis_in_band(scenario):
    seeds, duration = RUNS[scenario]
    _, stats = campaign(scenario, seeds, CONSISTENT_TUNING[scenario], duration=duration)
    by = {s.name: s for s in stats}
    assert set(by) >= {"nees_pose", "nees_velocity", "nees_state", "nis"}
    for s in stats:
        assert s.runs == len(seeds)
        assert s.consistent, s.line()
    assert by["nis"].in_band == pytest.approx(0.95, abs=0.02)
    assert by["nees_pose"].in_band > 0.9


def test_thesis_tuning_is_over_confident_in_nis():
    _, stats = campaign("dp_lumped", range(1, 4))
    nis = next(s for s in stats if s.name == "nis")
    assert not nis.consistent and nis.mean > 3.4  # 3.64 over 8 seeds: the 1 s window's biased R^-1


def test_thesis_tuning_is_under_confident_in_velocity_on_dp_wind():
    """Tab. 9.3 against a plant without process noise: velocity NEES about half its dof (1.49 over seeds 1-3 and
    5-20 s, 1.48 over 8 seeds and 35 s), NIS above its band (5.96: the 1 s window's biased R^-1)."""
    _, stats = campaign("dp_wind", range(1, 4), duration=20.0)
    by = {s.name: s for s in stats}
    assert by["nees_velocity"].mean < 2.0
    assert not by["nis"].consistent and by["nis"].mean > 5.5


def test_covariance_converges_to_the_riccati_steady_state():
    """Sec. 9.2.1: P -> P_inf. With a fixed R the AIEKF's P after its last update equals scipy's DARE solution of
    the model linearized at the final state (multi-rate: 5 predictions per update); with the adaptive R within the
    R estimate's scatter."""
    from msv_tools.consistency import steady_state_check

    fixed = steady_state_check("dp_lumped", {"msv_estimator": {"adaptive": False}})
    np.testing.assert_allclose(fixed.std_ratio(), 1.0, atol=0.01)
    adaptive = steady_state_check("dp_lumped")
    np.testing.assert_allclose(adaptive.std_ratio(), 1.0, atol=0.15)
