"""The in-process PF loop (msv_tools.inprocess_pf): reproducible per seed, seeds differ, overrides apply."""

from __future__ import annotations

import numpy as np
import pytest

from msv_tools.inprocess_pf import parse_overrides, run_pf_inprocess, scenario_with


def test_same_seed_same_run_other_seed_other_noise() -> None:
    a = run_pf_inprocess(scenario_with("pf_kiel", seed=3), duration=12.0)
    b = run_pf_inprocess(scenario_with("pf_kiel", seed=3), duration=12.0)
    c = run_pf_inprocess(scenario_with("pf_kiel", seed=4), duration=12.0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    assert not np.array_equal(a.x_hat, c.x_hat)  # other measurement noise and initial estimate
    assert a.t[-1] == pytest.approx(12.0) and len(a.statuses) == 5  # one solve every t_hor / N = 2.46 s
    assert np.isfinite(a.rms_cross_track)
    d, t_d, who = a.closest
    assert np.isfinite(d) and d > 0.0 and who  # the moored ship inside the first corner is the closest


def test_overrides_reach_the_nodes() -> None:
    sc = scenario_with("pf_kiel", seed=1, overrides=parse_overrides(["mpc.terminal_lookahead=45",
                                                                      "msv_sim:wind_speed=0"]))
    assert sc["parameters"]["msv_mpc"]["ros__parameters"]["mpc.terminal_lookahead"] == 45
    assert sc["parameters"]["msv_sim"]["ros__parameters"]["wind_speed"] == 0
    assert sc["parameters"]["msv_estimator"]["ros__parameters"]["seed"] == 1001
    with pytest.raises(ValueError, match="NAME=VALUE"):
        parse_overrides(["mpc.N"])
