#!/usr/bin/env python3
"""How the ``pf_kiel`` closed loop varies with the random wind and measurement noise: one in-process run
(``msv_tools.inprocess_pf``: the same cores as the node graph, no ROS) per seed, per parameter variant, run as
a campaign (``msv_tools.campaign``: the runs on Dask workers, rows and statistics of ``msv_tools.campaign_core``).

Prints, and writes section ``pf_seeds`` of docs/BENCHMARKS.md: per variant and seed the RMS cross-track error
(10.13)-(10.14) and the minimum true signed distance to the traffic, and per variant mean / median / max RMS
and the number of seeds with a collision (true hulls overlapping). A single seed of a chaotic closed loop
(a 161 m ship among moving traffic) says little; this is the figure to compare controller settings by.

Usage: ``.venv/bin/python scripts/bench_pf_seeds.py [--seeds 1-16] [--duration 400] [--jobs 2]
[--variant NAME [NODE:]PARAM=VALUE ...] [--scheduler tcp://HOST:8786] [--out DIR] [--no-write]``. The default
variants are those of ``config/campaigns/pf_seeds.yaml`` (the scenario as shipped and the alternatives of
docs/MPC.md); ``msv-campaign config/campaigns/pf_seeds.yaml`` runs the same runs. ~15 s per run and core
(16 seeds x 5 variants: ~10 min on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from msv_tools import campaign as campaigns
from msv_tools import campaign_core as core
from msv_tools.benchmarks import emit_section, machine_line

CAMPAIGN = Path(__file__).resolve().parents[1] / "config" / "campaigns" / "pf_seeds.yaml"


def campaign_sets(items: list[str]) -> list[str]:
    """``[NODE:]PARAM=VALUE`` (node default msv_mpc, as ``msv_tools.inprocess_pf.parse_overrides``) ->
    the campaign's ``NODE.PARAM=VALUE``."""
    out = []
    for item in items:
        if "=" not in item:
            raise SystemExit(f"bench_pf_seeds: override {item!r} is not [NODE:]PARAM=VALUE")
        name, value = item.split("=", 1)
        node, _, param = name.rpartition(":")
        out.append(f"{node or 'msv_mpc'}.{param}={value}")
    return out


def build_campaign(a: argparse.Namespace) -> core.Campaign:
    doc: dict[str, Any] = {k: v for k, v in core.load_campaign(CAMPAIGN).__dict__.items()
                           if k in ("name", "variants")}
    if a.variant:
        doc["variants"] = {v[0]: campaign_sets(v[1:]) for v in a.variant}
    doc.update(scenario=a.scenario, runner="inprocess", seeds=a.seeds)
    if a.duration is not None:
        doc["duration"] = a.duration
    return core.load_campaign(doc)


def table(c: core.Campaign, rows: list[dict[str, Any]], seeds_text: str) -> str:
    """The section: per variant the RMS mean / median / max, collisions and the worst closest pass, and the
    figures of every seed."""
    span = f"{c.duration:g} s" if c.duration else "the full run"
    lines = [f"{c.scenarios[0]}, {span}, seeds {seeds_text} (simulator seed s, estimator s + 1000), "
             f"in process (`scripts/bench_pf_seeds.py`, a campaign on Dask); {machine_line()}", "",
             "| variant | RMS cross-track mean / median / max (m) | seeds with a collision | "
             "min true signed distance (m), worst seed |",
             "|---|---|---|---|"]
    detail = ["", "Per seed (RMS m / min signed distance m):", ""]
    stats = {(s.cell, s.kpi): s for s in core.cell_stats(rows, ["rms_cross_track", "min_signed_distance"])}
    for name, sets in c.variants.items():
        rs = [r for r in rows if r["cell"] == name and r["status"] == "ok"]
        failed = [r for r in rows if r["cell"] == name and r["status"] != "ok"]
        note = f" ({len(failed)} failed)" if failed else ""
        if not rs:
            lines.append(f"| {name} | no run finished{note} | - | - |")
            continue
        rms, sd = stats[(name, "rms_cross_track")], stats[(name, "min_signed_distance")]
        worst = next(r for r in rs if r["seed"] == sd.worst_seed)
        n_col = sum(r["min_signed_distance"] < 0.0 for r in rs)
        lines.append(f"| {name} | {rms.mean:.1f} / {statistics.median(r['rms_cross_track'] for r in rs):.1f} / "
                     f"{rms.max:.1f} | {n_col} of {len(rs)}{note} | {sd.min:.1f} (seed {sd.worst_seed}, "
                     f"{worst['closest_target']}, t = {worst['closest_t']:.0f} s) |")
        detail.append(f"- {name} (`{' '.join(sets) or 'no overrides'}`): "
                      + ", ".join(f"{r['seed']}: {r['rms_cross_track']:.1f} / {r['min_signed_distance']:.1f}"
                                  for r in rs))
        detail += [f"  - seed {r['seed']} failed: {r['error']} (alone: `{core.repeat_command(r)}`)" for r in failed]
    return "\n".join(["## PF closed loop over seeds (in process)", ""] + lines + detail) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--scenario", default="pf_kiel")
    ap.add_argument("--seeds", default="1-16", help="e.g. 1-16 or 1,3,5-8")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the embedded Dask cluster")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler instead (see msv-campaign)")
    ap.add_argument("--out", metavar="DIR", help="the campaign's results directory (default: a new temporary one)")
    ap.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "PARAM=VALUE"),
                    help="a named variant with its overrides (repeatable); replaces the default variants")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    try:
        c = build_campaign(a)
        core.expand(c, "")  # every override checked before a cluster starts
    except core.CampaignError as e:
        for line in str(e).splitlines():
            print(f"bench_pf_seeds: {line}", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="pf_seeds-"))
    from distributed import Client

    cluster = None if a.scheduler else campaigns.local_cluster(a.jobs)
    try:
        with Client(a.scheduler or cluster, timeout="20s") as client:
            campaigns._require_resource(client)
            res = campaigns.run_campaign(c, out, client, resume=bool(a.out))
    finally:
        if cluster is not None:
            cluster.close()
    print(f"bench_pf_seeds: rows in {out}", file=sys.stderr)
    emit_section("pf_seeds", table(c, res.rows, a.seeds), write=not a.no_write)
    return 0 if all(r["status"] == "ok" for r in res.rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
