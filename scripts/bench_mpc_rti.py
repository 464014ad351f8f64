#!/usr/bin/env python3
"""Benchmark of a real-time-iteration variant of the NMPC: a few SQP steps per MPC step instead of an IPOPT solve.

The shipped controller (signed distance (7.56), culling, slot-sized NLPs, the same warm start) with each NLP solved
by CasADi's ``sqpmethod`` (exact Hessian, regularised; ``--sqp-iters`` steps, 1 = real-time iteration) and a QP
solver of the casadi wheel (``--qp``), against IPOPT (the reference) on the same recorded ``pf_kiel`` situations
(``bench_mpc.reference_run``), both replayed in order, iteration by iteration in one process. The SQP iterate is
accepted whatever its constraint violation (``constr_viol_tol`` raised), as a real-time iteration does; the table
gives that violation and the plan's distance to IPOPT's. Section ``mpc_rti`` of docs/BENCHMARKS.md.

Usage: ``.venv/bin/python scripts/bench_mpc_rti.py [--duration 150] [--qp qrqp] [--sqp-iters 1,3] [--no-write]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mpc

from msv_controller.nmpc import NMPCConfig, PathFollowingNMPC
from msv_numeric.fastcall import BufferedSolver
from msv_tools.benchmarks import emit_section, machine_line


class SQPNMPC(PathFollowingNMPC):
    """The NMPC with every NLP solved by ``sqpmethod`` (``sqp_iters`` steps, QP solver ``qp``)."""

    def __init__(self, cfg: NMPCConfig, qp: str, sqp_iters: int) -> None:
        self.qp, self.sqp_iters = qp, sqp_iters
        self.last_viol = float("nan")
        super().__init__(cfg)

    def _nlpsol(self, name: str, nlp: dict[str, Any], warm: bool = False) -> BufferedSolver:
        nlp = {**nlp, "f": ca.cse(nlp["f"]), "g": ca.cse(nlp["g"])}
        qp_opts: dict[str, Any] = {"error_on_fail": False, "print_time": False}
        if self.qp == "qrqp":
            qp_opts.update(print_iter=False, print_header=False)
        elif self.qp == "osqp":
            qp_opts["osqp"] = {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000}
        opts = {"max_iter": self.sqp_iters, "qpsol": self.qp, "qpsol_options": qp_opts, "print_header": False,
                "print_iteration": False, "print_status": False, "print_time": False, "error_on_fail": False,
                "calc_lam_p": False, "hessian_approximation": "exact", "convexify_strategy": "regularize",
                "convexify_margin": 1e-4}
        return BufferedSolver(ca.nlpsol(name, "sqpmethod", nlp, opts))

    def _solve_with(self, args, sel, lbg, ubg, which):  # type: ignore[no-untyped-def]
        out = super()._solve_with(args, sel, lbg, ubg, which)
        self.last_viol = out.viol
        return out


def qp_refusal(qp: str) -> str:
    """Why the QP solver cannot take the NMPC's NLP ("" if it can): the first line of CasADi's error."""
    try:
        SQPNMPC(NMPCConfig(constr_viol_tol=1e9), qp, 1)
    except RuntimeError as exc:
        lines = [ln for ln in str(exc).splitlines() if ln.strip()]
        return lines[-1].split(" Structure is:")[0][:300] if lines else "error"
    return ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=150.0, help="simulated time of the situations (s)")
    ap.add_argument("--qp", default="qrqp", help="QP solver of sqpmethod (qrqp, osqp, ...; hpipm is tried and "
                                                 "reported)")
    ap.add_argument("--sqp-iters", default="1,3", help="comma-separated SQP steps per MPC step (1: RTI)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write docs/BENCHMARKS.md")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    situations, figs = bench_mpc.reference_run(args.duration)
    path, _ = bench_mpc.pf_kiel_path()
    iters = [int(v) for v in args.sqp_iters.split(",")]
    ref = PathFollowingNMPC(NMPCConfig())
    ctrls = {k: SQPNMPC(replace(NMPCConfig(), constr_viol_tol=1e9), args.qp, k) for k in iters}
    for m in (ref, *ctrls.values()):
        m.set_path(path)
        m.prebuild()
    n = len(situations)
    rec: dict[Any, dict[str, np.ndarray]] = {k: {f: np.zeros(n) for f in ("solve", "du", "viol", "usable")}
                                             for k in iters}
    ref_solve, enc = np.zeros(n), np.zeros(n, dtype=bool)
    t0 = time.perf_counter()
    for i, (t, x, obs) in enumerate(situations):
        r = ref.step(t, x, obs)
        ref_solve[i], enc[i] = r.solve_time, r.n_nlp_vars > ref.n_core_w
        for k, m in ctrls.items():
            q = m.step(t, x, obs)
            rec[k]["solve"][i] = q.solve_time
            rec[k]["du"][i] = np.rad2deg(np.abs(q.u_plan - r.u_plan).max())
            rec[k]["viol"][i] = m.last_viol
            rec[k]["usable"][i] = not q.fallback_used
    print(f"{n} iterations in {time.perf_counter() - t0:.0f} s wall; {int(enc.sum())} with an obstacle slot")
    refusals = {qp: qp_refusal(qp) for qp in ("hpipm",) if qp != args.qp}
    md = [
        "## NMPC: SQP steps instead of IPOPT, real-time iteration (scripts/bench_mpc_rti.py)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start (shared host: read the ratios)",
        "",
        f"Situations: {n} MPC iterations of a {args.duration:.0f} s closed loop on the `pf_kiel` path (reference run: "
        f"RMS {figs['rms_cte_m']:.2f} m). The shipped controller (signed distance, culling, slot-sized NLPs, same warm "
        "start) with each NLP solved by CasADi `sqpmethod` (exact Hessian, regularised) with the QP solver "
        f"`{args.qp}`, "
        "the iterate accepted whatever its constraint violation, against IPOPT, both replayed in order, iteration by "
        "iteration. *Encounter*: the iterations whose culling leaves an obstacle slot (IPOPT's). Times in ms; *plan "
        "diff*: largest difference of the planned rudder to IPOPT's plan of the same iteration, deg; *violation*: "
        "largest constraint violation of the SQP iterate (the rudder bounds are ±30 deg: a larger plan diff means the "
        "accepted iterate left its bounds).",
        "",
        "| SQP steps per MPC step | encounter: solve median | solve p95 | IPOPT solve median | plan diff median | "
        "plan diff max | violation median | violation max | whole run: plan diff > 1 deg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k in iters:
        a = rec[k]
        md.append(f"| {k} | {1e3 * np.median(a['solve'][enc]):.1f} | {1e3 * np.percentile(a['solve'][enc], 95):.1f} | "
                  f"{1e3 * np.median(ref_solve[enc]):.1f} | {np.median(a['du'][enc]):.2g} | {a['du'].max():.2g} | "
                  f"{np.median(a['viol'][enc]):.2g} | {np.nanmax(a['viol']):.2g} | "
                  f"{int(np.sum(a['du'] > 1.0))} of {n} |")
        print(md[-1])
    for qp, why in refusals.items():
        md += ["", f"`{qp}` as the QP solver: " + (f"refused by CasADi on this NLP: \"{why}\" (it needs the OCP in "
                                                    "stage-wise form, as fatrop does, nmpc_stagewise.py)" if why
                                                    else "accepted")]
        print(md[-1])
    emit_section("mpc_rti", md, write=not args.no_write)


if __name__ == "__main__":
    main()
