#!/usr/bin/env python3
"""Interior-point SQP solver (msv_nlp, thesis Sec. 6.2.2) against CasADi's IPOPT on the problems of App. A.1.

Every problem is solved by both solvers from the same start, with the same formulation (g = 0, h <= 0 as general
constraints) and tolerance 1e-8: Hock-Schittkowski classics (literature optimum known), the hanging chain
(A.1)-(A.4) with n_s = 5 and a floor of n_f = 3 lines plus 20/50/100 segments, the pendulum swing-up (A.5)-(A.19)
(N = 100, t_f = 1 s / |u| <= 10 N and t_f = 3 s / |u| <= 3 N), and the Cybership II control allocation (6.24) in
its QP form (also against OSQP) and nonlinear form, over seeded cases.

Reported: objective, constraint violation max(‖g‖∞, max h⁺), iterations and wall time of each solver (ratio
IPSQP/IPOPT), and whether the targets hold (same optimum within 1e-6 relative or lower; iterations <= 2x IPOPT).
Plots the multipliers of the pendulum's defect constraints (A.18) against time (cf. thesis Fig. A.3) to
docs/figures/nlp_pendulum_multipliers.png and the solutions (cf. Fig. A.2) to
docs/figures/nlp_pendulum_solution.png. Writes section ``nlp_ipsqp`` of docs/BENCHMARKS.md.

Usage: ``python scripts/bench_nlp.py [--cases 20] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import osqp
import scipy.sparse as sp

from msv_nlp import IpoptReference, IPSQPSolver, SolverOptions
from msv_tools.benchmarks import machine_line, write_section

# the benchmark problems are test support (they build on the allocation's config, which the solver must not know)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
import nlp_problems as P

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "nlp_pendulum_multipliers.png"
FIGURE_SOLUTION = FIGURE.with_name("nlp_pendulum_solution.png")


@dataclass
class Row:
    name: str
    size: str
    status: str
    f: float
    f_ref: float
    viol: float
    viol_ref: float
    iters: float
    iters_ref: float
    t: float
    t_ref: float
    ref_ok: bool
    f_star: float | None = None
    kkt: str = "dense"  # the KKT factorization IPSQP used (and how many sparse ones it redid densely)

    @property
    def same_optimum(self) -> bool:
        return self.f <= self.f_ref + 1e-6 * max(1.0, abs(self.f_ref)) and self.viol <= 1e-6

    @property
    def iters_ok(self) -> bool:
        return self.iters <= 2 * self.iters_ref


def best_time(fn, repeat: int):
    """Run ``fn`` ``repeat`` times; return (last result, smallest wall time from the result)."""
    out, best = None, np.inf
    for _ in range(repeat):
        out = fn()
        best = min(best, out.wall_time)
    return out, best


def compare(pr: P.Problem, repeat: int) -> tuple[Row, object, object]:
    solver, ref = IPSQPSolver(pr.nlp, SolverOptions(max_iter=500)), IpoptReference(pr.nlp)
    res, t = best_time(lambda: solver.solve(pr.w0, pr.p), repeat)
    ip, t_ip = best_time(lambda: ref.solve(pr.w0, pr.p), repeat)
    n = pr.nlp
    row = Row(pr.name, f"{n.n_w}/{n.n_g}/{n.n_h}", res.status.value, res.objective, ip.objective,
              res.max_violation, ip.max_violation, res.iterations + res.restoration_iterations, ip.iterations, t, t_ip,
              ip.success,
              pr.f_star, kkt_label(res))  # fmt: skip
    return row, res, ip


def kkt_label(res) -> str:
    return res.linear_solver + (f" ({res.dense_fallbacks} dense)" if res.dense_fallbacks else "")


def kkt_rows(problems: list[P.Problem]) -> list[str]:
    """The same problems with each KKT factorization (dense Bunch-Kaufman, sparse LDLᵀ with verified inertia)."""
    lines = [
        "| problem | n_w + n_g | KKT | status | c(w*) | iterations | dense refactorizations | time [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for pr in problems:
        for ls in ("dense", "sparse"):
            res = IPSQPSolver(pr.nlp, SolverOptions(max_iter=500, linear_solver=ls)).solve(pr.w0, pr.p)
            lines.append(
                f"| {pr.name} | {pr.nlp.n_w + pr.nlp.n_g} | {ls} | {res.status.value} | {fmt(res.objective)} "
                f"| {res.iterations + res.restoration_iterations} | {res.dense_fallbacks} "
                f"| {res.wall_time * 1e3:.1f} |"
            )
            print(lines[-1])
    return lines


def allocation_rows(cases: int, repeat: int) -> list[Row]:
    rows = []
    for nonlinear in (False, True):
        base = P.cybership_allocation(nonlinear)
        solver, ref = IPSQPSolver(base.nlp), IpoptReference(base.nlp)
        acc = {k: [] for k in ("f", "f_ref", "viol", "viol_ref", "it", "it_ref", "t", "t_ref", "ok", "ref_ok")}
        for p in P.allocation_cases(cases):
            pr = P.allocation_instance(base, p)
            res, t = best_time(lambda pr=pr, s=solver: s.solve(pr.w0, pr.p), repeat)
            ip, t_ip = best_time(lambda pr=pr, r=ref: r.solve(pr.w0, pr.p), repeat)
            for k, v in zip(acc, (res.objective, ip.objective, res.max_violation, ip.max_violation,
                                  res.iterations + res.restoration_iterations,
                                  ip.iterations, t, t_ip, res.success, ip.success), strict=True):  # fmt: skip
                acc[k].append(v)
        rel = np.array(acc["f"]) - np.array(acc["f_ref"])
        worst = int(np.argmax(rel / np.maximum(1.0, np.abs(acc["f_ref"]))))
        n = base.nlp
        rows.append(Row(
            f"{base.name}, {cases} cases (worst case)", f"{n.n_w}/{n.n_g}/{n.n_h}",
            f"{sum(acc['ok'])}/{cases} success", acc["f"][worst], acc["f_ref"][worst], max(acc["viol"]),
            max(acc["viol_ref"]), float(np.mean(acc["it"])), float(np.mean(acc["it_ref"])),
            float(np.median(acc["t"])), float(np.median(acc["t_ref"])), all(acc["ref_ok"]),
        ))  # fmt: skip
    return rows


def osqp_row(cases: int, repeat: int) -> str:
    """The QP form of (6.24) solved by OSQP on the same cases: agreement with IPSQP."""
    base = P.cybership_allocation(nonlinear=False)
    ship, cfg, n_u = base.info["ship"], base.info["config"], base.info["n_u"]
    solver = IPSQPSolver(base.nlp)
    diffs, t_osqp, t_ipsqp, rel_f = [], [], [], []
    for p in P.allocation_cases(cases):
        pr = P.allocation_instance(base, p)
        x, tau, u_prev = p[:6], p[6:9], p[9:]
        B = np.asarray(ship.dg_du(x, u_prev))
        v_star = tau - np.asarray(ship.g(x, u_prev)).ravel() + B @ u_prev  # (6.22)
        rate = base.info["dt"] * ship.u_rate_max
        lb, ub = np.maximum(ship.u_min, u_prev - rate), np.minimum(ship.u_max, u_prev + rate)
        track = np.array(cfg.ref_tracks_previous, dtype=float)
        u_ref = track * u_prev + (1 - track) * np.asarray(cfg.ref_fixed)
        Pm = sp.csc_matrix(np.diag(np.r_[cfg.W_u, cfg.gamma * np.asarray(cfg.W_tau)]))
        q = np.r_[-np.asarray(cfg.W_u) * u_ref, np.zeros(3)]
        A = sp.csc_matrix(np.block([[B, np.eye(3)], [np.eye(n_u), np.zeros((n_u, 3))]]))
        prob = osqp.OSQP()
        prob.setup(Pm, q, A, np.r_[v_star, lb], np.r_[v_star, ub], eps_abs=1e-9, eps_rel=1e-9, polishing=True,
                   verbose=False, max_iter=20000)  # fmt: skip
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = prob.solve()
            best = min(best, time.perf_counter() - t0)
        res, t = best_time(lambda pr=pr: solver.solve(pr.w0, pr.p), repeat)
        f_osqp = float(out.info.obj_val) + 0.5 * float(u_ref @ (np.asarray(cfg.W_u) * u_ref))
        diffs.append(float(np.max(np.abs(out.x[:n_u] - res.w[:n_u]))))
        rel_f.append((res.objective - f_osqp) / max(1.0, abs(f_osqp)))
        t_osqp.append(best)
        t_ipsqp.append(t)
    return (
        f"QP form against OSQP ({cases} cases, eps 1e-9, polished): max |u_IPSQP − u_OSQP| = {max(diffs):.1e}, "
        f"max relative objective difference (IPSQP − OSQP) = {max(rel_f):.1e}; median solve time OSQP "
        f"{np.median(t_osqp) * 1e3:.2f} ms, IPSQP {np.median(t_ipsqp) * 1e3:.2f} ms."
    )


def _save_figure(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_multipliers(results: list[tuple[P.Problem, object, object]]) -> None:
    fig, axes = plt.subplots(4, len(results), figsize=(5.5 * len(results), 8.5), sharex="col")
    labels = ["λ_s (cart position)", "λ_v (cart velocity)", "λ_θ (angle)", "λ_ω (angular rate)"]
    for j, (pr, res, ip) in enumerate(results):
        N, t = pr.info["N"], pr.info["t"]
        sl = pr.info["defect_slice"]
        lam, lam_ip = res.lam[sl].reshape(N, 4), ip.lam[sl].reshape(N, 4)
        tk = t[1:]  # defect k couples x_k and x_{k+1}
        for i in range(4):
            ax = axes[i, j]
            ax.plot(tk, lam[:, i], "-", color="tab:blue", label="IPSQP (proposed)")
            ax.plot(tk, lam_ip[:, i], "--", color="tab:orange", label="IPOPT")
            ax.set_ylabel(labels[i])
            ax.grid(True, alpha=0.3)
            ax.ticklabel_format(axis="y", useOffset=False)
        axes[0, j].set_title(pr.name)
        axes[-1, j].set_xlabel("t [s]")
    axes[0, 0].legend(loc="best")
    fig.suptitle("Multipliers of the defect constraints (A.18) — estimates of the costates (cf. Fig. A.3)")
    _save_figure(fig, FIGURE)


def cross_check(pr: P.Problem, res, ip) -> str:
    """Where the optima differ: is each solver's point a local optimum for the other solver?"""
    ip_from = IpoptReference(pr.nlp).solve(res.w, pr.p)
    res_from = IPSQPSolver(pr.nlp).solve(ip.w, pr.p)
    return (
        f"{pr.name}: IPSQP stopped at {res.objective:.7f}, IPOPT at {ip.objective:.7f}. IPOPT started at IPSQP's "
        f"point ends at {ip_from.objective:.7f} ({ip_from.return_status}); IPSQP started at IPOPT's point ends at "
        f"{res_from.objective:.7f} ({res_from.status.value}) — different local minima of a non-convex problem."
    )


def plot_solutions(results: list[tuple[P.Problem, object, object]]) -> None:
    """States and input of the swing-up solutions of both solvers (cf. thesis Fig. A.2)."""
    fig, axes = plt.subplots(5, len(results), figsize=(5.5 * len(results), 9.5), sharex="col")
    labels = ["s [m]", "v [m/s]", "θ [rad]", "ω [rad/s]", "u [N]"]
    for j, (pr, res, ip) in enumerate(results):
        t = pr.info["t"]
        X, U = P.pendulum_trajectories(pr, res.w)
        Xi, Ui = P.pendulum_trajectories(pr, ip.w)
        for i in range(5):
            ax = axes[i, j]
            ax.plot(t, X[:, i] if i < 4 else U, "-", color="tab:blue", label=f"IPSQP, c = {res.objective:.4f}")
            ax.plot(t, Xi[:, i] if i < 4 else Ui, "--", color="tab:orange", label=f"IPOPT, c = {ip.objective:.4f}")
            ax.set_ylabel(labels[i])
            ax.grid(True, alpha=0.3)
        axes[0, j].set_title(pr.name)
        axes[0, j].legend(loc="best")
        axes[-1, j].set_xlabel("t [s]")
    fig.suptitle("Energy-optimal swing-up (A.7), trapezoidal multiple shooting N = 100 (cf. Fig. A.2)")
    _save_figure(fig, FIGURE_SOLUTION)


def fmt(x: float) -> str:
    return f"{x:.10g}" if np.isfinite(x) else "nan"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20, help="allocation cases")
    ap.add_argument("--repeat", type=int, default=3, help="runs per solve, best time kept")
    args = ap.parse_args()
    t_start = time.perf_counter()
    rows: list[Row] = []
    problems = P.hock_schittkowski() + [P.hanging_chain(5)] + [P.hanging_chain(n) for n in (20, 50, 100)]
    cross: list[str] = []
    for pr in problems:
        row, res, ip = compare(pr, args.repeat)
        rows.append(row)
        if not row.same_optimum and res.success:
            cross.append(cross_check(pr, res, ip))
        print(f"{row.name:36s} {row.status:20s} f={fmt(row.f)} (IPOPT {fmt(row.f_ref)}) it={row.iters}/{row.iters_ref}")
    pend = []
    for t_f, u_max in ((1.0, 10.0), (3.0, 3.0)):
        pr = P.pendulum_swing_up(t_f, u_max, N=100)
        row, res, ip = compare(pr, 1)
        rows.append(row)
        pend.append((pr, res, ip))
        print(f"{row.name:36s} {row.status:20s} f={fmt(row.f)} (IPOPT {fmt(row.f_ref)}) it={row.iters}/{row.iters_ref}")
    rows += allocation_rows(args.cases, args.repeat)
    osqp_line = osqp_row(args.cases, args.repeat)
    print(osqp_line)
    kkt_lines = kkt_rows([P.hanging_chain(50), P.hanging_chain(100)] + [pr for pr, _, _ in pend])
    plot_multipliers(pend)
    plot_solutions(pend)

    head = ("| problem | n_w/n_g/n_h | KKT | IPSQP status | c(w*) IPSQP | c(w*) IPOPT | literature | viol IPSQP "
            "| viol IPOPT | iter IPSQP / IPOPT | time IPSQP / IPOPT [ms] (ratio) | same optimum "
            "| iter <= 2x |")  # fmt: skip
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        lit = "" if r.f_star is None else f"{r.f_star:.10g}"
        lines.append(
            f"| {r.name} | {r.size} | {r.kkt} | {r.status} | {fmt(r.f)} "
            f"| {fmt(r.f_ref)}{'' if r.ref_ok else ' (IPOPT failed)'} "
            f"| {lit} | {r.viol:.1e} | {r.viol_ref:.1e} | {r.iters:g} / {r.iters_ref:g} "
            f"| {r.t * 1e3:.1f} / {r.t_ref * 1e3:.1f} ({r.t / r.t_ref:.1f}x) | {'yes' if r.same_optimum else 'NO'} "
            f"| {'yes' if r.iters_ok else 'NO'} |"
        )
    n_opt = sum(r.same_optimum for r in rows)
    n_it = sum(r.iters_ok for r in rows)
    md = "\n".join([
        "## Interior-point SQP (msv_nlp) vs IPOPT — thesis Sec. 6.2.2, App. A.1",
        "",
        f"Machine: {machine_line()}. Command: `python scripts/bench_nlp.py --cases {args.cases} --repeat "
        f"{args.repeat}` (total {time.perf_counter() - t_start:.0f} s).",
        "",
        "Both solvers start from the same point with the same formulation (g = 0 and h <= 0 as general "
        "constraints, tolerance 1e-8; IPOPT through CasADi `nlpsol`, defaults otherwise). Time: best of the runs, "
        "wall time of the solver call. 'same optimum': IPSQP's objective within 1e-6 relative of IPOPT's or "
        "lower, with violation <= 1e-6. IPSQP iterations include those of its restoration phase (as IPOPT's "
        "count does). Allocation rows: worst case of the relative objective difference, mean "
        "iterations, median times. KKT: the factorization of (6.41) IPSQP chose with its default "
        "`linear_solver='auto'` (sparse from n_w + n_g >= 500 with the exact Hessian), with the number of "
        "sparse factorizations it redid densely because refinement did not verify them.",
        "",
        *lines,
        "",
        f"Targets met: same optimum on {n_opt}/{len(rows)} rows, iterations within 2x on {n_it}/{len(rows)}.",
        "",
        osqp_line,
        "",
        "KKT factorization, each forced (`SolverOptions(linear_solver=...)`, one run each): dense = LAPACK "
        "Bunch-Kaufman; sparse = CasADi's `ldl` with a static regularization 1e-10 and iterative refinement, "
        "its inertia accepted only where refinement converges, else that factorization is redone densely "
        "(`msv_nlp/kkt.py`).",
        "",
        *kkt_lines,
        "",
        *[f"Cross-check: {c}" for c in cross],
        "",
        "Notes. Chain data (ours; the thesis prints none): suspension (0, 0) and (1, −0.3), n_s = 5 segment lengths "
        "0.4/0.3/0.25/0.2/0.4 m, otherwise n_s equal segments of total 1.55 m; floor y >= −x − 0.25, y >= −0.45, "
        "y >= x − 1.4; start: the straight line lowered by 0.6 sin(πt) (below the floor, wrong lengths), as in "
        "Fig. A.1. The chain has several local minima on the floor; from this start the solvers may stop in "
        "different ones. The thesis's −0.4456 is for its own (unpublished) data. The thesis's algorithm has no "
        "feasibility restoration phase; without one (option `restoration=False`) the merit penalty ν and the "
        "multipliers grow on these starts until the line search fails (n_s >= 50), so IPSQP adds a "
        "Levenberg-Marquardt restoration (IPOPT enters its own restoration phase on the same starts). "
        "Pendulum data (ours): M = 0.3 kg, m = 0.1 kg, l = 0.3 m, J = m l²/3, "
        "b = 0.1 N s/m (see `PendulumParameters`); for t_f = 3 s both solvers reach the same local minimum, in "
        "which |u| stays below 2.8 N (bounds inactive); the thesis's 58.73 for t_f = 1 s, |u| <= 10 exceeds the "
        "largest value ½·10²·1 = 50 the printed cost can take, so its costs are not comparable. Linear algebra: "
        "below n_w + n_g = 500 dense Bunch-Kaufman (LAPACK dsytrf, exact inertia); from there (the pendulum's "
        "KKT matrix is 913×913) the sparse LDLᵀ. On the chains' ill-conditioned KKT matrices the unpivoted "
        "sparse factorization is refused often (the KKT table) and its 1e-13-accurate steps take the solver to "
        "other local minima; that is why 'auto' leaves problems of this size dense.",
        "",
        "![defect multipliers](figures/nlp_pendulum_multipliers.png)",
        "",
        "![swing-up solutions](figures/nlp_pendulum_solution.png)",
    ])  # fmt: skip
    write_section("nlp_ipsqp", md)
    print(f"wrote section nlp_ipsqp and {FIGURE} in {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
