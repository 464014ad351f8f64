#!/usr/bin/env python3
"""How the ``pf_kiel`` closed loop varies with the random wind and measurement noise: one in-process run
(``msv_tools.inprocess_pf``: the same cores as the node graph, no ROS) per seed, per parameter variant.

Prints, and writes section ``pf_seeds`` of docs/BENCHMARKS.md: per variant and seed the RMS cross-track error
(10.13)-(10.14) and the minimum true signed distance to the traffic, and per variant mean / median / max RMS
and the number of seeds with a collision (true hulls overlapping). A single seed of a chaotic closed loop
(a 161 m ship among moving traffic) says little; this is the figure to compare controller settings by.

Usage: ``.venv/bin/python scripts/bench_pf_seeds.py [--seeds 1-16] [--duration 400] [--jobs 2]
[--variant NAME [NODE:]PARAM=VALUE ...] [--no-write]``. The default variants are the scenario as shipped and
the alternatives of docs/MPC.md. ~15 s per run and core (16 seeds x 5 variants: ~10 min on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from msv_tools.benchmarks import emit_section, machine_line
from msv_tools.inprocess_pf import parse_overrides, run_pf_inprocess, scenario_with

DEFAULT_VARIANTS: dict[str, list[str]] = {  # the variants of docs/MPC.md's table
    "shipped: tangent tail 45 s, signed distance (7.56)": [],
    "the same, indicator form (7.17)": ["mpc.constraint_form=indicator"],
    "extrapolated tail 90 s, no terminal collision stages": ["mpc.terminal_cost=extrapolated",
                                                              "mpc.terminal_lookahead=90"],
    "extrapolated tail 90 s + 2 terminal collision stages over 60 s (default until 2026-12-15)": [
        "mpc.terminal_cost=extrapolated", "mpc.terminal_lookahead=90", "mpc.terminal_collision_stages=2",
        "mpc.terminal_obstacle_extrapolation=true"],
    "lyapunov tail, tau 180 s": ["mpc.terminal_cost=lyapunov", "mpc.terminal_tau=180"],
}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _one(args: tuple[str, str, list[str], int, float | None]) -> dict[str, Any]:
    scenario, name, sets, seed, duration = args
    r = run_pf_inprocess(scenario_with(scenario, seed, parse_overrides(sets)), duration)
    d, t_d, who = r.closest
    return {"variant": name, "seed": seed, "rms": r.rms_cross_track, "min_sd": d, "t_sd": t_d, "who": who,
            "fallbacks": sum(s.startswith("fallback") for s in r.statuses), "wall": r.wall_time}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="pf_kiel")
    ap.add_argument("--seeds", default="1-16", help="e.g. 1-16 or 1,3,5-8")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "PARAM=VALUE"),
                    help="a named variant with its overrides (repeatable); replaces the default variants")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    variants = {v[0]: v[1:] for v in a.variant} if a.variant else DEFAULT_VARIANTS
    seeds = _seeds(a.seeds)
    jobs = [(a.scenario, name, sets, s, a.duration) for name, sets in variants.items() for s in seeds]
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        rows = list(ex.map(_one, jobs))
    span = f"{a.duration:g} s" if a.duration else "the full run"
    lines = [f"{a.scenario}, {span}, seeds {a.seeds} (simulator seed s, estimator s + 1000), "
             f"in process (`scripts/bench_pf_seeds.py`); {machine_line()}", "",
             "| variant | RMS cross-track mean / median / max (m) | seeds with a collision | "
             "min true signed distance (m), worst seed |",
             "|---|---|---|---|"]
    detail = ["", "Per seed (RMS m / min signed distance m):", ""]
    for name, sets in variants.items():
        rs = [r for r in rows if r["variant"] == name]
        rms = [r["rms"] for r in rs]
        worst = min(rs, key=lambda r: r["min_sd"])
        n_col = sum(r["min_sd"] < 0.0 for r in rs)
        lines.append(f"| {name} | {statistics.mean(rms):.1f} / {statistics.median(rms):.1f} / {max(rms):.1f} | "
                     f"{n_col} of {len(rs)} | {worst['min_sd']:.1f} (seed {worst['seed']}, {worst['who']}, "
                     f"t = {worst['t_sd']:.0f} s) |")
        detail.append(f"- {name} (`{' '.join(sets) or 'no overrides'}`): "
                      + ", ".join(f"{r['seed']}: {r['rms']:.1f} / {r['min_sd']:.1f}" for r in rs))
    text = "\n".join(["## PF closed loop over seeds (in process)", ""] + lines + detail) + "\n"
    emit_section("pf_seeds", text, write=not a.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
