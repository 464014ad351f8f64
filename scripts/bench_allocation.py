#!/usr/bin/env python3
"""Benchmark of the control allocation (6.24): OSQP solve time, the whole Python call, the pseudo-inverse baseline
and the nonlinear fallback (IPOPT, IPSQP), over the demands of a DP transient.

The demands come from a closed loop run here without ROS: the Cybership II plant (RK4, 100 Hz) from the initial
pose of Tab. 9.2 with the wind of Tab. 9.2, an ideal feedback-linearizing PD law with the poles of Tab. 9.2 plus
wind feed-forward (a stand-in for msv_controller, only to produce a realistic, seeded demand sequence, incl. the
saturated start), the allocation of msv_allocation in the loop, and seeded, time-correlated noise on the state
the allocation sees.
The recorded (τ*, x̂) sequence is then replayed through fresh allocators for timing.

Usage: ``.venv/bin/python scripts/bench_allocation.py [--seed 0] [--duration 35] [--nlp-samples 100]``
Writes the section ``allocation`` of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from msv_allocation.config import AllocationConfig, FallbackSolver
from msv_allocation.core import Allocator, PseudoInverseAllocator, Status
from msv_model.base import rotation
from msv_model.cybership2 import CyberShip2
from msv_model.frames import wrap_angle
from msv_model.integrators import rk4_step
from msv_tools.benchmarks import emit_section, machine_line, summarize

# Tab. 9.2: initial state, wind, poles (double pole -0.2 for x, y; -0.6, -0.7 for psi)
X0 = np.array([-1.0, -1.0, 30 * np.pi / 180, 0.0, 0.0, 0.0])
V_WIND, BETA_WIND = 2.0, -np.pi / 2
P1 = np.array([0.4, 0.4, 1.3])  # ë + p1 ė + p0 e = 0
P0 = np.array([0.04, 0.04, 0.42])


def dp_demands(model: CyberShip2, cfg: AllocationConfig, duration: float, seed: int):
    """Closed DP loop; returns τ* (N, 3), x̂ (N, 6), the allocation results and the final pose."""
    rng = np.random.default_rng(seed)
    dt = cfg.dt
    n = int(round(duration / dt))
    step = rk4_step(model.casadi_dynamics(), dt)
    alloc = Allocator(model, cfg)
    x = X0.copy()
    taus, xs, results = np.empty((n, 3)), np.empty((n, 6)), []
    S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    sigma = np.array([5e-3, 5e-3, 5e-3, 1e-3, 1e-3, 2e-3])  # estimation error std (order of Fig. 9.2)
    rho = 0.95  # estimation errors are correlated in time (AR(1), ≈ 0.2 s), not white
    err = rng.normal(0.0, sigma)
    for k in range(n):
        err = rho * err + np.sqrt(1 - rho**2) * rng.normal(0.0, sigma)
        x_hat = x + err
        eta, nu = x_hat[:3], x_hat[3:]
        R = rotation(eta[2])
        e = np.r_[eta[:2], wrap_angle(eta[2])]
        eta_dot = R @ nu
        a = -P1 * eta_dot - P0 * e  # (6.12) with the poles of Tab. 9.2
        nu_dot = R.T @ (a - nu[2] * R @ S @ nu)  # η̈ = R ν̇ + Ṙ ν
        tau_w = model.wind_force(x_hat, V_WIND, BETA_WIND)
        tau = model.M @ nu_dot + np.asarray(model.n(x_hat)).ravel() - tau_w  # (6.11) + wind feed-forward
        res = alloc.allocate(tau, x_hat)
        taus[k], xs[k] = tau, x_hat
        results.append(res)
        tau_ext = model.wind_force(x, V_WIND, BETA_WIND)
        x = np.asarray(step(x, res.u, tau_ext)).ravel()
    return taus, xs, results, x


def replay(alloc, taus: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    solve, total, out = np.empty(len(taus)), np.empty(len(taus)), []
    for k in range(len(taus)):
        t0 = time.perf_counter()
        res = alloc.allocate(taus[k], xs[k])
        total[k] = time.perf_counter() - t0
        solve[k] = res.qp_solve_time
        out.append(res)
    return solve, total, out


def nlp_times(model, cfg, solver: FallbackSolver, taus, xs, qp_results, samples: int, seed: int):
    """Nonlinear allocation solved at ``samples`` seeded steps of the run, from that step's QP solution."""
    rng = np.random.default_rng(seed)
    alloc = Allocator(model, dataclasses.replace(cfg, fallback_solver=solver))
    assert alloc.nlp is not None
    idx = np.sort(rng.choice(len(taus) - 1, size=min(samples, len(taus) - 1), replace=False)) + 1
    times, iters, ok = [], [], 0
    for k in idx:
        u_prev = qp_results[k - 1].u
        lb, ub = alloc.box(u_prev)
        sol = alloc.nlp.solve(xs[k], taus[k], alloc.u_ref(u_prev), lb, ub, qp_results[k].u)
        times.append(sol.solve_time)
        iters.append(sol.iterations)
        ok += int(sol.success)
    return np.array(times), np.array(iters), ok, len(idx)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=35.0, help="DP transient length [s] (Tab. 9.2: 35)")
    ap.add_argument("--nlp-samples", type=int, default=100, help="nonlinear solves timed per solver")
    ap.add_argument("--repeat", type=int, default=3, help="replays of the demand sequence (best median kept)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not update docs/BENCHMARKS.md")
    args = ap.parse_args(argv)

    load = os.getloadavg()[0]
    model = CyberShip2()
    cfg = AllocationConfig()
    taus, xs, loop_results, x_end = dp_demands(model, cfg, args.duration, args.seed)
    n = len(taus)
    n_sat = sum(r.status is Status.SATURATED for r in loop_results)
    n_fb = sum(r.fallback_used for r in loop_results)
    n_applied = sum(r.solver.value != "osqp" for r in loop_results)
    lin_err = np.array([r.linearization_error for r in loop_results])

    # the machine is shared: each replay is repeated and the repetition with the lowest median is reported
    qp_runs = [replay(Allocator(model, dataclasses.replace(cfg, fallback_enabled=False)), taus, xs)
               for _ in range(args.repeat)]  # fmt: skip
    _, qp_total, qp_res = min(qp_runs, key=lambda r: float(np.median(r[1])))
    qp_solve = min((r[0] for r in qp_runs), key=lambda a: float(np.median(a)))
    pi_runs = [replay(PseudoInverseAllocator(model, cfg), taus, xs) for _ in range(args.repeat)]
    _, pi_total, pi_res = min(pi_runs, key=lambda r: float(np.median(r[1])))
    pi_solve = np.array([r.qp_solve_time for r in pi_res])
    iters = np.array([r.iterations for r in qp_res])
    w = np.array(cfg.W_tau)

    def wres(res_list):
        return np.array([np.sqrt(r.slack @ (w * r.slack)) for r in res_list])

    rows = [
        ("QP (OSQP solve, `info.solve_time`)", summarize(qp_solve)),
        ("QP: whole `Allocator.allocate` call (linearization, update, solve, checks)", summarize(qp_total)),
        ("pseudo-inverse baseline: solve (pinv + clip)", summarize(pi_solve)),
        ("pseudo-inverse baseline: whole call", summarize(pi_total)),
    ]
    nlp_lines = []
    for solver in (FallbackSolver.IPOPT, FallbackSolver.IPSQP):
        try:
            t, it, ok, m = nlp_times(model, cfg, solver, taus, xs, qp_res, args.nlp_samples, args.seed)
        except ImportError as e:  # msv_nlp not available
            nlp_lines.append(f"- {solver.name}: not available ({e})")
            continue
        rows.append((f"nonlinear fallback, {solver.name} (from the QP solution)", summarize(t)))
        nlp_lines.append(f"- {solver.name}: {ok}/{m} converged, iterations median {np.median(it):.0f}, max {it.max()}")

    pose_err = np.r_[np.hypot(x_end[0], x_end[1]), abs(wrap_angle(x_end[2]))]
    table = ["| what | n | median µs | p95 µs | p99 µs | max µs |", "|---|---|---|---|---|---|"]
    for name, s in rows:
        table.append(f"| {name} | {s['n']:.0f} | {s['median_us']:.1f} | {s['p95_us']:.1f} | {s['p99_us']:.1f} | "
                     f"{s['max_us']:.0f} |")  # fmt: skip
    md = "\n".join(
        [
            "## Control allocation (6.24)",
            "",
            f"`scripts/bench_allocation.py --seed {args.seed} --duration {args.duration:g}` · {machine_line()} · "
            f"load average {load:.2f} at the start",
            "",
            f"Demands: {n} steps of a DP transient at 100 Hz (Tab. 9.2 start pose, wind 2 m/s from −π/2, ideal "
            "feedback-linearizing PD with the Tab. 9.2 poles + wind feed-forward, seeded AR(1) estimation error); "
            f"final pose error {pose_err[0]:.3f} m, {pose_err[1] * 180 / np.pi:.2f}° after {args.duration:g} s.",
            f"In the loop: {n_sat} steps saturated, nonlinear fallback solved {n_fb}× (applied {n_applied}×), "
            f"linearization error median {np.nanmedian(lin_err):.1e}, max {np.nanmax(lin_err):.1e}. "
            f"OSQP iterations median {np.median(iters):.0f}, max {iters.max()}.",
            "",
            *table,
            "",
            *nlp_lines,
            "",
            "Realized-force residual ‖τ* − g(x̂, u*)‖_Wτ over the run: QP median "
            f"{np.median(wres(qp_res)):.2e}, p95 {np.percentile(wres(qp_res), 95):.2e}; pseudo-inverse median "
            f"{np.median(wres(pi_res)):.2e}, p95 {np.percentile(wres(pi_res), 95):.2e} (same demands, open loop).",
            "",
            f"QP and pseudo-inverse rows: best of {args.repeat} replays (lowest median; other engineers share the "
            "2 cores). Nonlinear rows: one solve per sampled step.",
            "",
            "Target: QP median ≤ 100 µs (OSQP solve).",
        ]
    )
    emit_section("allocation", md, write=not args.no_write)


if __name__ == "__main__":
    main()
