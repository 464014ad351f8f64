"""A predictive path-following run (``pf_kiel``) read back from its bag, and the KPIs of thesis Sec. 10.2.

Used by the integration test (``test/integration/test_pf_scenario.py``) and ``scripts/run_pf_forms.py`` so that
both measure the same thing the same way (the pattern of :mod:`msv_tools.dp_analysis`).

What is read: own-ship truth ``sim/ground_truth`` and estimate ``estimator/odometry`` (NED/FRD), the rudder command
``allocation/actuators`` (joint ``rudder``) and what the plant applied, the path ``guidance/path`` (latched), the
MPC predictions ``controller/prediction`` and diagnostics ``msv_mpc/diagnostics`` (one per solve with
``diagnostics_period: 0``), the AIS bridge diagnostics, and the *true* tracks of the targets from the traffic's
truth CSV (``msv_ais_bridge.traffic.truth_tracks``; the bag holds only what the bridge published).

KPIs (:func:`compute_kpis`):

- RMS cross-track error (10.13)-(10.14) of the true own position over every simulator step
  (:meth:`msv_guidance.path.WaypointPath.rms_cross_track_error`);
- minimum signed distance (``msv_controller.geometry.signed_distance``, < 0: penetration depth) between the true
  own-ship polygon (Mariner footprint at the true pose) and each true target polygon over the run, and whether
  any pair overlapped (collision);
- theta (the path parameter at the start of each solve, diagnostics key ``theta``) strictly increasing
  (Fig. 10.3a);
- rudder command within the bounds and rate of (10.2) (max |delta| / delta_max, max |delta_dot| / rate_max);
- culling (Tab. 10.3): mean dual variables before / after over the solves with obstacles, and the reduction
  1 - mean(after) / mean(before) (thesis: 63.08 %); the same per row of Tab. 10.3 (:func:`culling_means`:
  the vessel's duals lambda, the obstacles' duals mu, both, and the number of obstacles K);
- MPC statuses (counts), solve times.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from msv_ais_bridge.traffic import DATA_DIR, TruthTrack, truth_tracks
from msv_controller.geometry import signed_distance, transform_points
from msv_guidance.path import WaypointPath
from msv_model.mariner import Mariner
from msv_ros import convert
from msv_ros.convert import MARINER_ACTUATORS
from msv_tools.bag import Bag, read_bag
from msv_tools.dp_analysis import Series, _odom, _odom_std, _pose, _series, load_diagnostics

TRUTH_CSV = DATA_DIR / "pf_kiel_traffic_truth.csv"
MPC_NODE = "msv_mpc"

# Tab. 10.3 (indicator form, the thesis's Kiel Canal AIS traffic): means over the MPC iterations with obstacles,
# without / with culling; rows named as in the thesis, with the diagnostics keys they are read from
TAB_10_3 = {"n_w_lambda": (133.79, 60.08), "n_w_mu": (133.79, 38.72), "n_w_lambda + n_w_mu": (267.58, 98.80),
            "K": (1.44, 1.16)}
TAB_10_3_KEYS = {"n_w_lambda": "dual_lambda", "n_w_mu": "dual_mu", "n_w_lambda + n_w_mu": "dual",
                 "K": "obstacles"}


@dataclass
class Prediction:
    """One ``controller/prediction``: stage times (N+1,) and predicted poses (N+1, 3) NED."""

    t: float
    times: np.ndarray
    eta: np.ndarray


@dataclass
class PFRun:
    bag: Bag
    truth: Series  # x = [eta, nu] (NED/FRD), one sample per simulator step
    estimate: Series  # x_hat
    rudder_cmd: Series  # allocation/actuators: delta (rad), (N, 1)
    rudder_applied: Series  # sim/actuators_applied
    path: WaypointPath | None  # guidance/path (the last one received)
    targets: dict[int, TruthTrack]  # true tracks of the traffic (truth CSV)
    predictions: list[Prediction] = field(default_factory=list)
    diagnostics: dict[str, list[convert.DiagnosticsReading]] = field(default_factory=dict)
    estimate_std: Series = field(default_factory=lambda: Series.empty(6))  # sqrt(diag P) of the EKF's odometry
    measurement: Series = field(default_factory=lambda: Series.empty(3))  # sim/pose_measurement

    def mpc_values(self, key: str) -> Series:
        """A numeric value of the MPC's per-solve diagnostics over time (missing in a reading: skipped)."""
        rows = [(d.t, d.values[key]) for d in self.diagnostics.get(MPC_NODE, [])
                if key in d.values and isinstance(d.values[key], int | float)]
        if not rows:
            return Series(np.zeros(0), np.zeros(0))
        return Series(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float))

    def mpc_strings(self, key: str) -> list[tuple[float, str]]:
        return [(d.t, str(d.values[key])) for d in self.diagnostics.get(MPC_NODE, []) if key in d.values]


def _rudder(m: Any) -> tuple[float, np.ndarray]:
    return convert.from_actuators(m, MARINER_ACTUATORS)


def load_pf_run(path: str | Path, truth_csv: str | Path = TRUTH_CSV) -> PFRun:
    """Read a PF bag (``pf_kiel`` / ``pf_kiel_short`` or any run of the same graph) and the traffic's truth."""
    bag = read_bag(path)
    diags = load_diagnostics(bag)
    wp_path = None
    try:
        msgs = bag.msgs(bag.resolve("guidance/path"))
    except KeyError:
        msgs = []
    if msgs:
        _, eta, _ = convert.from_path(msgs[-1])
        wp_path = WaypointPath.from_waypoints(eta[:, :2])
    preds = []
    try:
        pmsgs = bag.msgs(bag.resolve("controller/prediction"))
    except KeyError:
        pmsgs = []
    for m in pmsgs:
        t, eta, times = convert.from_path(m)
        preds.append(Prediction(t, times, eta))
    return PFRun(
        bag=bag,
        truth=_series(bag, "sim/ground_truth", _odom, 6),
        estimate=_series(bag, "estimator/odometry", _odom, 6),
        rudder_cmd=_series(bag, "allocation/actuators", _rudder, 1),
        rudder_applied=_series(bag, "sim/actuators_applied", _rudder, 1),
        path=wp_path,
        targets=truth_tracks(truth_csv),
        predictions=preds,
        diagnostics=diags,
        estimate_std=_series(bag, "estimator/odometry", _odom_std, 6),
        measurement=_series(bag, "sim/pose_measurement", _pose, 3),
    )


# ------------------------------------------------------------------------------------------------ KPIs


@dataclass
class PFKpis:
    rms_cross_track: float  # m, (10.13)-(10.14) of the true position over the run
    rms_cross_track_estimate: float  # m, the same of the estimate (for reference)
    max_abs_cross_track: float  # m
    min_signed_distance: float  # m, over every target and sample (< 0: overlap depth)
    min_signed_distance_by_target: dict[str, tuple[float, float]]  # name (or MMSI) -> (min sd m, at t s)
    collision: bool  # any true overlap
    theta_n: int  # number of theta values (solves)
    theta_min_increment: float  # m, min over consecutive solves of theta_{i+1} - theta_i (> 0: strictly increasing)
    theta_increasing: bool
    rudder_max_ratio: float  # max |delta_cmd| / delta_max (<= 1 inside the bounds)
    rudder_rate_ratio: float  # max |d delta_cmd / dt| / rate_max (<= 1 inside the rate limit)
    solves: int
    statuses: dict[str, int]
    dual_before: float  # mean dual variables (mu + lambda) per solve with obstacles, before culling
    dual_after: float
    culling_reduction: float  # 1 - dual_after / dual_before (Tab. 10.3), nan without obstacles
    solves_with_obstacles: int
    culling_table: dict[str, tuple[float, float]]  # Tab. 10.3 row -> (mean before, mean after), culling_means
    solve_time_median_ms: float
    solve_time_max_ms: float
    sim_time: float
    # the encounter phase: solves whose NLP keeps at least one obstacle after culling (culling_means over them)
    culling_table_encounter: dict[str, tuple[float, float]] = field(default_factory=dict)
    solves_encounter: int = 0
    encounter_span: tuple[float, float] = (float("nan"), float("nan"))  # first and last such solve [s]
    culled_share: dict[str, float] = field(default_factory=dict)  # rule -> share of all culled faces
    culled_share_encounter: dict[str, float] = field(default_factory=dict)
    path_end_time: float = float("nan")  # first time theta reaches the path's length (nan: never)
    path_length: float = float("nan")  # m
    theta_final: float = float("nan")  # m
    rms_cross_track_path: float = float("nan")  # m, RMS over t <= path_end_time (the path itself)

    def lines(self) -> list[str]:
        per = ", ".join(f"{k} {v[0]:.2f} m (t={v[1]:.1f} s)" for k, v in self.min_signed_distance_by_target.items())
        return [
            f"RMS cross-track error (10.13): {self.rms_cross_track:.2f} m (estimate {self.rms_cross_track_estimate:.2f}"
            f" m), max |e_cte| {self.max_abs_cross_track:.1f} m",
            f"min signed distance own hull - targets: {self.min_signed_distance:.2f} m, collision: "
            f"{'YES' if self.collision else 'no'}",
            f"  per target: {per}",
            f"theta over {self.theta_n} solves: min increment {self.theta_min_increment:.2f} m "
            f"({'strictly increasing' if self.theta_increasing else 'NOT strictly increasing'})",
            f"rudder: max |delta|/delta_max {self.rudder_max_ratio:.3f}, max rate/limit {self.rudder_rate_ratio:.3f}",
            f"MPC: {self.solves} solves, statuses {self.statuses}, solve time median {self.solve_time_median_ms:.1f} "
            f"ms, max {self.solve_time_max_ms:.1f} ms",
            f"culling (Tab. 10.3): duals {self.dual_before:.1f} -> {self.dual_after:.1f} per solve with obstacles "
            f"({self.solves_with_obstacles}), reduction {100 * self.culling_reduction:.1f} % (thesis 63.08 %)",
            *self.culling_table_lines(),
            *self.encounter_lines(),
            *self.path_lines(),
            f"simulated {self.sim_time:.2f} s",
        ]

    def encounter_lines(self) -> list[str]:
        """Tab. 10.3 over the encounter phase and the share of the culled faces per rule."""
        out = []
        if self.culling_table_encounter:
            out.append(f"culling during the encounters ({self.solves_encounter} solves whose NLP keeps an obstacle, "
                       f"t = {self.encounter_span[0]:.1f}-{self.encounter_span[1]:.1f} s):")
            for row, (b, a) in self.culling_table_encounter.items():
                tb, ta = TAB_10_3[row]
                out.append(f"  {row:22s} {b:8.2f} {a:8.2f} {_reduction(b, a):8.2f} %   {tb:.2f} / {ta:.2f} / "
                           f"{_reduction(tb, ta):.2f} %")
        for name, share in (("all solves", self.culled_share), ("encounters", self.culled_share_encounter)):
            if share:
                out.append(f"culled faces by rule ({name}): "
                           + ", ".join(f"{k} {100 * v:.1f} %" for k, v in share.items()))
        return out

    def path_lines(self) -> list[str]:
        if not np.isfinite(self.path_length):
            return []
        end = "never" if not np.isfinite(self.path_end_time) else f"t = {self.path_end_time:.1f} s"
        return [f"path: {self.path_length:.0f} m, theta reaches its end at {end}, theta at the end of the run "
                f"{self.theta_final:.0f} m (the vessel runs on past the last waypoint); RMS cross-track on the path "
                f"{self.rms_cross_track_path:.2f} m, over the whole run {self.rms_cross_track:.2f} m"]

    def culling_table_lines(self) -> list[str]:
        """Tab. 10.3 as the thesis lays it out, with the thesis's figures beside ours."""
        if not self.culling_table:
            return []
        out = [f"  {'Tab. 10.3':22s} {'without':>8s} {'with':>8s} {'reduction':>9s}   thesis: without / with / "
               "reduction"]
        for row, (b, a) in self.culling_table.items():
            tb, ta = TAB_10_3[row]
            out.append(f"  {row:22s} {b:8.2f} {a:8.2f} {_reduction(b, a):8.2f} %   {tb:.2f} / {ta:.2f} / "
                       f"{_reduction(tb, ta):.2f} %")
        return out


def _reduction(before: float, after: float) -> float:
    """Reduction in percent, as in Tab. 10.3 (nan if there was nothing before)."""
    return 100.0 * (1.0 - after / before) if before > 0 else float("nan")


CULL_RULES = ("frustum", "backface_vessel", "backface_obstacle", "occlusion")


def culled_share(diag: dict[str, np.ndarray], select: np.ndarray | None = None) -> dict[str, float]:
    """Share of each culling rule in all faces culled (``culled_<rule>`` per solve; over ``select`` if given)."""
    sums = {}
    for rule in CULL_RULES:
        a = np.asarray(diag.get(f"culled_{rule}", np.zeros(0)), dtype=float)
        if select is not None and a.size == select.size:
            a = a[select]
        sums[rule] = float(a.sum())
    total = sum(sums.values())
    return {k: v / total for k, v in sums.items()} if total > 0 else {}


def solves_with_obstacles(diag: dict[str, np.ndarray]) -> np.ndarray:
    """Per solve, whether it had obstacles: ``obstacles_before > 0`` (``dual_before > 0`` if
    ``obstacles_before`` is missing or not one value per solve)."""
    before = np.asarray(diag.get("dual_before", np.zeros(0)), dtype=float)
    obs = np.asarray(diag.get("obstacles_before", np.zeros(0)), dtype=float)
    return obs > 0 if obs.size == before.size else before > 0


def culling_means(diag: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    """Tab. 10.3 from the per-solve MPC diagnostics: each row's mean over the solves with obstacles, before and
    after culling.

    ``diag`` maps diagnostics keys (``dual_before``, ``dual_after``, ``dual_lambda_before``, ...,
    ``obstacles_after``) to arrays of one value per solve. The solves with obstacles are those with
    ``obstacles_before > 0`` (with ``dual_before > 0`` if ``obstacles_before`` is missing). A row whose arrays are
    missing or not one value per solve is left out; no solve with obstacles gives an empty table.
    """
    with_obs = solves_with_obstacles(diag)
    if not with_obs.any():
        return {}
    out: dict[str, tuple[float, float]] = {}
    for row, key in TAB_10_3_KEYS.items():
        b = np.asarray(diag.get(f"{key}_before", np.zeros(0)), dtype=float)
        a = np.asarray(diag.get(f"{key}_after", np.zeros(0)), dtype=float)
        if b.size == a.size == with_obs.size:
            out[row] = (float(b[with_obs].mean()), float(a[with_obs].mean()))
    return out


def min_signed_distances(truth: Series, targets: dict[int, TruthTrack], footprint: np.ndarray,
                         step: float = 0.25, reach: float = 150.0) -> dict[int, tuple[float, float]]:
    """Per target, (minimum signed distance, time) between the true own hull and the true target hull.

    Samples the own truth every ``step`` s (its own samples, no interpolation). A pair farther apart than the
    sum of the two hulls' radii plus ``reach`` m is not evaluated (its distance is larger than ``reach``), so an
    entry of ``(inf, nan)`` means "never within ``reach``".
    """
    t, x = truth.t, truth.v
    if t.size == 0:
        return {m: (np.inf, np.nan) for m in targets}
    keep = np.concatenate([[0], np.nonzero(np.diff(np.floor(t / step)) > 0)[0] + 1])
    r_own = float(np.max(np.hypot(footprint[:, 0], footprint[:, 1])))
    out: dict[int, tuple[float, float]] = {}
    for mmsi, tr in targets.items():
        r_tg = float(np.max(np.hypot(tr.polygon[:, 0], tr.polygon[:, 1])))
        best, t_best = np.inf, np.nan
        n = np.interp(t[keep], tr.t, tr.position[:, 0])
        e = np.interp(t[keep], tr.t, tr.position[:, 1])
        near = np.hypot(x[keep, 0] - n, x[keep, 1] - e) < r_own + r_tg + reach
        for k in keep[near]:
            d = signed_distance(transform_points(footprint, x[k, :3]), tr.polygon_at(float(t[k])))
            if d < best:
                best, t_best = float(d), float(t[k])
        out[mmsi] = (best, t_best)
    return out


def compute_kpis(run: PFRun, model: Mariner | None = None) -> PFKpis:
    """KPIs of a PF run (see the module docstring)."""
    model = model or Mariner()
    if run.truth.t.size == 0:
        raise ValueError(f"{run.bag.path}: no ground truth recorded")
    if run.path is None:
        raise ValueError(f"{run.bag.path}: no guidance/path recorded")
    pos = run.truth.v[:, :2]
    e = run.path.cross_track_errors(pos)
    rms = float(np.sqrt(np.mean(e**2)))  # = WaypointPath.rms_cross_track_error(pos)
    rms_est = run.path.rms_cross_track_error(run.estimate.v[:, :2]) if run.estimate.t.size else float("nan")
    sds = min_signed_distances(run.truth, run.targets, model.geometry.footprint)
    by_name = {(run.targets[m].name or str(m)): v for m, v in sds.items()}
    min_sd = min((v[0] for v in sds.values()), default=np.inf)
    theta = run.mpc_values("theta")
    inc = np.diff(theta.v)
    theta_min_inc = float(inc.min()) if inc.size else float("nan")
    u = run.rudder_cmd
    max_ratio, rate_ratio = 0.0, 0.0
    if u.t.size:
        max_ratio = float(np.max(np.abs(u.v[:, 0])) / model.u_max[0])
        if u.t.size > 1:
            dt = np.diff(u.t)
            ok = dt > 0
            rates = np.abs(np.diff(u.v[:, 0]))[ok] / dt[ok]
            rate_ratio = float(rates.max() / model.u_rate_max[0]) if rates.size else 0.0
    statuses = Counter(s for _, s in run.mpc_strings("status"))
    diag = {f"{key}_{when}": run.mpc_values(f"{key}_{when}").v for key in TAB_10_3_KEYS.values()
            for when in ("before", "after")}
    table = culling_means(diag)
    db, da = table.get("n_w_lambda + n_w_mu", (0.0, 0.0))
    n_with_obs = int(solves_with_obstacles(diag).sum())
    st = run.mpc_values("solve_time_ms")
    # the encounter phase: an obstacle survives culling (after ~147 s in pf_kiel every target is behind the vessel
    # and the frustum removes it whole: those solves have obstacles before culling but none in the NLP)
    after = np.asarray(diag.get("obstacles_after", np.zeros(0)), dtype=float)
    enc = after > 0
    diag_enc = {k: (np.asarray(v)[enc] if np.asarray(v).size == enc.size else np.zeros(0)) for k, v in diag.items()}
    cull = {f"culled_{r}": run.mpc_values(f"culled_{r}").v for r in CULL_RULES}
    t_solves = run.mpc_values("obstacles_after").t
    span = (float(t_solves[enc][0]), float(t_solves[enc][-1])) if enc.any() and t_solves.size == enc.size \
        else (float("nan"), float("nan"))
    plen = run.mpc_values("path_length_m")
    path_length = float(plen.v[-1]) if plen.v.size else float(getattr(run.path, "length", float("nan")))
    reached = np.nonzero(theta.v >= path_length)[0] if np.isfinite(path_length) else np.zeros(0, dtype=int)
    t_end = float(theta.t[reached[0]]) if reached.size else float("nan")
    on_path = run.truth.t <= t_end if np.isfinite(t_end) else np.ones(run.truth.t.size, dtype=bool)
    return PFKpis(
        rms_cross_track=rms,
        rms_cross_track_estimate=float(rms_est),
        max_abs_cross_track=float(np.max(np.abs(e))),
        min_signed_distance=float(min_sd),
        min_signed_distance_by_target=by_name,
        collision=bool(min_sd <= 0.0),
        theta_n=int(theta.v.size),
        theta_min_increment=theta_min_inc,
        theta_increasing=bool(inc.size > 0 and np.all(inc > 0.0)),
        rudder_max_ratio=max_ratio,
        rudder_rate_ratio=rate_ratio,
        solves=int(sum(statuses.values())),
        statuses=dict(statuses),
        dual_before=db,
        dual_after=da,
        culling_reduction=float(1.0 - da / db) if db > 0 else float("nan"),
        solves_with_obstacles=n_with_obs,
        culling_table=table,
        solve_time_median_ms=float(np.median(st.v)) if st.v.size else float("nan"),
        solve_time_max_ms=float(np.max(st.v)) if st.v.size else float("nan"),
        sim_time=float(run.truth.t[-1]),
        culling_table_encounter=culling_means(diag_enc) if enc.any() else {},
        solves_encounter=int(enc.sum()),
        encounter_span=span,
        culled_share=culled_share(cull),
        culled_share_encounter=culled_share(cull, enc) if enc.size else {},
        path_end_time=t_end,
        path_length=path_length,
        theta_final=float(theta.v[-1]) if theta.v.size else float("nan"),
        rms_cross_track_path=float(np.sqrt(np.mean(e[on_path] ** 2))) if on_path.any() else float("nan"),
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m msv_tools.pf_analysis BAG [--truth CSV]``: print the KPIs of a PF bag."""
    import argparse

    ap = argparse.ArgumentParser(description="KPIs of a predictive path-following bag (thesis Sec. 10.2)")
    ap.add_argument("bag", type=Path)
    ap.add_argument("--truth", type=Path, default=TRUTH_CSV, help="truth CSV of the traffic")
    args = ap.parse_args(argv)
    print("\n".join(compute_kpis(load_pf_run(args.bag, args.truth)).lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
