"""``msv-report BAG``: the figures of a recorded run as PNG, and its KPIs.

The run family is detected from the bag (:func:`detect_family`):

- **DP** (thesis Sec. 9.2, Figs. 9.1-9.8): ``sim/ground_truth``, ``controller/tau`` and ``allocation/actuators``
  with the CyberShip II joints. Read with :func:`msv_tools.dp_analysis.load_dp_run`, KPIs by
  :func:`msv_tools.dp_analysis.compute_kpis`; the RTS-smoothed estimate (8.15) by
  :func:`msv_tools.offline.smooth_bag` (re-runs the filter on the bag; skipped with a note if it fails).
- **PF** (Sec. 10.2, Figs. 10.2-10.5): joint ``rudder`` in ``allocation/actuators`` and/or
  ``controller/prediction`` / ``ais/obstacles``. Read with :func:`msv_tools.pf_analysis.load_pf_run` (with the
  targets' true tracks from the traffic's truth CSV), KPIs by :func:`msv_tools.pf_analysis.compute_kpis`.

Figures go to ``<bag stem>_report/`` next to the bag unless ``--out`` is given. Usage: docs/REPORT.md.
"""

from __future__ import annotations

import argparse
import enum
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, never a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from msv_model.base import rotation
from msv_model.cybership2 import CyberShip2
from msv_model.frames import wrap_angle
from msv_model.wind import true_wind_velocity
from msv_ros import convert
from msv_ros.convert import CYBERSHIP2_ACTUATORS, MARINER_ACTUATORS, Frame
from msv_tools.bag import Bag, BagError, read_bag
from msv_tools.consistency import chi2_band
from msv_tools.dp_analysis import DPKpis, DPRun, Series, bag_consistency, compute_kpis, load_dp_run
from msv_tools.pf_analysis import TRUTH_CSV, PFKpis, PFRun, load_pf_run
from msv_tools.pf_analysis import compute_kpis as compute_pf_kpis

EXIT_OK, EXIT_BAD_BAG = 0, 2


class Family(enum.Enum):
    """Which run a bag holds."""

    DP = "dp"
    PF = "pf"


class ReportError(RuntimeError):
    """A bag the report cannot draw (unreadable, unknown family, no ground truth)."""


@dataclass
class ReportConfig:
    """Options of a report.

    Attributes
    ----------
    out_dir : Path or None
        Where the PNGs go; None: ``<bag stem>_report/`` next to the bag.
    smooth : bool
        Re-run the filter and RTS-smooth it (8.15) (a few seconds per 35 s DP run).
    dpi : int
        PNG resolution.
    snapshots : tuple of int or None
        PF: MPC iterations (indices of ``controller/prediction``) drawn as snapshots; None: the last before the
        run's closest approach and the one with the most obstacle faces (at 1/3 and 2/3 of the run in a bag
        without ``controller/culling``).
    obstacle_timeout : float
        PF: a target whose last AIS report is older than this [s] is not predicted in a snapshot.
    truth_csv : Path or None
        PF: the traffic's truth CSV (true target tracks); None: ``pf_analysis.TRUTH_CSV`` (pf_kiel traffic).
    pose_std_true, wind_std_true : tuple of float or None
        True measurement noise std [m, m, rad] / [m/s, rad] for the adaptive-R figures; None: from the
        bag's scenario file (``msv_sim: pose_std, wind_sensor_std``), else Tab. 9.2 / 9.3
        (:attr:`DEFAULT_POSE_STD`, :attr:`DEFAULT_WIND_STD`).
    """

    out_dir: Path | None = None
    smooth: bool = True
    dpi: int = 110
    pose_std_true: tuple[float, ...] | None = None
    wind_std_true: tuple[float, ...] | None = None
    snapshots: tuple[int, ...] | None = None
    obstacle_timeout: float = 60.0
    truth_csv: Path | None = None

    DEFAULT_POSE_STD = (0.05, 0.05, 0.05)  # Tab. 9.2 sqrt(R_c,eta)
    DEFAULT_WIND_STD = (0.1, 0.05)  # Tab. 9.3 sqrt(R_c,w)


@dataclass
class Report:
    """What a report produced: the figure files, the KPI lines, and notes (what was left out and why)."""

    family: Family
    out_dir: Path
    figures: list[Path] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    kpis: DPKpis | None = None
    banner: str = ""  # "truncated at t = ... s ..." of a bag that ends early: first KPI line, on every figure
    warnings: list[str] = field(default_factory=list)  # one line each, printed to stderr
    sim_parameters: dict[str, Any] = field(default_factory=dict)  # msv_sim's parameters of the run


# ------------------------------------------------------------------------------------------ detection


def _joint_names(bag: Bag, topic: str) -> list[str] | None:
    try:
        name = bag.resolve(topic)
    except KeyError:
        return None
    if bag.count(name) == 0:
        return None
    return list(bag.msgs(name)[0].name)


def _has(bag: Bag, topic: str) -> bool:
    try:
        return bag.count(topic) > 0
    except KeyError:
        return False


def detect_family(bag: Bag) -> Family:
    """DP or PF from the bag's topics and actuator joints (raises :class:`ReportError` if neither)."""
    if not bag.topics:
        why = f" (truncated: {bag.error})" if bag.truncated else ""
        raise ReportError(f"{bag.path.name}: no topics recorded{why}")
    joints = _joint_names(bag, "allocation/actuators") or _joint_names(bag, "sim/actuators_applied") or []
    if sorted(joints) == sorted(MARINER_ACTUATORS.names) or _has(bag, "controller/prediction") or _has(
        bag, "ais/obstacles"
    ):
        return Family.PF
    dp_topics = all(_has(bag, t) for t in ("sim/ground_truth", "controller/tau", "allocation/actuators"))
    if dp_topics and sorted(joints) == sorted(CYBERSHIP2_ACTUATORS.names):
        return Family.DP
    raise ReportError(
        f"{bag.path.name}: neither a DP run (sim/ground_truth + controller/tau + allocation/actuators with the "
        f"CyberShip II joints) nor a PF run (joint 'rudder', controller/prediction or ais/obstacles); topics "
        f"{sorted(bag.topics)}, actuator joints {joints}"
    )


# ------------------------------------------------------------------------------------------- helpers


def _scenario_sim_parameters(bag: Bag) -> dict[str, Any]:
    """Every parameter of ``msv_sim`` in the scenario named in the bag's metadata ({} if unknown)."""
    from msv_tools.scenario import ScenarioError, node_parameters_of, scenario_of_bag

    name = scenario_of_bag(bag.metadata)
    try:
        return node_parameters_of(name, "msv_sim") if name else {}
    except ScenarioError:
        return {}


# the simulator parameters a report states (what the run was made with; units for the line)
REPORTED_SIM_PARAMETERS = (("wind_mode", ""), ("wind_speed", " m/s"), ("wind_direction", " rad"),
                           ("pose_std", ""), ("wind_sensor_std", ""), ("extra_disturbance_ned", " N"),
                           ("dt", " s"), ("seed", ""))


def run_sim_parameters(bag: Bag, report: Report) -> dict[str, Any]:
    """``msv_sim``'s parameters of the run, as recorded in the bag at its start (defaults, scenario file and
    ``--set`` overrides applied). A bag recorded without them: the scenario file named in the bag as it is
    now, with a warning in ``report.warnings``."""
    params = bag.node_parameters("msv_sim")
    if params is not None:
        report.lines.append("run parameters (from the bag): msv_sim " + _parameter_text(params))
        return params
    params = _scenario_sim_parameters(bag)
    report.warnings.append(f"{bag.path.name}: no run parameters recorded in the bag; using the scenario file "
                           f"as it is now ({'found' if params else 'not found'}), which may differ from the run")
    if params:
        report.lines.append("run parameters (from today's scenario file, not the bag): msv_sim "
                            + _parameter_text(params))
    return params


def _parameter_text(params: dict[str, Any]) -> str:
    return ", ".join(f"{k} {params[k]}{unit}" for k, unit in REPORTED_SIM_PARAMETERS if k in params)


def _begin(report: Report, bag: Bag) -> None:
    """What every report states first: the truncation banner, the run's parameters."""
    from msv_tools.recover import truncation_note

    note = truncation_note(bag)
    if note:
        report.banner = f"TRUNCATED BAG: {note}; KPIs and figures cover only the recorded part"
        # figures get "TRUNCATED BAG: truncated at t = ... s" (the text up to the cause)
        report.lines.append(report.banner)
    report.sim_parameters = run_sim_parameters(bag, report)


def _reference(run: DPRun) -> convert.ReferenceSamples | None:
    """The reference eta*(t) of ``guidance/reference``: its windows stitched in order (each replaces the earlier
    ones from its first sample on; one message when the whole reference was published at once), None if not
    recorded."""
    from msv_guidance.reference import stitch

    try:
        msgs = run.bag.msgs("guidance/reference")
    except KeyError:
        return None
    windows = []
    for m in msgs:
        try:
            r = convert.from_reference(m)
        except convert.MessageError:
            continue
        windows.append((r.t, r.eta, r.eta_dot, r.eta_ddot))
    if not windows:
        return None
    s = stitch(windows)
    return convert.ReferenceSamples(t=s.t, eta=s.eta, eta_dot=s.eta_dot, eta_ddot=s.eta_ddot)


def _reference_at(ref: convert.ReferenceSamples, t: np.ndarray) -> np.ndarray:
    """eta*(t) (N, 3), linear between the samples, held before the first and after the last."""
    return np.column_stack([np.interp(t, ref.t, ref.eta[:, i]) for i in range(3)])


def _deg_cols(a: np.ndarray, cols: Sequence[int]) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    if out.size:
        out[:, list(cols)] = np.degrees(out[:, list(cols)])
    return out


def _save(fig: Figure, path: Path, dpi: int, report: Report) -> None:
    if report.banner:  # short, in the top left corner: beside the centred title, not over it
        fig.text(0.005, 0.995, report.banner.split(" (")[0].split(";")[0], ha="left", va="top", fontsize=8,
                 color="white", weight="bold", bbox={"facecolor": "tab:red", "edgecolor": "none", "pad": 2})
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    report.figures.append(path)


def _legend(ax: Axes, **kw: Any) -> None:
    """A legend if anything labelled was drawn (a topic may be missing)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _finish_axes(axes: Sequence[Axes], xlabel: str = "t [s]") -> None:
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(xlabel)


def _finish_value_std(fig: Figure, axes: Any, left_title: str, legend_locs: tuple[str, str], suptitle: str,
                      path: Path, cfg: ReportConfig, report: Report) -> None:
    """Legends, titles, grids and saving of a figure with values (left column) and their estimation-error
    standard deviations (right column)."""
    for j, title in enumerate((left_title, "estimation-error standard deviation")):
        _legend(axes[0, j], loc=legend_locs[j], fontsize=8)
        axes[0, j].set_title(title)
        _finish_axes(axes[:, j])
    fig.suptitle(suptitle)
    fig.tight_layout()
    _save(fig, path, cfg.dpi, report)


# ---------------------------------------------------------------------------------------------- DP

STATE_LABELS = ("x (north) [m]", "y (east) [m]", "ψ [deg]", "u (surge) [m/s]", "v (sway) [m/s]", "r [deg/s]")
STD_LABELS = ("σ_x [m]", "σ_y [m]", "σ_ψ [deg]", "σ_u [m/s]", "σ_v [m/s]", "σ_r [deg/s]")
FORCE_LABELS = ("X [N]", "Y [N]", "N [N m]")
DIST_LABELS = ("d north [N]", "d east [N]", "d yaw [N m]")
ACTUATOR_LABELS = ("ω port [Tab. 9.1 units]", "δ port [deg]", "ω starboard [Tab. 9.1 units]",
                   "δ starboard [deg]", "ω bow tunnel [Tab. 9.1 units]")
ANGLE_STATES = (2, 5)  # psi, r: drawn in degrees
ANGLE_ACTUATORS = (1, 3)  # rudder angles


@dataclass
class Smoothed:
    """RTS-smoothed run (8.15) on the filter grid; states as in :mod:`msv_estimator.models`."""

    t: np.ndarray  # (N,)
    x: np.ndarray  # (N, n) smoothed
    std: np.ndarray  # (N, n) sqrt(diag P_check)
    x_filtered: np.ndarray  # (N, n)
    idx_d: slice | None
    idx_wind: slice | None
    std_filtered: np.ndarray | None = None  # (N, n) sqrt(diag P) of the re-run filter (every filter step)
    p_inf_ratio: np.ndarray | None = None  # sqrt(diag P / diag P_inf) at the re-run's end (Sec. 9.2.1)


def _smooth(path: Path, report: Report, bag: Bag) -> Smoothed | None:
    """The RTS re-run with the estimator configuration the run had (its recorded ``msv_estimator``
    parameters; for a bag without them the scenario file's, see :func:`run_sim_parameters`' warning)."""
    from msv_estimator.config import config_from_parameters
    from msv_tools.offline import smooth_bag  # heavy (casadi models): only when smoothing

    try:
        recorded = bag.node_parameters("msv_estimator")
        res, est, _ = smooth_bag(path, config_from_parameters(recorded) if recorded is not None else None)
    except Exception as e:  # noqa: BLE001 (any failure of the re-run: draw without, and say so)
        report.notes.append(f"RTS smoother not drawn: {type(e).__name__}: {e}")
        return None
    std = np.sqrt(np.clip(np.diagonal(res.P, axis1=1, axis2=2), 0.0, None))
    std_f = np.sqrt(np.clip(np.diagonal(res.P_filtered, axis1=1, axis2=2), 0.0, None))
    ratio = None
    try:  # P -> P_inf: the re-run's final P against the Riccati steady state at its final estimate
        from msv_estimator.models import Channel
        from msv_tools.consistency import riccati_steady_state

        f = est.filter
        if f is not None and Channel.POSE in f.channels and len(est.channels) == 1:
            steps = max(1, int(round(est.cfg.dt_y / est.cfg.dt_ekf)))
            P_inf = riccati_steady_state(est.model, f.x, est.u_applied, est.cfg.dt_ekf, steps,
                                         f.channels[Channel.POSE].R)
            ratio = np.sqrt(np.diag(f.P) / np.diag(P_inf))
    except Exception as e:  # noqa: BLE001 (a DARE without a solution is a note, not a failed report)
        report.notes.append(f"P -> P_inf check not done: {type(e).__name__}: {e}")
    return Smoothed(res.t, res.x, std, res.x_filtered, est.model.idx_d, est.model.idx_wind, std_f, ratio)


def _smoothed_wind_ned(sm: Smoothed) -> np.ndarray | None:
    """Smoothed true wind velocity (N, 2) NED from the states [V_wt, beta_wt] by (5.58)."""
    if sm.idx_wind is None:
        return None
    V, beta = sm.x[:, sm.idx_wind.start], sm.x[:, sm.idx_wind.start + 1]
    n, e = true_wind_velocity(V, beta)
    return np.column_stack([np.asarray(n, dtype=float).ravel(), np.asarray(e, dtype=float).ravel()])


def _disturbance_without_wind(run: DPRun) -> Series | None:
    """True lumped disturbance without the wind force, R(psi) tau_extra = d - R(psi) tau_w (NED).

    What the combined model's d_hat estimates (the wind force is its own model term, (9.10)); from
    ``sim/wind_force`` (body frame), which :class:`~msv_tools.dp_analysis.DPRun` does not load. None if absent.
    """
    try:
        t_w, tau_w, _ = run.bag.extract("sim/wind_force", lambda m: convert.from_wrench(m, Frame.BODY))
    except (KeyError, convert.MessageError):
        return None
    t_w, tau_w = np.asarray(t_w, dtype=float), np.asarray(tau_w, dtype=float)
    if t_w.size == 0 or run.disturbance_true.t.size == 0 or run.truth.t.size == 0:
        return None
    t = run.disturbance_true.t
    idx = np.clip(np.searchsorted(t_w, t, side="right") - 1, 0, t_w.size - 1)
    psi = run.truth.at(t)[:, 2]
    wind_ned = np.einsum("kij,kj->ki", np.array([rotation(p) for p in psi]), tau_w[idx])
    return Series(t, run.disturbance_true.v - wind_ned)


def _plot(ax: Axes, s: Series, col: int, scale_deg: bool = False, **kw: Any) -> None:
    if s.t.size == 0:
        return
    v = s.v[:, col] if s.v.ndim == 2 else s.v
    ax.plot(s.t, np.degrees(v) if scale_deg else v, **kw)


def _fig_states(run: DPRun, ref: convert.ReferenceSamples | None, sm: Smoothed | None, cfg: ReportConfig,
                out: Path, report: Report) -> None:
    """Fig. 9.1 / 9.5: states x (left) and estimation-error std sqrt(diag P_x) (right)."""
    fig, axes = plt.subplots(6, 2, figsize=(13, 14), sharex=True)
    for i in range(6):
        deg = i in ANGLE_STATES
        ax = axes[i, 0]
        _plot(ax, run.truth, i, deg, color="k", lw=1.4, label="true")
        if i < 3:
            _plot(ax, run.measurement, i, deg, color="0.6", ls="none", marker=".", ms=2, label="measured")
        _plot(ax, run.estimate, i, deg, color="tab:blue", lw=1.0, label="estimated (AIEKF)")
        if sm is not None:
            ax.plot(sm.t, np.degrees(sm.x[:, i]) if deg else sm.x[:, i], color="tab:green", lw=1.0, ls="--",
                    label="smoothed (RTS)")
        if ref is not None and i < 3 and run.truth.t.size:
            eta_ref = _reference_at(ref, run.truth.t)[:, i]
            ax.plot(run.truth.t, np.degrees(eta_ref) if deg else eta_ref, color="tab:red", lw=1.0, ls=":",
                    label="target η*")
        ax.set_ylabel(STATE_LABELS[i])
        ax = axes[i, 1]
        _plot(ax, run.estimate_std, i, deg, color="tab:blue", lw=1.0, label="filter √P (odometry)")
        if sm is not None:
            ax.plot(sm.t, np.degrees(sm.std[:, i]) if deg else sm.std[:, i], color="tab:green", lw=1.0, ls="--",
                    label="smoother √P")
        ax.set_yscale("log")
        ax.set_ylabel(STD_LABELS[i])
    _finish_value_std(fig, axes, "states (NED / body FRD)", ("best", "lower right"),
                      f"{run.bag.path.name}: states (thesis Fig. 9.1 / 9.5)", out / "states.png", cfg, report)


def _fig_estimation_error(run: DPRun, sm: Smoothed | None, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Estimation error x_hat - x with the filter's +-2 sqrt(P) band, and the smoothed error."""
    if run.estimate.t.size == 0 or run.truth.t.size == 0:
        report.notes.append("estimation_error.png not drawn: no estimator/odometry or no ground truth")
        return
    fig, axes = plt.subplots(6, 1, figsize=(10, 13), sharex=True)
    t = run.estimate.t
    e = run.estimate.v - run.truth.at(t)
    e[:, 2] = np.asarray(wrap_angle(e[:, 2]))
    s = run.estimate_std.v
    e_s = None
    if sm is not None:
        e_s = sm.x[:, :6] - run.truth.at(sm.t)
        e_s[:, 2] = np.asarray(wrap_angle(e_s[:, 2]))
    for i, ax in enumerate(axes):
        k = np.degrees(1.0) if i in ANGLE_STATES else 1.0
        ax.plot(t, k * e[:, i], color="tab:blue", lw=0.9, label="x̂ − x (filter)")
        ax.fill_between(t, -2 * k * s[:, i], 2 * k * s[:, i], color="tab:blue", alpha=0.15, label="±2σ filter")
        if e_s is not None and sm is not None:
            ax.plot(sm.t, k * e_s[:, i], color="tab:green", lw=0.9, ls="--", label="x̌ − x (smoother)")
        ax.set_ylabel("e " + STATE_LABELS[i])
    _legend(axes[0], loc="upper right", fontsize=8)
    _finish_axes(axes)
    fig.suptitle(f"{run.bag.path.name}: estimation error and its ±2σ band")
    fig.tight_layout()
    _save(fig, out / "estimation_error.png", cfg.dpi, report)


def _fig_disturbances(run: DPRun, sm: Smoothed | None, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 9.2 / 9.6: d (and wind) true vs estimated (left), their estimation-error std (right)."""
    has_wind = run.wind_true.t.size > 0 and run.wind_est.t.size > 0
    rows = 5 if has_wind else 3
    fig, axes = plt.subplots(rows, 2, figsize=(13, 2.4 * rows + 1.5), sharex=True)
    d_std = run.diag_series("msv_estimator", "d_std")
    # the combined model estimates the wind force separately: its d_hat is the rest (9.10)
    d_rest = _disturbance_without_wind(run) if has_wind else None
    for i in range(3):
        ax = axes[i, 0]
        _plot(ax, run.disturbance_true, i, color="k", lw=1.4,
              label="true d = R(ψ)(τ_w + τ_extra) (sim)" if d_rest is not None else "true d (sim)")
        if d_rest is not None:
            _plot(ax, d_rest, i, color="tab:purple", lw=1.2, ls="-.", label="true d − R(ψ)τ_w (no wind)")
        _plot(ax, run.disturbance_est, i, color="tab:blue", lw=1.0, label="estimated d̂")
        if sm is not None and sm.idx_d is not None:
            ax.plot(sm.t, sm.x[:, sm.idx_d.start + i], color="tab:green", lw=1.0, ls="--", label="smoothed")
        ax.set_ylabel(DIST_LABELS[i])
        ax = axes[i, 1]
        if d_std.t.size and d_std.v.ndim == 2 and d_std.v.shape[1] == 3:
            ax.plot(d_std.t, d_std.v[:, i], color="tab:blue", marker="o", ms=3, lw=1.0,
                    label="filter √P_d (diagnostics)")
        if sm is not None and sm.idx_d is not None and sm.std_filtered is not None:
            ax.plot(sm.t, sm.std_filtered[:, sm.idx_d.start + i], color="tab:red", lw=0.8,
                    label="filter √P_d (re-run, every step)")
        if sm is not None and sm.idx_d is not None:
            ax.plot(sm.t, sm.std[:, sm.idx_d.start + i], color="tab:green", lw=1.0, ls="--", label="smoother √P_d")
        ax.set_yscale("log")
        ax.set_ylabel("σ " + DIST_LABELS[i])
    if has_wind:
        w_s = _smoothed_wind_ned(sm) if sm is not None else None
        for j, comp in enumerate(("north", "east")):
            ax = axes[3 + j, 0]
            _plot(ax, run.wind_true, j, color="k", lw=1.4, label="true wind (sim)")
            _plot(ax, run.wind_est, j, color="tab:blue", lw=1.0, label="estimated wind")
            if w_s is not None and sm is not None:
                ax.plot(sm.t, w_s[:, j], color="tab:green", lw=1.0, ls="--", label="smoothed")
            ax.set_ylabel(f"v_w,t {comp} [m/s]")
        ax_v, ax_b = axes[3, 1], axes[4, 1]
        if sm is not None and sm.idx_wind is not None:
            if sm.std_filtered is not None:  # Fig. 9.6b: the filter's sigma beside the smoother's
                ax_v.plot(sm.t, sm.std_filtered[:, sm.idx_wind.start], color="tab:red", lw=0.8,
                          label="filter (re-run)")
                ax_b.plot(sm.t, np.degrees(sm.std_filtered[:, sm.idx_wind.start + 1]), color="tab:red", lw=0.8,
                          label="filter (re-run)")
            ax_v.plot(sm.t, sm.std[:, sm.idx_wind.start], color="tab:green", ls="--", label="smoother")
            ax_b.plot(sm.t, np.degrees(sm.std[:, sm.idx_wind.start + 1]), color="tab:green", ls="--",
                      label="smoother")
            ax_v.set_yscale("log")
            ax_b.set_yscale("log")
        else:  # the filter publishes no wind covariance: only the smoother has it
            for ax in (ax_v, ax_b):
                ax.text(0.5, 0.5, "no smoother: wind std not available", ha="center", va="center",
                        transform=ax.transAxes, color="0.4")
        ax_v.set_ylabel("σ V_w,t [m/s]")
        ax_b.set_ylabel("σ β_w,t [deg]")
        _legend(axes[3, 0], loc="upper right", fontsize=8)
    _finish_value_std(fig, axes, "disturbance (NED world frame)" + (" and true wind velocity" if has_wind else ""),
                      ("upper right", "upper right"), f"{run.bag.path.name}: disturbances (thesis Fig. 9.2 / 9.6)",
                      out / "disturbances.png", cfg, report)


def _fig_tau(run: DPRun, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 9.3a / 9.7a: tau_fb, tau*_c and the realized g(x_hat, u*)."""
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, ax in enumerate(axes):
        _plot(ax, run.tau_fb, i, color="tab:orange", lw=1.0, label="τ_fb (feedback)")
        _plot(ax, run.tau_cmd, i, color="tab:blue", lw=1.0, label="τ*_c (commanded)")
        _plot(ax, run.tau_realized, i, color="k", lw=1.0, ls="--", label="τ realized g(x̂, u*)")
        ax.set_ylabel(FORCE_LABELS[i])
    _legend(axes[0], loc="upper right", fontsize=8)
    _finish_axes(axes)
    fig.suptitle(f"{run.bag.path.name}: control forces, body frame (thesis Fig. 9.3 / 9.7 left)")
    fig.tight_layout()
    _save(fig, out / "tau.png", cfg.dpi, report)


def _fig_actuators(run: DPRun, vessel: CyberShip2, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 9.3b / 9.7b: actuator commands u* and the applied u against the bounds of Tab. 9.1."""
    fig, axes = plt.subplots(5, 1, figsize=(10, 12), sharex=True)
    for i, ax in enumerate(axes):
        deg = i in ANGLE_ACTUATORS
        _plot(ax, run.u_cmd, i, deg, color="tab:blue", lw=1.0, label="u* commanded (allocation)")
        _plot(ax, run.u_applied, i, deg, color="k", lw=0.9, ls="--", label="u applied (sim)")
        k = np.degrees(1.0) if deg else 1.0
        for b, name in ((vessel.u_min[i], "min"), (vessel.u_max[i], "max")):
            ax.axhline(k * b, color="tab:red", lw=1.0, ls=":", label="bound" if name == "min" else None)
        ax.set_ylabel(ACTUATOR_LABELS[i])
    _legend(axes[0], loc="center right", fontsize=8)
    _finish_axes(axes)
    fig.suptitle(f"{run.bag.path.name}: actuators against their bounds (thesis Fig. 9.3 / 9.7 right)")
    fig.tight_layout()
    _save(fig, out / "actuators.png", cfg.dpi, report)


def _true_std(cfg_value: tuple[float, ...] | None, scenario: dict[str, Any], key: str,
              default: tuple[float, ...]) -> np.ndarray:
    if cfg_value is not None:
        return np.asarray(cfg_value, dtype=float)
    if key in scenario:
        return np.asarray(scenario[key], dtype=float)
    return np.asarray(default, dtype=float)


def _fig_adaptive_r(run: DPRun, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 9.4 / 9.8: adaptive sqrt(diag R) (EWMA (8.20)) against the true noise std."""
    scenario = report.sim_parameters
    r_pose = run.update_series("R_std_pose")
    r_wind = run.update_series("R_std_wind")
    source = "every update (estimator/updates)"
    if r_pose.t.size == 0:  # older bags: the 1 Hz diagnostics samples
        r_pose = run.diag_series("msv_estimator", "r_std_pose")
        r_wind = run.diag_series("msv_estimator", "r_std_wind")
        source = "1 Hz diagnostics samples (no estimator/updates recorded)"
        report.notes.append("adaptive_r.png from the 1 Hz diagnostics: the bag has no estimator/updates")
    if r_pose.t.size == 0:
        report.notes.append("adaptive_r.png not drawn: no r_std_pose in msv_estimator diagnostics")
        return
    true_pose = _true_std(cfg.pose_std_true, scenario, "pose_std", ReportConfig.DEFAULT_POSE_STD)
    true_wind = _true_std(cfg.wind_std_true, scenario, "wind_sensor_std", ReportConfig.DEFAULT_WIND_STD)
    has_wind = r_wind.t.size > 0
    fig, axes = plt.subplots(1, 2 if has_wind else 1, figsize=(13 if has_wind else 8, 4.5), squeeze=False)
    ax = axes[0, 0]
    colors = ("tab:blue", "tab:orange", "tab:green")
    mk = {"marker": "o", "ms": 3} if r_pose.t.size < 200 else {"lw": 1.0}
    for i, (name, unit_k) in enumerate((("x [m]", 1.0), ("y [m]", 1.0), ("ψ [rad]", 1.0))):
        ax.plot(r_pose.t, unit_k * r_pose.v[:, i], color=colors[i], label=f"adaptive √R {name}", **mk)
        ax.axhline(true_pose[i], color=colors[i], ls=":", lw=1.2, label=f"true {name}")
    ax.set_title("pose measurement noise √R_c,η (EWMA (8.20))")
    ax.set_ylabel("std [m] / [rad]")
    _legend(ax, fontsize=7, ncol=2)
    lines = [f"adaptive R (last of {r_pose.t.size} samples, {source}) vs true std: pose "
             + " ".join(f"{a:.4f}/{b:.4f}" for a, b in zip(r_pose.v[-1], true_pose, strict=False))]
    t_conv = adaptive_r_convergence_time(r_pose, true_pose)
    sc = adaptive_r_scatter(r_pose, true_pose)
    lines.append("adaptive R pose std first within 10 % of the true std at "
                 + ", ".join("never" if not np.isfinite(v) else f"{v:.2f} s" for v in t_conv)
                 + " [x y psi] (thesis Fig. 9.4: converges in about 5 s); after 5 s, 5-95 % of std / true: "
                 + " ".join(f"{a:.2f}-{b:.2f}" for a, b in sc.T))
    if has_wind:
        ax = axes[0, 1]
        for i, name in enumerate(("V_w,a [m/s]", "γ_w,a [rad]")):
            ax.plot(r_wind.t, r_wind.v[:, i], color=colors[i], label=f"adaptive √R {name}", **mk)
            ax.axhline(true_wind[i], color=colors[i], ls=":", lw=1.2, label=f"true {name}")
        ax.set_title("wind measurement noise √R_c,w (EWMA (8.20))")
        ax.set_ylabel("std [m/s] / [rad]")
        _legend(ax, fontsize=7)
        lines[0] += ", wind " + " ".join(f"{a:.4f}/{b:.4f}" for a, b in zip(r_wind.v[-1], true_wind, strict=False))
    report.lines.extend(lines)
    for a in axes[0]:
        _finish_axes([a])
    fig.suptitle(f"{run.bag.path.name}: adaptive measurement noise (thesis Fig. 9.4 / 9.8)")
    fig.tight_layout()
    _save(fig, out / "adaptive_r.png", cfg.dpi, report)


def adaptive_r_convergence_time(r: Series, true_std: np.ndarray, tol: float = 0.10) -> np.ndarray:
    """Per component: the first time the adaptive std comes within ``tol`` of the true std (nan: never). It does
    not stay there: single EWMA samples scatter by +-25 % (:func:`adaptive_r_scatter`)."""
    out = np.full(r.v.shape[1], np.nan)
    for i in range(r.v.shape[1]):
        hit = np.nonzero(np.abs(r.v[:, i] / true_std[i] - 1.0) <= tol)[0]
        if hit.size:
            out[i] = float(r.t[hit[0]])
    return out


def adaptive_r_scatter(r: Series, true_std: np.ndarray, t_min: float = 5.0) -> np.ndarray:
    """(2, n): 5th and 95th percentile of adaptive std / true std after ``t_min``."""
    k = r.t > t_min
    if not k.any():
        return np.full((2, r.v.shape[1]), np.nan)
    return np.percentile(r.v[k] / true_std[: r.v.shape[1]], [5.0, 95.0], axis=0)


def _fig_consistency(run: DPRun, cfg: ReportConfig, out: Path, report: Report) -> None:
    """NEES of the published estimate (pose, velocity) at every odometry and NIS at every update, with their
    two-sided 95 % chi-square bands (dashed), t > 5 s in the KPIs."""
    c = bag_consistency(run)
    if c is None:
        report.notes.append("consistency.png not drawn: no estimator/odometry with covariance or no ground truth")
        return
    report.lines.extend(c.lines())
    has_nis = c.nis.size > 0
    fig, axes = plt.subplots(3 if has_nis else 2, 1, figsize=(10, 8 if has_nis else 5.5), sharex=True)
    panels = [(axes[0], c.t, c.nees_pose, 3, "NEES pose (dof 3)"), (axes[1], c.t, c.nees_velocity, 3,
                                                                    "NEES velocity (dof 3)")]
    if has_nis:
        panels.append((axes[2], c.nis_t, c.nis, c.nis_dof, f"NIS per update (dof {c.nis_dof})"))
    for ax, t, v, n, title in panels:
        lo, hi = chi2_band(n)
        ax.semilogy(t, np.maximum(v, 1e-3), color="tab:blue", lw=0.6, label=title)
        ax.axhline(n, color="k", lw=1.0, label=f"E = {n}")
        ax.axhline(lo, color="r", ls="--", lw=1.0, label="95 % band (χ²)")
        ax.axhline(hi, color="r", ls="--", lw=1.0)
        ax.set_ylabel(title.split(" (")[0])
        _legend(ax, fontsize=7, loc="upper right")
    _finish_axes(list(axes))
    fig.suptitle(f"{run.bag.path.name}: filter consistency")
    fig.tight_layout()
    _save(fig, out / "consistency.png", cfg.dpi, report)


def dp_run_kpis(run: DPRun, vessel: CyberShip2 | None = None) -> tuple[DPKpis, convert.ReferenceSamples | None]:
    """The KPIs of a DP run against its recorded set-point (the guidance reference at the end of the run,
    eta* = 0 without one) and the bounds of ``vessel`` (default Tab. 9.1); and the reference (None if not
    recorded)."""
    vessel = vessel or CyberShip2()
    ref = _reference(run)
    target = _reference_at(ref, run.truth.t[-1:])[0] if ref is not None else None
    kpis = compute_kpis(run, target=target, u_min=vessel.u_min, u_max=vessel.u_max, u_rate_max=vessel.u_rate_max)
    return kpis, ref


def dp_report(path: str | Path, cfg: ReportConfig | None = None) -> Report:
    """Draw the DP figures of Sec. 9.2 of a bag and compute its KPIs.

    Figures (PNG in ``cfg.out_dir``): ``states.png`` (Fig. 9.1/9.5), ``estimation_error.png``,
    ``disturbances.png`` (Fig. 9.2/9.6), ``tau.png`` and ``actuators.png`` (Fig. 9.3/9.7),
    ``adaptive_r.png`` (Fig. 9.4/9.8, at every update when ``estimator/updates`` is recorded),
    ``consistency.png`` (NEES / NIS with their chi-square bands).
    """
    cfg = cfg or ReportConfig()
    path = Path(path)
    run = load_dp_run(path)
    out = cfg.out_dir or path.with_name(f"{path.stem}_report")
    out.mkdir(parents=True, exist_ok=True)
    report = Report(Family.DP, out)
    if run.truth.t.size == 0:
        raise ReportError(f"{path.name}: no sim/ground_truth messages")
    _begin(report, run.bag)
    vessel = CyberShip2()
    kpis, ref = dp_run_kpis(run, vessel)
    if ref is None:
        report.notes.append("no guidance/reference recorded: KPIs against eta* = 0, no target drawn")
    report.kpis = kpis
    report.lines.extend(kpis.lines())
    sm = _smooth(path, report, run.bag) if cfg.smooth else None
    if not cfg.smooth:
        report.notes.append("RTS smoother not drawn: disabled (--no-smooth)")
    if sm is not None:
        xt = run.truth.at(sm.t)
        e_f, e_s = sm.x_filtered[:, :6] - xt, sm.x[:, :6] - xt
        for e in (e_f, e_s):
            e[:, 2] = np.asarray(wrap_angle(e[:, 2]))
        t_skip = 5.0 if sm.t[-1] > 10.0 else 0.0  # as compute_kpis (after the transient), unless the run is short
        keep = sm.t >= t_skip
        if keep.any():
            rf = np.sqrt(np.mean(e_f[keep] ** 2, axis=0))
            rs = np.sqrt(np.mean(e_s[keep] ** 2, axis=0))
            report.lines.append(f"RMS error re-run filter / RTS smoother (t >= {t_skip:g} s) [x y psi u v r]: "
                                + " ".join(f"{a:.4f}/{b:.4f}" for a, b in zip(rf, rs, strict=True)))
        if sm.p_inf_ratio is not None:
            report.lines.append("P -> P_inf (Sec. 9.2.1; scipy.linalg.solve_discrete_are at the final estimate, the "
                                "last adaptive R): sqrt(diag P / diag P_inf) at the end = "
                                + " ".join(f"{v:.3f}" for v in sm.p_inf_ratio))
    _fig_states(run, ref, sm, cfg, out, report)
    _fig_estimation_error(run, sm, cfg, out, report)
    _fig_disturbances(run, sm, cfg, out, report)
    _fig_tau(run, cfg, out, report)
    _fig_actuators(run, vessel, cfg, out, report)
    _fig_adaptive_r(run, cfg, out, report)
    _fig_consistency(run, cfg, out, report)
    return report


# ---------------------------------------------------------------------------------------------- PF
#
# The run is read by msv_tools.pf_analysis.load_pf_run (own ship, path, predictions, MPC diagnostics, and the
# targets' true tracks from the traffic's truth CSV); only what the AIS bridge published (ais/obstacles: what
# the MPC saw and predicted from) is read here, for the snapshots.


@dataclass
class AisTrack:
    """The AIS reports of one target (MMSI) as the bridge published them, in report order (NED)."""

    mmsi: int
    t: np.ndarray  # (K,) report times [s]
    position: np.ndarray  # (K, 2) [north, east] [m]
    reports: list[Any]  # (K,) msv_model.obstacles.Obstacle

    def latest(self, t: float, timeout: float) -> Any | None:
        """The last report at or before ``t`` if not older than ``timeout`` [s], else None."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        if i < 0 or t - self.t[i] > timeout:
            return None
        return self.reports[i]


def ais_tracks(bag: Bag) -> dict[int, AisTrack]:
    """Every target's reports on ``ais/obstacles`` (one per report time), decoded by
    :func:`msv_ros.convert.from_obstacles`."""
    from msv_ros.convert import from_obstacles

    reports: dict[int, dict[float, Any]] = {}
    try:
        msgs = bag.msgs("ais/obstacles")
    except KeyError:
        msgs = []
    for m in msgs:
        obs, _ = from_obstacles(m)
        for ob in obs:
            reports.setdefault(ob.mmsi, {})[ob.t_report] = ob
    out = {}
    for mmsi, by_t in reports.items():
        ts = sorted(by_t)
        obs_k = [by_t[t] for t in ts]
        out[mmsi] = AisTrack(mmsi, np.array(ts), np.array([o.position for o in obs_k]), obs_k)
    return out


def _draw_path(ax: Axes, run: PFRun, label: str | None = "path (waypoints)") -> None:
    if run.path is not None:
        w = run.path.waypoints
        ax.plot(w[:, 1], w[:, 0], color="k", lw=1.0, ls="--", marker="s", ms=4, label=label)


def _closed_ne(poly_ned: np.ndarray) -> np.ndarray:
    """A closed polygon (NED vertices) as (east, north) columns for plotting."""
    p = np.vstack([poly_ned, poly_ned[:1]])
    return p[:, ::-1]


NE_ZOOM_RANGE = 400.0  # m, the zoom panel of ne_plane.png covers where a target comes this close to the vessel
NE_ZOOM_MARGIN = 60.0  # m around it


def _encounter_box(run: PFRun) -> tuple[np.ndarray, float, float] | None:
    """Where and when the traffic comes within NE_ZOOM_RANGE of the vessel: ((4,) east/north limits, t_first,
    t_last), or None if it never does."""
    t, x = run.truth.t, run.truth.v
    pts, times = [], []
    for tr in run.targets.values():
        sel = (t >= tr.t[0]) & (t <= tr.t[-1])
        if not sel.any():
            continue
        n = np.interp(t[sel], tr.t, tr.position[:, 0])
        e = np.interp(t[sel], tr.t, tr.position[:, 1])
        near = np.hypot(x[sel, 0] - n, x[sel, 1] - e) < NE_ZOOM_RANGE
        if near.any():
            pts += [np.column_stack([e[near], n[near]]), x[sel][near][:, [1, 0]]]
            times.append(t[sel][near])
    if not pts:
        return None
    p = np.vstack(pts)
    lim = np.array([p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()])
    lim += np.array([-1.0, 1.0, -1.0, 1.0]) * NE_ZOOM_MARGIN
    tt = np.concatenate(times)
    return lim, float(tt.min()), float(tt.max())


def _draw_ne(ax: Axes, run: PFRun, ais: dict[int, AisTrack], marks: np.ndarray, legend: bool) -> None:
    """The path, the own track with its hull at the truth samples ``marks``, the targets' tracks and their hulls
    at the same times, and the AIS report positions, on east/north axes."""
    from msv_controller.geometry import transform_points
    from msv_model.mariner import Mariner

    def label(text: str) -> str | None:
        return text if legend else None

    _draw_path(ax, run, label("path (waypoints)"))
    x = run.truth.v
    ax.plot(x[:, 1], x[:, 0], color="tab:green", lw=1.6, label=label("vessel (true)"))
    if run.estimate.t.size:
        ax.plot(run.estimate.v[:, 1], run.estimate.v[:, 0], color="tab:olive", lw=0.8, ls=":",
                label=label("estimated"))
    hull = np.asarray(Mariner().geometry.footprint, dtype=float)
    t0, t1 = float(run.truth.t[0]), float(run.truth.t[-1])
    for k in marks:
        poly = _closed_ne(transform_points(hull, x[k, :3]))
        ax.plot(poly[:, 0], poly[:, 1], color="tab:green", lw=0.8)
        ax.annotate(f"{run.truth.t[k]:.0f} s", (x[k, 1], x[k, 0]), fontsize=7, color="tab:green", xytext=(0, -12),
                    textcoords="offset points", ha="center")
    for i, tr in enumerate(run.targets.values()):
        sel = (tr.t >= t0) & (tr.t <= t1)
        if not sel.any():
            continue
        ax.plot(tr.position[sel, 1], tr.position[sel, 0], color="tab:blue", lw=1.0, alpha=0.6,
                label=label("target tracks (true)") if i == 0 else None)
        for j, k in enumerate(marks):  # the targets' true hulls at the vessel's marked times
            poly = _closed_ne(tr.polygon_at(float(run.truth.t[k])))
            ax.fill(poly[:, 0], poly[:, 1], color="darkred", alpha=0.5,
                    label=label("targets") if i == 0 and j == 0 else None)
        end = tr.pose(float(run.truth.t[marks[-1]]))[0]
        ax.annotate(tr.name or str(tr.mmsi), (end[1], end[0]), fontsize=7, xytext=(4, 4), textcoords="offset points",
                    annotation_clip=True)
    for j, a in enumerate(ais.values()):
        sel = (a.t >= t0) & (a.t <= t1)
        ax.plot(a.position[sel, 1], a.position[sel, 0], "k.", ms=2, label=label("AIS reports") if j == 0 else None)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)


def _fig_ne_plane(run: PFRun, ais: dict[int, AisTrack], cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 10.2a: north-east plane with the path, the vessel's track, the targets and their tracks; below it,
    the same zoomed on where the traffic comes within NE_ZOOM_RANGE of the vessel, with the hulls at 8 times
    of that stretch (the whole run's 8 times would leave the encounters unreadable on a 3 km track)."""
    x = run.truth.v
    pts = [x[:, [1, 0]]] + [tr.position[:, [1, 0]] for tr in run.targets.values()
                            if ((tr.t >= run.truth.t[0]) & (tr.t <= run.truth.t[-1])).any()]
    p = np.vstack(pts)
    span_e, span_n = max(np.ptp(p[:, 0]), 1.0), max(np.ptp(p[:, 1]), 1.0)
    box = _encounter_box(run)
    if box is not None and (box[0][1] - box[0][0]) * (box[0][3] - box[0][2]) >= 0.5 * span_e * span_n:
        box = None  # the encounters span most of the track: no zoom panel
    width = 12.0
    h_all = float(np.clip(width * span_n / span_e, 2.5, 8.0)) + 1.0
    if box is not None:
        lim, tz0, tz1 = box
        h_zoom = float(np.clip(width * (lim[3] - lim[2]) / (lim[1] - lim[0]), 3.0, 8.0)) + 1.0
        fig, (ax, az) = plt.subplots(2, 1, figsize=(width, h_all + h_zoom), height_ratios=[h_all, h_zoom])
    else:
        fig, ax = plt.subplots(figsize=(width, max(h_all, 6.0)))
    marks = np.linspace(0, x.shape[0] - 1, 8).astype(int)
    _draw_ne(ax, run, ais, marks, legend=True)
    _legend(ax, loc="best", fontsize=8)
    ax.set_title(f"{run.bag.path.name}: north-east plane, hulls at 8 common times (thesis Fig. 10.2a)")
    if box is not None:
        in_zoom = np.flatnonzero((run.truth.t >= tz0) & (run.truth.t <= tz1))
        marks_z = in_zoom[np.linspace(0, in_zoom.size - 1, 8).astype(int)]
        _draw_ne(az, run, ais, marks_z, legend=False)
        az.set_xlim(lim[0], lim[1])
        az.set_ylim(lim[2], lim[3])
        az.set_title(f"where a target comes within {NE_ZOOM_RANGE:.0f} m (t = {tz0:.0f}-{tz1:.0f} s), hulls at 8 "
                     "common times of that stretch", fontsize=10)
        ax.add_patch(plt.Rectangle((lim[0], lim[2]), lim[1] - lim[0], lim[3] - lim[2], fill=False, ls=":",
                                   color="0.3", lw=1.0))
    fig.tight_layout()
    _save(fig, out / "ne_plane.png", cfg.dpi, report)


def _fig_cross_track(run: PFRun, kpis: PFKpis, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 10.2b: cross-track error (10.13) over time."""
    if run.path is None:
        return
    e = run.path.cross_track_errors(run.truth.v[:, :2])
    fig, ax = plt.subplots(figsize=(11, 4))
    ax.plot(run.truth.t, e, color="tab:green", lw=1.0, label="e_cte (true position)")
    if run.estimate.t.size:
        ax.plot(run.estimate.t, run.path.cross_track_errors(run.estimate.v[:, :2]), color="tab:olive", lw=0.8,
                ls=":", label="e_cte (estimate)")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel("cross-track error [m]")
    ax.set_title(f"{run.bag.path.name}: cross-track error (10.13), RMS {kpis.rms_cross_track:.2f} m "
                 "(thesis Fig. 10.2b)")
    _legend(ax, loc="upper right", fontsize=8)
    _finish_axes([ax])
    fig.tight_layout()
    _save(fig, out / "cross_track.png", cfg.dpi, report)


PF_STATE_LABELS = ("x (north) [m]", "y (east) [m]", "ψ [deg]", "u [m/s]", "v [m/s]", "r [deg/s]")


def _fig_ekf_states(run: PFRun, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 10.6: the path-following EKF's states (10.11) against the truth and the pose measurements (red
    crosses), and the filter's sigma (sqrt diag P of estimator/odometry)."""
    if run.estimate.t.size == 0:
        report.notes.append("ekf_states.png not drawn: no estimator/odometry")
        return
    fig, axes = plt.subplots(6, 2, figsize=(13, 14), sharex=True)
    deg = (2, 5)
    for i in range(6):
        k = np.degrees(1.0) if i in deg else 1.0
        ax = axes[i, 0]
        if i < 3 and run.measurement.t.size:
            m = run.measurement.v[:, i]
            m = np.degrees(np.asarray(wrap_angle(m))) if i == 2 else m
            ax.plot(run.measurement.t, m, "x", color="r", ms=2.5, label="measured (sim/pose_measurement)")
        tv = run.truth.v[:, i] if i != 2 else np.asarray(wrap_angle(run.truth.v[:, 2]))
        ev = run.estimate.v[:, i] if i != 2 else np.asarray(wrap_angle(run.estimate.v[:, 2]))
        ax.plot(run.truth.t, k * tv, color="k", lw=1.2, label="true")
        ax.plot(run.estimate.t, k * ev, color="tab:blue", lw=0.9, ls="--", label="EKF estimate")
        ax.set_ylabel(PF_STATE_LABELS[i])
        ax = axes[i, 1]
        if run.estimate_std.t.size:
            ax.semilogy(run.estimate_std.t, k * run.estimate_std.v[:, i], color="tab:blue", lw=1.0,
                        label="EKF σ = √P")
            err = np.abs(run.estimate.v[:, i] - run.truth.at(run.estimate.t)[:, i])
            if i == 2:
                err = np.abs(np.asarray(wrap_angle(err)))
            ax.semilogy(run.estimate.t, np.maximum(k * err, 1e-9), color="0.6", lw=0.5, label="|x̂ − x|")
        ax.set_ylabel("σ " + PF_STATE_LABELS[i])
    _legend(axes[0, 0], fontsize=7, loc="upper right")
    _legend(axes[0, 1], fontsize=7, loc="upper right")
    _finish_axes(list(axes[-1]))
    fig.suptitle(f"{run.bag.path.name}: path-following EKF states and σ (thesis Fig. 10.6)")
    fig.tight_layout()
    if run.estimate_std.t.size:
        keep = run.estimate_std.t > 5.0
        if keep.any():
            report.lines.append("EKF sigma, mean over t > 5 s [x y psi u v r]: " + " ".join(
                f"{v:.4g}" for v in np.mean(run.estimate_std.v[keep], axis=0)))
    _save(fig, out / "ekf_states.png", cfg.dpi, report)


#: Fig. 10.2's styles per constraint form, as its caption names them
FORM_STYLES = {"indicator": ("tab:red", "-", "indicator"), "distance": ("tab:green", "--", "distance"),
               "signed_distance_unit_norm": ("tab:orange", "-.", "signed distance [161]"),
               "signed_distance": ("tab:purple", ":", "signed distance (7.56)")}


def _constraint_form(bag: Bag) -> str:
    params = bag.node_parameters("msv_mpc") or {}
    v = params.get("mpc.constraint_form")
    return str(v).lower() if v is not None else "unknown"


def compare_pf(paths: Sequence[Path], cfg: ReportConfig | None = None) -> Report:
    """Fig. 10.2 as the thesis draws it: the tracks of several PF runs (e.g. the four constraint forms) in one
    north-east plot and their cross-track errors in one plot, each labelled with its form and RMS."""
    cfg = cfg or ReportConfig()
    truth_csv = Path(cfg.truth_csv) if cfg.truth_csv is not None else TRUTH_CSV
    runs = [load_pf_run(p, truth_csv) for p in paths]
    out = cfg.out_dir or Path(paths[0]).with_name("compare_report")
    out.mkdir(parents=True, exist_ok=True)
    report = Report(Family.PF, out)
    fig_ne, ax_ne = plt.subplots(figsize=(9, 9))
    fig_ct, ax_ct = plt.subplots(figsize=(11, 4))
    drawn_path = False
    for p, run in zip(paths, runs, strict=True):
        if run.path is None or run.truth.t.size == 0:
            report.notes.append(f"{Path(p).name}: no guidance/path or ground truth, left out")
            continue
        form = _constraint_form(run.bag)
        color, ls, name = FORM_STYLES.get(form, ("0.3", "-", form))
        e = run.path.cross_track_errors(run.truth.v[:, :2])
        rms = float(np.sqrt(np.mean(e**2)))
        report.lines.append(f"{Path(p).name}: constraint form {form}, RMS cross-track {rms:.2f} m, max |e_cte| "
                            f"{np.max(np.abs(e)):.1f} m")
        if not drawn_path:
            _draw_path(ax_ne, run)
            drawn_path = True
        ax_ne.plot(run.truth.v[:, 1], run.truth.v[:, 0], color=color, ls=ls, lw=1.4, label=f"{name}")
        ax_ct.plot(run.truth.t, e, color=color, ls=ls, lw=1.2, label=f"{name}, RMS {rms:.2f} m")
    ax_ne.set_xlabel("east [m]")
    ax_ne.set_ylabel("north [m]")
    ax_ne.set_aspect("equal", adjustable="datalim")
    ax_ne.set_title("true tracks per constraint form (thesis Fig. 10.2a)")
    _legend(ax_ne, fontsize=8)
    ax_ct.axhline(0.0, color="k", lw=0.6)
    ax_ct.set_ylabel("cross-track error [m]")
    ax_ct.set_title("cross-track error (10.13) per constraint form (thesis Fig. 10.2b)")
    _legend(ax_ct, fontsize=8, loc="upper right")
    _finish_axes([ax_ct])
    for f in (fig_ne, fig_ct):
        f.tight_layout()
    _save(fig_ne, out / "compare_ne_plane.png", cfg.dpi, report)
    _save(fig_ct, out / "compare_cross_track.png", cfg.dpi, report)
    return report


def _fig_theta_rudder(run: PFRun, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 10.3: path parameter theta (left) and rudder angle (right) with its bounds (10.2)."""
    from msv_model.mariner import Mariner

    vessel = Mariner()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.5))
    theta = run.mpc_values("theta")
    if theta.t.size:
        a1.plot(theta.t, theta.v, color="tab:blue", marker=".", ms=3, label="θ at each solve (MPC diagnostics)")
    else:
        a1.text(0.5, 0.5, "no theta in the MPC diagnostics", ha="center", transform=a1.transAxes, color="0.4")
    a1.set_ylabel("path parameter θ [m]")
    _plot(a2, run.rudder_cmd, 0, True, color="tab:blue", lw=1.0, label="δ* commanded")
    _plot(a2, run.rudder_applied, 0, True, color="k", lw=0.8, ls="--", label="δ applied (sim)")
    for b, lab in ((vessel.u_min[0], "bound"), (vessel.u_max[0], None)):
        a2.axhline(np.degrees(b), color="tab:red", ls=":", label=lab)
    a2.set_ylabel("rudder angle δ [deg]")
    for a in (a1, a2):
        _legend(a, loc="best", fontsize=8)
        _finish_axes([a])
    fig.suptitle(f"{run.bag.path.name}: path parameter and rudder (thesis Fig. 10.3)")
    fig.tight_layout()
    _save(fig, out / "theta_rudder.png", cfg.dpi, report)


def culling_views(bag: Bag) -> dict[int, Any]:
    """The MPC's ``controller/culling`` views by their iteration time in ns (empty if the bag has none; a
    malformed message is left out, the snapshot of its iteration is drawn without its culling)."""
    from msv_controller.culling_msg import culling_view_from_markers

    try:
        msgs = bag.msgs("controller/culling")
    except KeyError:
        return {}
    views = {}
    for m in msgs:
        try:
            v = culling_view_from_markers(m)
        except convert.MessageError:
            continue
        views[_ns(v.t)] = v
    return views


def _ns(t: float) -> int:
    """An iteration time as the key of :func:`culling_views` (ns: the stamps' resolution)."""
    return round(t * 1e9)


# what each culling rule is (the diagnostics' culled_<rule> and the outcomes of msv_controller.culling_view)
_RULE_LABEL = {
    "frustum": "view frustum (7.58)",
    "occlusion": "occlusion (7.59)",
    "backface_obstacle": "obstacle backface (7.61a)",
    "backface_vessel": "own-vessel backface (7.61b)",
}


def _default_snapshots(run: PFRun, kpis: PFKpis, views: dict[int, Any]) -> tuple[int, ...]:
    """With culling views: the last iteration before the run's closest approach to a target and the iteration
    with the most obstacle faces before culling (thesis Fig. 10.4 shows an evasion and a crossing); else the
    iterations at 1/3 and 2/3 of the run."""
    n = len(run.predictions)
    faces = np.array([sum(a.shape[0] for a in v.obstacle_faces.values())
                      if (v := views.get(_ns(p.t))) is not None else 0 for p in run.predictions])
    if not faces.any():
        return (n // 3, (2 * n) // 3)
    times = np.array([p.t for p in run.predictions])
    by_target = kpis.min_signed_distance_by_target  # name -> (min signed distance, its time)
    t_min = min(by_target.values())[1] if by_target else times[int(np.argmax(faces))]
    with_faces = np.flatnonzero(faces)
    before = with_faces[times[with_faces] <= t_min]
    first = int(before[-1]) if before.size else int(with_faces[0])
    rest = [int(i) for i in np.argsort(-faces, kind="stable") if i != first and faces[i] > 0]
    return (first, rest[0]) if rest else (first,)


def _draw_segments(ax: Axes, segments: np.ndarray, color: Any, label: str, **kw: Any) -> None:
    """NED segments (n, 2, 2) as one line collection (east, north)."""
    from matplotlib.collections import LineCollection

    if segments.shape[0]:
        ax.add_collection(LineCollection(list(segments[:, :, ::-1]), colors=color, label=label, **kw))


def _draw_culling(ax: Axes, view: Any) -> None:
    """The iteration's culling (``controller/culling``): faces per outcome, p(theta_k), radar range."""
    from msv_controller.culling_view import KEPT, OBSTACLE_COLORS, VESSEL_COLORS

    for name, color in VESSEL_COLORS.items():
        label = "own faces in the NLP" if name == KEPT else f"own faces culled: {_RULE_LABEL[name]}"
        _draw_segments(ax, view.vessel_faces.get(name, np.zeros((0, 2, 2))), color, label, lw=0.6, alpha=0.5)
    for name, color in OBSTACLE_COLORS.items():
        label = "obstacle faces in the NLP" if name == KEPT else f"culled: {_RULE_LABEL[name]}"
        _draw_segments(ax, view.obstacle_faces.get(name, np.zeros((0, 2, 2))), color, label,
                       lw=1.6 if name == KEPT else 1.0, alpha=0.9)
    if view.reference_points.shape[0]:
        ax.plot(view.reference_points[:, 1], view.reference_points[:, 0], "ko", ms=4,
                label="reference path points p(theta_k)")
    if view.radar_range > 0.0:
        a = np.linspace(0.0, 2.0 * np.pi, 361)
        ax.plot(view.radar_center[1] + view.radar_range * np.sin(a), view.radar_center[0]
                + view.radar_range * np.cos(a), color="darkblue", lw=1.0, label="radar range")


def _fig_snapshots(run: PFRun, ais: dict[int, AisTrack], kpis: PFKpis, cfg: ReportConfig, out: Path,
                   report: Report) -> None:
    """Fig. 10.4: MPC iterations with the predicted vessel positions and the targets' predicted positions, and,
    where the bag has ``controller/culling``, the faces the NLP got and those culled per rule, the reference
    path points p(theta_k) and the radar range."""
    from msv_controller.geometry import transform_points
    from msv_model.mariner import Mariner
    from msv_model.obstacles import polygon_world, predict

    hull = np.asarray(Mariner().geometry.footprint, dtype=float)
    n = len(run.predictions)
    if n == 0:
        report.notes.append("mpc_snapshots.png not drawn: no controller/prediction recorded")
        return
    views = culling_views(run.bag)
    if not views:
        report.notes.append("snapshots without culled faces: the bag has no controller/culling")
    idx = [i for i in (cfg.snapshots or _default_snapshots(run, kpis, views)) if 0 <= i < n] or [n - 1]
    fig, axes = plt.subplots(1, len(idx), figsize=(7 * len(idx), 6.5), squeeze=False)
    for ax, i in zip(axes[0], idx, strict=True):
        pr = run.predictions[i]
        _draw_path(ax, run)
        past = run.truth.t <= pr.t
        ax.plot(run.truth.v[past, 1], run.truth.v[past, 0], color="0.5", lw=1.0, label="vessel past track")
        ax.plot(pr.eta[:, 1], pr.eta[:, 0], color="tab:green", ls="none", marker="o", mfc="none", ms=7,
                label="predicted vessel positions")
        own = _closed_ne(transform_points(hull, run.truth.at(np.array([pr.t]))[0, :3]))
        ax.plot(own[:, 0], own[:, 1], color="tab:green", lw=1.2, label="vessel (true hull)")
        horizon = float(pr.times[-1] - pr.t) if pr.times.size else 0.0
        first = True
        for tr in run.targets.values():
            seen = (tr.t <= pr.t) & (tr.t >= pr.t - 2 * horizon)
            later = (tr.t >= pr.t) & (tr.t <= pr.t + horizon)
            if not (seen.any() or later.any()):
                continue
            ax.plot(tr.position[seen, 1], tr.position[seen, 0], color="lightskyblue", lw=1.5,
                    label="targets' past path (true)" if first else None)
            ax.plot(tr.position[later, 1], tr.position[later, 0], color="lightskyblue", lw=1.5, ls="--",
                    label="targets' future path (true)" if first else None)
            poly = _closed_ne(tr.polygon_at(pr.t))
            ax.fill(poly[:, 0], poly[:, 1], color="darkred", alpha=0.7, label="targets (true hull)" if first else None)
            first = False
        first = True
        for a in ais.values():  # what the MPC predicted from: the last AIS report, moved linearly (Sec. 10.2)
            ob = a.latest(pr.t, cfg.obstacle_timeout)
            if ob is None:
                continue
            pos, _ = predict(ob, pr.times)
            ax.plot(pos[:, 1], pos[:, 0], "k.", ms=4, label="targets' predicted positions (AIS)" if first else None)
            now, _ = predict(ob, np.array([pr.t]))
            poly = _closed_ne(polygon_world(now[0], ob.heading, ob.polygon))
            ax.plot(poly[:, 0], poly[:, 1], color="k", lw=0.8, label="targets' predicted hull" if first else None)
            first = False
        view = views.get(_ns(pr.t))
        if view is not None:
            _draw_culling(ax, view)
        span = float(np.ptp(pr.eta[:, :2], axis=0).max()) if pr.eta.shape[0] > 1 else 100.0
        c = pr.eta[:, :2].mean(axis=0)
        half = 0.75 * span + 50.0
        ax.set_xlim(c[1] - half, c[1] + half)
        ax.set_ylim(c[0] - half, c[0] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"MPC iteration {i} (t = {pr.t:.1f} s)")
        _legend(ax, loc="best", fontsize=6)
    fig.suptitle(f"{run.bag.path.name}: MPC snapshots (thesis Fig. 10.4)")
    fig.tight_layout()
    _save(fig, out / "mpc_snapshots.png", cfg.dpi, report)


def _fig_culling(run: PFRun, kpis: PFKpis, cfg: ReportConfig, out: Path, report: Report) -> None:
    """Fig. 10.5: dual variables before and after culling per MPC solve (10.5a), the faces culled per rule
    (10.5b), and the obstacles before and after culling."""
    before, after = run.mpc_values("dual_before"), run.mpc_values("dual_after")
    if before.t.size == 0:
        report.notes.append("culling.png not drawn: no dual_before in the MPC diagnostics")
        return
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(11, 9.5), sharex=True)
    a1.plot(before.t, before.v, color="tab:blue", marker=".", ms=3, label="dual variables before culling")
    a1.plot(after.t, after.v, color="tab:orange", marker=".", ms=3, label="after culling")
    if kpis.solves_with_obstacles:  # the averages over the solves with obstacles (dashed, as in Fig. 10.5a)
        a1.axhline(kpis.dual_before, color="tab:blue", ls="--", lw=1.0, label=f"mean {kpis.dual_before:.1f}")
        a1.axhline(kpis.dual_after, color="tab:orange", ls="--", lw=1.0, label=f"mean {kpis.dual_after:.1f}")
    a1.set_ylabel("dual variables [-]")
    a1.set_title(f"reduction {100 * kpis.culling_reduction:.1f} % over the solves with obstacles (thesis: 63.08 %)")
    from msv_controller.culling_view import OBSTACLE_COLORS, VESSEL_COLORS

    colors = {**OBSTACLE_COLORS, **VESSEL_COLORS}
    drawn = False
    for rule, label in _RULE_LABEL.items():
        s = run.mpc_values(f"culled_{rule}")
        if s.t.size:
            a2.plot(s.t, s.v, color=colors[rule], marker=".", ms=3, label=label)
            drawn = True
    if not drawn:
        report.notes.append("culling.png: no culled_* counts in the MPC diagnostics (faces per rule not drawn)")
    a2.set_ylabel("faces culled [-]")
    ob_b, ob_a = run.mpc_values("obstacles_before"), run.mpc_values("obstacles_after")
    if ob_b.t.size:
        a3.plot(ob_b.t, ob_b.v, color="tab:blue", marker=".", ms=3, label="obstacles before culling")
        a3.plot(ob_a.t, ob_a.v, color="tab:orange", marker=".", ms=3, label="after culling")
    a3.set_ylabel("obstacles [-]")
    a3.set_xlabel("t [s] (one point per MPC diagnostics message)")
    for a in (a1, a2, a3):
        _legend(a, loc="best", fontsize=8)
        a.grid(True, alpha=0.3)
    fig.suptitle(f"{run.bag.path.name}: culling (thesis Fig. 10.5)")
    fig.tight_layout()
    _save(fig, out / "culling.png", cfg.dpi, report)


def pf_report(path: str | Path, cfg: ReportConfig | None = None) -> Report:
    """Draw the PF figures of Sec. 10.2 of a bag and compute its KPIs (:mod:`msv_tools.pf_analysis`).

    Figures: ``ne_plane.png`` (Fig. 10.2a), ``cross_track.png`` (10.2b), ``theta_rudder.png`` (10.3),
    ``mpc_snapshots.png`` (10.4), ``culling.png`` (10.5), ``ekf_states.png`` (10.6).
    """
    cfg = cfg or ReportConfig()
    path = Path(path)
    truth_csv = Path(cfg.truth_csv) if cfg.truth_csv is not None else TRUTH_CSV
    if not truth_csv.is_file():
        raise ReportError(f"traffic truth CSV {truth_csv} not found (--truth)")
    run = load_pf_run(path, truth_csv)
    try:
        kpis = compute_pf_kpis(run)
    except ValueError as e:
        raise ReportError(str(e)) from e
    out = cfg.out_dir or path.with_name(f"{path.stem}_report")
    out.mkdir(parents=True, exist_ok=True)
    report = Report(Family.PF, out)
    _begin(report, run.bag)
    report.lines.extend(kpis.lines())
    ais = ais_tracks(run.bag)
    _fig_ne_plane(run, ais, cfg, out, report)
    _fig_cross_track(run, kpis, cfg, out, report)
    _fig_theta_rudder(run, cfg, out, report)
    _fig_snapshots(run, ais, kpis, cfg, out, report)
    _fig_culling(run, kpis, cfg, out, report)
    _fig_ekf_states(run, cfg, out, report)
    report.notes.append(f"targets' true tracks from {truth_csv.name}")
    return report


# --------------------------------------------------------------------------------------------- main


def make_report(path: str | Path, cfg: ReportConfig | None = None, family: Family | None = None) -> Report:
    """Detect the family of a bag (unless given) and draw its report."""
    path = Path(path)
    if family is None:
        try:
            bag = read_bag(path)
        except (BagError, OSError) as e:
            raise ReportError(f"{path}: cannot read the bag: {e}") from e
        family = detect_family(bag)
    return dp_report(path, cfg) if family is Family.DP else pf_report(path, cfg)


def _campaign_main(opts: argparse.Namespace) -> int:
    from msv_tools.campaign_report import CampaignReportError, campaign_report

    try:
        rep = campaign_report(opts.campaign, opts.out, dpi=opts.dpi)
    except (CampaignReportError, OSError) as e:
        print(f"msv-report: {e}", file=sys.stderr)
        return EXIT_BAD_BAG
    print(f"{opts.campaign}: campaign of {len(rep.rows)} runs, report in {rep.out_dir}")
    for f in rep.files:
        print(f"  wrote {f.name}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="msv-report", description=__doc__.split("\n", 1)[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path, nargs="?", help="a bag (directory or .mcap) recorded by msv-launch / msv-record")
    ap.add_argument("--campaign", type=Path, default=None, metavar="DIR",
                    help="instead of a bag: the results directory of msv-campaign (KPI box plots per grid cell, "
                         "bootstrap intervals of the means, worst seeds; figures and campaign_report.md in -o, "
                         "default DIR/report)")
    ap.add_argument("--compare", type=Path, nargs="+", default=None, metavar="BAG",
                    help="PF: further bags drawn with BAG in one north-east and one cross-track plot (Fig. 10.2), "
                         "labelled by their recorded constraint form")
    ap.add_argument("-o", "--out", type=Path, default=None, help="figure directory (default: <bag stem>_report/)")
    ap.add_argument("--family", choices=[f.value for f in Family], default=None,
                    help="skip the detection (dp / pf)")
    ap.add_argument("--no-smooth", action="store_true", help="do not re-run the filter for the RTS smoother")
    ap.add_argument("--dpi", type=int, default=ReportConfig.dpi)
    ap.add_argument("--pose-std", type=float, nargs=3, default=None, metavar=("X", "Y", "PSI"),
                    help="true pose noise std [m m rad] (default: the bag's scenario, else Tab. 9.2)")
    ap.add_argument("--wind-std", type=float, nargs=2, default=None, metavar=("V", "GAMMA"),
                    help="true wind-sensor noise std [m/s rad] (default: the bag's scenario, else Tab. 9.3)")
    ap.add_argument("--snapshots", type=int, nargs="+", default=None, metavar="I",
                    help="PF: MPC iterations drawn as snapshots (default: the last before the closest approach "
                         "and the one with the most obstacle faces; without controller/culling at 1/3 and 2/3)")
    ap.add_argument("--truth", type=Path, default=None, metavar="CSV",
                    help="PF: truth CSV of the traffic (default: the pf_kiel traffic's)")
    opts = ap.parse_args(argv)
    if opts.campaign is not None:
        return _campaign_main(opts)
    if opts.bag is None:
        ap.error("a bag is needed (or --campaign DIR)")
    cfg = ReportConfig(out_dir=opts.out, smooth=not opts.no_smooth, dpi=opts.dpi,
                       pose_std_true=tuple(opts.pose_std) if opts.pose_std else None,
                       wind_std_true=tuple(opts.wind_std) if opts.wind_std else None,
                       snapshots=tuple(opts.snapshots) if opts.snapshots else None, truth_csv=opts.truth)
    if not opts.bag.exists():
        print(f"msv-report: {opts.bag}: no such file or directory", file=sys.stderr)
        return EXIT_BAD_BAG
    for extra in opts.compare or []:
        if not extra.exists():
            print(f"msv-report: {extra}: no such file or directory", file=sys.stderr)
            return EXIT_BAD_BAG
    try:
        if opts.compare:
            report = compare_pf([opts.bag, *opts.compare], cfg)
        else:
            report = make_report(opts.bag, cfg, Family(opts.family) if opts.family else None)
    except ReportError as e:
        print(f"msv-report: {e}", file=sys.stderr)
        return EXIT_BAD_BAG
    except (BagError, OSError) as e:
        print(f"msv-report: {opts.bag}: cannot read the bag: {e}", file=sys.stderr)
        return EXIT_BAD_BAG
    for w in report.warnings:
        print(f"msv-report: warning: {w}", file=sys.stderr)
    print(f"{opts.bag.name}: {report.family.value.upper()} run, figures in {report.out_dir}")
    for line in report.lines:
        print(f"  {line}")
    for f in report.figures:
        print(f"  wrote {f.name}")
    for n in report.notes:
        print(f"  note: {n}")
    return EXIT_OK


__all__ = ["Family", "Report", "ReportConfig", "ReportError", "compare_pf", "detect_family", "dp_report", "main",
           "make_report", "ais_tracks", "pf_report"]


if __name__ == "__main__":
    sys.exit(main())
