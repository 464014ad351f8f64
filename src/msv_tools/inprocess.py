"""The DP loop of a scenario run in one process without ROS: the same cores, built from the same scenario
file as the nodes build them, called in the order the lockstep protocol calls them.

It is the baseline of the middleware-cost benchmark (``scripts/bench_dp.py``): the ratio of its real-time
factor to the node graph's is what the ROS 2 transport costs. It is also a quick way to try parameters.

    python -m msv_tools.inprocess dp_lumped [--duration 35]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from msv_allocation.config import AllocationConfig
from msv_allocation.core import Allocator
from msv_controller.feedback_linearization import FeedbackLinearizationController, ReferencePoint, saturate
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_guidance.config import build_reference
from msv_model.capabilities import ForceModel, require_force_model
from msv_model.registry import make_vessel
from msv_sim.config import build_plant
from msv_tools import scenario as scenarios


def load_scenario(name_or_path: str | Path) -> dict[str, Any]:
    """The scenario document (name or path, found as :func:`msv_tools.scenario.find_scenario` finds it), for a
    caller that changes it before :func:`run_inprocess`."""
    doc, _, _ = scenarios.read_document(name_or_path)
    if "parameters" not in doc:
        raise scenarios.ScenarioError(f"{name_or_path}: not a scenario file (needs 'scenario:' and 'parameters:')")
    return doc


def resolve(scenario: str | Path | dict[str, Any] | scenarios.Scenario, duration: float | None = None,
            overrides: dict[str, dict[str, Any]] | None = None) -> scenarios.Scenario:
    """The scenario with every node's parameters resolved and checked as the launcher does (name, path,
    document or an already resolved scenario)."""
    if isinstance(scenario, scenarios.Scenario):
        return scenario
    return scenarios.load_scenario(scenario, overrides, duration=duration)


def node_parameters(scenario: dict[str, Any], node: str) -> dict[str, Any]:
    """Every resolved parameter of ``node`` (defaults, shared values and the file's)."""
    return scenarios.node_parameters_of(scenario, node)


@dataclass
class DPCores:
    """The cores of a DP loop, each built from the configuration its node would hold."""

    plant: Any  # msv_sim.core.Plant
    estimator: Estimator
    reference: Any  # the guidance's reference trajectory (evaluate(t) -> eta*, eta*', eta*'')
    controller: FeedbackLinearizationController
    allocator: Allocator
    model: ForceModel  # the controller's and the allocation's vessel model
    tau_min: np.ndarray  # controller output limits [N, N, N m] (FRD)
    tau_max: np.ndarray
    dt: float  # s, the plant's step
    final_time: float  # s


def build_dp_cores(sc: scenarios.Scenario, duration: float | None = None) -> DPCores:
    """Plant, estimator, guidance, controller and allocation of a resolved DP scenario (what its nodes build;
    every vessel model through :func:`msv_model.registry.make_vessel`, so a registered plug-in vessel runs here
    as in the graph)."""
    sim_cfg = sc.config("msv_sim")
    ccfg = sc.config("msv_controller")
    model = require_force_model(make_vessel(ccfg.vessel), "the DP controller and the allocation")
    return DPCores(
        plant=build_plant(sim_cfg),
        estimator=Estimator(sc.config("msv_estimator")),
        reference=build_reference(sc.config("msv_guidance")),
        controller=FeedbackLinearizationController(model, ccfg.control()),
        allocator=Allocator(model, sc.config("msv_allocation", AllocationConfig)),
        model=model,
        tau_min=np.asarray(ccfg.tau_min),
        tau_max=np.asarray(ccfg.tau_max),
        dt=float(sim_cfg.dt),
        final_time=float(duration if duration is not None else sim_cfg.final_time),
    )


@dataclass
class InprocessResult:
    t: np.ndarray  # (K,) sample times
    x: np.ndarray  # (K, 6) true state
    x_hat: np.ndarray  # (K, 6) estimate
    u: np.ndarray  # (K, n_u) allocated command
    wall_time: float  # s for the whole loop
    step_times: dict[str, np.ndarray]  # per part, s per step

    @property
    def real_time_factor(self) -> float:
        return float(self.t[-1] / self.wall_time) if self.wall_time > 0 else float("nan")


def run_inprocess(scenario: str | Path | dict[str, Any] | scenarios.Scenario,
                  duration: float | None = None,
                  observer: Callable[[Any, Estimator], None] | None = None) -> InprocessResult:
    """Run a DP scenario's loop in this process (plant, estimator, guidance, controller, allocation), each core
    built from the configuration its node would hold (:mod:`msv_tools.scenario`).

    ``scenario`` is a scenario name, a path, an already loaded (possibly modified) scenario mapping or a
    resolved :class:`~msv_tools.scenario.Scenario`. ``observer(out, est)``, if given, is called after every
    estimator tick with the plant's :class:`~msv_sim.core.StepOutput` and the estimator (read-only use: the
    consistency analysis reads P, the NIS and the adaptive R there, :mod:`msv_tools.consistency`).
    """
    cores = build_dp_cores(resolve(scenario, duration), duration)
    plant, est, reference, ctrl, alloc = cores.plant, cores.estimator, cores.reference, cores.controller, \
        cores.allocator
    tau_min, tau_max = cores.tau_min, cores.tau_max
    n = int(round(cores.final_time / cores.dt)) + 1
    t = np.empty(n)
    xs, xh, us = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, cores.model.n_u))
    parts = {k: np.empty(n) for k in ("sim", "estimator", "controller", "allocation")}
    wall0 = time.perf_counter()
    for k in range(n):
        w0 = time.perf_counter()
        out = plant.output()
        w1 = time.perf_counter()
        if out.pose_measurement is not None:
            est.add_measurement(Channel.POSE, out.t, out.pose_measurement)
        if out.wind_measurement is not None and Channel.WIND in est.channels:
            est.add_measurement(Channel.WIND, out.t, np.asarray(out.wind_measurement))
        est.step(out.t)
        if observer is not None:
            observer(out, est)
        x_hat = est.x[:6].copy()
        d_hat = est.disturbance
        wind = est.wind
        w2 = time.perf_counter()
        ref = ReferencePoint(*reference.evaluate(out.t))
        c = ctrl.compute(x_hat, ref, d_hat, None if wind is None else np.asarray(wind))
        tau, _ = saturate(c.tau_c, tau_min, tau_max)
        w3 = time.perf_counter()
        res = alloc.allocate(tau, x_hat)
        w4 = time.perf_counter()
        est.set_input(res.u, out.t)
        plant.set_command(res.u)
        t[k], xs[k], xh[k], us[k] = out.t, out.x, x_hat, res.u
        if k < n - 1:
            plant.step()
        w5 = time.perf_counter()
        parts["sim"][k] = (w1 - w0) + (w5 - w4)
        parts["estimator"][k] = w2 - w1
        parts["controller"][k] = w3 - w2
        parts["allocation"][k] = w4 - w3
    return InprocessResult(t, xs, xh, us, time.perf_counter() - wall0, parts)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="dp_lumped")
    ap.add_argument("--duration", type=float, default=None)
    a = ap.parse_args(argv)
    r = run_inprocess(a.scenario, a.duration)
    e = r.x[-1, :3]
    print(f"{a.scenario} in process: {r.t[-1]:.2f} s simulated in {r.wall_time:.2f} s wall "
          f"(real-time factor {r.real_time_factor:.2f}); final pose {np.round(e, 4).tolist()}")
    for name, s in r.step_times.items():
        print(f"  {name:<11} median {np.median(s) * 1e6:8.1f} us/step, mean {np.mean(s) * 1e6:8.1f}, "
              f"max {np.max(s) * 1e3:7.2f} ms")


if __name__ == "__main__":
    main()
