"""Monte-Carlo campaigns, the part without an execution engine: the campaign file, its expansion into runs,
one run (:func:`execute_run`, what a worker calls), the results table and the per-cell statistics.

:mod:`msv_tools.campaign` sends the runs of :func:`expand` to Dask workers; everything here is plain Python
(no Dask), so it is tested directly and a run can be repeated in this process with the same result.

A campaign file (YAML)::

    name: dp_seeds             # default: the file's stem
    scenario: dp_lumped        # or  scenarios: [dp_lumped, dp_wind]
    runner: inprocess          # the ROS-free cores in lockstep order (msv_tools.inprocess / inprocess_pf),
                               # or graph: the node graph through the launcher, one bag per run
    seeds: [1, 2, 3]           # or "1-16" / "1,3,5-8"
    duration: 10.0             # optional: simulated seconds (default: the scenario's final_time)
    set: [msv_sim.wind_speed=2]          # optional: overrides of every run (msv-launch --set form)
    variants:                  # optional: named override lists, one grid axis
      shipped: []
      indicator: [msv_mpc.mpc.constraint_form=indicator]
    grid:                      # optional: parameter -> values, the Cartesian product of all axes
      msv_sim.wind_speed: [0.0, 2.0]
    retries: 0                 # optional: Dask retries of a run whose task raised (worker-side errors)
    kpis: [final_position_error, position_convergence_time]   # optional: the columns of the printed table
    domain_ids: 40-79          # optional, runner graph: the ROS_DOMAIN_IDs its runs lease (msv_ros.domains)

A grid cell is one combination of variant and grid values; every cell runs every seed. Seeds: the simulator
takes ``seed``, the estimator ``seed + 1000`` (independent streams, as ``msv_tools.inprocess_pf.scenario_with``
and ``scripts/bench_pf_seeds.py`` do), unless the overrides set ``msv_estimator.seed`` themselves.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shlex
import socket
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from msv_tools import scenario as scenarios

RUNNERS = ("inprocess", "graph")
KNOWN_KEYS = {"name", "scenario", "scenarios", "runner", "seeds", "duration", "set", "variants", "grid",
              "retries", "kpis", "description", "domain_ids"}
PAYLOAD = "_payload"  # a row key a task may add: data for the caller, taken out before the row is journaled
BAGS = "bags"  # runner graph: <out>/bags/<run>, logs in <out>/logs/<run>
ESTIMATOR_SEED_OFFSET = 1000
CONFIDENCE = 0.95

# NEES / NIS of the DP estimator (msv_tools.consistency: time means after its T_MIN and fractions of samples in
# the 95 % chi-square band); nees_ext only for the lumped model
CONSISTENCY_KPIS = tuple(f"{q}_{w}" for q in ("nees_pose", "nees_velocity", "nees_state", "nees_ext", "nis")
                         for w in ("mean", "in_band"))
# KPI columns per scenario family (the analyses' KPIs; see dp_kpis / pf_kpis)
DP_KPIS = ("final_position_error", "final_heading_error", "position_convergence_time",
           "heading_convergence_time", "rms_est_x", "rms_est_y", "rms_est_psi", "rms_est_u", "rms_est_v",
           "rms_est_r", "max_bound_violation", "max_rate_ratio", "final_x", "final_y", "final_psi", "sim_time",
           "real_time_factor", *CONSISTENCY_KPIS)
PF_KPIS = ("rms_cross_track", "rms_cross_track_estimate", "max_abs_cross_track", "min_signed_distance",
           "collision", "closest_t", "solves", "fallbacks", "solve_time_median_ms", "solve_time_p95_ms",
           "rudder_max_ratio", "rudder_rate_ratio", "final_x", "final_y", "final_psi", "sim_time",
           "real_time_factor")
#: columns that measure the machine, not the closed loop: they differ between runs of one key
TIMING_COLUMNS = ("wall_time", "started", "real_time_factor", "solve_time_median_ms", "solve_time_p95_ms")
DEFAULT_TABLE_KPIS = {"dp": ("final_position_error", "position_convergence_time", "heading_convergence_time",
                             "rms_est_x", "rms_est_y"),
                      "pf": ("rms_cross_track", "min_signed_distance", "collision", "fallbacks")}
ROW_COLUMNS = ("campaign", "key", "scenario", "family", "runner", "cell", "overrides", "seed", "duration",
               "version", "git_revision", "status", "error", "wall_time", "started", "worker", "host", "domain_id",
               "bag")


class CampaignError(ValueError):
    """A campaign file that cannot be run (one line per problem)."""


@dataclass(frozen=True)
class RunSpec:
    """One run: scenario, seed and overrides (``--set`` form, in order) of one grid cell."""

    campaign: str
    scenario: str
    runner: str
    seed: int
    cell: str  # label of the grid cell ("shipped, msv_sim.wind_speed=2")
    overrides: tuple[str, ...]  # NODE.PARAM=VALUE, every override of the run
    duration: float | None
    version: str  # project version the run is keyed on
    # where and how it runs, not what it computes (not in the key):
    out: str = ""  # runner graph: the campaign's results directory (bags and logs below it)
    domain_ids: tuple[int, int] | None = None  # runner graph: ROS_DOMAIN_ID range (default msv_ros.domains')

    @property
    def key(self) -> str:
        """Identity of the run's result: (scenario, runner, overrides, seed, duration, version)."""
        text = json.dumps([self.scenario, self.runner, list(self.overrides), self.seed, self.duration,
                           self.version])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def command(self) -> str:
        """The shell command that repeats this run alone (a one-run campaign would give the same row)."""
        dur = f" --duration {self.duration:g}" if self.duration is not None else ""
        sets = "".join(f" --set {shlex.quote(s)}" for s in self.overrides)
        runner = f" --runner {self.runner}" if self.runner != "inprocess" else ""
        return f"python -m msv_tools.campaign --one {self.scenario} --seed {self.seed}{dur}{runner}{sets}"


@dataclass
class Campaign:
    name: str
    scenarios: list[str]
    runner: str
    seeds: list[int]
    duration: float | None = None
    sets: list[str] = field(default_factory=list)
    variants: dict[str, list[str]] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    retries: int = 0
    kpis: list[str] = field(default_factory=list)
    path: Path | None = None
    domain_ids: tuple[int, int] | None = None  # runner graph; None: msv_ros.domains.campaign_range() per worker


def parse_seeds(value: Any) -> list[int]:
    """``[1, 2]``, ``5``, ``"1-16"`` or ``"1,3,5-8"`` -> a list of distinct seeds in the given order."""
    if isinstance(value, bool):
        raise CampaignError(f"seeds: {value!r} is not a seed list")
    if isinstance(value, int):
        items: list[int] = [value]
    elif isinstance(value, str):
        items = []
        for part in value.split(","):
            lo, _, hi = part.strip().partition("-")
            try:
                items += list(range(int(lo), int(hi or lo) + 1))
            except ValueError:
                raise CampaignError(f"seeds: {value!r} is not like '1-16' or '1,3,5-8'") from None
    elif isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        items = list(value)
    else:
        raise CampaignError(f"seeds: {value!r} is not a non-empty list of integers or a range like '1-16'")
    if len(set(items)) != len(items):
        raise CampaignError(f"seeds: {value!r} repeats a seed")
    if any(s < 0 for s in items):
        raise CampaignError(f"seeds: {value!r} has a negative seed")
    return items


def _set_items(where: str, value: Any) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise CampaignError(f"{where}: must be a list of NODE.PARAM=VALUE strings")
    try:
        scenarios.parse_set(value)
    except scenarios.ScenarioError as e:
        raise CampaignError(f"{where}: {e}") from None
    return list(value)


def _format_value(v: Any) -> str:
    """A grid value in ``--set`` form: text that :func:`msv_tools.scenario.parse_set` reads back to ``v``."""
    if isinstance(v, str) and scenarios.load_yaml(v) == v:
        return v
    return json.dumps(v)


def load_campaign(source: str | Path | Mapping[str, Any]) -> Campaign:
    """Read and check a campaign file (path or loaded mapping); every problem at once, one line each."""
    path: Path | None = None
    if isinstance(source, Mapping):
        doc: Any = dict(source)
    else:
        path = Path(source)
        try:
            doc = scenarios.load_yaml(path.read_text())
        except OSError as e:
            raise CampaignError(f"{path}: cannot read: {e.strerror}") from None
        except yaml.YAMLError as e:
            raise CampaignError(f"{path}: invalid YAML: {e}") from None
    where = str(path) if path else "campaign"
    if not isinstance(doc, dict):
        raise CampaignError(f"{where}: not a campaign file (a mapping with scenario, runner, seeds)")
    errors: list[str] = []
    unknown = sorted(set(doc) - KNOWN_KEYS)
    if unknown:
        errors.append(f"{where}: unknown keys {unknown} (known: {sorted(KNOWN_KEYS)})")
    if ("scenario" in doc) == ("scenarios" in doc):
        errors.append(f"{where}: give exactly one of `scenario:` or `scenarios:`")
    names = doc.get("scenarios", [doc.get("scenario")] if "scenario" in doc else [])
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        errors.append(f"{where}: scenarios must be scenario names or paths")
        names = []
    runner = doc.get("runner", "inprocess")
    if runner not in RUNNERS:
        errors.append(f"{where}: runner {runner!r} is not one of {list(RUNNERS)}")
    domain_ids: tuple[int, int] | None = None
    if doc.get("domain_ids") is not None:
        from msv_ros.domains import parse_range

        try:
            domain_ids = parse_range(str(doc["domain_ids"]) if not isinstance(doc["domain_ids"], list)
                                     else doc["domain_ids"])
        except ValueError as e:
            errors.append(f"{where}: domain_ids: {e}")
    seeds: list[int] = []
    if "seeds" not in doc:
        errors.append(f"{where}: missing `seeds:`")
    else:
        try:
            seeds = parse_seeds(doc["seeds"])
        except CampaignError as e:
            errors.append(f"{where}: {e}")
    duration = doc.get("duration")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, int | float)
                                 or not duration > 0):
        errors.append(f"{where}: duration must be a number > 0 (s)")
    sets: list[str] = []
    variants: dict[str, list[str]] = {}
    grid: dict[str, list[Any]] = {}
    try:
        sets = _set_items(f"{where}: set", doc.get("set"))
    except CampaignError as e:
        errors.append(str(e))
    raw_variants = doc.get("variants") or {}
    if not isinstance(raw_variants, dict):
        errors.append(f"{where}: variants must map a name to a list of NODE.PARAM=VALUE")
    else:
        for name, items in raw_variants.items():
            try:
                variants[str(name)] = _set_items(f"{where}: variants.{name}", items)
            except CampaignError as e:
                errors.append(str(e))
    raw_grid = doc.get("grid") or {}
    if not isinstance(raw_grid, dict):
        errors.append(f"{where}: grid must map NODE.PARAM to a list of values")
    else:
        for param, values in raw_grid.items():
            node, dot, name = str(param).partition(".")
            if not dot or not node or not name:
                errors.append(f"{where}: grid.{param}: expected NODE.PARAM")
            elif not isinstance(values, list) or not values:
                errors.append(f"{where}: grid.{param}: must be a non-empty list of values")
            else:
                grid[str(param)] = values
    retries = doc.get("retries", 0)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        errors.append(f"{where}: retries must be an integer >= 0")
        retries = 0
    kpis = doc.get("kpis") or []
    if not isinstance(kpis, list) or not all(k in DP_KPIS or k in PF_KPIS for k in kpis):
        errors.append(f"{where}: kpis must be a list of KPI columns (DP: {', '.join(DP_KPIS)}; PF: "
                      f"{', '.join(PF_KPIS)})")
        kpis = []
    if errors:
        raise CampaignError("\n".join(errors))
    name = str(doc.get("name") or (path.stem if path else "campaign"))
    return Campaign(name=name, scenarios=list(names), runner=str(runner), seeds=seeds,
                    duration=float(duration) if duration is not None else None, sets=sets, variants=variants,
                    grid=grid, retries=int(retries), kpis=list(kpis), path=path, domain_ids=domain_ids)


def cells(c: Campaign) -> list[tuple[str, list[str]]]:
    """The grid cells: (label, overrides) for every combination of variant and grid values, in file order."""
    variant_axis = list(c.variants.items()) or [("", [])]
    grid_axes = [[f"{p}={_format_value(v)}" for v in vs] for p, vs in c.grid.items()]
    out: list[tuple[str, list[str]]] = []
    for (vname, vsets), combo in itertools.product(variant_axis, itertools.product(*grid_axes)):
        label = ", ".join([vname, *combo] if vname else list(combo)) or "-"
        out.append((label, [*c.sets, *vsets, *combo]))
    return out


def expand(c: Campaign, version: str) -> list[RunSpec]:
    """Every run of the campaign (scenario x cell x seed), each checked against its scenario: an override the
    scenario refuses (unknown parameter, out of range, ...) is a :class:`CampaignError` before anything runs."""
    runs: list[RunSpec] = []
    errors: list[str] = []
    for sc_name in c.scenarios:
        for label, sets in cells(c):
            try:  # check once per cell (the seed does not change what is valid)
                scenarios.load_scenario(sc_name, run_overrides(sets, c.seeds[0]), duration=c.duration,
                                        seed=c.seeds[0])
            except scenarios.ScenarioError as e:
                errors.append(f"{sc_name} [{label}]: " + str(e).replace("\n", f"\n{sc_name} [{label}]: "))
                continue
            for seed in c.seeds:
                runs.append(RunSpec(campaign=c.name, scenario=sc_name, runner=c.runner, seed=seed, cell=label,
                                    overrides=tuple(sets), duration=c.duration, version=version,
                                    domain_ids=c.domain_ids))
    if errors:
        raise CampaignError("\n".join(errors))
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):
        raise CampaignError(f"{c.name}: two grid cells give the same runs (a repeated value or variant)")
    return runs


def run_overrides(sets: Sequence[str], seed: int) -> dict[str, dict[str, Any]]:
    """The ``{node: {param: value}}`` overrides of a run: its ``--set`` items, and the estimator's seed
    ``seed + 1000`` unless they set it (the simulator's seed goes through ``load_scenario(seed=)``)."""
    ov = scenarios.parse_set(list(sets))
    ov.setdefault("msv_estimator", {}).setdefault("seed", int(seed) + ESTIMATOR_SEED_OFFSET)
    return ov


def load_run_scenario(spec: RunSpec) -> scenarios.Scenario:
    """The run's scenario resolved by :func:`msv_tools.scenario.load_scenario` (seed, overrides, duration)."""
    return scenarios.load_scenario(spec.scenario, run_overrides(spec.overrides, spec.seed), duration=spec.duration,
                                   seed=spec.seed)


# ------------------------------------------------------------------------------------------------ one run


class _NoBag:
    """Stands in for the bag of a run the analyses' KPI functions read (they name its path in errors)."""

    def __init__(self, name: str) -> None:
        self.path = Path(f"<in-process run {name}>")


def _dp_columns(k: Any, x: np.ndarray, real_time_factor: float) -> dict[str, Any]:
    """The DP columns of a :class:`msv_tools.dp_analysis.DPKpis` and the true states ``x`` (K, 6)."""
    out: dict[str, Any] = {
        "final_position_error": k.final_position_error, "final_heading_error": k.final_heading_error,
        "position_convergence_time": k.position_convergence_time,
        "heading_convergence_time": k.heading_convergence_time,
        "max_bound_violation": k.max_bound_violation, "max_rate_ratio": k.max_rate_ratio,
        "sim_time": k.sim_time, "real_time_factor": float(real_time_factor),
    }
    for name, v in zip(("x", "y", "psi", "u", "v", "r"), k.rms_estimation_error, strict=True):
        out[f"rms_est_{name}"] = float(v)
    out.update(final_x=float(x[-1, 0]), final_y=float(x[-1, 1]), final_psi=float(x[-1, 2]))
    return out


def dp_kpis(sc: scenarios.Scenario, keep: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run a DP scenario in process (:func:`msv_tools.inprocess.run_inprocess`) and compute the KPIs of
    :func:`msv_tools.dp_analysis.compute_kpis` (against the set-point at the final time, with the vessel's
    actuator bounds and rate limits, as the report does), and the estimator's NEES / NIS of
    :func:`msv_tools.consistency.run_consistency` from the same run (its observer samples the estimator).
    ``keep``: gets ``consistency``, the run's :class:`~msv_tools.consistency.ConsistencyRun` (its NEES / NIS
    series only)."""
    from typing import cast

    from msv_guidance.config import build_reference
    from msv_model.registry import make_vessel
    from msv_tools.bag import Bag
    from msv_tools.consistency import ConsistencyRun, consistency_of, sampler
    from msv_tools.dp_analysis import DPRun, Series, compute_kpis
    from msv_tools.inprocess import run_inprocess

    sampled = sampler()  # NEES / NIS read from the same run (msv_tools.consistency.run_consistency's figures)
    r = run_inprocess(sc, observer=sampled)
    vessel = make_vessel(sc.config("msv_controller").vessel)
    target = np.asarray(build_reference(sc.config("msv_guidance")).evaluate(float(r.t[-1]))[0], dtype=float)[:3]
    empty = Series.empty(6)
    run = DPRun(bag=cast(Bag, _NoBag(sc.name)), truth=Series(r.t, r.x), measurement=empty,
                estimate=Series(r.t, r.x_hat), estimate_std=empty, disturbance_true=Series.empty(3),
                disturbance_est=Series.empty(3), tau_cmd=Series.empty(3), tau_fb=Series.empty(3),
                tau_realized=Series.empty(3), u_cmd=Series(r.t, r.u), u_applied=Series(r.t, r.u),
                wind_true=Series.empty(2), wind_est=Series.empty(2))
    k = compute_kpis(run, target=target, u_min=vessel.u_min, u_max=vessel.u_max, u_rate_max=vessel.u_rate_max)
    out = _dp_columns(k, r.x, r.real_time_factor)
    cons = consistency_of(sampled)
    out.update(cons.row())
    if keep is not None:
        keep["consistency"] = ConsistencyRun(cons.quantities)
    return out


def solve_time_columns(solve_times_ms: Sequence[float] | np.ndarray) -> dict[str, float]:
    """``solve_time_median_ms`` and ``solve_time_p95_ms`` (numpy's linear-interpolation percentile) of the MPC's
    NLP solve times of a run (nan without a solve)."""
    st = np.asarray(solve_times_ms, dtype=float)
    st = st[np.isfinite(st)]
    if st.size == 0:
        return {"solve_time_median_ms": math.nan, "solve_time_p95_ms": math.nan}
    return {"solve_time_median_ms": float(np.median(st)), "solve_time_p95_ms": float(np.percentile(st, 95.0))}


def _pf_columns(k: Any, x: np.ndarray, closest: tuple[float, float, str], solve_times_ms: Any,
                real_time_factor: float) -> dict[str, Any]:
    """The PF columns of a :class:`msv_tools.pf_analysis.PFKpis`, the true states ``x`` (K, 6), the closest pass
    (distance, t, target) and the MPC's solve times."""
    _, t_closest, who = closest
    return {
        "rms_cross_track": k.rms_cross_track, "rms_cross_track_estimate": k.rms_cross_track_estimate,
        "max_abs_cross_track": k.max_abs_cross_track, "min_signed_distance": k.min_signed_distance,
        "collision": k.collision, "closest_t": t_closest, "closest_target": who, "solves": k.solves,
        "fallbacks": sum(n for s, n in k.statuses.items() if s.startswith("fallback")),
        **solve_time_columns(solve_times_ms),
        "rudder_max_ratio": k.rudder_max_ratio, "rudder_rate_ratio": k.rudder_rate_ratio,
        "final_x": float(x[-1, 0]), "final_y": float(x[-1, 1]), "final_psi": float(x[-1, 2]),
        "sim_time": k.sim_time, "real_time_factor": float(real_time_factor),
    }


def pf_kpis(sc: scenarios.Scenario) -> dict[str, Any]:
    """Run a PF scenario in process (:func:`msv_tools.inprocess_pf.run_pf_inprocess`) and compute the KPIs of
    :func:`msv_tools.pf_analysis.compute_kpis` from its series (path, true hulls of the traffic, MPC statuses),
    and the median / 95th percentile of the MPC's NLP solve times."""
    from typing import cast

    from msv_ais_bridge.traffic import truth_tracks
    from msv_guidance.path import WaypointPath
    from msv_ros.convert import DiagnosticsReading, Level
    from msv_tools.bag import Bag
    from msv_tools.dp_analysis import Series
    from msv_tools.inprocess_pf import mpc_configs, run_pf_inprocess
    from msv_tools.pf_analysis import MPC_NODE, TRUTH_CSV, PFRun, compute_kpis

    r = run_pf_inprocess(sc)
    ncfg, _ = mpc_configs(sc)
    wp = sc.config("msv_guidance").waypoints or ncfg.waypoints
    path = WaypointPath.from_waypoints(np.reshape(np.asarray(wp, dtype=float), (-1, 2)))
    tracks = truth_tracks(TRUTH_CSV) if Path(TRUTH_CSV).exists() else {}
    diag = {MPC_NODE: [DiagnosticsReading(float("nan"), MPC_NODE, Level.OK, "", {"status": s})
                       for s in r.statuses]}
    run = PFRun(bag=cast(Bag, _NoBag(sc.name)), truth=Series(r.t, r.x), estimate=Series(r.t, r.x_hat),
                rudder_cmd=Series(r.t, r.u), rudder_applied=Series(r.t, r.u), path=path, targets=tracks,
                diagnostics=diag)
    k = compute_kpis(run)
    rtf = float(r.t[-1] / r.wall_time) if r.wall_time > 0 else math.nan
    return _pf_columns(k, r.x, r.closest, 1e3 * np.asarray(r.solve_times, dtype=float), rtf)


# ------------------------------------------------------------------------------------------------ graph runner


def _bag_path(spec: RunSpec) -> Path:
    """``<out>/bags/<scenario>-seed<S>-<key>`` (``-2``, ``-3``, ... when a failed attempt left one there)."""
    base = Path(spec.out or ".").resolve() / BAGS
    stem = f"{Path(spec.scenario).stem}-seed{spec.seed}-{spec.key}"
    path, n = base / stem, 1
    while path.exists():
        n += 1
        path = base / f"{stem}-{n}"
    return path


def launch_graph(spec: RunSpec, domain_wait: float = 600.0) -> tuple[Any, int]:
    """Run the scenario's node graph through :func:`msv_tools.launch.launch_scenario` (lockstep or as the scenario
    says, recorded to :func:`_bag_path`, node logs in ``<out>/logs/<bag name>``) on a ROS_DOMAIN_ID leased from
    :mod:`msv_ros.domains` for the run (the spec's range, else this host's campaign range). A domain another
    graph without a lease turns out to use (the launcher's check before it starts anything) is left out and the
    next free one taken. Returns (:class:`~msv_tools.launch.LaunchResult`, domain id); raises if the launch did
    not end normally."""
    import io

    from msv_ros import dds, domains
    from msv_tools.launch import DomainInUseError, launch_scenario

    if os.environ.get(dds.NETWORK_ENV) == "1":
        raise CampaignError(f"{dds.NETWORK_ENV}=1 on this worker: DDS is open to the network, so a domain id "
                            "leased on this host may be in use on another; graph runs need the loopback profile")
    lo, hi = spec.domain_ids or domains.campaign_range()
    bag = _bag_path(spec)
    logs = bag.parent.parent / "logs" / bag.name
    bag.parent.mkdir(parents=True, exist_ok=True)
    console = io.StringIO()
    busy: set[int] = set()
    while True:
        lease = domains.acquire(lo, hi, domain_wait, exclude=busy)
        try:
            res = launch_scenario(spec.scenario, run_overrides(spec.overrides, spec.seed), duration=spec.duration,
                                  seed=spec.seed, domain_id=lease.domain, bag_path=bag, log_dir=logs, quiet=True,
                                  console=console, summarize=False)
        except DomainInUseError:
            busy.add(lease.domain)
            if len(busy) > hi - lo:
                raise
            continue
        finally:
            lease.release()
            (logs.parent / f"{bag.name}.launch.log").parent.mkdir(parents=True, exist_ok=True)
            (logs.parent / f"{bag.name}.launch.log").write_text(console.getvalue())
        break
    if res.returncode != 0:
        died = f", died {res.died}" if res.died else ""
        raise RuntimeError(f"graph run ended with exit code {res.returncode} ({res.reason.value}{died}; "
                           f"ROS_DOMAIN_ID {lease.domain}; logs in {res.log_dir})")
    return res, lease.domain


def graph_dp_columns(bag: Path, sc: scenarios.Scenario, real_time_factor: float) -> dict[str, Any]:
    """The DP columns of a recorded run: :func:`msv_tools.report.dp_run_kpis` (the report's KPIs against the
    recorded set-point) and the NEES / NIS of :func:`msv_tools.dp_analysis.bag_consistency` (published pose and
    twist covariance blocks: the 6-D NEES is the block-diagonal P's, no ``nees_ext``)."""
    from msv_model import CyberShip2
    from msv_tools.consistency import T_MIN, in_band_fraction
    from msv_tools.dp_analysis import bag_consistency, load_dp_run
    from msv_tools.report import dp_run_kpis

    run = load_dp_run(bag)
    k, _ = dp_run_kpis(run, CyberShip2(sc.config("msv_controller").vessel))
    out = _dp_columns(k, run.truth.v, real_time_factor)
    cons = {q: math.nan for q in CONSISTENCY_KPIS}
    bc = bag_consistency(run)
    if bc is not None:
        keep, keep_nis = bc.t > T_MIN, bc.nis_t > T_MIN
        for name, values, dof, sel in (("nees_pose", bc.nees_pose, 3, keep),
                                       ("nees_velocity", bc.nees_velocity, 3, keep),
                                       ("nees_state", bc.nees_state, 6, keep), ("nis", bc.nis, bc.nis_dof, keep_nis)):
            v = values[sel]
            fin = v[np.isfinite(v)]
            cons[f"{name}_mean"] = float(np.mean(fin)) if fin.size else math.nan
            cons[f"{name}_in_band"] = in_band_fraction(v, dof)
    out.update(cons)
    return out


def graph_pf_columns(bag: Path, real_time_factor: float) -> dict[str, Any]:
    """The PF columns of a recorded run: :func:`msv_tools.pf_analysis.compute_kpis` of the bag and the MPC's
    ``solve_time_ms`` diagnostics."""
    from msv_tools.pf_analysis import compute_kpis, load_pf_run

    run = load_pf_run(bag)
    k = compute_kpis(run)
    closest: tuple[float, float, str] = (math.inf, math.nan, "")
    if k.min_signed_distance_by_target:
        who, (d, t) = min(k.min_signed_distance_by_target.items(), key=lambda kv: kv[1][0])
        closest = (d, t, who)
    return _pf_columns(k, run.truth.v, closest, run.mpc_values("solve_time_ms").v, real_time_factor)


def graph_kpis(spec: RunSpec, sc: scenarios.Scenario, family: str) -> dict[str, Any]:
    """Runner ``graph``: the run's node graph through the launcher (:func:`launch_graph`), its KPIs from the
    bag, and where it ran (``domain_id``, ``bag``)."""
    res, domain = launch_graph(spec)
    rtf = float(res.real_time_factor) if res.real_time_factor else math.nan
    bag = Path(res.bag_path)
    cols = graph_dp_columns(bag, sc, rtf) if family == "dp" else graph_pf_columns(bag, rtf)
    return {**cols, "domain_id": domain, "bag": str(bag)}


def scenario_family(sc: scenarios.Scenario) -> str:
    """``dp`` or ``pf`` (the scenario's ``family:``; else from its nodes)."""
    fam = str(sc.raw.get("family", ""))
    if fam in ("dp", "pf"):
        return fam
    names = {n.name for n in sc.nodes}
    return "pf" if "msv_mpc" in names else "dp"


def base_row(spec: RunSpec) -> dict[str, Any]:
    return {"campaign": spec.campaign, "key": spec.key, "scenario": spec.scenario, "family": "",
            "runner": spec.runner, "cell": spec.cell, "overrides": json.dumps(list(spec.overrides)), "seed": spec.seed,
            "duration": spec.duration if spec.duration is not None else math.nan, "version": spec.version,
            "git_revision": "", "status": "failed", "error": "", "wall_time": math.nan, "started": math.nan,
            "worker": os.getpid(), "host": socket.gethostname(), "domain_id": -1, "bag": ""}


def import_runners(runner: str = "inprocess") -> None:
    """Import the runners and analyses (what a worker needs before its first run)."""
    import msv_tools.dp_analysis
    import msv_tools.inprocess
    import msv_tools.inprocess_pf
    import msv_tools.pf_analysis

    if runner == "graph":
        import msv_tools.launch
        import msv_tools.report  # noqa: F401


def execute_run(spec: RunSpec, git_revision: str = "", payload: bool = False) -> dict[str, Any]:
    """One run, as a worker executes it: the row of its KPIs (status ``ok``), or of its error (status
    ``failed``, ``error`` = the exception's type and message; the traceback's last frame). Never raises.
    ``payload`` (in-process DP runs): the row also has :data:`PAYLOAD`, ``{"consistency": ConsistencyRun}``,
    the NEES / NIS series of the run (what the seed statistics of :mod:`msv_tools.consistency` need)."""
    row = base_row(spec)
    row["git_revision"] = git_revision
    try:
        import_runners(spec.runner)  # a fresh worker's imports are not the run's time
    except Exception as e:  # noqa: BLE001
        row["error"] = f"{type(e).__name__}: {e}"
        return row
    t0 = time.perf_counter()
    row["started"] = time.time()
    keep: dict[str, Any] = {}
    try:
        sc = load_run_scenario(spec)
        fam = scenario_family(sc)
        row["family"] = fam
        if spec.runner == "graph":
            row.update(graph_kpis(spec, sc, fam))
        else:
            row.update(dp_kpis(sc, keep if payload else None) if fam == "dp" else pf_kpis(sc))
        row["status"] = "ok"
    except Exception as e:  # noqa: BLE001 - a run's failure is a row, the campaign goes on
        tb = traceback.extract_tb(e.__traceback__)
        where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
        row["error"] = f"{type(e).__name__}: {e}{where}".replace("\n", "; ")
    row["wall_time"] = time.perf_counter() - t0
    if payload:
        row[PAYLOAD] = keep
    return row


def failed_row(spec: RunSpec, reason: str, git_revision: str = "") -> dict[str, Any]:
    """The row of a run that produced no row of its own (its worker died, the engine lost it)."""
    row = base_row(spec)
    row.update(git_revision=git_revision, error=reason, worker=-1, host="")
    return row


# ------------------------------------------------------------------------------------------------ results


def student_t_quantile(p: float, dof: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(p, dof))


@dataclass
class CellStats:
    """Statistics of one KPI over the finished (``ok``) runs of one grid cell with a finite value."""

    scenario: str
    cell: str
    kpi: str
    n: int  # runs with a finite value
    n_runs: int  # ok runs of the cell
    mean: float
    std: float  # sample standard deviation (ddof = 1)
    min: float
    max: float
    ci_low: float  # CONFIDENCE interval of the mean: mean -/+ t_{(1+c)/2, n-1} std / sqrt(n) (Student t)
    ci_high: float
    worst_seed: int  # seed of the max (for errors) -- or of the min for distances


LOWER_IS_WORSE = {"min_signed_distance"}


def cell_stats(rows: Sequence[Mapping[str, Any]], kpis: Sequence[str] | None = None) -> list[CellStats]:
    """Per (scenario, cell) and KPI: n, mean, sample std, min, max and the Student-t confidence interval of the
    mean at :data:`CONFIDENCE` (needs n >= 2; nan otherwise). Failed runs and non-finite values (e.g. a
    convergence time of a run that never converged) are left out of the figures; ``n`` says how many count."""
    ok = [r for r in rows if r.get("status") == "ok"]
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in ok:
        groups.setdefault((str(r["scenario"]), str(r["cell"])), []).append(r)
    out: list[CellStats] = []
    for (sc, cell), rs in groups.items():
        fam = str(rs[0].get("family", "dp"))
        names = list(kpis) if kpis else list(DP_KPIS if fam == "dp" else PF_KPIS)
        for kpi in names:
            pairs = [(float(r[kpi]), int(r["seed"])) for r in rs
                     if kpi in r and r[kpi] is not None and np.isfinite(float(r[kpi]))]
            n = len(pairs)
            if n == 0:
                nan = math.nan
                out.append(CellStats(sc, cell, kpi, 0, len(rs), nan, nan, nan, nan, nan, nan, -1))
                continue
            a = np.array([p[0] for p in pairs])
            mean = float(np.mean(a))
            std = float(np.std(a, ddof=1)) if n >= 2 else math.nan
            half = student_t_quantile(0.5 + CONFIDENCE / 2, n - 1) * std / math.sqrt(n) if n >= 2 else math.nan
            worst = min(pairs) if kpi in LOWER_IS_WORSE else max(pairs)
            out.append(CellStats(sc, cell, kpi, n, len(rs), mean, std, float(a.min()), float(a.max()),
                                 mean - half, mean + half, worst[1]))
    return out


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "nan" if math.isnan(v) else str(v)
    return f"{v:.4g}"


def repeat_command(row: Mapping[str, Any]) -> str:
    """The command that repeats a row's run alone, here (``msv-campaign --one``)."""
    dur = row.get("duration")
    spec = RunSpec(campaign="", scenario=str(row["scenario"]), runner=str(row.get("runner", "inprocess")),
                   seed=int(row["seed"]), cell="", overrides=tuple(json.loads(str(row.get("overrides") or "[]"))),
                   duration=float(dur) if dur is not None and not math.isnan(float(dur)) else None, version="")
    return spec.command()


def stats_table(stats: Sequence[CellStats]) -> list[str]:
    """The statistics as a Markdown table."""
    lines = [f"| scenario | cell | KPI | n (of ok) | mean | std | min | max | {100 * CONFIDENCE:.0f} % CI of mean "
             "(Student t) | worst seed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for s in stats:
        ci = f"[{_fmt(s.ci_low)}, {_fmt(s.ci_high)}]" if s.n >= 2 else "n < 2"
        lines.append(f"| {s.scenario} | {s.cell} | {s.kpi} | {s.n} ({s.n_runs}) | {_fmt(s.mean)} | {_fmt(s.std)} "
                     f"| {_fmt(s.min)} | {_fmt(s.max)} | {ci} | {s.worst_seed if s.n else '-'} |")
    return lines


def summary_lines(rows: Sequence[Mapping[str, Any]], kpis: Sequence[str] | None = None) -> list[str]:
    """Counts, the statistics table of the campaign's KPIs (its ``kpis:`` or the family's default) and the
    failed runs with their reasons."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    fams = sorted({str(r.get("family")) for r in ok})
    names: list[str] = list(kpis) if kpis else [k for f in fams for k in DEFAULT_TABLE_KPIS.get(f, ())]
    lines = [f"{len(rows)} runs: {len(ok)} ok, {len(failed)} failed", ""]
    if ok:
        lines += stats_table(cell_stats(rows, names))
    if failed:
        lines += ["", "Failed runs:"]
        lines += [f"- {r['scenario']} [{r['cell']}] seed {r['seed']}: {r.get('error', '')} (alone: "
                  f"`{repeat_command(r)}`)" for r in failed]
    return lines


def stats_rows(stats: Sequence[CellStats]) -> list[dict[str, Any]]:
    return [asdict(s) for s in stats]
