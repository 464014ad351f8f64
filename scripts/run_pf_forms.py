#!/usr/bin/env python3
"""Run the full ``pf_kiel`` scenario (Tab. 10.2, 400 s) once per collision-avoidance constraint form (Tab. 7.1).

Each run is the real node graph started by the launcher (``msv_tools.launch.launch_scenario``) in lockstep, with
``msv_mpc``'s ``mpc.constraint_form`` overridden; the bag is evaluated with ``msv_tools.pf_analysis``. Prints and
writes section ``pf_forms`` of docs/BENCHMARKS.md: RMS cross-track error (10.13)-(10.14) per form next to the
thesis's Fig. 10.2b values (14.46, 15.47, 17.78, 14.13 m; the text of Sec. 10.2 gives 18.04 m for the last),
minimum true signed distance to the traffic, MPC statuses and the culling reduction (Tab. 10.3).

Usage: ``.venv/bin/python scripts/run_pf_forms.py [--forms INDICATOR DISTANCE ...] [--duration 400]
[--domain-id 75] [--bag-dir bags] [--no-write] [--reuse]``. Each 400 s run takes ~2-3 min of wall time on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from msv_controller.collision import ConstraintForm
from msv_tools.benchmarks import emit_section, machine_line
from msv_tools.launch import REPO, Mode, launch_scenario
from msv_tools.pf_analysis import PFKpis, compute_kpis, load_pf_run

THESIS_RMS = {  # Fig. 10.2b
    ConstraintForm.INDICATOR: 14.46,
    ConstraintForm.DISTANCE: 15.47,
    ConstraintForm.SIGNED_DISTANCE_UNIT_NORM: 17.78,
    ConstraintForm.SIGNED_DISTANCE: 14.13,
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--forms", nargs="*", default=[f.name for f in ConstraintForm],
                    choices=[f.name for f in ConstraintForm])
    ap.add_argument("--scenario", default="pf_kiel")
    ap.add_argument("--duration", type=float, default=None, help="simulated s (default: the scenario's 400 s)")
    ap.add_argument("--domain-id", type=int, default=75)
    ap.add_argument("--bag-dir", type=Path, default=REPO / "bags")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write docs/BENCHMARKS.md")
    ap.add_argument("--reuse", action="store_true", help="evaluate existing bags of an earlier run, launch the rest")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows: list[tuple[ConstraintForm, PFKpis | None, float, str]] = []
    for name in args.forms:
        form = ConstraintForm[name]
        bag = args.bag_dir / f"{args.scenario}-{name.lower()}.mcap"
        t0 = time.perf_counter()
        if args.reuse and bag.exists():
            k = compute_kpis(load_pf_run(bag))
            print(f"{name} (reused bag {bag}):\n  " + "\n  ".join(k.lines()))
            rows.append((form, k, float("nan"), ""))
            continue
        res = launch_scenario(args.scenario, {"msv_mpc": {"mpc.constraint_form": name}}, mode=Mode.LOCKSTEP,
                              domain_id=args.domain_id, bag_path=bag, duration=args.duration, quiet=True,
                              timeout=3600.0)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            print(f"{name}: run failed ({res.reason}, died {res.died}), logs in {res.log_dir}")
            rows.append((form, None, wall, str(res.reason.value)))
            continue
        k = compute_kpis(load_pf_run(bag))
        print(f"{name} ({wall:.0f} s wall, bag {bag}):\n  " + "\n  ".join(k.lines()))
        rows.append((form, k, wall, ""))
    md = [
        "## Path following pf_kiel per constraint form (scripts/run_pf_forms.py)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start",
        "",
        f"Scenario `{args.scenario}` (Tab. 10.2{'' if args.duration is None else f', {args.duration:.0f} s'}) "
        "launched as the node graph in lockstep (Mariner sim with random wind and pose noise, EKF, AIS bridge "
        "replaying the generated traffic, NMPC with culling), one run per form of Tab. 7.1 (full body), "
        "evaluated with `msv_tools.pf_analysis`: RMS cross-track error (10.13) of the true position; minimum "
        "signed distance between the true own hull and the true target hulls (truth CSV); culling = "
        "1 - mean duals after / before over solves with obstacles (Tab. 10.3: 63.08 %). Thesis RMS: Fig. 10.2b "
        "(the text of Sec. 10.2 gives 18.04 m for (7.56)). The traffic is synthetic (docs/AIS.md), not the "
        "thesis's Kiel Canal AIS, so the numbers compare the forms, not the thesis's run.",
        "",
        "| form | RMS cross-track (m) | thesis (m) | max abs cross-track (m) | min signed distance (m) | closest "
        "target | collision | theta increasing | MPC statuses | culling reduction | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for form, k, wall, err in rows:
        if k is None:
            md.append(f"| {form.name} | run failed: {err} | {THESIS_RMS[form]:.2f} | | | | | | | | {wall:.0f} |")
            continue
        closest = min(k.min_signed_distance_by_target.items(), key=lambda kv: kv[1][0])
        st = ", ".join(f"{s} {n}" for s, n in sorted(k.statuses.items()))
        md.append(f"| {form.name} | {k.rms_cross_track:.2f} | {THESIS_RMS[form]:.2f} | {k.max_abs_cross_track:.1f} | "
                  f"{k.min_signed_distance:.2f} | {closest[0]} (t = {closest[1][1]:.0f} s) | "
                  f"{'YES' if k.collision else 'no'} | {'yes' if k.theta_increasing else 'NO'} | {st} | "
                  f"{100 * k.culling_reduction:.1f} % | {'earlier run' if wall != wall else f'{wall:.0f}'} |")
    text = "\n".join(md)
    emit_section("pf_forms", text, write=not args.no_write)
    return 0 if all(k is not None for _, k, _, _ in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
