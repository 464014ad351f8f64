#!/usr/bin/env python3
"""Benchmark of the path-following NMPC: solve time per iteration per constraint form, with and without culling.

The obstacle situations are generated once: a closed loop of the default controller (signed distance (7.56),
culling on) on the ``pf_kiel`` path (Tab. 10.2 waypoints and start pose) among the synthetic ``pf_kiel``
traffic (``msv_ais_bridge.traffic``, true tracks as ideal AIS: position, heading, speed over ground at the
MPC time), the plant being the same Mariner model integrated between MPC steps. Every recorded iteration
(t, x, obstacles) is then re-solved, in order and warm-started from its own previous solution, by a fresh
controller of each form (Tab. 7.1) x culling on / off, so all rows see the same situations.

Figures per row: NLP solve time (IPOPT wall time), culling time (predictions (7.57), rules (7.58)-(7.61),
bounds), iteration time = both; fallbacks; decision variables (total / free after fixing the culled ones);
dual variables before / after culling (Tab. 10.3). Writes section ``mpc`` of docs/BENCHMARKS.md.

Usage: ``.venv/bin/python scripts/bench_mpc.py [--duration 400] [--no-write] [--solvers | --pairs]``
(``--solvers``: IPOPT against fatrop, section ``mpc_solvers``; ``--pairs``: the NLPs without culled pairs, section
``mpc_pairs``)
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from msv_ais_bridge.traffic import DATA_DIR, PF_KIEL_START, PF_KIEL_WAYPOINTS, truth_tracks
from msv_controller.collision import ConstraintForm
from msv_controller.culling import FACE_RULES
from msv_controller.geometry import signed_distance, transform_points
from msv_controller.nmpc import NMPCConfig, PathFollowingNMPC
from msv_guidance.path import WaypointPath
from msv_model.frames import geodetic_to_ned
from msv_model.obstacles import Obstacle
from msv_tools.benchmarks import emit_section, machine_line


def pf_kiel_path() -> tuple[WaypointPath, np.ndarray]:
    """Waypoints (NED about the start position) and the start state of Tab. 10.2."""
    origin = (PF_KIEL_START[0], PF_KIEL_START[1])
    wp = np.array([geodetic_to_ned(lat, lon, origin) for lat, lon in PF_KIEL_WAYPOINTS])
    return WaypointPath.from_waypoints(wp), np.array([0.0, 0.0, math.radians(PF_KIEL_START[2]), 7.7175, 0.0, 0.0])


def obstacles_at(tracks: dict, t: float) -> list[Obstacle]:
    """Ideal AIS at time t: true pose, heading, speed and course over ground of every target."""
    out = []
    for tr in tracks.values():
        p, psi = tr.pose(t)
        p1, _ = tr.pose(t + 0.5)
        p0, _ = tr.pose(t - 0.5)
        v = p1 - p0
        sog = float(np.hypot(*v))
        course = float(math.atan2(v[1], v[0])) if sog > 1e-6 else psi
        out.append(Obstacle(mmsi=tr.mmsi, t_report=t, position=p, heading=psi, sog=sog, course=course,
                            polygon=tr.polygon, name=tr.name))
    return out


def reference_run(duration: float) -> tuple[list[tuple[float, np.ndarray, list[Obstacle]]], dict[str, float]]:
    """Closed loop of the default controller; returns the situations and a few evaluation figures."""
    path, x = pf_kiel_path()
    tracks = truth_tracks(DATA_DIR / "pf_kiel_traffic_truth.csv")
    mpc = PathFollowingNMPC(NMPCConfig())
    mpc.set_path(path)
    f = mpc.model.casadi_dynamics()
    fp = mpc.model.geometry.footprint
    situations = []
    t, dt = 0.0, mpc.cfg.dt
    min_sd, xs, fallbacks = np.inf, [], 0
    while t < duration - 1e-9:
        obs = obstacles_at(tracks, t)
        situations.append((t, x.copy(), obs))
        res = mpc.step(t, x, obs)
        fallbacks += res.fallback_used
        sol = solve_ivp(lambda tt, xx: np.asarray(f(xx, mpc.current_command(tt), np.zeros(3))).ravel(),
                        (t, t + dt), x, max_step=0.25, rtol=1e-7, dense_output=True)
        for tt in np.arange(t, t + dt, 0.5):  # true clearance on a 0.5 s grid
            xt = sol.sol(tt)
            xs.append(xt[:2])
            hull = transform_points(fp, xt[:3])
            for tr in tracks.values():
                min_sd = min(min_sd, signed_distance(hull, tr.polygon_at(tt)))
        x, t = sol.y[:, -1], t + dt
    figs = {"rms_cte_m": path.rms_cross_track_error(np.array(xs)), "min_signed_distance_m": float(min_sd),
            "fallbacks": float(fallbacks), "iterations": float(len(situations))}
    return situations, figs


class ProfiledNMPC(PathFollowingNMPC):
    """The shipped controller, recording per step the wall time IPOPT spent in the NLP's functions (CasADi's
    ``t_wall_nlp_*`` statistics, differenced solve by solve per NLP) and the rows of the NLP solved."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        self.fn_time = 0.0
        self.rows = 0
        self._fn_prev: dict[Any, float] = {}
        super().__init__(*args, **kw)

    def _solve_with(self, args, sel, lbg, ubg, which):  # type: ignore[no-untyped-def]
        out = super()._solve_with(args, sel, lbg, ubg, which)
        key = (which, "lam_g0" in args, None if sel is None else sel.variant)
        total = sum(float(v) for k, v in out.stats.items() if k.startswith("t_wall_nlp_"))
        self.fn_time += total - self._fn_prev.get(key, 0.0)
        self._fn_prev[key] = total
        self.rows = int(self._g.numel()) if sel is None else int(getattr(sel, "n_g", np.size(getattr(sel, "ig", []))))
        return out

    def prebuild(self) -> None:
        """The slot-sized NLPs only: the pair-sized ones are built on first use here, so that the table counts how
        many different ones a run needs (and ExactPatternNMPC never uses them)."""
        pairs, self.cfg.pair_variants = self.cfg.pair_variants, False
        try:
            super().prebuild()
        finally:
            self.cfg.pair_variants = pairs


class ExactPatternNMPC(ProfiledNMPC):
    """The bound of pair-sized NLPs: one NLP per exact pattern of enabled pairs, each block on its own stage's pose
    (no pose copies, no links, no selectors), built when the pattern first occurs (the patterns hardly repeat, so
    nearly every iteration builds one; the build is not counted in the solve)."""

    def _pair_selection(self, enabled, poses, exact=True):  # type: ignore[no-untyped-def]
        return super()._pair_selection(enabled, poses, exact=True)


class Replayer:
    """A fresh controller that re-solves recorded situations in order (``cfg_kw``: further NMPCConfig fields;
    ``exact_patterns``: :class:`ExactPatternNMPC`, with pair_variants) and records per iteration what it solved
    and how long it took (:func:`summary` makes the row's figures)."""

    def __init__(self, form: ConstraintForm, culling: bool, n: int, k_max: int | None = None,
                 slot_variants: bool = True, warm_start_duals: bool | None = None, exact_patterns: bool = False,
                 **cfg_kw: Any) -> None:
        path, _ = pf_kiel_path()
        cfg = replace(NMPCConfig(constraint_form=form, culling=culling, slot_variants=slot_variants), **cfg_kw)
        if warm_start_duals is not None:
            cfg = replace(cfg, warm_start_duals=warm_start_duals)
        if k_max is not None:  # fewer obstacle slots than the default (k_max = 0: the NLP without collision avoidance)
            cfg = replace(cfg, k_max=k_max)
        if exact_patterns:
            cfg = replace(cfg, pair_variants=True)
        self.mpc = mpc = (ExactPatternNMPC if exact_patterns else ProfiledNMPC)(cfg)
        mpc.set_path(path)
        mpc.prebuild()  # the slot-sized NLPs: their one-off build is not part of any iteration
        keys = ("solve", "cull", "fallback", "free", "dual_before", "dual_after", "present", "iters", "nlp",
                "acceptable", "solver_fallback", "fn", "rows", "built", "build_time",
                *(f"culled_{rule}" for rule in FACE_RULES))
        self.a = {k: np.zeros(n) for k in keys}
        self.a["u"] = np.zeros((n, cfg.N + 1))
        self.a["counts"] = np.zeros((n, mpc._collision.n_stages))  # enabled pairs per stage (kept slots only)

    def step(self, i: int, situation: tuple[float, np.ndarray, list[Obstacle]]) -> None:
        t, x, obs = situation
        mpc, a = self.mpc, self.a
        mpc.fn_time = 0.0
        n_built = len(mpc._variants)
        t_step = time.perf_counter()
        r = mpc.step(t, x, obs)
        wall = time.perf_counter() - t_step
        a["built"][i] = len(mpc._variants) - n_built
        a["build_time"][i] = max(wall - r.solve_time - r.cull_time, 0.0) if a["built"][i] else 0.0
        a["fn"][i], a["rows"][i] = mpc.fn_time, mpc.rows
        if mpc._collision.kept_slots.size:
            a["counts"][i] = mpc._collision.enabled_pairs().sum(axis=1)
        a["u"][i] = r.u_plan[:, 0]
        a["acceptable"][i] = r.solver_status == "Solved_To_Acceptable_Level"
        a["solver_fallback"][i] = r.solver_fallback
        a["solve"][i], a["cull"][i], a["fallback"][i] = r.solve_time, r.cull_time, r.fallback_used
        a["free"][i], a["iters"][i], a["nlp"][i] = r.n_free_vars, r.iterations, r.n_nlp_vars
        a["dual_before"][i], a["dual_after"][i], a["present"][i] = r.n_dual_before, r.n_dual_after, \
            r.n_obstacles_before > 0
        for rule in FACE_RULES:
            a[f"culled_{rule}"][i] = r.culled_by.get(rule, 0)

    def result(self) -> dict[str, np.ndarray | float]:
        return {**self.a, "n_w": float(self.mpc.n_w), "n_core_w": float(self.mpc.n_core_w)}


def replay(form: ConstraintForm, culling: bool, situations, **kw: Any) -> dict[str, np.ndarray | float]:
    """Re-solve the recorded situations in order with a fresh controller (:class:`Replayer`)."""
    rp = Replayer(form, culling, len(situations), **kw)
    for i, sit in enumerate(situations):
        rp.step(i, sit)
    return rp.result()


def interleaved_replays(variants: dict[str, dict], situations, repeats: int) -> dict[str, dict]:
    """As :func:`best_replays`, but interleaved per iteration: ``repeats`` controllers per variant all solve
    situation i before any solves i + 1, so a slow stretch of the shared host hits every variant alike."""
    reps = {name: [Replayer(n=len(situations), **kw) for _ in range(repeats)] for name, kw in variants.items()}
    for i, sit in enumerate(situations):
        for r in range(repeats):
            for name in variants:
                reps[name][r].step(i, sit)
    return {name: summary(combined([rp.result() for rp in rs])) for name, rs in reps.items()}


def summary(a: dict[str, np.ndarray | float]) -> dict[str, float | dict[str, np.ndarray]]:
    """The row's figures from the per-iteration arrays of :func:`replay` (or of :func:`combined`)."""
    solve, cull, iters, nlp = (np.asarray(a[k]) for k in ("solve", "cull", "iters", "nlp"))
    it = solve + cull
    with_obs = np.asarray(a["present"]) > 0
    dual_b, dual_a = np.asarray(a["dual_before"]), np.asarray(a["dual_after"])
    return {
        "solve_med": 1e3 * np.median(solve), "solve_p95": 1e3 * np.percentile(solve, 95),
        "solve_max": 1e3 * solve.max(), "cull_med": 1e3 * np.median(cull), "cull_p95": 1e3 * np.percentile(cull, 95),
        "it_med": 1e3 * np.median(it), "it_p95": 1e3 * np.percentile(it, 95), "it_max": 1e3 * it.max(),
        "fallbacks": float(np.sum(a["fallback"])), "n_w": float(a["n_w"]), "free_med": float(np.median(a["free"])),
        "nlp_med": float(np.median(nlp)), "nlp_mean": float(np.mean(nlp)),
        "dual_before": float(dual_b[with_obs].mean()) if with_obs.any() else 0.0,
        "dual_after": float(dual_a[with_obs].mean()) if with_obs.any() else 0.0,
        "cull_sum": float(cull.sum()), "solve_sum": float(solve.sum()),
        "solve_sum_but_max": float(solve.sum() - solve.max()), "iters_med": float(np.median(iters)),
        "iters_max": float(iters.max()), "iters_sum": float(iters.sum()),
        "acceptable": float(np.sum(a["acceptable"])),
        # per iteration, for the split of the totals; slot: the NLP solved had an obstacle slot
        "per_it": {"solve": solve, "cull": cull, "iters": iters, "slot": nlp > float(a["n_core_w"]),
                   "u": np.asarray(a.get("u", np.zeros((len(solve), 0)))), "fallback": np.asarray(a["fallback"]),
                   "solver_fallback": np.asarray(a["solver_fallback"]), "fn": np.asarray(a["fn"]),
                   "rows": np.asarray(a["rows"]), "nlp": nlp, "built": np.asarray(a["built"]),
                   "build_time": np.asarray(a["build_time"]),
                   "counts": np.asarray(a.get("counts", np.zeros((len(solve), 0))))},
    }


def combined(runs: list[dict[str, np.ndarray | float]]) -> dict[str, np.ndarray | float]:
    """Replays of one variant as one: per iteration the lowest solve and culling time of the replays (the
    solves are the same in each, so the spread is the host's: other machines share its cores, and a slow
    stretch would otherwise decide a row's totals); the rest from the first replay."""
    out = dict(runs[0])
    out["solver_fallback"] = np.max(np.stack([np.asarray(r["solver_fallback"]) for r in runs]), axis=0)
    for key in ("solve", "cull"):
        out[key] = np.min(np.stack([np.asarray(r[key]) for r in runs]), axis=0)
    # the function time of the replay with the lowest solve time of the iteration
    best = np.argmin(np.stack([np.asarray(r["solve"]) for r in runs]), axis=0)
    out["fn"] = np.stack([np.asarray(r["fn"]) for r in runs])[best, np.arange(best.size)]
    return out


def best_replays(variants: dict[str, dict], situations, repeats: int) -> dict[str, dict]:
    """Per variant (keyword arguments of :func:`replay`), the figures of ``repeats`` replays combined per
    iteration (:func:`combined`); the variants' replays interleaved, so that a change of the host's speed hits
    them alike. Prints how many iterations differ in IPOPT iterations between the replays (0 expected)."""
    runs: dict[str, list[dict[str, np.ndarray | float]]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, kw in variants.items():
            runs[name].append(replay(situations=situations, **kw))
    for name, rs in runs.items():
        differ = sum(int(np.sum(np.asarray(r["iters"]) != np.asarray(rs[0]["iters"]))) for r in rs[1:])
        if differ:
            print(f"  {name}: {differ} iterations solved with other IPOPT iteration counts between replays")
    return {name: summary(combined(rs)) for name, rs in runs.items()}


def solver_table(situations, figs: dict[str, float], args: argparse.Namespace, load: float) -> None:
    """Section ``mpc_solvers``: per form, IPOPT and fatrop, culling on and off, on the iterations where culling
    leaves an obstacle slot (the encounter phase) and on all of them; the rows of one form interleaved."""
    forms = [ConstraintForm(f) for f in args.forms.split(",")] if args.forms else list(ConstraintForm)
    md = [
        "## NMPC solvers: IPOPT against fatrop, encounter phase first (scripts/bench_mpc.py --solvers)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start (a 2-core host shared with other work: read the "
        "ratios, measured in one run with the rows of a form interleaved, before the absolute times)",
        "",
        f"Situations: {len(situations)} MPC iterations of a {args.duration:.0f} s closed loop on the `pf_kiel` path "
        f"(reference run: RMS {figs['rms_cte_m']:.2f} m, min signed distance {figs['min_signed_distance_m']:.2f} m). "
        "*Encounter*: the iterations whose culling leaves an obstacle slot in the NLP (IPOPT, culling on, decides "
        "the set; the same iterations in every row). Times in ms, per iteration the lowest of "
        f"{args.repeats} replays; *iteration* = NLP solve + obstacle preparation and culling. *fatrop->IPOPT*: "
        "solves where fatrop's result was not usable or unsafe and IPOPT solved again (its time counted). "
        "*plan diff*: largest difference of the planned rudder to IPOPT's (same form and culling), deg. fatrop runs "
        "without culling only: with culling it hangs inside its first iteration on one of these situations (no "
        "time limit of its own, so the IPOPT fallback cannot catch it; docs/MPC.md); "
        f"fatrop rows for: {args.fatrop_forms} (without culling it hangs at t = 64 s with signed_distance).",
        "",
        "| form | solver | culling | encounter: iterations | solve median | iteration median | iteration p95 | "
        "solve total | IPOPT/fatrop it. median | whole run: solve median | iteration median | iteration p95 | "
        "solve total | fatrop->IPOPT | fallbacks | plan diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ratios: list[str] = []
    t_start = time.perf_counter()
    for form in forms:
        # fatrop with culling hangs inside its first iteration on a recorded situation (t = 4.9 s, docs/MPC.md),
        # so it runs without culling only (--fatrop-culling adds that row for a situation set that does not hang)
        pairs = [("ipopt", "on"), ("ipopt", "off")]
        if args.fatrop_forms == "all" or form.value in args.fatrop_forms.split(","):
            pairs.append(("fatrop", "off"))
        variants = {f"{sv}_{c}": dict(form=form, culling=c == "on", solver=sv) for sv, c in pairs}
        if args.fatrop_culling:
            variants["fatrop_on"] = dict(form=form, culling=True, solver="fatrop")
        best = best_replays(variants, situations, args.repeats)
        enc = best["ipopt_on"]["per_it"]["slot"]
        for name, r in best.items():
            sv, c = name.split("_")
            pi = r["per_it"]
            it = pi["solve"] + pi["cull"]
            diff = np.rad2deg(np.abs(pi["u"] - best[f"ipopt_{c}"]["per_it"]["u"]).max())

            def ms(v: np.ndarray, q: float | None = None) -> str:
                if v.size == 0:
                    return "-"
                return f"{1e3 * (np.median(v) if q is None else np.percentile(v, q)):.1f}"

            md.append(f"| {form.value} | {sv} | {c} | {int(enc.sum())} | {ms(pi['solve'][enc])} | {ms(it[enc])} | "
                      f"{ms(it[enc], 95)} | {1e3 * pi['solve'][enc].sum():.0f} | "
                      f"{np.median(pi['iters'][enc]) if enc.any() else 0:.0f} | {ms(pi['solve'])} | {ms(it)} | "
                      f"{ms(it, 95)} | {1e3 * pi['solve'].sum():.0f} | {int(pi['solver_fallback'].sum())} | "
                      f"{int(pi['fallback'].sum())} | {diff:.2g} |")
            print(md[-1])
        for c in ("on", "off"):
            if f"fatrop_{c}" not in best:
                continue
            f_, i_ = best[f"fatrop_{c}"]["per_it"], best[f"ipopt_{c}"]["per_it"]
            ratios.append(f"{form.value} culling {c}: fatrop/IPOPT solve on the encounter iterations, median "
                          f"{np.median(f_['solve'][enc]) / np.median(i_['solve'][enc]):.2f}, total "
                          f"{f_['solve'][enc].sum() / i_['solve'][enc].sum():.2f}; whole run total "
                          f"{f_['solve'].sum() / i_['solve'].sum():.2f}")
        for sv in ("ipopt", "fatrop"):
            if f"{sv}_on" not in best:
                continue
            on, off = best[f"{sv}_on"]["per_it"], best[f"{sv}_off"]["per_it"]
            it_on = on["solve"] + on["cull"]
            ratios.append(f"{form.value} {sv}: on the encounter iterations solve with culling over without, median "
                          f"{np.median(on['solve'][enc]) / np.median(off['solve'][enc]):.2f}, total "
                          f"{on['solve'][enc].sum() / off['solve'][enc].sum():.2f}; iteration with culling over "
                          f"solve without, median {np.median(it_on[enc]) / np.median(off['solve'][enc]):.2f}")
    md += ["", "Ratios (same run):", ""] + [f"- {r}" for r in ratios]
    print(f"solver table: {time.perf_counter() - t_start:.0f} s wall")
    for r in ratios:
        print(r)
    emit_section("mpc_solvers", md, write=not args.no_write)


def pairs_table(situations, figs: dict[str, float], args: argparse.Namespace, load: float) -> None:
    """Section ``mpc_pairs``: per form, the slot-sized NLPs (shipped), the pair-sized NLPs (``pair_variants``), the
    NLP of each exact pattern (the bound) and no culling, on the iterations where culling leaves an obstacle slot
    (the encounter phase) and on all; the rows of one form interleaved; where each solve's time goes."""
    forms = [ConstraintForm(f) for f in args.forms.split(",")] if args.forms else list(ConstraintForm)
    names = {"slots": "slot-sized (shipped)", "pairs": "pair-sized (`pair_variants`)",
             "exact": "one NLP per exact pattern (bound)", "off": "no culling"}
    md = [
        "## NMPC: NLPs without the culled pairs, encounter phase first (scripts/bench_mpc.py --pairs)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start (a 2-core host shared with other work: read the "
        "ratios, measured in one run with the rows of a form interleaved, before the absolute times)",
        "",
        f"Situations: {len(situations)} MPC iterations of a {args.duration:.0f} s closed loop on the `pf_kiel` path "
        f"(reference run: RMS {figs['rms_cte_m']:.2f} m, min signed distance {figs['min_signed_distance_m']:.2f} m). "
        "IPOPT, culling on unless *no culling*. NLPs: *slot-sized*: the kept slots' blocks at every stage, a pair "
        "that culling disables keeps its rows (unbounded) and its variables (fixed); *pair-sized*: only the enabled "
        "pairs, each on a pose copy with 3 linear rows picking its stage (one-hot parameters), one NLP per number of "
        "enabled pairs, cached; *exact pattern*: only the enabled pairs, each on its stage's pose (nothing extra), "
        "one NLP per pattern, built when the pattern first occurs (not counted in the solve). *Encounter*: the "
        "iterations whose culling leaves an obstacle slot (decided by the slot-sized row; the same iterations in "
        "every row). Times in ms, per iteration the lowest of "
        f"{args.repeats} replays, the rows' replays interleaved iteration by iteration; *iteration* = NLP solve + "
        "obstacle preparation and culling; *functions* / *rest*: "
        "the solve's time in the NLP's functions (CasADi's `t_wall_nlp_*`) and the rest (IPOPT with MUMPS, set-up "
        "included), per IPOPT iteration; *NLPs built*: over the whole run, with their median build time; *plan "
        "diff*: largest difference of the planned rudder to the slot-sized row's, deg.",
        "",
        "| form | NLP | encounter: iterations | solve median | iteration median | iteration p95 | solve total | "
        "IPOPT it. total | functions / rest per IPOPT it. | NLP vars / rows median | whole run: solve total | "
        "iteration median | NLPs built (median ms) | fallbacks | plan diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ratios: list[str] = []
    t_start = time.perf_counter()
    for form in forms:
        variants = {"slots": dict(form=form, culling=True), "pairs": dict(form=form, culling=True, pair_variants=True),
                    "exact": dict(form=form, culling=True, exact_patterns=True),
                    "off": dict(form=form, culling=False)}
        best = interleaved_replays(variants, situations, args.repeats)
        enc = best["slots"]["per_it"]["slot"]
        for name, r in best.items():
            pi = r["per_it"]
            it = pi["solve"] + pi["cull"]
            diff = np.rad2deg(np.abs(pi["u"] - best["slots"]["per_it"]["u"]).max())
            n_it = pi["iters"][enc].sum()
            fn, rest = pi["fn"][enc].sum(), (pi["solve"] - pi["fn"])[enc].sum()
            built = pi["built"] > 0
            bt = f"{int(pi['built'].sum())} ({1e3 * np.median(pi['build_time'][built]):.0f})" if built.any() else "0"

            def ms(v: np.ndarray, q: float | None = None) -> str:
                if v.size == 0:
                    return "-"
                return f"{1e3 * (np.median(v) if q is None else np.percentile(v, q)):.1f}"

            md.append(f"| {form.value} | {names[name]} | {int(enc.sum())} | {ms(pi['solve'][enc])} | {ms(it[enc])} | "
                      f"{ms(it[enc], 95)} | {1e3 * pi['solve'][enc].sum():.0f} | {int(n_it)} | "
                      f"{1e3 * fn / max(n_it, 1):.2f} / {1e3 * rest / max(n_it, 1):.2f} | "
                      f"{np.median(pi['nlp'][enc]):.0f} / {np.median(pi['rows'][enc]):.0f} | "
                      f"{1e3 * pi['solve'].sum():.0f} | {ms(it)} | {bt} | {int(pi['fallback'].sum())} | {diff:.2g} |")
            print(md[-1])
        sl, off = best["slots"]["per_it"], best["off"]["per_it"]
        for name in ("pairs", "exact"):
            o = best[name]["per_it"]
            ratios.append(f"{form.value}: {names[name]} over slot-sized on the encounter iterations: solve median "
                          f"{np.median(o['solve'][enc]) / np.median(sl['solve'][enc]):.2f}, total "
                          f"{o['solve'][enc].sum() / sl['solve'][enc].sum():.2f}, functions "
                          f"{o['fn'][enc].sum() / sl['fn'][enc].sum():.2f}, rest "
                          f"{(o['solve'] - o['fn'])[enc].sum() / (sl['solve'] - sl['fn'])[enc].sum():.2f}; with "
                          f"culling over without (solve totals) {o['solve'][enc].sum() / off['solve'][enc].sum():.2f} "
                          f"(slot-sized {sl['solve'][enc].sum() / off['solve'][enc].sum():.2f})")
    # how often a cache of NLPs keyed by the enabled pairs per bin of W stages would have to build (W = 1: the exact
    # per-stage counts; W = N: the number of enabled pairs, the pair-sized NLPs' key), signed distance's slot-sized row
    counts = best["slots"]["per_it"]["counts"][enc]
    n_st = counts.shape[1]
    keys = {W: len({tuple(np.add.reduceat(c, np.arange(0, n_st, W)).astype(int)) for c in counts})
            for W in (1, 2, 4, 7, n_st)}
    md += ["", "Ratios (same run):", ""] + [f"- {r}" for r in ratios]
    md += ["", f"Cache keys on the {int(enc.sum())} encounter iterations ({forms[-1].value}): enabled pairs counted "
           "per bin of W stages take " + ", ".join(f"{v} different values for W = {W}" for W, v in keys.items()) +
           f" (W = {n_st}: the number of enabled pairs, the pair-sized NLPs' key; W = 1: pairs per stage). Only the "
           "total repeats, so a cache keyed by where the pairs are would build an NLP in almost every iteration."]
    print(md[-1])
    print(f"pairs table: {time.perf_counter() - t_start:.0f} s wall")
    for r in ratios:
        print(r)
    emit_section("mpc_pairs", md, write=not args.no_write)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=400.0, help="simulated time of the situations (s)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write docs/BENCHMARKS.md")
    ap.add_argument("--repeats", type=int, default=2, help="replays per row; per iteration the lowest time is kept")
    ap.add_argument("--solvers", action="store_true",
                    help="only the table of IPOPT against fatrop per form (section mpc_solvers), encounter phase first")
    ap.add_argument("--fatrop-culling", action="store_true", help="with --solvers: also fatrop with culling")
    ap.add_argument("--fatrop-forms", default="all",
                    help="with --solvers: the forms with fatrop rows (comma-separated, default all)")
    ap.add_argument("--forms", default="",
                    help="with --solvers or --pairs: comma-separated constraint forms (default: all)")
    ap.add_argument("--pairs", action="store_true",
                    help="only the table of the NLPs without culled pairs per form (section mpc_pairs), encounter "
                         "phase first")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    situations, figs = reference_run(args.duration)
    print(f"reference closed loop: {len(situations)} MPC iterations in {time.perf_counter() - t0:.1f} s wall; "
          f"RMS cross-track {figs['rms_cte_m']:.2f} m, min signed distance {figs['min_signed_distance_m']:.2f} m, "
          f"fallbacks {int(figs['fallbacks'])}")
    if args.solvers:
        solver_table(situations, figs, args, load)
        return
    if args.pairs:
        pairs_table(situations, figs, args, load)
        return
    rows = []
    for form in ConstraintForm:
        variants = {"on": dict(form=form, culling=True), "off": dict(form=form, culling=False)}
        if form is ConstraintForm.SIGNED_DISTANCE:
            # the same with one NLP of all slots (slot_variants off), and its floors: 0 or 1 obstacle slot
            variants["single"] = dict(form=form, culling=True, slot_variants=False)
            # culling without the vessel-face rule (7.61b)
            variants["no_vessel_faces"] = dict(form=form, culling=True, cull_backface_vessel=False)
            for k in (0, 1):
                variants[f"floor{k}"] = dict(form=form, culling=True, k_max=k, slot_variants=False)
            # IPOPT's dual warm start against none, with and without culling
            for c in (True, False):
                for w in (False, True):
                    variants[f"wsd{int(w)}_{'on' if c else 'off'}"] = dict(form=form, culling=c, warm_start_duals=w)
        best = best_replays(variants, situations, args.repeats)
        if form is ConstraintForm.SIGNED_DISTANCE:
            single = best["single"]
            no_vf = best["no_vessel_faces"]
            floor = {k: best[f"floor{k}"] for k in (0, 1)}
            wsd = {(c, w): best[f"wsd{int(w)}_{'on' if c else 'off'}"] for c in (True, False) for w in (False, True)}
        res = {True: best["on"], False: best["off"]}
        for c in (True, False):
            r = res[c]
            red = 100.0 * (1.0 - r["dual_after"] / r["dual_before"]) if r["dual_before"] else 0.0
            ratio = res[True]["cull_sum"] / res[False]["solve_sum"] if c else float("nan")
            nlp = res[True]["solve_sum"] / res[False]["solve_sum"] if c else float("nan")
            whole = (res[True]["cull_sum"] + res[True]["solve_sum"]) / res[False]["solve_sum"] if c else float("nan")
            rows.append((form.value, "on" if c else "off", r, red, ratio, nlp, whole))
            print(f"{form.value:26s} culling {'on ' if c else 'off'}: solve median {r['solve_med']:.1f} ms, p95 "
                  f"{r['solve_p95']:.1f}, max {r['solve_max']:.1f}; iteration median {r['it_med']:.1f} ms, p95 "
                  f"{r['it_p95']:.1f}; culling {r['cull_med']:.1f} ms median; fallbacks {int(r['fallbacks'])}; "
                  f"duals {r['dual_before']:.1f} -> {r['dual_after']:.1f} ({red:.1f} %)")
    print(f"signed_distance culling on, slot_variants off: solve median {single['solve_med']:.1f} ms, total "
          f"{single['solve_sum'] * 1e3:.0f} ms")
    for k, r in floor.items():
        print(f"k_max={k}: solve median {r['solve_med']:.1f} ms, total {r['solve_sum'] * 1e3:.0f} ms; iteration "
              f"total {(r['solve_sum'] + r['cull_sum']) * 1e3:.0f} ms")
    md = [
        "## NMPC path following (scripts/bench_mpc.py)",
        "",
        f"{machine_line()} · load average {load:.2f} at the start",
        "",
        f"Situations: {len(situations)} MPC iterations of a {args.duration:.0f} s closed loop on the `pf_kiel` path "
        f"among the synthetic `pf_kiel` traffic (ideal AIS from the true tracks); the reference run (signed "
        f"distance (7.56), culling on) had RMS cross-track error {figs['rms_cte_m']:.2f} m, minimum true signed "
        f"distance {figs['min_signed_distance_m']:.2f} m and {int(figs['fallbacks'])} fallbacks. Each row re-solves "
        "the same situations in order (warm-started from its own previous solution). Times in ms; "
        "*iteration* = NLP solve + obstacle preparation and culling. Duals: mean over iterations with obstacles of "
        "the dual variables (mu and lambda) before / after culling (Tab. 10.3). *NLP vars*: median / mean size of "
        "the NLP solved (slot-sized NLPs, `slot_variants`: an iteration whose culling or empty slots leave k < "
        "k_max slots with a free dual solves the NLP built with k slots; same solutions). *cull/solve(off)*: total "
        "culling time over total NLP time of the same form without culling; *solve(on)/solve(off)*: total NLP "
        "time with culling over that without; *iteration(on)/solve(off)*: total iteration time with culling over "
        "the NLP time without (the three readings of the target). *IPOPT it.*: iterations per solve (median / "
        f"max; less load-dependent than times). {args.repeats} replays per row, each iteration's time the lowest "
        "of them (the solves are the same in every replay); the replays of one form's rows (and, with "
        "signed_distance, of the rows with one NLP and of the floor) interleaved.",
        "",
        "| form | culling | solve median | solve p95 | solve max | iteration median | iteration p95 | "
        "culling median | IPOPT it. | fallbacks | decision vars (free median) | NLP vars | duals before -> after | "
        "reduction | cull/solve(off) | solve(on)/solve(off) | iteration(on)/solve(off) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def row(name: str, c: str, r: dict, red: float, ratio: float, nlp: float, whole: float) -> str:
        return (f"| {name} | {c} | {r['solve_med']:.1f} | {r['solve_p95']:.1f} | {r['solve_max']:.1f} | "
                f"{r['it_med']:.1f} | {r['it_p95']:.1f} | {r['cull_med']:.1f} | {int(r['iters_med'])} / "
                f"{int(r['iters_max'])} | {int(r['fallbacks'])} | {int(r['n_w'])} ({int(r['free_med'])}) | "
                f"{int(r['nlp_med'])} / {r['nlp_mean']:.0f} | {r['dual_before']:.1f} -> {r['dual_after']:.1f} | "
                f"{red:.1f} % | {'' if math.isnan(ratio) else f'{ratio:.2f}'} | "
                f"{'' if math.isnan(nlp) else f'{nlp:.2f}'} | {'' if math.isnan(whole) else f'{whole:.2f}'} |")

    for name, on_off, r, red, ratio, nlp, whole in rows:
        md.append(row(name, on_off, r, red, ratio, nlp, whole))
    off_sd = next(r for name, c, r, *_ in rows if name == ConstraintForm.SIGNED_DISTANCE.value and c == "off")
    s_red = 100.0 * (1.0 - single["dual_after"] / single["dual_before"]) if single["dual_before"] else 0.0
    s_nlp = single["solve_sum"] / off_sd["solve_sum"]
    md.append(row("signed_distance, one NLP with all slots (`slot_variants` off)", "on", single, s_red,
                  single["cull_sum"] / off_sd["solve_sum"], s_nlp,
                  (single["cull_sum"] + single["solve_sum"]) / off_sd["solve_sum"]))
    v_red = 100.0 * (1.0 - no_vf["dual_after"] / no_vf["dual_before"]) if no_vf["dual_before"] else 0.0
    md.append(row("signed_distance, without the vessel-face rule (7.61b) (`cull_backface_vessel` off)", "on", no_vf,
                  v_red, no_vf["cull_sum"] / off_sd["solve_sum"], no_vf["solve_sum"] / off_sd["solve_sum"],
                  (no_vf["cull_sum"] + no_vf["solve_sum"]) / off_sd["solve_sum"]))
    md += ["", "The same situations with fewer obstacle slots (form signed_distance, culling on, one NLP; the "
           "obstacles beyond the slots are ignored, so these rows are not safe controllers, only the cost floor of "
           "the NLP):", "",
           "| obstacle slots k_max | decision vars | solve median | solve total | iteration total |",
           "|---|---|---|---|---|"]
    for k, r in floor.items():
        md.append(f"| {k} | {int(r['n_w'])} | {r['solve_med']:.1f} | {r['solve_sum'] * 1e3:.0f} | "
                  f"{(r['solve_sum'] + r['cull_sum']) * 1e3:.0f} |")
    md += ["", "IPOPT's dual warm start (`mpc.warm_start_duals`, on by default: the previous solve's multipliers "
           "`lam_x`, `lam_g`, shifted by the elapsed MPC steps like the primal warm start, into an IPOPT with "
           "`warm_start_init_point`, only when the NLP has no obstacle rows and the same path window as the "
           "previous solve), form signed_distance, the same situations (replays interleaved with the rows above):",
           "",
           "| culling | dual warm start | IPOPT iterations (total) | solve total | solve median | solve p95 | "
           "solved to acceptable level only | fallbacks |", "|---|---|---|---|---|---|---|---|"]
    for (c, w), r in wsd.items():
        md.append(f"| {'on' if c else 'off'} | {'on' if w else 'off'} | {int(r['iters_sum'])} | "
                  f"{r['solve_sum'] * 1e3:.0f} | {r['solve_med']:.1f} | {r['solve_p95']:.1f} | "
                  f"{int(r['acceptable'])} | {int(r['fallbacks'])} |")
    md += ["", "Solve with culling over solve without, both without / both with the dual warm start: totals "
           f"{wsd[True, False]['solve_sum'] / wsd[False, False]['solve_sum']:.2f} / "
           f"{wsd[True, True]['solve_sum'] / wsd[False, True]['solve_sum']:.2f}, medians "
           f"{wsd[True, False]['solve_med'] / wsd[False, False]['solve_med']:.2f} / "
           f"{wsd[True, True]['solve_med'] / wsd[False, True]['solve_med']:.2f}."]
    on = [r for r in rows if r[1] == "on"]
    off_sum = {name: r["solve_sum"] for name, c, r, *_ in rows if c == "off"}
    lo_off, hi_off = min(off_sum.values()), max(off_sum.values())
    f0 = floor[0]["solve_sum"]
    cull_tot = [r[2]["cull_sum"] for r in on]
    off_med = {name: r["solve_med"] for name, c, r, *_ in rows if c == "off"}
    med_nlp = [r[2]["solve_med"] / off_med[r[0]] for r in on]
    med_it = [r[2]["it_med"] / off_med[r[0]] for r in on]
    off_but_max = {name: r["solve_sum_but_max"] for name, c, r, *_ in rows if c == "off"}
    but_max = [r[2]["solve_sum_but_max"] / off_but_max[r[0]] for r in on]
    # whole iterations with culling against whole iterations without (the NLP and its obstacle preparation both)
    off_it = {name: r for name, c, r, *_ in rows if c == "off"}
    it_it_med = [r[2]["it_med"] / off_it[r[0]]["it_med"] for r in on]
    it_it_sum = [(r[2]["solve_sum"] + r[2]["cull_sum"]) / (off_it[r[0]]["solve_sum"] + off_it[r[0]]["cull_sum"])
                 for r in on]
    med_ok = all(r[2]["it_med"] <= 20.0 for r in on)
    p95_ok = all(r[2]["it_p95"] <= 100.0 for r in on)
    md += ["", "Targets: iteration median <= 20 ms and p95 <= 100 ms with culling "
           f"({'met' if med_ok and p95_ok else 'not met'} by every form: medians "
           f"{min(r[2]['it_med'] for r in on):.1f}-{max(r[2]['it_med'] for r in on):.1f} ms, p95 "
           f"{min(r[2]['it_p95'] for r in on):.1f}-{max(r[2]['it_p95'] for r in on):.1f} ms); culling at most half "
           "the solve time without: read as the culling's own cost (cull/solve(off) <= 0.5) met by "
           f"{sum(r[4] <= 0.5 for r in on)} of {len(on)} forms; read as the NLP with culling (solve(on)/solve(off) "
           f"<= 0.5) met by {sum(r[5] <= 0.5 for r in on)} of {len(on)} forms "
           f"({min(r[5] for r in on):.2f}-{max(r[5] for r in on):.2f}; {s_nlp:.2f} with one NLP of all slots; "
           f"{min(but_max):.2f}-{max(but_max):.2f} without each row's largest solve, which can be one solve that "
           f"hit the 0.5 s budget); read "
           "as the whole iteration with culling (iteration(on)/solve(off) <= 0.5) met by "
           f"{sum(r[6] <= 0.5 for r in on)} of {len(on)} forms ({min(r[6] for r in on):.2f}-"
           f"{max(r[6] for r in on):.2f}). The same two readings on the medians instead of the totals (the "
           "iteration target above is stated on medians): solve median with culling over solve median without "
           f"{min(med_nlp):.2f}-{max(med_nlp):.2f} (<= 0.5 for {sum(v <= 0.5 for v in med_nlp)} of {len(on)} "
           f"forms), iteration median with culling over solve median without {min(med_it):.2f}-{max(med_it):.2f} "
           f"(<= 0.5 for {sum(v <= 0.5 for v in med_it)} of {len(on)}). Read as whole iterations with culling "
           "over whole iterations without (both prepare their obstacles; without culling that is the polygons, "
           f"parameters, bounds and dual guess): medians {min(it_it_med):.2f}-{max(it_it_med):.2f} (<= 0.5 for "
           f"{sum(v <= 0.5 for v in it_it_med)} of {len(on)}), totals {min(it_it_sum):.2f}-{max(it_it_sum):.2f} "
           f"(<= 0.5 for {sum(v <= 0.5 for v in it_it_sum)} of {len(on)}).",
           "",
           "What bounds the last two readings: IPOPT removes fixed variables but keeps the rows of a slot that is "
           "switched off, and CasADi evaluates every slot, so with one NLP of all slots culling shortens the solve "
           "far less than it removes duals; the slot-sized NLPs drop such slots. Below that, the NLP with no "
           f"obstacle slot at all needs {f0 * 1e3:.0f} ms over these {len(situations)} iterations, "
           f"{f0 / hi_off:.2f}-{f0 / lo_off:.2f} of the NLP time without culling (IPOPT's fixed cost per solve and "
           "per iteration on a 112-variable NLP), and obstacle preparation with culling costs "
           f"{min(cull_tot) * 1e3:.0f}-{max(cull_tot) * 1e3:.0f} ms in total, so the whole-iteration reading "
           f"(at most {0.5 * lo_off * 1e3:.0f}-{0.5 * hi_off * 1e3:.0f} ms) would need "
           f"{(f0 + min(cull_tot)) * 1e3:.0f} ms before any collision constraint is solved."]
    md += ["", "Where the totals go: the iterations split by what the culling leaves of the NLP (the culling-on row's "
           "NLP has an obstacle slot or not; the same iterations of the culling-off row solve the NLP of every slot "
           "with an obstacle present). Solve time total [ms] and IPOPT iterations, with / without culling:", "",
           "| form | iterations | culling leaves a slot: solve | its IPOPT it. | culling leaves none: solve | "
           "its IPOPT it. |", "|---|---|---|---|---|---|"]
    split: dict[str, list[float]] = {}
    for form in ConstraintForm:
        r_on = next(r for name, c, r, *_ in rows if name == form.value and c == "on")["per_it"]
        r_off = next(r for name, c, r, *_ in rows if name == form.value and c == "off")["per_it"]
        slot = r_on["slot"]
        cells = []
        for m in (slot, ~slot):
            cells += [f"{1e3 * r_on['solve'][m].sum():.0f} / {1e3 * r_off['solve'][m].sum():.0f}",
                      f"{int(r_on['iters'][m].sum())} / {int(r_off['iters'][m].sum())}"]
        md.append(f"| {form.value} | {int(slot.sum())} / {int((~slot).sum())} | " + " | ".join(cells) + " |")
        split[form.value] = [r_on["solve"][m].sum() / r_off["solve"][m].sum() if m.any() else math.nan
                             for m in (slot, ~slot)]

    def span(i: int) -> str:
        """The range of the split's column i over the forms ("no such iteration" if the group is empty)."""
        v = [r[i] for r in split.values() if not math.isnan(r[i])]
        return f"{min(v):.2f}-{max(v):.2f}" if v else "no such iteration"

    md += ["", "Culling's NLP time over that without it, in the iterations where culling leaves a slot: "
           f"{span(0)}; where it leaves none: {span(1)}. Where a slot is left, culling saves little: the IPOPT "
           "iterations are about those without culling (table), and an iteration of the NLP with culled slots is "
           "only somewhat cheaper than one of the full NLP (its slots' rows stay in IPOPT's KKT system even where "
           "every dual of a pair is fixed, docs/MPC.md); the totals' gain comes from the iterations culling "
           "empties."]
    emit_section("mpc", md, write=not args.no_write)


if __name__ == "__main__":
    main()
