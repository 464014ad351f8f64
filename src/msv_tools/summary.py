"""Run summaries printed by ``msv-launch`` at the end of a run.

``summarize(bag_path, scenario_cfg)`` is the generic fallback: messages per topic with their rates, and
the real-time factor. A scenario may name another function in ``scenario: summary: module:function``
(same signature), e.g. one adding the DP KPIs of Ch. 9.2; it can call :func:`topic_table` and
:func:`real_time_factor` for the generic part.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from msv_tools.bag import Bag, read_bag


def topic_rates(bag: Bag) -> dict[str, tuple[int, float]]:
    """Topic -> (count, rate [Hz]) in simulated time: over the header stamps where the type has them
    (publish_time differs from log_time), else over the receive times mapped to simulated time through the
    recorded ``/clock`` (a lockstep run is faster than real time: a 1 Hz topic without a header, e.g. the AIS
    ``MarkerArray``, would otherwise show RTF Hz). Without a ``/clock`` the receive times are used as they are."""
    clock = bag.raw.get("/clock", [])
    c_log = np.array([r.log_time for r in clock], dtype=float)  # receive time -> simulated time, both in ns
    c_sim = np.array([r.publish_time for r in clock], dtype=float)
    out = {}
    for name in sorted(bag.topics):
        raws = bag.raw[name]
        n = len(raws)
        if n < 2:
            out[name] = (n, 0.0)
            continue
        stamped = any(r.publish_time != r.log_time for r in raws)
        times = np.array([r.publish_time if stamped else r.log_time for r in raws], dtype=np.int64)
        if not stamped and c_log.size >= 2:
            times = np.interp(times.astype(float), c_log, c_sim)
        span = (times.max() - times.min()) * 1e-9
        out[name] = (n, (n - 1) / span if span > 0 else float("inf"))
    return out


def real_time_factor(bag: Bag) -> float | None:
    """Simulated time / wall time over the recorded ``/clock`` (None without a clock)."""
    raws = bag.raw.get("/clock", [])
    if len(raws) < 2:
        return None
    sim = (raws[-1].publish_time - raws[0].publish_time) * 1e-9
    wall = (raws[-1].log_time - raws[0].log_time) * 1e-9
    return sim / wall if wall > 0 else None


def sim_time_span(bag: Bag) -> tuple[float, float] | None:
    """First and last simulated time of the recorded ``/clock`` [s]."""
    raws = bag.raw.get("/clock", [])
    if not raws:
        return None
    return raws[0].publish_time * 1e-9, raws[-1].publish_time * 1e-9


def topic_table(bag: Bag) -> str:
    """Plain-text table of counts and rates."""
    lines = [f"  {'topic':<42} {'count':>7} {'rate Hz':>9}"]
    for name, (n, rate) in topic_rates(bag).items():  # '-': no time span (one message, or all at one stamp)
        lines.append(f"  {name:<42} {n:>7} {rate:>9.2f}" if np.isfinite(rate) else f"  {name:<42} {n:>7} {'-':>9}")
    return "\n".join(lines)


def summarize(bag_path: str | Path, scenario_cfg: Mapping[str, Any]) -> str:
    """Generic run summary: topics with counts and rates, simulated time span, real-time factor."""
    return _bag_summary(read_bag(bag_path), scenario_cfg)


def _bag_summary(bag: Bag, scenario_cfg: Mapping[str, Any]) -> str:
    """:func:`summarize` of a bag already read (the DP and PF summaries read it once for both parts)."""
    from msv_tools.recover import truncation_note

    name = scenario_cfg.get("name", "?")
    note = truncation_note(bag)
    lines = [f"scenario {name}: {sum(i.count for i in bag.topics.values())} messages on "
             f"{len(bag.topics)} topics" + (f" (TRUNCATED BAG: {note})" if note else "")]
    span = sim_time_span(bag)
    if span is not None:
        lines.append(f"  simulated time {span[0]:.2f} .. {span[1]:.2f} s")
    rtf = real_time_factor(bag)
    if rtf is not None:
        lines.append(f"  real-time factor {rtf:.2f} (sim time / wall time over /clock)")
    lines.append(topic_table(bag))
    return "\n".join(lines)


def summarize_dp(bag_path: str | Path, scenario_cfg: Mapping[str, Any]) -> str:
    """DP runs (``scenario: summary: msv_tools.summary:summarize_dp``): the KPIs of Sec. 9.2 (final pose error,
    convergence times, estimation error, actuator use, real-time factor; :func:`msv_tools.report.dp_run_kpis`,
    the same figures ``msv-report`` prints) above the generic summary."""
    from msv_tools.dp_analysis import load_dp_run
    from msv_tools.report import dp_run_kpis

    run = load_dp_run(bag_path)
    kpis, _ = dp_run_kpis(run)
    return "\n".join([*_banner(run.bag), *kpis.lines(), _bag_summary(run.bag, scenario_cfg)])


def summarize_pf(bag_path: str | Path, scenario_cfg: Mapping[str, Any]) -> str:
    """PF runs (``scenario: summary: msv_tools.summary:summarize_pf``): the KPIs of Sec. 10.2 (RMS cross-track
    error, clearance to the targets, theta, rudder use, culling; :func:`msv_tools.pf_analysis.compute_kpis`)
    above the generic summary."""
    from msv_tools.pf_analysis import compute_kpis, load_pf_run

    run = load_pf_run(bag_path)
    return "\n".join([*_banner(run.bag), *compute_kpis(run).lines(), _bag_summary(run.bag, scenario_cfg)])


def _banner(bag: Bag) -> list[str]:
    """The first line of a KPI printout of a bag that ends early (none for a complete bag)."""
    from msv_tools.recover import truncation_note

    note = truncation_note(bag)
    return [f"TRUNCATED BAG: {note}; the KPIs below cover only the recorded part"] if note else []


__all__ = ["real_time_factor", "sim_time_span", "summarize", "summarize_dp", "summarize_pf", "topic_rates",
           "topic_table"]
