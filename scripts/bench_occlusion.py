#!/usr/bin/env python3
"""What occlusion culling (7.59) with the occluder measure (7.60) does in the ``pf_kiel`` situations.

Tab. 10.2 sets the occluder threshold Omega_min = 15. With ``a_k`` the chord length (Sec. 7.5.2), (7.60) is
``a_k cos / d``, about the angle in rad under which the occluder's chord is seen, so it exceeds 15 only when the
vessel practically touches a long, slender obstacle: on a rectangle L x B it peaks at 2 L / B, next to the middle
of a long side. This script measures, on the 163 situations of ``scripts/bench_mpc.py``'s reference closed loop:

1. the largest (7.60) each ``pf_kiel`` target can reach from any point 0.5 m or more outside its hull;
2. the (7.60) values of every (predicted state, stage, obstacle) pair the occlusion rule evaluates (it evaluates
   all of them with Omega_min = 0: every obstacle is then an occluder candidate);
3. a sweep of Omega_min (default controller: signed distance (7.56), culling on, slot-sized NLPs): faces culled
   per rule, dual variables left, and what the culling and the NLP cost, against occlusion switched off.

Faces are attributed to the first rule that culls them (frustum, occlusion, obstacle backface), so occlusion's
own gain is the duals it removes beyond the other rules: the row's duals against the row without occlusion.
Writes section ``occlusion`` of docs/BENCHMARKS.md.

Usage: ``.venv/bin/python scripts/bench_occlusion.py [--duration 400] [--repeats 2] [--no-write]``
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mpc

from msv_ais_bridge.traffic import DATA_DIR, truth_tracks
from msv_controller import culling
from msv_controller.geometry import ConvexPolygon
from msv_controller.nmpc import NMPCConfig, PathFollowingNMPC
from msv_tools.benchmarks import emit_section, machine_line

THRESHOLDS = (15.0, 4.0, 2.0, 1.0, 0.5, 0.25)
CLEARANCE = 0.5  # m, apexes this far outside a hull for the reachable maximum of (7.60)


def reachable_max(polygon: np.ndarray, clearance: float = CLEARANCE, per_edge: int = 200) -> float:
    """Largest (7.60) of the convex polygon (n, 2) seen from points ``clearance`` outside its faces (a dense
    sample along every face, shifted along the face's outward normal)."""
    poly = ConvexPolygon.from_vertices(np.asarray(polygon, dtype=float))
    v = poly.vertices
    best = 0.0
    for a, b, n in zip(v, np.roll(v, -1, axis=0), poly.A, strict=True):  # face a -> b, unit outward normal n
        for s in np.linspace(0.0, 1.0, per_edge):
            best = max(best, culling.solid_angle(v, a + s * (b - a) + clearance * n)[0])
    return best


def evaluated_measures(situations: list) -> tuple[np.ndarray, list[float]]:
    """(7.60) of every pair the occlusion rule evaluates with Omega_min = 0, and the largest per situation."""
    values: list[float] = []
    original = culling.solid_angle

    def recording(vertices: np.ndarray, apex: np.ndarray) -> tuple[float, np.ndarray | None]:
        omega, chord = original(vertices, apex)
        values.append(omega)
        return omega, chord

    path, _ = bench_mpc.pf_kiel_path()
    mpc = PathFollowingNMPC(replace(NMPCConfig(), solid_angle_min=0.0))
    mpc.set_path(path)
    per_situation = []
    culling.solid_angle = recording  # the module-level name _occlusion calls
    try:
        for t, x, obs in situations:
            n0 = len(values)
            mpc.step(t, x, obs)
            per_situation.append(max(values[n0:], default=0.0))
    finally:
        culling.solid_angle = original
    return np.asarray(values), per_situation


def sweep_row(situations: list, **cfg_kw: Any) -> dict[str, float]:
    """Replay the situations in order with the default controller and the given culling settings
    (``bench_mpc.replay``); the row's totals over the iterations (duals: over those with obstacles)."""
    default = NMPCConfig()
    a = {k: np.asarray(v) for k, v in bench_mpc.replay(default.constraint_form, default.culling, situations,
                                                        **cfg_kw).items()}
    with_obs = a["present"] > 0
    out = {rule: float(a[f"culled_{rule}"].sum()) for rule in culling.FACE_RULES}
    out.update(dual_before=float(a["dual_before"][with_obs].sum()), dual_after=float(a["dual_after"][with_obs].sum()),
               with_obstacles=float(with_obs.sum()), cull=float(a["cull"].sum()), solve=float(a["solve"].sum()),
               iterations=float(a["iters"].sum()), fallbacks=float(a["fallback"].sum()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=400.0, help="simulated time of the situations (s)")
    ap.add_argument("--repeats", type=int, default=2, help="interleaved replays per row; the lowest times are kept")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write docs/BENCHMARKS.md")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    situations, figs = bench_mpc.reference_run(args.duration)
    print(f"reference closed loop: {len(situations)} MPC iterations, RMS {figs['rms_cte_m']:.2f} m", flush=True)

    tracks = truth_tracks(DATA_DIR / "pf_kiel_traffic_truth.csv")
    reach = {tr.name or str(tr.mmsi): reachable_max(tr.polygon) for tr in tracks.values()}
    values, per_sit = evaluated_measures(situations)
    pct = np.percentile(values, [50, 90, 99]) if values.size else np.zeros(3)

    variants: dict[str, dict[str, object]] = {"off": dict(cull_occlusion=False)}
    variants.update({f"{om:g}": dict(solid_angle_min=om) for om in THRESHOLDS})
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, kw in variants.items():
            runs[name].append(sweep_row(situations, **kw))
            print(f"  {name}: {runs[name][-1]}", flush=True)
    best = {}
    for name, rs in runs.items():  # counts are the same in every replay; times: the lowest of the replays
        best[name] = dict(rs[0], cull=min(r["cull"] for r in rs), solve=min(r["solve"] for r in rs))
    off = best["off"]

    md = [
        "## Occlusion culling and its threshold (scripts/bench_occlusion.py)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start",
        "",
        f"Situations: the {len(situations)} MPC iterations of `scripts/bench_mpc.py`'s reference closed loop "
        f"(`pf_kiel` path and traffic, {args.duration:.0f} s). (7.60) with `a_k` the chord length is "
        "`a_k cos / d`, about the angle under which the occluder's chord is seen (rad), and on a rectangle L x B "
        "it peaks at 2 L / B next to the middle of a long side; Tab. 10.2's Omega_min = 15 is above that for every "
        "target here:",
        "",
        f"| target | largest (7.60) from {CLEARANCE} m outside its hull |",
        "|---|---|",
    ]
    md += [f"| {name} | {om:.2f} |" for name, om in sorted(reach.items(), key=lambda kv: -kv[1])]
    md += [
        "",
        f"(7.60) of the {values.size} (predicted state, stage, obstacle) pairs the occlusion rule evaluated over "
        f"the situations (Omega_min = 0, so every obstacle is a candidate): median {pct[0]:.2f}, 90 % "
        f"{pct[1]:.2f}, 99 % {pct[2]:.2f}, largest {values.max() if values.size else 0.0:.2f}; situations whose "
        "largest exceeds 0.5 / 1 / 2 / 15: "
        + " / ".join(str(sum(v > th for v in per_sit)) for th in (0.5, 1.0, 2.0, 15.0)) + ".",
        "",
        "Sweep of Omega_min (default controller, culling on). Faces culled per rule over all iterations "
        "(attributed to the first rule that culls them); duals: total over the iterations with obstacles; "
        "*gain*: duals removed beyond the row without occlusion; times: total over the iterations, lowest of "
        f"{args.repeats} interleaved replays. The other rules' counts move a little between rows too: the "
        "shifted previous plan is one of the states the culling samples, and the plans differ slightly.",
        "",
        "| Omega_min | frustum | occlusion | obstacle backface | vessel backface | duals before -> after | reduction "
        "| gain | culling total [ms] | NLP total [ms] | IPOPT iterations | fallbacks |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in best.items():
        label = "occlusion off" if name == "off" else name
        red = 100.0 * (1.0 - r["dual_after"] / r["dual_before"]) if r["dual_before"] else 0.0
        md.append(f"| {label} | {int(r['frustum'])} | {int(r['occlusion'])} | {int(r['backface_obstacle'])} | "
                  f"{int(r['backface_vessel'])} | {int(r['dual_before'])} -> {int(r['dual_after'])} | {red:.2f} % | "
                  f"{int(off['dual_after'] - r['dual_after'])} | {1e3 * r['cull']:.0f} | {1e3 * r['solve']:.0f} | "
                  f"{int(r['iterations'])} | {int(r['fallbacks'])} |")
    gains = {name: off["dual_after"] - r["dual_after"] for name, r in best.items() if name != "off"}
    top = max(gains, key=lambda k: gains[k])
    low = best[f"{THRESHOLDS[-1]:g}"]
    taken = (off["backface_obstacle"] - low["backface_obstacle"]) / low["occlusion"] if low["occlusion"] else 0.0
    md += [
        "",
        f"Reading: with Omega_min = 15 occlusion culls {int(best['15']['occlusion'])} faces here. Lower thresholds "
        f"make it fire, but about {100.0 * taken:.0f} % of the faces it takes at Omega_min = {THRESHOLDS[-1]:g} would "
        "have been culled by the obstacle-backface rule anyway "
        f"(the largest gain, at Omega_min = {top}, is {int(gains[top])} duals of {int(off['dual_after'])}, "
        f"{100.0 * gains[top] / off['dual_before']:.2f} % of those before culling), while the culling's cost "
        f"grows from {1e3 * best['15']['cull']:.0f} to {1e3 * low['cull']:.0f} ms. The targets of this "
        "canal scene pass along the path, beside rather than behind one another as seen from the vessel, so an "
        "occluder hides little that the frustum and backface rules do not already remove.",
    ]
    emit_section("occlusion", md, write=not args.no_write)


if __name__ == "__main__":
    main()
