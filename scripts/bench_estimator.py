#!/usr/bin/env python3
"""Estimator step times: predict (8.3a)-(8.3b) and iterated update (8.8)-(8.10) with gating and adaptive R.

For the lumped (9.4) and combined (9.10) models of Tab. 9.2 / 9.3 and the Mariner EKF (10.11), on the states
of a seeded synthetic run of the shared model (so the operating points are realistic):

- predict: one Euler step F, A from one casadi FunctionBuffer call + P- = A P A^T + G Q G^T dt;
- update: the stateful filter's update (N_iekf iterations, chi-square gate, EWMA R (8.20), (8.26));
- tick: one :meth:`Estimator.step` of the multi-rate core at 100 Hz with a measurement every 5th tick, averaged;
- for reference, one plain ``casadi.Function.__call__`` of the same F, A (numpy -> DM -> numpy).

Targets: predict <= 200 us, iterated update <= 500 us. Writes section ``estimator`` of
docs/BENCHMARKS.md. Each figure is from the best (lowest median) of ``--repeat`` interleaved runs: other engineers
share the 2 cores. Usage: ``python scripts/bench_estimator.py [--n 2000] [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from msv_estimator.config import EstimatorConfig, combined_config, lumped_config, mariner_config
from msv_estimator.ekf import ExtendedKalmanFilter
from msv_estimator.estimator import Estimator
from msv_estimator.models import build_model, initial_covariance, measurement_covariance
from msv_estimator.synthetic import SyntheticRun, run_estimator, simulate
from msv_model.cybership2 import CyberShip2
from msv_tools.benchmarks import machine_line, summarize, write_section


def _run_for(cfg: EstimatorConfig, seconds: float) -> SyntheticRun:
    if cfg.vessel == "mariner":
        from msv_model.mariner import Mariner

        return simulate(Mariner(), cfg.x0, [0.05], seconds, seed=1, dt=0.05, dt_y=0.05,
                        pose_std=np.array([3.87, 3.87, 0.32]))
    wind = (2.0, -np.pi / 2) if cfg.model.value == "combined" else None
    return simulate(CyberShip2(), cfg.x0, cfg.u0, seconds, seed=1, d_ned=np.array([0.3, -0.2, 0.02]),
                    true_wind=wind)


def bench(cfg: EstimatorConfig, n: int) -> dict[str, dict[str, float]]:
    model = build_model(cfg)
    run = _run_for(cfg, 10.0)
    X, _ = run_estimator(Estimator(cfg, model=model), run)  # realistic states and covariances
    kf = ExtendedKalmanFilter(model, X[-1], initial_covariance(cfg), measurement_covariance(cfg, model),
                              n_iter=cfg.iterations, adaptive=cfg.adaptive, alpha=cfg.alpha,
                              gate_probability=cfg.gate_probability)
    u = run.u[-1]
    channels = tuple(measurement_covariance(cfg, model).keys())
    y = model.measure(X[-1])[0][model.rows(channels)]
    t_pred, t_upd, t_call = np.zeros(n), np.zeros(n), np.zeros(n)
    x_ref, P_ref = kf.x.copy(), kf.P.copy()
    for i in range(n):
        kf.x, kf.P = x_ref.copy(), P_ref.copy()
        t0 = time.perf_counter()
        kf.predict(u, cfg.dt_ekf)
        t1 = time.perf_counter()
        kf.update(y, channels)
        t2 = time.perf_counter()
        model.fa(x_ref, u, cfg.dt_ekf)
        t3 = time.perf_counter()
        t_pred[i], t_upd[i], t_call[i] = t1 - t0, t2 - t1, t3 - t2
    # whole ticks of the multi-rate core (100 Hz, measurement every 5th tick)
    est = Estimator(cfg, model=model)
    w0 = time.perf_counter()
    run_estimator(est, run)
    tick = (time.perf_counter() - w0) / run.t.size
    return {
        "predict": summarize(t_pred),
        "update": summarize(t_upd),
        "casadi_call": summarize(t_call),
        "tick": {"median_us": 1e6 * tick},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="samples per figure")
    ap.add_argument("--repeat", type=int, default=5, help="interleaved runs; the best median is reported")
    opts = ap.parse_args()
    cases = [
        ("lumped (9.4), IEKF N=2, adaptive R", lumped_config()),
        ("combined (9.10), IEKF N=2, adaptive R, pose + wind", combined_config()),
        ("Mariner (10.11), EKF", mariner_config()),
    ]
    load0 = os.getloadavg()[0]
    best: dict[str, dict[str, dict[str, float]]] = {}
    for _ in range(opts.repeat):
        for name, cfg in cases:
            r = bench(cfg, opts.n)
            b = best.setdefault(name, r)
            for key in r:
                if r[key]["median_us"] < b[key]["median_us"]:
                    b[key] = r[key]
    rows = []
    for name, cfg in cases:
        r = best[name]
        rows.append((name, cfg, r))
        print(f"{name}: predict median {r['predict']['median_us']:.1f} us (p95 {r['predict']['p95_us']:.1f}), "
              f"update median {r['update']['median_us']:.1f} us (p95 {r['update']['p95_us']:.1f}), "
              f"tick {r['tick']['median_us']:.1f} us, plain casadi call {r['casadi_call']['median_us']:.1f} us")
    md = [
        "## Estimator (`scripts/bench_estimator.py`)",
        "",
        machine_line() + f" · load average (1 min) {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end",
        "",
        f"{opts.n} samples each, best median of {opts.repeat} interleaved runs (shared machine); "
        "predict = F, A (one casadi FunctionBuffer call) + P- = A P A^T + Q; update = "
        "iterated update with chi-square gate and EWMA R (8.20), (8.26); tick = mean wall time per tick of feeding "
        "a 10 s synthetic run through `Estimator.step` (measurement buffering, bookkeeping and the feeding loop "
        "included; CyberShip II: 100 Hz ticks, a measurement every 5th; Mariner: 20 Hz, a measurement each tick). "
        "Targets: predict <= 200 us, iterated update <= 500 us.",
        "",
        "| model | n_x | predict median / p95 [us] | update median / p95 [us] | tick mean [us] "
        "| plain `Function` call of F, A [us] |",
        "|---|---|---|---|---|---|",
    ]
    for name, cfg, r in rows:
        n_x = build_model(cfg).n_x
        md.append(
            f"| {name} | {n_x} | {r['predict']['median_us']:.1f} / {r['predict']['p95_us']:.1f} "
            f"| {r['update']['median_us']:.1f} / {r['update']['p95_us']:.1f} | {r['tick']['median_us']:.1f} "
            f"| {r['casadi_call']['median_us']:.1f} |"
        )
    md += [
        "",
        "The last column is what a predict would cost with `casadi.Function.__call__` (numpy -> DM -> numpy) "
        "instead of the bound FunctionBuffer.",
    ]
    write_section("estimator", "\n".join(md))
    print("written: docs/BENCHMARKS.md section 'estimator'")


if __name__ == "__main__":
    main()

