"""msv-report --campaign DIR on a tiny campaign (two 6 s dp_lumped runs, executed here without Dask and
written by msv-campaign's table writer): the figure's boxes, means and error bars are the rows' values, their
mean and scipy's seeded bootstrap interval; the Markdown summary lists the worst seed with the command that
repeats it."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

from msv_tools import campaign as camp
from msv_tools import campaign_core as core
from msv_tools import campaign_report as cr
from msv_tools import report

DOC = {"name": "tiny", "scenario": "dp_lumped", "runner": "inprocess", "seeds": [1, 2], "duration": 6.0}


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tiny")
    rows = [core.execute_run(s) for s in core.expand(core.load_campaign(DOC), "test")]
    assert [r["status"] for r in rows] == ["ok", "ok"], [r["error"] for r in rows]
    camp.write_tables(rows, d)
    return d


def test_campaign_report_figure_and_summary(campaign_dir: Path, tmp_path: Path, capsys: Any) -> None:
    assert report.main(["--campaign", str(campaign_dir), "-o", str(tmp_path)]) == 0
    assert "campaign of 2 runs" in capsys.readouterr().out
    rows = camp.read_results(campaign_dir)
    rep = cr.campaign_report(campaign_dir, tmp_path / "again")
    fig = rep.figures[cr.figure_name("dp_lumped")]
    assert (tmp_path / cr.figure_name("dp_lumped")).exists() and (tmp_path / cr.SUMMARY).exists()
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == list(cr.REPORT_KPIS["dp"]), titles
    drawn = 0
    for ax in fig.axes:
        kpi = ax.get_title()
        vals = np.array([r[kpi] for r in rows], dtype=float)
        if not np.isfinite(vals).any():  # e.g. a convergence time in a 6 s run: said, not drawn
            assert [t.get_text() for t in ax.texts] == ["no finite value in any run (e.g. never converged)"]
            assert not ax.lines
            continue
        drawn += 1
        # the box's median line, the mean marker and the error bar's ends
        medians = [ln for ln in ax.lines if ln.get_xydata().shape == (2, 2) and np.allclose(
            ln.get_ydata(), np.median(vals)) and ln.get_xdata()[0] != ln.get_xdata()[1]]
        assert medians, kpi
        (mean_line,) = [ln for ln in ax.lines if ln.get_gid() == "mean"]
        assert mean_line.get_ydata()[0] == pytest.approx(vals.mean(), rel=1e-12)
        lo, hi = stats.bootstrap((vals,), np.mean, confidence_level=0.95, n_resamples=cr.BOOTSTRAP_RESAMPLES,
                                 method="percentile",
                                 random_state=np.random.default_rng(cr.BOOTSTRAP_SEED)).confidence_interval
        (bar,) = [c for c in ax.collections if c.get_segments()]
        (seg,) = bar.get_segments()
        assert sorted(seg[:, 1]) == [pytest.approx(lo, rel=1e-12), pytest.approx(hi, rel=1e-12)], kpi
        assert lo <= vals.mean() <= hi
    assert drawn >= 5  # final error, RMS x / y, NEES, NIS
    md = (tmp_path / cr.SUMMARY).read_text()
    assert "2 runs: 2 ok, 0 failed" in md
    worst = max(rows, key=lambda r: r["final_position_error"])
    line = next(ln for ln in md.splitlines() if ln.startswith("- [-] final_position_error = "))
    assert f"(seed {worst['seed']})" in line
    cmd = line.split("`")[1]
    assert shlex.split(cmd) == ["python", "-m", "msv_tools.campaign", "--one", "dp_lumped", "--seed",
                                str(worst["seed"]), "--duration", "6"]
    table_row = next(ln for ln in md.splitlines() if ln.startswith("| - | final_position_error |"))
    assert f"| 2 | {vals_fmt(np.mean([r['final_position_error'] for r in rows]))} |" in table_row


def vals_fmt(v: float) -> str:
    return f"{v:.4g}"


def test_a_directory_without_results_is_a_clear_error(tmp_path: Path, capsys: Any) -> None:
    assert report.main(["--campaign", str(tmp_path)]) == report.EXIT_BAD_BAG
    err = capsys.readouterr().err
    assert "no campaign results" in err and str(tmp_path) in err
