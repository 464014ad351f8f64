"""The dynamic-positioning scenarios of Ch. 9 launched as the real node graph (lockstep), checked on their bags.

Each scenario is run once per module (``dp_lumped`` = Tab. 9.2, ``dp_wind`` = Tab. 9.3), one process per node,
plus a short second ``dp_lumped`` run with the same seed and all nodes composed in one ``msv-container`` process
(``--compose``) for the determinism check. What is checked, and against what:

- every expected topic is recorded at its rate (in simulated time, from the header stamps);
- the pose converges to eta* = 0 (thesis Sec. 9.2). With Tab. 9.1's rate limits applied in the allocation (6.24d)
  and the plant, the first seconds are actuator-limited and the heading needs longer than the thesis's
  ~10 s: the tolerances below are what this loop reaches, the thesis's times are reproduced by
  ``test_thesis_convergence_times_without_rate_limits`` in ``test_dp_inprocess.py`` (docs/DP_RESULTS.md);
- the adaptive R (8.20)/(8.26) converges to the true pose noise std (Fig. 9.4);
- every actuator command is inside its bounds and rate limits (Tab. 9.1);
- the same seed gives the same bag content, whether the nodes run as processes or composed in one.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from msv_model import CyberShip2
from msv_tools.dp_analysis import DPRun, compute_kpis, load_dp_run
from msv_tools.launch import LaunchResult, StopReason, launch_scenario

pytestmark = pytest.mark.integration

MODEL = CyberShip2()
TRUE_POSE_STD = np.array([5e-2, 5e-2, 5e-2])  # Tab. 9.2 / 9.3 sqrt(R_c,eta)


def _launch(name: str, bag: Path, domain: int, duration: float | None = None, compose: bool = False) -> LaunchResult:
    res = launch_scenario(name, duration=duration, domain_id=domain, bag_path=bag, quiet=True, timeout=600.0,
                          compose=compose)
    assert res.returncode == 0, f"{name} failed: {res.reason}, died {res.died}, logs in {res.log_dir}"
    # the launcher sees the final /clock, or the simulator's own normal exit at its final time first
    assert res.reason in (StopReason.FINAL_TIME, StopReason.SIM_EXITED), res.reason
    return res


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[LaunchResult | None, DPRun]]:
    from conftest import acquire_domain_id

    out: dict[str, tuple[LaunchResult | None, DPRun]] = {}
    # MSV_DP_BAGS=<dir>: re-check the bags of an earlier run (developer convenience; CI always launches)
    keep = os.environ.get("MSV_DP_BAGS")
    d = Path(keep) if keep else tmp_path_factory.mktemp("dp_bags")
    d.mkdir(parents=True, exist_ok=True)
    for key, name, duration in (("lumped", "dp_lumped", None), ("wind", "dp_wind", None),
                                ("lumped_again", "dp_lumped", 10.0)):
        bag = d / f"{key}.mcap"
        compose = key == "lumped_again"  # the same graph composed in one process (msv-container)
        res = None
        if not (keep and bag.exists()):
            domain, fd = acquire_domain_id()  # held for the run: no other test process launches on this domain
            try:
                res = _launch(name, bag, domain, duration, compose)
            finally:
                os.close(fd)
        out[key] = (res, load_dp_run(bag))
    return out


def _rate(run: DPRun, topic: str) -> tuple[int, float]:
    # unique stamps: while the graph starts, the simulator re-sends its first step (lockstep protocol)
    t = np.unique(run.bag.publish_times(topic))
    return t.size, (t.size - 1) / (t[-1] - t[0])


@pytest.mark.parametrize("key", ["lumped", "wind"])
def test_bag_complete_and_topics_at_rate(runs: dict, key: str) -> None:
    res, run = runs[key]
    assert not run.bag.truncated, run.bag.error
    expected = {  # topic: rate in Hz of simulated time (DESIGN.md, Tab. 9.2: 100 Hz loop, 20 Hz pose)
        "/clock": 100.0, "sim/pose_measurement": 20.0, "sim/ground_truth": 100.0, "sim/disturbance": 100.0,
        "estimator/odometry": 100.0, "estimator/disturbance": 100.0, "controller/tau": 100.0,
        "controller/tau_feedback": 100.0, "allocation/actuators": 100.0, "allocation/tau_realized": 100.0,
    }
    if key == "wind":
        expected |= {"sim/wind_measurement": 20.0, "estimator/wind": 100.0}
    for topic, rate in expected.items():
        n, measured = _rate(run, topic)
        assert n >= 0.95 * rate * 35.0, f"{topic}: {n} messages"
        assert measured == pytest.approx(rate, rel=0.01), topic
    assert run.bag.count("guidance/reference") >= 1
    for node in ("msv_sim", "msv_estimator", "msv_controller", "msv_allocation"):
        assert run.bag.count(f"{node}/diagnostics") >= 30, node
    # every simulator step was answered by a command stamped with it (lockstep protocol)
    steps = set(np.round(run.truth.t[:-1], 6))
    assert steps <= set(np.round(run.u_cmd.t, 6))


def test_lumped_pose_converges(runs: dict) -> None:
    _, run = runs["lumped"]
    k = compute_kpis(run, position_tol=0.05, heading_tol=np.radians(2.0))
    assert k.heading_convergence_time <= 20.0, k.lines()  # thesis ~10 s; actuator-limited here (docstring)
    assert k.position_convergence_time <= 27.0, k.lines()  # thesis ~25 s (4 % of the initial error)
    assert k.final_position_error < 0.05 and k.final_heading_error < np.radians(2.0)


def test_wind_pose_converges(runs: dict) -> None:
    _, run = runs["wind"]
    k = compute_kpis(run, position_tol=0.05, heading_tol=np.radians(2.0))
    assert k.heading_convergence_time <= 20.0, k.lines()
    assert k.position_convergence_time <= 27.0, k.lines()  # thesis: ~10 s with the wind model
    assert k.final_position_error < 0.05 and k.final_heading_error < np.radians(2.0)


@pytest.mark.parametrize("key", ["lumped", "wind"])
def test_estimation_error_small(runs: dict, key: str) -> None:
    _, run = runs[key]
    k = compute_kpis(run)
    # pose RMS error below the measurement noise (5 cm, 2.9 deg): the filter averages the 20 Hz measurements
    assert np.all(k.rms_estimation_error[:3] < 0.6 * TRUE_POSE_STD), k.rms_estimation_error


@pytest.mark.parametrize("key", ["lumped", "wind"])
def test_adaptive_R_converges_to_true_noise(runs: dict, key: str) -> None:
    _, run = runs[key]
    r = run.diag_series("msv_estimator", "r_std_pose")
    assert r.t.size >= 30
    after = r.v[r.t >= 5.0]
    # Fig. 9.4: from the deliberately wrong initial value (Tab. 9.2: 1e-2 diag(10, 10, 8.83)) to the truth in
    # about 5 s. The EWMA over the 1 s window of Tab. 9.2 (20 samples, alpha = 2/21 (8.21)) has a sampling
    # spread of about 16 % in std, so single samples scatter: the mean is held to 10 %, the typical (median)
    # sample to the 20 % of the issue, and 90 % of the samples to 35 %.
    rel = np.abs(after / TRUE_POSE_STD - 1.0)
    np.testing.assert_allclose(after.mean(axis=0), TRUE_POSE_STD, rtol=0.10)
    assert np.all(np.median(rel, axis=0) < 0.20), np.median(rel, axis=0)
    assert np.all(np.percentile(rel, 90, axis=0) < 0.35), np.percentile(rel, 90, axis=0)


@pytest.mark.parametrize("key", ["lumped", "wind"])
def test_actuators_within_bounds_and_rates(runs: dict, key: str) -> None:
    _, run = runs[key]
    k = compute_kpis(run, u_min=MODEL.u_min, u_max=MODEL.u_max, u_rate_max=MODEL.u_rate_max)
    assert k.max_bound_violation <= 1e-9
    assert k.max_rate_ratio <= 1.0 + 1e-6
    # what the plant applied during [t_k, t_k+1] (reported at t_k+1) equals the command of t_k: the allocation
    # already honours bounds and rates, so the plant's own limits never cut in
    applied = {round(t, 6): u for t, u in zip(run.u_applied.t, run.u_applied.v, strict=True)}
    pairs = [(applied[round(t + 0.01, 6)], u) for t, u in zip(run.u_cmd.t, run.u_cmd.v, strict=True)
             if round(t + 0.01, 6) in applied]
    assert len(pairs) > 3000
    np.testing.assert_allclose(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]), atol=1e-9)


def test_wind_model_estimates_true_wind(runs: dict) -> None:
    _, run = runs["wind"]
    t = run.wind_est.t
    keep = t > 5.0
    v_true = run.wind_true.at(t[keep])
    err = np.linalg.norm(run.wind_est.v[keep] - v_true, axis=1)
    assert np.median(err) < 0.2  # m/s, true wind 2 m/s (Tab. 9.3), Fig. 9.6a


def test_lumped_disturbance_tracks_wind_force(runs: dict) -> None:
    _, run = runs["lumped"]
    t = run.disturbance_est.t
    keep = t > 10.0
    d_true = run.disturbance_true.at(t[keep])
    err = run.disturbance_est.v[keep] - d_true
    # the sway component carries the wind of Tab. 9.2 (~0.48 N from the west): estimated within 0.1 N RMS
    assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.1
    assert abs(np.mean(err[:, 1])) < 0.03


def test_same_seed_same_bag_content(runs: dict) -> None:
    """Bit-identical streams from the same seed: lockstep makes a run deterministic, and composing the nodes in
    one process (``lumped_again``) must not change what they compute (only how messages travel)."""
    _, a = runs["lumped"]
    _, b = runs["lumped_again"]
    # a wait that timed out (a load spike longer than the scenario's sync timeouts) is the one designed way to
    # lose determinism: name it in a failure
    waits = {n: {k: v for k, v in r.diagnostics[n][-1].values.items() if "timeout" in k or "unpaired" in k}
             for r in (a, b) for n in ("msv_estimator", "msv_controller", "msv_allocation") if r.diagnostics.get(n)}
    for series in ("truth", "measurement", "estimate", "tau_cmd", "u_cmd", "disturbance_est"):
        sa, sb = getattr(a, series), getattr(b, series)
        n = sb.t.size - 5  # the short run ends earlier; compare everything it has
        assert n > 150, series
        np.testing.assert_array_equal(sa.t[:n], sb.t[:n], err_msg=series)
        np.testing.assert_array_equal(sa.v[:n], sb.v[:n], err_msg=f"{series}; waits: {waits}")



def test_graph_equals_the_cores_in_one_process(runs: dict) -> None:
    """The node graph computes what its cores compute when called in one process in the same order.

    Catches any error of the message boundary (frames, units, stamps, ordering). Not bit-identical: a pose
    travels as a quaternion, whose round trip changes the last bit, and OSQP stops its iterations where its
    1e-6 tolerances are met, which turns such differences into command differences of order 1e-6; the closed
    loop then amplifies them (and the allocation's active set and fallback switch on them). From t = 1.45 s
    the bow thruster rests at ω = 0, a stationary point of its |ω|ω thrust, where the QP answers 1e-15 input
    differences with 3e-9 command differences (until 2026-12-17 the nonlinear fallback ran on those steps and
    hid that; it now runs only where moving the thruster lowers the cost). Measured on 2026-12-17: the true
    states agree to 6e-16 over the first 1.5 s, 1.8e-6 over 2 s, 8e-6 over 5 s and 7e-3 over 10 s (the last
    figure depends on the host). So the first 1.4 s are compared tightly (1e-8: a delay of one step, a
    frame, sign or unit error gives far more), the 10 s to 0.05 (m, rad, m/s, rad/s; a frame or sign error
    gives errors of order 1), and the commands in RMS.
    """
    from msv_tools.inprocess import run_inprocess

    _, run = runs["lumped_again"]
    ref = run_inprocess("dp_lumped", duration=10.0)
    n = min(run.truth.t.size, ref.t.size)
    assert n > 990
    np.testing.assert_allclose(run.truth.t[:n], ref.t[:n], atol=1e-9)
    early = int(np.searchsorted(ref.t, 1.4))
    np.testing.assert_allclose(run.truth.v[:early], ref.x[:early], atol=1e-8)
    np.testing.assert_allclose(run.truth.v[:n], ref.x[:n], atol=0.05)
    rms = np.sqrt(np.mean((run.u_cmd.v[: n - 1] - ref.u[: n - 1]) ** 2, axis=0))
    assert np.all(rms < 0.02 * (MODEL.u_max - MODEL.u_min)), rms


@pytest.mark.parametrize("key", ["lumped", "wind"])
def test_launcher_prints_the_dp_kpis(runs: dict, key: str) -> None:
    """Item 8: the launcher's summary of a DP run has the final pose error, the convergence times and the RTF."""
    res, run = runs[key]
    if res is None:
        pytest.skip("MSV_DP_BAGS: re-checking earlier bags, no launcher output")
    kpis = compute_kpis(run)
    assert f"final pose error: position {kpis.final_position_error:.4f} m" in res.summary
    assert "convergence: heading within" in res.summary and "position within" in res.summary
    assert "real-time factor" in res.summary and "/msv/sim/ground_truth" in res.summary
