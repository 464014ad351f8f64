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
from msv_tools.dp_analysis import Series, _odom, _series, load_diagnostics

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
            f"simulated {self.sim_time:.2f} s",
        ]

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
