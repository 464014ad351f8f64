"""The AIEKF's consistency in the DP scenarios, in process over 8 seeds (msv_tools.consistency).

The consistent tuning (CONSISTENT_TUNING) must keep every NEES and the NIS inside their 95 % tests; the thesis's
Tab. 9.2 tuning (the scenario default) must fail the NIS test, which is what the tuning corrects. The same check
is what says "consistent" on the linear toy problem (test_consistency.py) where the answer is known.
"""

from __future__ import annotations

import numpy as np
import pytest

from msv_tools.consistency import CONSISTENT_TUNING, campaign

SEEDS = range(1, 9)


@pytest.mark.parametrize("scenario", sorted(CONSISTENT_TUNING))
def test_consistent_tuning_holds_nees_and_nis_in_band(scenario):
    _, stats = campaign(scenario, SEEDS, CONSISTENT_TUNING[scenario])
    by = {s.name: s for s in stats}
    assert set(by) >= {"nees_pose", "nees_velocity", "nees_state", "nis"}
    for s in stats:
        assert s.runs == 8
        assert s.consistent, s.line()
    assert by["nis"].in_band == pytest.approx(0.95, abs=0.02)
    assert by["nees_pose"].in_band > 0.9


def test_thesis_tuning_is_over_confident_in_nis():
    _, stats = campaign("dp_lumped", range(1, 4))
    nis = next(s for s in stats if s.name == "nis")
    assert not nis.consistent and nis.mean > 3.4  # 3.64 over 8 seeds: the 1 s window's biased R^-1


def test_covariance_converges_to_the_riccati_steady_state():
    """Sec. 9.2.1: P -> P_inf. With a fixed R the AIEKF's P after its last update equals scipy's DARE solution of
    the model linearized at the final state (multi-rate: 5 predictions per update); with the adaptive R within the
    R estimate's scatter."""
    from msv_tools.consistency import steady_state_check

    fixed = steady_state_check("dp_lumped", {"msv_estimator": {"adaptive": False}})
    np.testing.assert_allclose(fixed.std_ratio(), 1.0, atol=0.01)
    adaptive = steady_state_check("dp_lumped")
    np.testing.assert_allclose(adaptive.std_ratio(), 1.0, atol=0.15)
