#!/usr/bin/env python3
"""Throughput of msv-campaign's engine: the same runs (``dp_lumped`` in process, seeds 1..N, short duration)
as a plain serial loop in this process, on an embedded Dask LocalCluster with 1 and 2 single-thread worker
processes, and on a ``concurrent.futures.ProcessPoolExecutor`` of 2 processes (a plain
pool without a scheduler), measured in one run, in rounds of alternating order; and, in the same rounds, the
first ``--graph-runs`` of those runs with the ``graph`` runner (the node graph through the launcher, one bag per
run, each on its own leased ROS_DOMAIN_ID) on the 2-worker cluster.

Prints, and writes section ``campaign`` of docs/BENCHMARKS.md: runs per minute per engine, the efficiency of 2
workers against 1, the engine's per-run overhead against the serial loop, the cluster's start-up time (not
counted in the throughput: every engine's workers have imported the runners before the clock starts), the graph
runner's throughput beside the in-process runner's and how far its final states are from the in-process ones.

Usage: ``.venv/bin/python scripts/bench_campaign.py [--runs 6] [--duration 5] [--rounds 2] [--graph-runs 2]
[--domain-ids 40-79] [--no-write]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from msv_tools import campaign as camp
from msv_tools import campaign_core as core
from msv_tools.benchmarks import emit_section, machine_line


def _specs(n: int, duration: float, tag: str) -> list[core.RunSpec]:
    c = core.load_campaign({"name": f"bench-{tag}", "scenario": "dp_lumped", "seeds": list(range(1, n + 1)),
                            "duration": duration})
    return core.expand(c, "bench")


def _serial(specs: list[core.RunSpec]) -> tuple[float, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    rows = [core.execute_run(s) for s in specs]
    return time.perf_counter() - t0, rows


def _dask(client: Any, specs: list[core.RunSpec], tmp: str, runner: str = "inprocess",
          domain_ids: str | None = None) -> tuple[float, list[dict[str, Any]]]:
    doc: dict[str, Any] = {"name": specs[0].campaign, "scenario": "dp_lumped", "seeds": [s.seed for s in specs],
                           "duration": specs[0].duration, "runner": runner}
    if domain_ids:
        doc["domain_ids"] = domain_ids
    c = core.load_campaign(doc)
    t0 = time.perf_counter()
    res = camp.run_campaign(c, tmp, client, version="bench", git_revision="", progress=False)
    return time.perf_counter() - t0, res.rows


def _pool(pool: ProcessPoolExecutor, specs: list[core.RunSpec]) -> tuple[float, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    rows = list(pool.map(core.execute_run, specs))
    return time.perf_counter() - t0, rows


def main() -> int:
    import tempfile

    from distributed import Client

    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--graph-runs", type=int, default=2, help="runs per round with the graph runner (0: none)")
    ap.add_argument("--domain-ids", default=None, help="the graph runs' ROS_DOMAIN_IDs (default: the campaigns')")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    core.import_runners("graph")
    engines = ["serial", "dask 1 worker", "dask 2 workers", "pool 2"] + (["graph, dask 2 workers"]
                                                                        if a.graph_runs > 0 else [])
    walls: dict[str, list[float]] = {k: [] for k in engines}
    n_runs = {k: a.graph_runs if k.startswith("graph") else a.runs for k in engines}
    busy: dict[str, list[float]] = {k: [] for k in walls}  # sum of the runs' own wall times per round
    loads: list[float] = []
    startup: dict[str, float] = {}
    reference: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    c1 = camp.local_cluster(1)
    startup["dask 1 worker"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    c2 = camp.local_cluster(2)
    startup["dask 2 workers"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pool = ProcessPoolExecutor(max_workers=2, initializer=core.import_runners)
    list(pool.map(time.sleep, [1.0, 1.0]))  # both processes started and imported
    startup["pool 2"] = time.perf_counter() - t0
    mismatches = 0
    with Client(c1) as k1, Client(c2) as k2, tempfile.TemporaryDirectory() as tmp:
        k1.run(core.import_runners)
        k2.run(core.import_runners, "graph")
        graph_diff: list[float] = []  # |final position, graph - in process| per graph run
        for rnd in range(a.rounds):
            order = list(walls) if rnd % 2 == 0 else list(reversed(walls))
            for name in order:
                sp = _specs(n_runs[name], a.duration, f"{rnd}-{name}")  # fresh keys: nothing cached anywhere
                if name.startswith("graph"):
                    w, rows = _dask(k2, sp, f"{tmp}/{rnd}-graph", "graph", a.domain_ids)
                elif name == "serial":
                    w, rows = _serial(sp)
                elif name == "pool 2":
                    w, rows = _pool(pool, sp)
                else:
                    w, rows = _dask(k1 if name.startswith("dask 1") else k2, sp, f"{tmp}/{rnd}-{name[5]}")
                walls[name].append(w)
                busy[name].append(sum(r["wall_time"] for r in rows))
                loads.append(os.getloadavg()[0])
                bad = [r["error"] for r in rows if r["status"] != "ok"]
                if bad:
                    raise SystemExit(f"bench_campaign: {name}: {len(bad)} runs failed: {bad[0]}")
                finals = [(r["status"], r["final_x"], r["final_y"]) for r in rows]
                if not reference:
                    reference = [dict(zip(("status", "x", "y"), f, strict=True)) for f in finals]
                if name.startswith("graph"):  # its own transport, not bit for bit: how far from the in-process runs
                    graph_diff += [float(((f[1] - ref["x"]) ** 2 + (f[2] - ref["y"]) ** 2) ** 0.5)
                                   for f, ref in zip(finals, reference, strict=False)]
                else:
                    mismatches += sum(f != (ref["status"], ref["x"], ref["y"]) for f, ref in
                                      zip(finals, reference, strict=True))
                print(f"round {rnd + 1} {name}: {n_runs[name]} runs in {w:.1f} s", flush=True)
    pool.shutdown()
    c1.close()
    c2.close()
    rate = {k: n_runs[k] / statistics.median(v) * 60 for k, v in walls.items()}
    serial_per_run = statistics.median(walls["serial"]) / a.runs
    over1 = statistics.median(walls["dask 1 worker"]) / a.runs - serial_per_run
    # the engine's own share: elapsed minus the time the worker spent in runs (independent of the host's speed)
    engine1 = statistics.median([(w - b) / a.runs for w, b in zip(walls["dask 1 worker"], busy["dask 1 worker"],
                                                                   strict=True)])
    run1 = statistics.median(busy["dask 1 worker"]) / a.runs
    lines = [
        "## Campaign engine throughput (msv-campaign on Dask)", "",
        f"{a.runs} in-process `dp_lumped` runs of {a.duration:g} s simulated (seeds 1..{a.runs}), per engine, "
        + (f"and the first {a.graph_runs} of them with the graph runner on the 2-worker cluster, "
           if a.graph_runs > 0 else "")
        + f"{a.rounds} rounds in alternating order, medians; `scripts/bench_campaign.py`. {machine_line()}. "
        "The host is a shared 2-core machine with other work running: the figures are from one run, the ratios "
        "within it are what they say, absolute rates are not the machine's.", "",
        f"Load average (1 min) after each measurement: {min(loads):.1f} to {max(loads):.1f} on "
        f"{os.cpu_count()} cores."
        + (" Above the core count the workers share the cores with other work: the 2-worker speed-up is bounded "
           "by what is left of them, not by the engine." if max(loads) > (os.cpu_count() or 1) else ""), "",
        "| engine | runs / min | wall per round (s) | runs in parallel (sum of run times / wall) | "
        "start-up (s, not counted) |", "|---|---|---|---|---|",
    ]
    for k, v in walls.items():
        par = statistics.median([b / w for b, w in zip(busy[k], v, strict=True)])
        start = f"{startup[k]:.1f}" if k in startup else ("-" if k.startswith("graph") else "0.0")
        lines.append(f"| {k} | {rate[k]:.1f} | {' / '.join(f'{x:.1f}' for x in v)} | {par:.2f} | {start} |")
    lines += [
        "",
        f"- 2 Dask workers against 1: speed-up {rate['dask 2 workers'] / rate['dask 1 worker']:.2f}, "
        f"efficiency {rate['dask 2 workers'] / rate['dask 1 worker'] / 2 * 100:.0f} %.",
        f"- Dask (1 worker) against the serial loop: {over1 * 1e3:+.0f} ms per run "
        f"({over1 / serial_per_run * 100:+.1f} % of a {serial_per_run:.2f} s run).",
        f"- The engine's own time per run with 1 worker (wall minus the run's time in the worker): "
        f"{engine1 * 1e3:.0f} ms ({engine1 / run1 * 100:.1f} % of a {run1:.2f} s run).",
        f"- Dask 2 workers against a plain 2-process pool: "
        f"{rate['dask 2 workers'] / rate['pool 2']:.2f} x the pool's throughput.",
        f"- Every in-process engine gave the same final states for the same seeds: {mismatches} mismatches.",
    ]
    if a.graph_runs > 0:
        g = "graph, dask 2 workers"
        per_run = statistics.median(busy[g]) / a.graph_runs
        lines += [
            f"- The graph runner (node processes, DDS, recorder; one bag per run) on the same 2 workers: "
            f"{rate[g]:.1f} runs / min, {rate['dask 2 workers'] / rate[g]:.1f} x fewer than in process; a run of "
            f"{a.duration:g} s simulated takes {per_run:.1f} s in its worker (start of the nodes, discovery and the "
            f"settle wait, the run, stopping, the bag's KPIs) against "
            f"{statistics.median(busy['dask 2 workers']) / a.runs:.2f} s in process. Its final positions are "
            f"{max(graph_diff):.1g} m or less from the in-process runs' of the same seeds.",
        ]
    emit_section("campaign", lines, write=not a.no_write)
    return 0 if mismatches == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
