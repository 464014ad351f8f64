#!/usr/bin/env python3
"""Throughput of msv-campaign's engine: the same runs (``dp_lumped`` in process, seeds 1..N, short duration)
as a plain serial loop in this process, on an embedded Dask LocalCluster with 1 and 2 single-thread worker
processes, and on a ``concurrent.futures.ProcessPoolExecutor`` of 2 processes (a plain
pool without a scheduler), measured in one run, in rounds of alternating order.

Prints, and writes section ``campaign`` of docs/BENCHMARKS.md: runs per minute per engine, the efficiency of 2
workers against 1, the engine's per-run overhead against the serial loop, the cluster's start-up time (not
counted in the throughput: every engine's workers have imported the runners before the clock starts).

Usage: ``.venv/bin/python scripts/bench_campaign.py [--runs 6] [--duration 5] [--rounds 2] [--no-write]``.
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


def _dask(client: Any, specs: list[core.RunSpec], tmp: str) -> tuple[float, list[dict[str, Any]]]:
    c = core.load_campaign({"name": specs[0].campaign, "scenario": "dp_lumped",
                            "seeds": [s.seed for s in specs], "duration": specs[0].duration})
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
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    core.import_runners()
    walls: dict[str, list[float]] = {k: [] for k in ("serial", "dask 1 worker", "dask 2 workers", "pool 2")}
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
        k2.run(core.import_runners)
        for rnd in range(a.rounds):
            order = list(walls) if rnd % 2 == 0 else list(reversed(walls))
            for name in order:
                sp = _specs(a.runs, a.duration, f"{rnd}-{name}")  # fresh keys: nothing cached anywhere
                if name == "serial":
                    w, rows = _serial(sp)
                elif name == "pool 2":
                    w, rows = _pool(pool, sp)
                else:
                    w, rows = _dask(k1 if name.startswith("dask 1") else k2, sp, f"{tmp}/{rnd}-{name[5]}")
                walls[name].append(w)
                busy[name].append(sum(r["wall_time"] for r in rows))
                loads.append(os.getloadavg()[0])
                finals = [(r["status"], r["final_x"], r["final_y"]) for r in rows]
                if not reference:
                    reference = [dict(zip(("status", "x", "y"), f, strict=True)) for f in finals]
                mismatches += sum(f != (ref["status"], ref["x"], ref["y"]) for f, ref in
                                  zip(finals, reference, strict=True))
                print(f"round {rnd + 1} {name}: {a.runs} runs in {w:.1f} s", flush=True)
    pool.shutdown()
    c1.close()
    c2.close()
    rate = {k: a.runs / statistics.median(v) * 60 for k, v in walls.items()}
    serial_per_run = statistics.median(walls["serial"]) / a.runs
    over1 = statistics.median(walls["dask 1 worker"]) / a.runs - serial_per_run
    # the engine's own share: elapsed minus the time the worker spent in runs (independent of the host's speed)
    engine1 = statistics.median([(w - b) / a.runs for w, b in zip(walls["dask 1 worker"], busy["dask 1 worker"],
                                                                   strict=True)])
    run1 = statistics.median(busy["dask 1 worker"]) / a.runs
    lines = [
        "## Campaign engine throughput (msv-campaign on Dask)", "",
        f"{a.runs} in-process `dp_lumped` runs of {a.duration:g} s simulated (seeds 1..{a.runs}), per engine, "
        f"{a.rounds} rounds in alternating order, medians; `scripts/bench_campaign.py`. {machine_line()}. "
        "The host is a shared 2-core machine with other work running: ratios within this run are what the "
        "figures say, absolute rates are not the machine's.", "",
        f"Load average (1 min) after each measurement: {min(loads):.1f} to {max(loads):.1f} on 2 cores.", "",
        "| engine | runs / min | wall per round (s) | runs in parallel (sum of run times / wall) | "
        "start-up (s, not counted) |", "|---|---|---|---|---|",
    ]
    for k, v in walls.items():
        par = statistics.median([b / w for b, w in zip(busy[k], v, strict=True)])
        lines.append(f"| {k} | {rate[k]:.1f} | {' / '.join(f'{x:.1f}' for x in v)} | {par:.2f} | "
                     f"{startup.get(k, 0.0):.1f} |")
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
        f"- Every engine gave the same final states for the same seeds: {mismatches} mismatches.",
    ]
    emit_section("campaign", lines, write=not a.no_write)
    return 0 if mismatches == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
