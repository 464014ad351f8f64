"""msv-report on a small synthetic DP bag: family detection, PNGs written, KPIs printed, error paths."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from matplotlib import image as mpimg
from scipy import stats

from msv_controller.culling_msg import culling_markers
from msv_controller.culling_view import CullingView
from msv_estimator.config import lumped_config
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_estimator.synthetic import simulate
from msv_model.base import rotation
from msv_model.cybership2 import CyberShip2
from msv_ros import convert
from msv_ros.convert import MARINER_ACTUATORS, Frame
from msv_tools import report
from msv_tools.bag import BagWriter, read_bag
from msv_tools.dp_analysis import compute_kpis, load_dp_run

DP_FIGURES = ("states.png", "estimation_error.png", "disturbances.png", "tau.png", "actuators.png", "adaptive_r.png",
              "consistency.png")
TARGET = np.array([0.1, -0.2, 0.0])  # eta* (NED) published on guidance/reference
D_NED = np.array([0.2, -0.1, 0.01])  # constant true lumped disturbance
DPI = 50  # small PNGs: the tests check that they are written and not blank, not how they look


def write_dp_bag(path: Path, final_time: float = 2.0, with_pose: bool = True,
                 run_params: dict | None = None, scenario: str | None = None, with_updates: bool = False) -> np.ndarray:
    """A few seconds of a consistent DP run: plant, noisy pose, the live AIEKF, tau messages, actuators;
    ``run_params`` ({node: {param: value}}) recorded as the recorder does, ``scenario`` named in ``msv_record``.

    Returns the simulated true states (K, 6).
    """
    cs = CyberShip2()
    cfg = lumped_config(seed=3)
    u = np.asarray(cfg.u0, dtype=float)
    run = simulate(cs, cfg.x0, u, final_time, seed=30, d_ned=D_NED)
    est = Estimator(cfg)
    R = np.eye(3) * 0.05**2
    with BagWriter(path) as w:
        if run_params is not None:
            w.add_run_parameters(run_params)
        if scenario is not None:
            w.add_metadata("msv_record", {"scenario": scenario})
        w.write("/msv/guidance/reference", convert.reference_msg(0.0, np.array([0.0]), TARGET[None, :]), 0)
        jp = 0
        for k, t in enumerate(run.t):
            t = float(t)
            ns = int(round(t * 1e9))
            x = run.x[k]
            w.write("/clock", convert.clock_msg(t), ns)
            while with_pose and jp < run.t_pose.size and run.t_pose[jp] <= t:
                tp = float(run.t_pose[jp])
                w.write("/msv/sim/pose_measurement", convert.pose_measurement_msg(tp, run.y_pose[jp], R), ns)
                est.add_measurement(Channel.POSE, tp, run.y_pose[jp])
                jp += 1
            before = est.counters["updates"] + est.counters["gate_rejections"]
            est.step(t)
            if with_updates and est.counters["updates"] + est.counters["gate_rejections"] > before:
                f = est.filter  # what the node publishes on estimator/updates
                w.write("/msv/estimator/updates", convert.diagnostics_msg(t, "msv_estimator/update", {
                    "channels": "pose", "accepted": True, "updates": 1, "nis": f.nis, "dof": 3,
                    "gate": f.threshold(3), "innovation": f.y.tolist(),
                    "R_std_pose": est.R_std(Channel.POSE).tolist()}), ns)
            w.write("/msv/sim/ground_truth", convert.odometry_msg(t, x[:3], x[3:]), ns)
            w.write("/msv/sim/disturbance", convert.wrench_msg(t, D_NED, Frame.WORLD), ns)
            w.write("/msv/sim/actuators_applied", convert.actuators_msg(t, run.u[k]), ns)
            w.write("/msv/estimator/disturbance", convert.wrench_msg(t, est.disturbance, Frame.WORLD), ns)
            w.write("/msv/estimator/odometry", convert.odometry_msg(t, est.x[:3], est.x[3:6], est.P[:6, :6]), ns)
            tau = cs.propulsion(x, run.u[k])  # the plant's tau; the feedback part is tau + R^T d_hat
            w.write("/msv/controller/tau", convert.wrench_msg(t, tau, Frame.BODY), ns)
            tau_fb = tau + rotation(float(est.x[2])).T @ est.disturbance
            w.write("/msv/controller/tau_feedback", convert.wrench_msg(t, tau_fb, Frame.BODY), ns)
            w.write("/msv/allocation/actuators", convert.actuators_msg(t, run.u[k]), ns)
            w.write("/msv/allocation/tau_realized", convert.wrench_msg(t, cs.propulsion(est.x[:6], run.u[k]),
                                                                        Frame.BODY), ns)
            est.set_input(run.u[k], t)
            if k % 50 == 0:
                w.write("/msv/msv_estimator/diagnostics",
                        convert.diagnostics_msg(t, "msv_estimator", est.diagnostics()), ns)
    return run.x


@pytest.fixture(scope="module")
def dp_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    path = tmp_path_factory.mktemp("report") / "dp_synthetic.mcap"
    x = write_dp_bag(path)
    return path, x


def assert_pngs(out: Path, names: tuple[str, ...]) -> None:
    for name in names:
        f = out / name
        assert f.is_file(), f"{name} missing"
        img = mpimg.imread(f)
        assert img.ndim == 3 and img.shape[0] > 150 and img.shape[1] > 150
        assert np.std(img[..., :3]) > 0.01  # something drawn, not a blank canvas


def test_dp_report_writes_figures_and_prints_kpis(dp_bag, tmp_path, capsys):
    path, x = dp_bag
    out = tmp_path / "figs"
    assert report.main([str(path), "-o", str(out), "--dpi", str(DPI)]) == report.EXIT_OK
    text = capsys.readouterr().out
    assert "DP run" in text
    assert_pngs(out, DP_FIGURES)
    # the KPIs printed are compute_kpis' against the published eta* and the CyberShip II bounds
    cs = CyberShip2()
    kpis = compute_kpis(load_dp_run(path), target=TARGET, u_min=cs.u_min, u_max=cs.u_max, u_rate_max=cs.u_rate_max)
    for line in kpis.lines():
        assert line in text
    # ... whose final position error is the simulated truth's distance to eta* (reference value)
    assert f"position {np.hypot(*(x[-1, :2] - TARGET[:2])):.4f} m" in text
    assert "RMS error re-run filter / RTS smoother" in text and "RTS smoother not drawn" not in text
    ratio = re.search(r"sqrt\(diag P / diag P_inf\) at the end = (.*)", text)
    assert ratio is not None
    values = [float(v) for v in ratio.group(1).split()]
    assert len(values) == 9 and all(0.0 < v < 10.0 for v in values)  # 2 s: not yet at the steady state
    assert "adaptive R (last of " in text and "1 Hz diagnostics samples" in text and "/0.0500" in text
    assert "adaptive_r.png from the 1 Hz diagnostics: the bag has no estimator/updates" in text
    assert "NIS per update: no estimator/updates recorded" in text


def test_default_directory_next_to_the_bag(dp_bag, tmp_path):
    path, _ = dp_bag
    copy = tmp_path / "run-1.mcap"
    copy.write_bytes(path.read_bytes())
    rep = report.make_report(copy, report.ReportConfig(smooth=False, dpi=DPI))
    assert rep.out_dir == tmp_path / "run-1_report"
    assert [f.name for f in rep.figures] == list(DP_FIGURES)
    assert any("disabled" in n for n in rep.notes)


def test_smoother_failure_is_a_note_not_a_crash(tmp_path):
    path = tmp_path / "no_pose.mcap"  # no sim/pose_measurement: the filter cannot be re-run
    write_dp_bag(path, final_time=1.0, with_pose=False)
    rep = report.dp_report(path, report.ReportConfig(out_dir=tmp_path / "out", dpi=DPI))
    assert any(n.startswith("RTS smoother not drawn: KeyError") for n in rep.notes)
    assert_pngs(tmp_path / "out", DP_FIGURES)


def test_detect_family(dp_bag, tmp_path):
    path, _ = dp_bag
    assert report.detect_family(read_bag(path)) is report.Family.DP
    pf = tmp_path / "pf.mcap"
    with BagWriter(pf) as w:
        w.write("/msv/allocation/actuators", convert.actuators_msg(0.0, np.array([0.1]), MARINER_ACTUATORS), 0)
    assert report.detect_family(read_bag(pf)) is report.Family.PF
    other = tmp_path / "clock_only.mcap"
    with BagWriter(other) as w:
        w.write("/clock", convert.clock_msg(0.0), 0)
    with pytest.raises(report.ReportError, match="neither a DP run .* nor a PF run"):
        report.detect_family(read_bag(other))
    assert report.main([str(other)]) == report.EXIT_BAD_BAG


def test_bad_paths(tmp_path, capsys):
    assert report.main([str(tmp_path / "missing.mcap")]) == report.EXIT_BAD_BAG
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert report.main([str(junk)]) == report.EXIT_BAD_BAG
    assert "cannot read the bag" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ PF

PF_FIGURES = ("ne_plane.png", "cross_track.png", "theta_rudder.png", "mpc_snapshots.png", "culling.png")
WAYPOINTS = np.array([[0.0, 0.0], [1000.0, 0.0], [1500.0, 500.0]])  # NED [m]
CTE_AMPLITUDE = 5.0  # m: the vessel sways sinusoidally about the first (northward) leg
# two targets: (mmsi, name, start [north, east], heading [rad], sog [m/s], AIS dimensions a b c d [m])
TARGETS = [
    (211000001, "BLOCKER", np.array([200.0, 60.0]), 0.0, 3.0, (40.0, 40.0, 8.0, 8.0)),  # 60 m east of the path
    (211000002, "MOORED", np.array([900.0, -300.0]), 1.0, 0.0, (40.0, 40.0, 8.0, 8.0)),
]


def _target_position(p0: np.ndarray, heading: float, sog: float, t: np.ndarray | float) -> np.ndarray:
    return p0 + sog * np.multiply.outer(np.asarray(t), np.array([np.cos(heading), np.sin(heading)]))


def write_truth_csv(path: Path, final_time: float) -> None:
    """The targets' true tracks in the traffic truth CSV layout (grid rows) that pf_analysis reads."""
    cols = "kind,t,unix_time,mmsi,name,role,lat,lon,north,east,heading_deg,cog_deg,sog_mps,status,a,b,c,d"
    rows = [cols]
    for mmsi, name, p0, h, sog, dims in TARGETS:
        for t in np.arange(0.0, final_time + 1.0, 1.0):
            n, e = _target_position(p0, h, sog, t)
            rows.append(f"grid,{t},0,{mmsi},{name},test,0,0,{n},{e},{np.degrees(h)},{np.degrees(h)},{sog},0,"
                        + ",".join(str(d) for d in dims))
    path.write_text("\n".join(rows) + "\n")


CULLING_FROM, CULLING_TO = 10, 25  # MPC iterations (every 2 s) with a controller/culling message


def _culling_view(t: float, i: int, pred: np.ndarray) -> CullingView:
    """A small view of iteration i: one kept face and i faces culled by the frustum (so the most at the last)."""
    seg = np.array([[[pred[0, 0] + 100.0, 60.0], [pred[0, 0] + 110.0, 60.0]]])
    none = np.zeros((0, 2, 2))
    return CullingView(t=t, obstacle_faces={"kept": seg, "frustum": np.repeat(seg, i, axis=0), "occlusion": none,
                                            "backface_obstacle": none},
                       vessel_faces={"kept": seg, "backface_vessel": none}, reference_points=pred[:, :2],
                       radar_center=pred[0, :2], radar_range=1500.0)


def write_pf_bag(path: Path, final_time: float = 60.0, amplitude: float | None = None,
                 form: str | None = None) -> dict[str, np.ndarray]:
    """A fake but consistent PF run on the first leg: a Mariner 5 m (``amplitude``) sinusoidally east of the path,
    the two TARGETS reported on ais/obstacles, an MPC prediction and diagnostics every 2 s; ``form`` recorded as
    the msv_mpc parameter mpc.constraint_form."""
    from msv_ais_bridge.msg import marker_array
    from msv_ais_bridge.tracks import footprint
    from msv_model.obstacles import Obstacle

    u0, dt = 7.7, 0.1
    t = np.arange(0.0, final_time + dt / 2, dt)
    north = u0 * t
    east = (CTE_AMPLITUDE if amplitude is None else amplitude) * np.sin(2 * np.pi * t / 30.0)
    rudder = np.radians(10.0) * np.sin(2 * np.pi * t / 30.0)
    theta, dual_b, dual_a = [], [], []
    with BagWriter(path) as w:
        if form is not None:
            w.add_run_parameters({"msv_mpc": {"mpc.constraint_form": form}})
        w.write("/msv/guidance/path", convert.path_msg(0.0, WAYPOINTS), 0)
        for k, tk in enumerate(t):
            tk = float(tk)
            ns = int(round(tk * 1e9))
            eta = np.array([north[k], east[k], 0.0])
            w.write("/msv/sim/ground_truth", convert.odometry_msg(tk, eta, np.array([u0, 0.0, 0.0])), ns)
            P = np.diag([0.5, 0.5, 0.01, 0.1, 0.1, 0.002]) ** 2 * (1.0 + tk / 60.0)
            w.write("/msv/estimator/odometry", convert.odometry_msg(tk, eta, np.array([u0, 0.0, 0.0]), P), ns)
            u = convert.actuators_msg(tk, rudder[k : k + 1], MARINER_ACTUATORS)
            w.write("/msv/allocation/actuators", u, ns)
            w.write("/msv/sim/actuators_applied", u, ns)
            if k % 20 == 0:  # MPC iteration and AIS report every 2 s
                obs = [Obstacle(m, tk, _target_position(p0, h, sog, tk), h, sog, h, footprint(dims), name)
                       for m, name, p0, h, sog, dims in TARGETS]
                w.write("/msv/ais/obstacles", marker_array(obs, [], tk), ns)
                times = tk + np.linspace(0.0, 32.0, 14)
                pred = np.column_stack([u0 * times, np.zeros_like(times), np.zeros_like(times)])
                w.write("/msv/controller/prediction", convert.path_msg(tk, pred, times=times), ns)
                if CULLING_FROM <= k // 20 <= CULLING_TO:  # controller/culling of these iterations only
                    w.write("/msv/controller/culling", culling_markers(_culling_view(tk, k // 20, pred)), ns)
                theta.append(u0 * tk + 1.0)
                dual_b.append(40.0)
                dual_a.append(10.0 + (k // 20) % 5)
                w.write("/msv/msv_mpc/diagnostics", convert.diagnostics_msg(tk, "msv_mpc", {
                    "status": "optimal", "theta": theta[-1], "dual_before": dual_b[-1], "dual_after": dual_a[-1],
                    "obstacles_before": 2, "obstacles_after": 1, "solve_time_ms": 12.0 + k % 7,
                    "culled_frustum": 20, "culled_occlusion": 0, "culled_backface_obstacle": 6,
                    "culled_backface_vessel": 4 + k % 3}), ns)
    write_truth_csv(path.with_suffix(".csv"), final_time)
    return {"t": t, "north": north, "east": east, "rudder": rudder, "dual_before": np.array(dual_b),
            "dual_after": np.array(dual_a)}


@pytest.fixture(scope="module")
def pf_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    path = tmp_path_factory.mktemp("report_pf") / "pf_synthetic.mcap"
    return path, write_pf_bag(path)


def test_pf_report_writes_figures_and_kpis(pf_bag, tmp_path, capsys):
    path, truth = pf_bag
    assert report.detect_family(read_bag(path)) is report.Family.PF
    out = tmp_path / "pf"
    csv = path.with_suffix(".csv")
    assert report.main([str(path), "-o", str(out), "--snapshots", "5", "20", "--truth", str(csv),
                        "--dpi", str(DPI)]) == report.EXIT_OK
    text = capsys.readouterr().out
    assert "PF run" in text
    assert_pngs(out, PF_FIGURES)
    # the lines printed are pf_analysis' KPIs ...
    from msv_tools import pf_analysis

    kpis = pf_analysis.compute_kpis(pf_analysis.load_pf_run(path, csv))
    for line in kpis.lines():
        assert line in text
    # ... with the reference values of the fake run: e_cte (10.13) on the northward leg is the east offset;
    # culling 1 - mean(after) / mean(before); the closest target is 60 m east of the path with half-beams
    # 11.585 m (Mariner) and 8 m, the vessel at most 5 m east: clearance within [60 - 5, 60] - 19.585 m
    rms = np.sqrt(np.mean(truth["east"] ** 2))
    assert f"RMS cross-track error (10.13): {rms:.2f} m" in text
    red = 1.0 - truth["dual_after"].mean() / truth["dual_before"].mean()
    assert f"reduction {100 * red:.1f} %" in text
    assert "strictly increasing" in text and "collision: no" in text
    assert 60.0 - CTE_AMPLITUDE - 19.585 - 1e-6 <= kpis.min_signed_distance <= 60.0 - 19.585 + 1e-6
    tracks = report.ais_tracks(read_bag(path))
    assert set(tracks) == {211000001, 211000002} and tracks[211000001].t.size == 31
    np.testing.assert_allclose(tracks[211000001].position[-1], _target_position(*TARGETS[0][2:5], 60.0), atol=1e-6)


def test_pf_snapshots_default_to_the_closest_approach_and_the_most_faces(pf_bag, tmp_path, capsys):
    """Without --snapshots: the last iteration with a culling view before the run's closest approach, and the
    one with the most obstacle faces; the views are read back from controller/culling."""
    from msv_tools import pf_analysis

    path, _ = pf_bag
    csv = path.with_suffix(".csv")
    run = pf_analysis.load_pf_run(path, csv)
    kpis = pf_analysis.compute_kpis(run)
    views = report.culling_views(run.bag)
    times = np.array([p.t for p in run.predictions])
    assert sorted(views) == [round(t * 1e9) for t in times[CULLING_FROM:CULLING_TO + 1]]
    v = views[round(times[12] * 1e9)]
    assert v.counts()["frustum"] == 12 and v.radar_range == 1500.0
    np.testing.assert_allclose(v.reference_points, [[p, 0.0] for p in run.predictions[12].eta[:, 0]], atol=1e-9)
    t_min = min(kpis.min_signed_distance_by_target.values())[1]
    with_views = np.arange(CULLING_FROM, CULLING_TO + 1)
    before = with_views[times[with_views] <= t_min]
    first = int(before[-1]) if before.size else CULLING_FROM
    expected = (first,) + ((CULLING_TO,) if first != CULLING_TO else (CULLING_TO - 1,))
    assert report._default_snapshots(run, kpis, views) == expected
    assert report.main([str(path), "-o", str(tmp_path), "--truth", str(csv), "--dpi", str(DPI)]) == report.EXIT_OK
    printed = capsys.readouterr().out
    assert "without culled faces" not in printed and "faces per rule not drawn" not in printed
    assert (tmp_path / "mpc_snapshots.png").stat().st_size > 0


def test_pf_report_without_truth_csv(pf_bag, tmp_path, capsys):
    path, _ = pf_bag
    assert report.main([str(path), "-o", str(tmp_path), "--truth", str(tmp_path / "none.csv")]) == report.EXIT_BAD_BAG
    assert "truth CSV" in capsys.readouterr().err


def test_empty_bag_is_reported(tmp_path, capsys):
    empty = tmp_path / "empty.mcap"
    BagWriter(empty).finish()
    with pytest.raises(report.ReportError, match="no topics recorded"):
        report.detect_family(read_bag(empty))
    assert report.main([str(empty)]) == report.EXIT_BAD_BAG
    assert "no topics recorded" in capsys.readouterr().err


def test_ne_plane_zoom_box_covers_where_targets_come_close() -> None:
    """ne_plane.png's zoom panel: the box around the stretch where a target is within NE_ZOOM_RANGE of the own
    vessel (both positions, plus the margin), with its first and last time; none if no target comes close."""
    from types import SimpleNamespace

    from msv_ais_bridge.traffic import TruthTrack
    from msv_tools.dp_analysis import Series

    t = np.arange(0.0, 101.0, 1.0)
    own = np.zeros((t.size, 6))
    own[:, 1] = 10.0 * t  # east at 10 m/s along north = 0
    box = np.array([[5.0, -5.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, -5.0]])
    moored = TruthTrack(mmsi=1, name="near", role="moored", t=np.array([0.0, 100.0]),
                        position=np.array([[100.0, 500.0]] * 2), heading=np.zeros(2), polygon=box)
    far = TruthTrack(mmsi=2, name="far", role="moored", t=np.array([0.0, 100.0]),
                     position=np.array([[5000.0, 0.0]] * 2), heading=np.zeros(2), polygon=box)
    run = SimpleNamespace(truth=Series(t, own), targets={1: moored, 2: far})
    lim, t0, t1 = report._encounter_box(run)
    # within 400 m of (100 N, 500 E) while east in 500 +- sqrt(400^2 - 100^2) = 500 +- 387.3: t = 12 .. 88 s
    assert (t0, t1) == (12.0, 88.0)
    m = report.NE_ZOOM_MARGIN
    np.testing.assert_allclose(lim, [120.0 - m, 880.0 + m, 0.0 - m, 100.0 + m])
    assert report._encounter_box(SimpleNamespace(truth=Series(t, own), targets={2: far})) is None


def _run_params(*overrides: str) -> dict:
    """Every node's resolved parameters of dp_lumped with ``--set`` overrides, as msv-launch hands them to the
    recorder (``Scenario.params_document(resolved=True)``)."""
    from msv_tools.scenario import load_scenario, parse_set

    doc = load_scenario("dp_lumped", overrides=parse_set(list(overrides))).params_document(resolved=True)
    return {node: body["ros__parameters"] for node, body in doc.items()}


def test_report_takes_the_run_parameters_from_the_bag(tmp_path, capsys):
    """A run made with --set msv_sim.wind_speed=5 (and another pose noise) is reported with wind speed 5 and
    its own true pose std, not with the scenario file's values; the bag names dp_lumped, whose file says 2."""
    from msv_tools.scenario import node_parameters_of

    assert node_parameters_of("dp_lumped", "msv_sim")["wind_speed"] != 5
    path = tmp_path / "run"
    write_dp_bag(path, final_time=1.0, scenario="dp_lumped",
                 run_params=_run_params("msv_sim.wind_speed=5", "msv_sim.pose_std=[0.07,0.07,0.07]"))
    assert report.main([str(path), "-o", str(tmp_path / "figs"), "--dpi", str(DPI), "--no-smooth"]) == 0
    out, err = capsys.readouterr()
    assert re.search(r"run parameters \(from the bag\): msv_sim .*wind_speed 5(\.0)? m/s", out), out
    assert "/0.0700" in out and "/0.0500" not in out  # adaptive R against the run's true pose std
    assert err == ""


def test_old_bag_without_parameters_warns_and_uses_the_scenario_file(tmp_path, capsys):
    from msv_tools.scenario import node_parameters_of

    path = tmp_path / "old"
    write_dp_bag(path, final_time=1.0, scenario="dp_lumped")
    assert report.main([str(path), "-o", str(tmp_path / "figs"), "--dpi", str(DPI), "--no-smooth"]) == 0
    out, err = capsys.readouterr()
    (line,) = err.strip().splitlines()
    assert line.startswith("msv-report: warning: old: no run parameters recorded in the bag")
    wind = node_parameters_of("dp_lumped", "msv_sim")["wind_speed"]
    assert "run parameters (from today's scenario file, not the bag): msv_sim wind_mode" in out
    assert f"wind_speed {wind} m/s" in out


def _red_rows(png: Path) -> int:
    """Rows of the image's top tenth that hold the banner's red (tab:red)."""
    img = mpimg.imread(png)[..., :3]
    top = img[: max(1, img.shape[0] // 10)]
    red = (np.abs(top[..., 0] - 0.84) < 0.06) & (top[..., 1] < 0.25) & (top[..., 2] < 0.25)
    return int(red.any(axis=1).sum())


def test_truncated_bag_banner_on_kpis_and_every_figure(tmp_path, capsys):
    """A bag cut at 50 %: the report's first line and every figure say "truncated at t = ... s"; the same run
    complete has neither."""
    full = tmp_path / "full"
    write_dp_bag(full, final_time=3.0)
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (full / "full_0.mcap").read_bytes()
    (cut / "cut_0.mcap").write_bytes(data[: len(data) // 2])
    bag = read_bag(cut)
    assert bag.truncated
    t_end = bag.publish_times("/clock")[-1]
    assert 0.2 < t_end < 2.9
    assert report.main([str(cut), "-o", str(tmp_path / "cut_figs"), "--dpi", str(DPI), "--no-smooth"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[1].strip().startswith(f"TRUNCATED BAG: truncated at t = {t_end:.2f} s")
    assert report.main([str(full), "-o", str(tmp_path / "full_figs"), "--dpi", str(DPI), "--no-smooth"]) == 0
    assert "TRUNCATED" not in capsys.readouterr().out
    for name in DP_FIGURES:
        assert _red_rows(tmp_path / "cut_figs" / name) > 0, name
        assert _red_rows(tmp_path / "full_figs" / name) == 0, name
    # the launcher's KPI summary says it too
    from msv_tools.summary import summarize_dp

    assert summarize_dp(cut, {"name": "x"}).startswith(f"TRUNCATED BAG: truncated at t = {t_end:.2f} s")
    assert "TRUNCATED" not in summarize_dp(full, {"name": "x"})


def test_smoother_re_runs_with_the_recorded_estimator_configuration(tmp_path, monkeypatch):
    """The RTS re-run gets the estimator configuration of the run (its recorded parameters), not the file's."""
    import msv_tools.offline as offline

    seen = []
    real = offline.smooth_bag

    def spy(path, config=None):
        seen.append(config)
        return real(path, config)

    monkeypatch.setattr(offline, "smooth_bag", spy)
    path = tmp_path / "run"
    write_dp_bag(path, final_time=1.0, scenario="dp_lumped", run_params=_run_params("msv_estimator.seed=77"))
    rep = report.dp_report(path, report.ReportConfig(out_dir=tmp_path / "figs", dpi=DPI))
    assert not any(n.startswith("RTS smoother not drawn") for n in rep.notes), rep.notes
    (cfg,) = seen
    assert cfg is not None and cfg.seed == 77
    old = tmp_path / "old"
    write_dp_bag(old, final_time=1.0, scenario="dp_lumped")
    report.dp_report(old, report.ReportConfig(out_dir=tmp_path / "figs_old", dpi=DPI))
    assert seen[1] is None  # no recorded parameters: smooth_bag's own fallback (the scenario file)


def test_consistency_and_adaptive_r_at_every_update(tmp_path, capsys):
    """NEES/NIS lines and adaptive R from estimator/updates: the values a direct computation gives (scipy's chi2)."""
    path = tmp_path / "dp_updates.mcap"
    write_dp_bag(path, final_time=8.0, with_updates=True)
    out = tmp_path / "figs"
    assert report.main([str(path), "-o", str(out), "--dpi", str(DPI), "--no-smooth"]) == report.EXIT_OK
    text = capsys.readouterr().out
    assert_pngs(out, ("adaptive_r.png", "consistency.png"))
    run = load_dp_run(path)
    assert len(run.updates) == 8 * 20 + 1  # one per 20 Hz pose update (t = 0 included)
    assert "every update (estimator/updates)" in text and "1 Hz diagnostics" not in text
    # independent: e^T P^-1 e from the recorded odometry and truth, band from scipy
    t = run.estimate.t
    e = run.estimate.v - run.truth.at(t)
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    P = run.estimate_cov.v
    keep = t > 5.0
    nees_pose = np.array([ek @ np.linalg.solve(Pk, ek) for ek, Pk in zip(e[keep, :3], P[keep, :3, :3], strict=True)])
    lo, hi = stats.chi2.ppf(0.025, 3), stats.chi2.ppf(0.975, 3)
    frac = np.mean((nees_pose >= lo) & (nees_pose <= hi))
    assert (f"NEES pose (t > 5 s): mean {nees_pose.mean():.3f} (dof 3), {100 * frac:.1f} % of samples in "
            f"[{lo:.3f}, {hi:.3f}]") in text
    nis = np.array([u.values["nis"] for u in run.updates if u.t > 5.0])
    assert f"NIS (per update, t > 5 s): mean {nis.mean():.3f} (dof 3)" in text
    assert "adaptive R pose std first within 10 % of the true std at " in text
    r = run.update_series("R_std_pose")
    first = [r.t[np.nonzero(np.abs(r.v[:, i] / 0.05 - 1.0) <= 0.1)[0][0]] for i in range(3)]
    assert ", ".join(f"{v:.2f} s" for v in first) in text


class Drawn(NamedTuple):
    """One line of a saved figure, as the report drew it."""

    label: str
    color: Any
    style: Any
    x: Any
    y: Any


def capture_figures(monkeypatch: pytest.MonkeyPatch) -> dict[str, list[Drawn]]:
    """``{png name: its lines}`` of every figure the report saves from now on (the figures are still written)."""
    figs: dict[str, list[Drawn]] = {}
    real_save = report._save

    def keep(fig, p, dpi, rep):
        figs[p.name] = [Drawn(ln.get_label(), ln.get_color(), ln.get_linestyle(), ln.get_xdata(), ln.get_ydata())
                        for ax in fig.axes for ln in ax.get_lines()]
        real_save(fig, p, dpi, rep)

    monkeypatch.setattr(report, "_save", keep)
    return figs


def test_disturbance_figure_has_the_filters_sigma_beside_the_smoothers(dp_bag, tmp_path, monkeypatch):
    """Fig. 9.2/9.6 b: the re-run filter's sqrt(P_d) at every step next to the smoother's, which is never larger
    (the RTS smoother's covariance is at most the filter's)."""
    path, _ = dp_bag
    figs = capture_figures(monkeypatch)
    report.make_report(path, report.ReportConfig(out_dir=tmp_path / "f", dpi=DPI))
    lines = figs["disturbances.png"]
    filt = [(ln.label, ln.x, ln.y) for ln in lines if ln.label == "filter √P_d (re-run, every step)"]
    smooth = [(ln.label, ln.x, ln.y) for ln in lines if ln.label == "smoother √P_d"]
    assert len(filt) == len(smooth) == 3
    for (_, tf, yf), (_, ts, ys) in zip(filt, smooth, strict=True):
        np.testing.assert_array_equal(tf, ts)
        assert tf.size > 100  # every filter step, not the 1 Hz diagnostics
        assert np.all(np.asarray(ys) <= np.asarray(yf) * (1 + 1e-9))
        mid = tf.size // 2  # equal at the last step (RTS starts there), smaller before
        assert np.asarray(ys)[mid] < np.asarray(yf)[mid] and np.asarray(ys)[-1] == pytest.approx(np.asarray(yf)[-1])


def test_pf_ekf_states_figure_draws_the_published_sigma(pf_bag, tmp_path, monkeypatch):
    """Fig. 10.6: ekf_states.png holds the EKF's sigma as published in the odometry covariance."""
    path, _ = pf_bag
    figs = capture_figures(monkeypatch)
    report.make_report(path, report.ReportConfig(out_dir=tmp_path / "f", dpi=DPI, truth_csv=path.with_suffix(".csv")))
    sig = [(ln.label, ln.x, ln.y) for ln in figs["ekf_states.png"] if ln.label == "EKF σ = √P"]
    assert len(sig) == 6
    t = np.asarray(sig[0][1])
    np.testing.assert_allclose(sig[0][2], 0.5 * np.sqrt(1.0 + t / 60.0), rtol=1e-9)  # x [m]
    np.testing.assert_allclose(sig[2][2], np.degrees(0.01) * np.sqrt(1.0 + t / 60.0), rtol=1e-9)  # psi [deg]


def test_compare_draws_each_form_with_its_caption_style(tmp_path, capsys, monkeypatch):
    """Fig. 10.2: msv-report BAG --compare BAG...: one north-east and one cross-track plot, each run labelled by
    its recorded constraint form and styled as the thesis's caption names it, with its RMS."""
    bags = []
    for form, amp in (("INDICATOR", 3.0), ("SIGNED_DISTANCE", 6.0)):
        p = tmp_path / f"{form.lower()}.mcap"
        write_pf_bag(p, final_time=30.0, amplitude=amp, form=form)
        bags.append(p)
    figs = capture_figures(monkeypatch)
    out = tmp_path / "cmp"
    assert report.main([str(bags[0]), "--compare", str(bags[1]), "-o", str(out), "--dpi", str(DPI),
                        "--truth", str(bags[0].with_suffix(".csv"))]) == report.EXIT_OK
    text = capsys.readouterr().out
    assert_pngs(out, ("compare_ne_plane.png", "compare_cross_track.png"))
    ct = {ln.label.split(",")[0]: (ln.label, ln.color, ln.style, ln.y) for ln in figs["compare_cross_track.png"]
          if "RMS" in str(ln.label)}
    assert set(ct) == {"indicator", "signed distance (7.56)"}
    assert ct["indicator"][1] == "tab:red" and ct["indicator"][2] == "-"
    assert ct["signed distance (7.56)"][1] == "tab:purple" and ct["signed distance (7.56)"][2] == ":"
    for name, amp in (("indicator", 3.0), ("signed distance (7.56)", 6.0)):
        e = np.asarray(ct[name][3])
        assert np.max(np.abs(e)) == pytest.approx(amp, rel=0.02)
        assert f"{name}, RMS {np.sqrt(np.mean(e ** 2)):.2f} m" == ct[name][0]
    assert "constraint form indicator, RMS cross-track" in text and "constraint form signed_distance" in text
    assert report.main([str(bags[0]), "--compare", str(tmp_path / "missing.mcap")]) == report.EXIT_BAD_BAG
