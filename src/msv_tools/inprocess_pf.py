"""The path-following loop of a PF scenario run in one process without ROS: simulator core (Mariner, random
wind, pose noise), EKF, AIS bridge core on the scenario's NMEA log, NMPC, built from the same scenario file as
the nodes build them and called in the order of the lockstep protocol.

A 400 s run takes ~14 s (the lockstep graph ~50 s), so it is the tool for questions that need many runs: how the
closed loop varies with the random wind and measurement noise (``scripts/bench_pf_seeds.py``), or what a
parameter does. It mirrors the graph, it does not replace it: the node graph's bag stays the evaluated record.

    python -m msv_tools.inprocess_pf pf_kiel [--seed 3] [--duration 400] [--set mpc.terminal_lookahead=60]

Protocol (as in the graph): every simulator step t the estimator takes the due pose measurement and steps;
the bridge steps at t_k = k / publish_rate with the own position of the latest estimate; the MPC keeps the
targets in :class:`~msv_controller.obstacle_memory.ObstacleMemory`, solves when t reaches its next MPC time
(with the node's ``obstacle_delay`` / ``obstacle_timeout``) and answers t with its plan at t (6.69).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from msv_ais_bridge.core import AisBridge
from msv_ais_bridge.node import DEFAULT_LOG
from msv_ais_bridge.traffic import TruthTrack, truth_tracks
from msv_controller.mpc_node import MPCNodeParams
from msv_controller.nmpc import NMPCConfig, PathFollowingNMPC, next_mpc_time
from msv_controller.obstacle_memory import ObstacleMemory
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_guidance.path import WaypointPath
from msv_model.capabilities import require_planning_model
from msv_model.registry import make_vessel
from msv_sim.config import build_plant
from msv_tools import scenario as scenarios
from msv_tools.dp_analysis import Series
from msv_tools.inprocess import load_scenario, resolve
from msv_tools.pf_analysis import TRUTH_CSV, min_signed_distances


@dataclass
class PFInprocessResult:
    t: np.ndarray  # (K,) simulator step times
    x: np.ndarray  # (K, 6) true state (NED / FRD)
    x_hat: np.ndarray  # (K, 6) estimate
    u: np.ndarray  # (K, 1) rudder command
    statuses: list[str]  # MPC status per solve
    rms_cross_track: float  # m, (10.13)-(10.14) of the true position over every step
    min_signed_distance: dict[int, tuple[float, float]]  # per MMSI (m, t) of the true hulls
    names: dict[int, str]
    wall_time: float
    solve_times: list[float] = dataclasses.field(default_factory=list)  # s, MPCResult.solve_time per solve

    @property
    def closest(self) -> tuple[float, float, str]:
        """(minimum true signed distance over all targets, its time, the target's name or MMSI)."""
        if not self.min_signed_distance:
            return float("inf"), float("nan"), ""
        m, (d, t) = min(self.min_signed_distance.items(), key=lambda kv: kv[1][0])
        return d, t, self.names.get(m) or str(m)


def scenario_with(scenario: str | Path | dict[str, Any], seed: int | None = None,
                  overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """A copy of the scenario with the simulator's seed set to ``seed`` and the estimator's to ``seed + 1000``
    (independent streams) and ``{node: {param: value}}`` overrides applied."""
    sc = load_scenario(scenario) if not isinstance(scenario, dict) else scenario
    sc = yaml.safe_load(yaml.safe_dump(sc))  # deep copy
    params = sc["parameters"]
    if seed is not None:
        params.setdefault("msv_sim", {}).setdefault("ros__parameters", {})["seed"] = int(seed)
        params.setdefault("msv_estimator", {}).setdefault("ros__parameters", {})["seed"] = int(seed) + 1000
    for node, values in (overrides or {}).items():
        if node == "shared":  # values several nodes take (msv_tools.scenario.SHARED)
            sc.setdefault("shared", {}).update(values)
            continue
        params.setdefault(node, {}).setdefault("ros__parameters", {}).update(values)
    return sc


def mpc_configs(scenario: str | Path | dict[str, Any] | scenarios.Scenario) -> tuple[MPCNodeParams, NMPCConfig]:
    """The ``msv_mpc`` node's own parameters and its ``mpc.*`` NMPCConfig, as the node reads them."""
    sc = resolve(scenario)
    return sc.config("msv_mpc", MPCNodeParams), sc.config("msv_mpc", "mpc.")


def run_pf_inprocess(scenario: str | Path | dict[str, Any] | scenarios.Scenario, duration: float | None = None,
                     truth_csv: str | Path = TRUTH_CSV,
                     path_changes: Sequence[tuple[float, WaypointPath]] = ()) -> PFInprocessResult:
    """Run a PF scenario's loop in this process; see the module docstring for the protocol. Each core is built
    from the configuration its node would hold (:mod:`msv_tools.scenario`). ``path_changes``: ``(t, path)``
    pairs, each path given to the MPC at the first step at or after ``t`` (as a ``guidance/waypoints_in``
    message republished on ``guidance/path`` reaches the MPC node; the result's RMS is of the last path)."""
    sc = resolve(scenario, duration)
    sim_cfg = sc.config("msv_sim")
    plant = build_plant(sim_cfg)
    est = Estimator(sc.config("msv_estimator"))
    bcfg = sc.config("msv_ais_bridge")
    if not bcfg.source_path:
        bcfg = dataclasses.replace(bcfg, source_path=str(DEFAULT_LOG))
    bridge = AisBridge(bcfg.source(), bcfg.tracker())
    ncfg, mcfg = mpc_configs(sc)
    model = require_planning_model(make_vessel(ncfg.vessel), "the path-following NMPC")
    mpc = PathFollowingNMPC(mcfg, model)
    wp = sc.config("msv_guidance").waypoints or ncfg.waypoints
    mpc.set_path(WaypointPath.from_waypoints(np.reshape(np.asarray(wp, dtype=float), (-1, 2))))
    memory = ObstacleMemory()
    final = float(duration if duration is not None else sim_cfg.final_time)
    n = int(round(final / sim_cfg.dt)) + 1
    t_arr, xs, xh, us = np.empty(n), np.empty((n, 6)), np.empty((n, 6)), np.empty((n, model.n_u))
    statuses: list[str] = []
    solve_times: list[float] = []
    next_solve, k_ais = 0.0, 0
    changes = sorted(path_changes, key=lambda c: c[0])
    wall0 = time.perf_counter()
    for k in range(n):
        out = plant.output()
        t = out.t
        if out.pose_measurement is not None:
            est.add_measurement(Channel.POSE, t, out.pose_measurement)
        est.step(t)
        x_hat = est.x[:6].copy()
        while k_ais / bcfg.publish_rate <= t + 1e-9:  # the bridge's 1 Hz snapshots, t_k = k / rate
            snap = bridge.step(k_ais / bcfg.publish_rate, x_hat[:2])
            memory.delete(snap.deleted)
            memory.add(snap.obstacles)
            k_ais += 1
        while changes and changes[0][0] <= t + 1e-9:
            mpc.set_path(changes.pop(0)[1])
            next_solve = t  # the MPC node solves at the next odometry after a new path
        if t >= next_solve - 1e-6:
            memory.expire(t, ncfg.obstacle_timeout)
            res = mpc.step(t, x_hat, memory.select(t, ncfg.obstacle_delay))
            statuses.append(res.status.value)
            solve_times.append(res.solve_time)
            next_solve = next_mpc_time(t, mpc.cfg.dt)
        u = mpc.current_command(t)
        est.set_input(u, t)
        plant.set_command(u)
        t_arr[k], xs[k], xh[k], us[k] = t, out.x[:6], x_hat, u
        if k < n - 1:
            plant.step()
    wall = time.perf_counter() - wall0
    bridge.close()
    path = mpc.path
    assert path is not None
    tracks: dict[int, TruthTrack] = truth_tracks(truth_csv) if Path(truth_csv).exists() else {}
    sd = min_signed_distances(Series(t_arr, xs), tracks, model.geometry.footprint) if tracks else {}
    return PFInprocessResult(t=t_arr, x=xs, x_hat=xh, u=us, statuses=statuses,
                             rms_cross_track=path.rms_cross_track_error(xs[:, :2]), min_signed_distance=sd,
                             names={m: tr.name for m, tr in tracks.items()}, wall_time=wall,
                             solve_times=solve_times)


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["mpc.terminal_lookahead=60", "msv_sim:wind_speed=0"]`` -> {node: {param: value}} (YAML values; the
    node defaults to msv_mpc)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not NAME=VALUE")
        name, value = item.split("=", 1)
        node, _, param = name.rpartition(":")
        out.setdefault(node or "msv_mpc", {})[param] = scenarios.load_yaml(value)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="pf_kiel")
    ap.add_argument("--seed", type=int, default=None, help="simulator seed (estimator: seed + 1000)")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--set", nargs="*", default=[], metavar="[NODE:]PARAM=VALUE",
                    help="parameter overrides (default node msv_mpc), e.g. mpc.terminal_lookahead=60")
    a = ap.parse_args(argv)
    r = run_pf_inprocess(scenario_with(a.scenario, a.seed, parse_overrides(a.set)), a.duration)
    d, t_d, who = r.closest
    fallbacks = sum(s.startswith("fallback") for s in r.statuses)
    print(f"{a.scenario} seed {a.seed} in process: {r.t[-1]:.0f} s simulated in {r.wall_time:.1f} s wall; "
          f"RMS cross-track {r.rms_cross_track:.2f} m; min true signed distance {d:.2f} m at t={t_d:.0f} s "
          f"({who}); {len(r.statuses)} solves, {fallbacks} fallbacks")


if __name__ == "__main__":
    main()
