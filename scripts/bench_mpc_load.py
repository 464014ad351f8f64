#!/usr/bin/env python3
"""Load benchmark of the NMPC's obstacle handling: 1000 valid AIS targets at once.

The situations of ``bench_mpc.reference_run`` (the ``pf_kiel`` path among its synthetic traffic) are re-solved,
in order, by the shipped controller with extra valid targets (seeded): ``wide``, spread over a 20 km square about
the vessel (most beyond the 1500 m radar range), and ``near``, all in the ring 600-1500 m about the vessel (every
one a candidate). The MPC's cap is its obstacle slots: of the targets within ``radar_range`` the ``k_max`` closest
get a slot (an MMSI keeps its slot), the others are left out, so the NLP and the culling never grow with the
number of targets; only the slot assignment (a pass over all of them and a sort of those in range) does.

Figures per row: obstacle preparation + culling + dual guess (the ``cull_time`` of each step, slot assignment
included), the NLP solve, the whole step (wall time of ``PathFollowingNMPC.step``), per iteration the lowest of
the replays; statuses; how many targets reached a slot. Writes section ``mpc_load`` of docs/BENCHMARKS.md.

Usage: ``.venv/bin/python scripts/bench_mpc_load.py [--duration 60] [--targets 1000] [--repeats 2] [--no-write]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mpc

from msv_ais_bridge.obstacles import Obstacle
from msv_controller.nmpc import USABLE, NMPCConfig, PathFollowingNMPC
from msv_tools.benchmarks import emit_section, machine_line

HULL = np.array([[40.0, 0.0], [30.0, 7.0], [-40.0, 7.0], [-40.0, -7.0], [30.0, -7.0]])  # an 80 m x 14 m ship, FRD


class Fleet:
    """``n`` valid AIS targets (finite pose, speed 0-8 m/s, convex footprint), the same MMSIs in every situation.

    ``wide``: spread over a 20 km square about the vessel's first position, sailing straight on at their speed;
    ``near``: at fixed offsets 600-1500 m from the vessel wherever it is (every one inside the radar range)."""

    def __init__(self, rng: np.random.Generator, n: int, layout: str, centre: np.ndarray, t0: float) -> None:
        self.layout, self.t0 = layout, t0
        if layout == "wide":
            self.pos = centre + rng.uniform(-10000.0, 10000.0, size=(n, 2))
        else:
            r = rng.uniform(600.0, 1500.0, n)
            a = rng.uniform(0.0, 2 * np.pi, n)
            self.pos = np.column_stack([r * np.cos(a), r * np.sin(a)])
        self.heading = rng.uniform(-np.pi, np.pi, n)
        self.sog = rng.uniform(0.0, 8.0, n)
        self.vel = self.sog[:, None] * np.column_stack([np.cos(self.heading), np.sin(self.heading)])

    def at(self, t: float, vessel: np.ndarray) -> list[Obstacle]:
        pos = self.pos + self.vel * (t - self.t0) if self.layout == "wide" else vessel + self.pos
        return [Obstacle(mmsi=900_000_000 + i, t_report=t, position=pos[i], heading=float(self.heading[i]),
                         sog=float(self.sog[i]), course=float(self.heading[i]), polygon=HULL)
                for i in range(pos.shape[0])]


def replay(situations: list, extra: list[list[Obstacle]] | None) -> dict[str, np.ndarray]:
    path, _ = bench_mpc.pf_kiel_path()
    mpc = PathFollowingNMPC(NMPCConfig())
    mpc.set_path(path)
    mpc.prebuild()
    n = len(situations)
    out = {k: np.zeros(n) for k in ("step", "cull", "solve", "usable", "slots", "given")}
    for i, (t, x, obs) in enumerate(situations):
        targets = list(obs) + (extra[i] if extra is not None else [])
        t0 = time.perf_counter()
        r = mpc.step(t, x, targets)
        out["step"][i] = time.perf_counter() - t0
        out["cull"][i], out["solve"][i] = r.cull_time, r.solve_time
        out["usable"][i] = r.status in USABLE
        out["slots"][i] = r.n_obstacles_before
        out["given"][i] = len(targets)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated time of the situations (s)")
    ap.add_argument("--targets", type=int, default=1000, help="extra valid AIS targets per situation")
    ap.add_argument("--repeats", type=int, default=2, help="replays per row; per iteration the lowest time is kept")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write docs/BENCHMARKS.md")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    situations, _ = bench_mpc.reference_run(args.duration)
    rng = np.random.default_rng(18)
    layouts = {"recorded traffic only": None}
    t_first, x_first = situations[0][0], situations[0][1]
    for lay in ("wide", "near"):
        fleet = Fleet(rng, args.targets, lay, x_first[0:2], t_first)
        layouts[f"+{args.targets} targets, {lay}"] = [fleet.at(t, x[0:2]) for t, x, _ in situations]
    runs: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in layouts}
    for _ in range(args.repeats):  # interleaved, so a change of the host's speed hits every row alike
        for name, extra in layouts.items():
            runs[name].append(replay(situations, extra))
    md = ["## NMPC under AIS load (scripts/bench_mpc_load.py)", "",
          f"{machine_line()} · load average {load:.2f} at the start (a shared 2-core host: compare the rows, "
          "measured interleaved in one run)", "",
          f"{len(situations)} MPC iterations of a {args.duration:.0f} s `pf_kiel` closed loop (bench_mpc's reference "
          f"run), re-solved in order by the shipped controller with {args.targets} extra valid AIS targets per "
          "iteration (seeded): *wide* over a 20 km square about the vessel, *near* all 600-1500 m from it (inside "
          "the 1500 m radar range). The cap is the NLP's `k_max = 4` obstacle slots: the closest targets in range "
          "get them, the rest are left out (`mpc.k_max`, `mpc.radar_range`). *preparation*: slot assignment, "
          "predicted polygons, culling and dual guess; *step*: the whole `PathFollowingNMPC.step`. Times in ms, per "
          f"iteration the lowest of {args.repeats} replays.", "",
          "| targets | given (median) | in slots (max) | preparation median | preparation p95 | preparation max | "
          "solve median | step median | step p95 | step max | usable plans |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, rs in runs.items():
        r = {k: np.min(np.stack([x[k] for x in rs]), axis=0) for k in ("step", "cull", "solve")}
        first = rs[0]
        md.append(f"| {name} | {np.median(first['given']):.0f} | {first['slots'].max():.0f} | "
                  f"{1e3 * np.median(r['cull']):.2f} | {1e3 * np.percentile(r['cull'], 95):.2f} | "
                  f"{1e3 * r['cull'].max():.2f} | {1e3 * np.median(r['solve']):.1f} | "
                  f"{1e3 * np.median(r['step']):.1f} | "
                  f"{1e3 * np.percentile(r['step'], 95):.1f} | {1e3 * r['step'].max():.1f} | "
                  f"{int(min(x['usable'].sum() for x in rs))} of {len(situations)} |")
    emit_section("mpc_load", md, write=not args.no_write)


if __name__ == "__main__":
    main()
