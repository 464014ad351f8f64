"""The report of a campaign's results directory (``msv-report --campaign DIR``): per scenario and grid cell the
distribution of each KPI over the seeds (box plots), the mean with its bootstrap confidence interval
(``scipy.stats.bootstrap``, percentile method, seeded), the worst seeds with the command that repeats each
run alone, and a Markdown summary (``campaign_report.md``) beside the figures.

The rows are those ``msv-campaign`` wrote (``results.parquet``, else the journal ``runs.jsonl``); only ``ok``
runs with a finite value count for a KPI (``n`` says how many).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, never a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from msv_tools import campaign_core as core

SUMMARY = "campaign_report.md"
BOOTSTRAP_RESAMPLES = 9999
BOOTSTRAP_SEED = 0  # every interval is drawn with a generator of this seed: the same rows give the same report
WORST = 3  # worst seeds listed per cell and KPI
#: KPIs drawn per family (those present in the rows)
REPORT_KPIS = {"dp": ("final_position_error", "position_convergence_time", "heading_convergence_time",
                      "rms_est_x", "rms_est_y", "nees_pose_mean", "nis_mean"),
               "pf": ("rms_cross_track", "min_signed_distance", "max_abs_cross_track", "fallbacks",
                      "solve_time_p95_ms")}


class CampaignReportError(ValueError):
    """A directory without campaign results."""


@dataclass
class KpiCell:
    """One KPI over the ok runs of one grid cell (finite values only)."""

    scenario: str
    cell: str
    kpi: str
    seeds: list[int]
    values: np.ndarray
    mean: float
    ci_low: float  # bootstrap confidence interval of the mean (nan for n < 2)
    ci_high: float
    worst: list[dict[str, Any]]  # the WORST worst rows, worst first


@dataclass
class CampaignReport:
    out_dir: Path
    rows: list[dict[str, Any]]
    cells: list[KpiCell] = field(default_factory=list)
    figures: dict[str, Figure] = field(default_factory=dict)  # file name -> figure (kept open for readers)
    files: list[Path] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)  # the Markdown summary


def read_rows(directory: str | Path) -> list[dict[str, Any]]:
    """The rows of a campaign directory: ``results.parquet``, else the journal (last row per key)."""
    from msv_tools import campaign as campaigns

    d = Path(directory)
    if (d / f"{campaigns.RESULTS}.parquet").exists():
        return campaigns.read_results(d)
    rows = list({r["key"]: r for r in campaigns.read_journal(d)}.values())
    if not rows:
        raise CampaignReportError(f"{d}: no campaign results (results.parquet or {campaigns.JOURNAL})")
    return rows


def bootstrap_ci(values: np.ndarray, confidence: float = core.CONFIDENCE,
                 seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (``scipy.stats.bootstrap``, ``BOOTSTRAP_RESAMPLES``, a generator
    seeded with ``seed``); nan for fewer than 2 values."""
    from scipy import stats

    a = np.asarray(values, dtype=float)
    if a.size < 2:
        return math.nan, math.nan
    if np.all(a == a[0]):  # no spread: the interval is the value (scipy refuses a degenerate distribution)
        return float(a[0]), float(a[0])
    res = stats.bootstrap((a,), np.mean, confidence_level=confidence, n_resamples=BOOTSTRAP_RESAMPLES,
                          method="percentile", random_state=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def kpi_cells(rows: Sequence[Mapping[str, Any]], kpis: Sequence[str] | None = None) -> list[KpiCell]:
    """Per (scenario, cell) in the rows' order and KPI: the values, mean, bootstrap CI and worst seeds."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("status") == "ok":
            groups.setdefault((str(r["scenario"]), str(r["cell"])), []).append(r)
    out: list[KpiCell] = []
    for (sc, cell), rs in groups.items():
        fam = str(rs[0].get("family") or "dp")
        names = list(kpis) if kpis else [k for k in REPORT_KPIS.get(fam, ()) if any(k in r for r in rs)]
        for kpi in names:
            ok = [r for r in rs if r.get(kpi) is not None and np.isfinite(float(r[kpi]))]
            vals = np.array([float(r[kpi]) for r in ok])
            lower_worse = kpi in core.LOWER_IS_WORSE
            worst = sorted(ok, key=lambda r: float(r[kpi]), reverse=not lower_worse)[:WORST]
            lo, hi = bootstrap_ci(vals)
            out.append(KpiCell(sc, cell, kpi, [int(r["seed"]) for r in ok], vals,
                               float(np.mean(vals)) if vals.size else math.nan, lo, hi, [dict(r) for r in worst]))
    return out


def _fmt(v: float) -> str:
    return f"{v:.4g}" if np.isfinite(v) else ("nan" if math.isnan(v) else str(v))


def _figure(scenario: str, cells: Sequence[KpiCell]) -> Figure:
    """One axis per KPI: a box plot of each cell's values, the mean (diamond) and its bootstrap CI (error bar)."""
    kpis = list(dict.fromkeys(c.kpi for c in cells))
    labels = list(dict.fromkeys(c.cell for c in cells))
    fig, axes = plt.subplots(len(kpis), 1, figsize=(max(6.0, 1.6 * len(labels) + 2), 2.9 * len(kpis)),
                             squeeze=False)
    for ax, kpi in zip(axes[:, 0], kpis, strict=True):
        cs = {c.cell: c for c in cells if c.kpi == kpi}
        pos = [i + 1 for i, lab in enumerate(labels) if lab in cs and cs[lab].values.size]
        data = [cs[labels[p - 1]].values for p in pos]
        if data:
            ax.boxplot(data, positions=pos, widths=0.5)
            means = [cs[labels[p - 1]] for p in pos]
            m = np.array([c.mean for c in means])
            lo = np.array([c.ci_low for c in means])
            hi = np.array([c.ci_high for c in means])
            err = np.vstack([m - lo, hi - m])
            eb = ax.errorbar(pos, m, yerr=np.where(np.isfinite(err), err, 0.0), fmt="D", color="C3", capsize=4,
                             label=f"mean, {100 * core.CONFIDENCE:.0f} % bootstrap CI")
            eb.lines[0].set_gid("mean")
            ax.legend(fontsize=7, loc="best")
        else:
            ax.text(0.5, 0.5, "no finite value in any run (e.g. never converged)", transform=ax.transAxes,
                    ha="center", va="center", fontsize=8)
        ax.set_xticks(range(1, len(labels) + 1), [textwrap.fill(lab, 26) for lab in labels], fontsize=7)
        ax.set_xlim(0.4, len(labels) + 0.6)
        ax.set_title(kpi, fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(f"{scenario}: KPIs over seeds per grid cell", fontsize=10)
    fig.tight_layout()
    return fig


def figure_name(scenario: str) -> str:
    return "campaign_" + "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in scenario) + ".png"


def campaign_report(directory: str | Path, out_dir: str | Path | None = None, kpis: Sequence[str] | None = None,
                    dpi: int = 110) -> CampaignReport:
    """Figures (one per scenario) and the Markdown summary of a campaign directory, written to ``out_dir``
    (default ``DIR/report``)."""
    d = Path(directory)
    rows = read_rows(d)
    out = Path(out_dir) if out_dir is not None else d / "report"
    out.mkdir(parents=True, exist_ok=True)
    rep = CampaignReport(out_dir=out, rows=rows, cells=kpi_cells(rows, kpis))
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    name = str(rows[0].get("campaign", d.name)) if rows else d.name
    lines = [f"# Campaign {name}", "", f"{len(rows)} runs: {len(ok)} ok, {len(failed)} failed "
             f"(versions {', '.join(sorted({str(r.get('version')) for r in rows}))}). Means with their "
             f"{100 * core.CONFIDENCE:.0f} % bootstrap interval (scipy.stats.bootstrap, percentile, "
             f"{BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}) over the ok runs with a finite value (n).", ""]
    for sc in dict.fromkeys(c.scenario for c in rep.cells):
        cs = [c for c in rep.cells if c.scenario == sc]
        fname = figure_name(sc)
        fig = _figure(sc, cs)
        path = out / fname
        fig.savefig(path, dpi=dpi)
        rep.figures[fname] = fig
        rep.files.append(path)
        lines += [f"## {sc}", "", f"![{sc}]({fname})", "",
                  f"| cell | KPI | n | mean | {100 * core.CONFIDENCE:.0f} % bootstrap CI | median | min | max | "
                  "worst seeds |", "|---|---|---|---|---|---|---|---|---|"]
        for c in cs:
            n = c.values.size
            ci = f"[{_fmt(c.ci_low)}, {_fmt(c.ci_high)}]" if n >= 2 else "n < 2"
            med, lo, hi = (float(np.median(c.values)), float(c.values.min()), float(c.values.max())) if n \
                else (math.nan,) * 3
            worst = ", ".join(f"{r['seed']} ({_fmt(float(r[c.kpi]))})" for r in c.worst) or "-"
            lines.append(f"| {c.cell} | {c.kpi} | {n} | {_fmt(c.mean)} | {ci} | {_fmt(med)} | {_fmt(lo)} | "
                         f"{_fmt(hi)} | {worst} |")
        lines += ["", "Worst seeds, each repeated alone by its command:", ""]
        for c in cs:
            for r in c.worst:
                lines.append(f"- [{c.cell}] {c.kpi} = {_fmt(float(r[c.kpi]))} (seed {r['seed']}): "
                             f"`{core.repeat_command(r)}`")
        lines.append("")
    if failed:
        lines += ["## Failed runs", ""]
        lines += [f"- {r['scenario']} [{r['cell']}] seed {r['seed']}: {r.get('error', '')} "
                  f"(`{core.repeat_command(r)}`)" for r in failed]
    rep.lines = lines
    md = out / SUMMARY
    md.write_text("\n".join(lines).rstrip("\n") + "\n")
    rep.files.append(md)
    return rep
