"""Scenarios: find, load, apply overrides, resolve and check every node's parameters. One module for the
launcher, the in-process runners, the report and the offline tools.

A scenario is a YAML file::

    scenario:
      name: dp_lumped
      final_time: 35.0          # [s] simulated time at which the run stops (the sim node's `final_time`)
      mode: lockstep            # default mode, parameter `mode` of the sim node (realtime | lockstep)
      sim_node: msv_sim         # the node owning time (default: sim, msv_sim or the msv-sim node)
      record: true
      namespace: /msv
      summary: msv_tools.summary:summarize   # module:function(bag_path, scenario_cfg) -> str
      nodes:                    # started in this order, after the recorder
        - name: msv_sim
          executable: msv-sim   # console script (venv bin or PATH) ...
        - name: msv_estimator
          module: msv_estimator.node   # ... or `python -m module`
          args: []              # extra arguments before --ros-args
          use_sim_time: true    # default true
          component: msv-estimator     # the node class (default: from the executable / module)
    shared:                     # values several nodes must agree on, written once (see SHARED)
      u0: [15.0, 0.0017, 15.0, 0.0017, -10.0]
      pose_period: 0.05
    parameters:                 # standard params-file form, keys are node names
      msv_sim:
        ros__parameters: {dt: 0.01}
    realtime_parameters:        # optional: merged over `parameters` in real-time runs only
      msv_allocation:
        ros__parameters: {nlp_deadline: 0.004}

**Finding** ``NAME``: a path to a YAML file, else ``NAME.yaml`` in the directories of ``MSV_SCENARIO_PATH``
(``:``-separated), then ``./config/scenarios``, then the source tree's ``config/scenarios``, then the scenarios
packaged with ``msv_tools`` (``msv_tools/data``, the same files, so an installed package finds them too).

**Resolving** a node's parameters: its dataclass defaults, then ``shared:`` values, then ``parameters:``
(and ``realtime_parameters:`` in real-time runs), then ``--set NODE.PARAM=VALUE`` overrides
(``--set shared.NAME=VALUE`` sets a shared value for every node that takes it); the sim node also gets
``mode``, ``final_time`` (= the scenario's), ``wait_for_start`` and ``seed`` (``--seed``). Each known node's
values are then checked with the dataclasses and validation the node itself declares
(:mod:`msv_tools.node_parameters`): an unknown parameter name (with the nearest known names), a wrong type, a
value outside its range or refused by the node's validation, and shared values that disagree are all reported
at once, one line each, as a :class:`ScenarioError`.
"""

from __future__ import annotations

import copy
import difflib
import enum
import importlib.resources
import math
import os
import re
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from msv_ros.params import ROS_BUILTIN_PARAMETERS, parameter_names, resolve_parameters
from msv_ros.sync import RENAMED

SCENARIO_PATH_ENV = "MSV_SCENARIO_PATH"
RESERVED_NODE_NAMES = ("recorder", "container")
WILDCARD = "/**"

#: shared value -> the (component, parameter) pairs that take it; they must agree after resolution
SHARED: dict[str, tuple[tuple[str, str], ...]] = {
    "u0": (("msv-sim", "u0"), ("msv-estimator", "u0"), ("msv-allocation", "u0")),
    # the estimator's nominal measurement period is the simulator's pose sampling period (Tab. 9.2: 5 dt_ekf)
    "pose_period": (("msv-sim", "pose_period"), ("msv-estimator", "dt_y")),
}


class ScenarioError(ValueError):
    """A scenario file or override that cannot be used (the message has one line per problem)."""


class Mode(enum.Enum):
    """Simulator pacing (parameter ``mode`` of the sim node)."""

    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


# ------------------------------------------------------------------------------------------ finding


def _source_tree_dir() -> Path | None:
    d = Path(__file__).resolve().parents[2] / "config" / "scenarios"
    return d if d.is_dir() else None


def _packaged_dir() -> Path | None:
    try:
        d = importlib.resources.files("msv_tools") / "data"
    except (ModuleNotFoundError, TypeError):
        return None
    p = Path(str(d))
    return p if p.is_dir() else None


def search_path() -> list[Path]:
    """The directories searched for ``NAME.yaml``, in order (see the module docstring)."""
    dirs = [Path(p) for p in os.environ.get(SCENARIO_PATH_ENV, "").split(os.pathsep) if p]
    dirs.append(Path.cwd() / "config" / "scenarios")
    dirs += [d for d in (_source_tree_dir(), _packaged_dir()) if d is not None]
    out: list[Path] = []
    for d in dirs:
        if d not in out:
            out.append(d)
    return out


def available() -> list[str]:
    """Names of the scenarios on the search path."""
    names = {f.stem for d in search_path() if d.is_dir() for f in d.glob("*.yaml")}
    return sorted(names)


def find_scenario(name_or_path: str | Path) -> Path:
    """The file of a scenario name or path (ScenarioError naming the available ones if none)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    for d in search_path():
        f = d / f"{name_or_path}.yaml"
        if f.is_file():
            return f
    raise ScenarioError(f"no scenario {str(name_or_path)!r} (available: {', '.join(available()) or 'none'}; "
                        f"searched {', '.join(str(d) for d in search_path())})")


# ------------------------------------------------------------------------------------------ model


@dataclass(frozen=True)
class NodeSpec:
    """A node of a scenario: its name, how to start it and its node class (``component``, for containers and
    for checking its parameters)."""

    name: str
    executable: str = ""
    module: str = ""
    args: tuple[str, ...] = ()
    use_sim_time: bool = True
    component: str = ""

    @property
    def command(self) -> tuple[str, ...]:
        """The command that starts the node (ScenarioError if its executable is not found)."""
        if self.module:
            return (sys.executable, "-m", self.module, *self.args)
        venv_bin = Path(sys.executable).parent / self.executable
        found = str(venv_bin) if venv_bin.is_file() else shutil.which(self.executable)
        if found is None:
            raise ScenarioError(f"node {self.name!r}: executable {self.executable!r} not found")
        return (found, *self.args)


@dataclass
class Scenario:
    """A scenario after overrides, with every node's parameters resolved and checked.

    ``parameters`` are the values given to each node (shared values, file, overrides, the sim node's run
    values): what the launcher passes in a params file. ``resolved`` are every parameter of each node (the
    node's defaults included), in ROS form; ``configs`` the nodes' dataclasses ``{node: {prefix: config}}``.
    """

    name: str
    path: Path | None
    text: str
    final_time: float
    mode: Mode
    sim_node: str
    record: bool
    namespace: str
    nodes: list[NodeSpec]
    parameters: dict[str, dict[str, Any]]
    resolved: dict[str, dict[str, Any]]
    configs: dict[str, list[tuple[str, Any]]]
    summary: str
    raw: dict[str, Any]
    document: dict[str, Any]
    compose: bool = False
    unchecked: list[str] = field(default_factory=list)  # nodes whose parameters could not be checked

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"scenario {self.name}: no node {name!r} (nodes: {', '.join(n.name for n in self.nodes)})")

    def config(self, node: str, which: str | type = "") -> Any:
        """The dataclass node ``node`` holds: of the parameter set with prefix ``which`` (``"mpc."``; the only
        or first one without prefix by default) or of the dataclass type ``which``."""
        for prefix, cfg in self.configs.get(node, []):
            if (isinstance(which, type) and isinstance(cfg, which)) or prefix == which:
                return cfg
        raise KeyError(f"scenario {self.name}: no checked parameters {which or '(no prefix)'} of node {node!r}")

    def fully_qualified(self, node: str) -> str:
        return node if node == WILDCARD else f"{self.namespace.rstrip('/')}/{node}"

    def params_document(self, resolved: bool = False) -> dict[str, Any]:
        """The params-file document (``/ns/node: ros__parameters: {...}``) of the given or resolved values."""
        src = self.resolved if resolved else self.parameters
        return {self.fully_qualified(n): {"ros__parameters": dict(v)} for n, v in src.items()}

    def write_params_file(self, path: Path, resolved: bool = False) -> Path:
        """Write :meth:`params_document` as YAML (``--params-file`` form) and return ``path``."""
        path.write_text(yaml.dump(self.params_document(resolved), Dumper=_NoAliasDumper, sort_keys=False))
        return path


class _NoAliasDumper(yaml.SafeDumper):
    """Every value written out in full: rcl's params-file parser refuses YAML anchors and aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


# ------------------------------------------------------------------------------------------ YAML


class YamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: ``3e-5`` and ``1E6`` are numbers, as in rcl's params-file
    parser (which the nodes read their parameters with), not the strings YAML 1.1 makes of an exponent without
    a decimal point."""


YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with :class:`YamlLoader` (scenario and campaign files, ``--set`` values)."""
    return yaml.load(text, Loader=YamlLoader)


# ------------------------------------------------------------------------------------------ overrides


def parse_set(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["msv_sim.wind_speed=3", "msv_mpc.mpc.N=13"]`` -> ``{"msv_sim": {"wind_speed": 3}, ...}`` (YAML
    values; the node is the text before the first dot, ``shared`` for shared values)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not node or not param:
            raise ScenarioError(f"--set {item!r}: expected NODE.PARAM=VALUE")
        try:
            out.setdefault(node, {})[param] = load_yaml(value)
        except yaml.YAMLError as e:
            raise ScenarioError(f"--set {item!r}: value is not YAML: {e}") from None
    return out


def _nearest(name: str, known: Sequence[str], n: int = 3) -> str:
    near = difflib.get_close_matches(name, known, n=n, cutoff=0.0)
    return ", ".join(near) if near else "none"


# ------------------------------------------------------------------------------------------ loading


def read_document(source: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], Path | None, str]:
    """(document, file or None, text) of a scenario name, path or already loaded mapping."""
    if isinstance(source, Mapping):
        doc = copy.deepcopy(dict(source))
        return doc, None, yaml.safe_dump(doc, sort_keys=False)
    path = find_scenario(source)
    text = path.read_text()
    try:
        doc = load_yaml(text) or {}
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: invalid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise ScenarioError(f"{path}: not a scenario file (needs `scenario:` and `parameters:`)")
    return doc, path, text


def load_scenario(
    source: str | Path | Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    duration: float | None = None,
    mode: Mode | None = None,
    seed: int | None = None,
    check: bool = True,
) -> Scenario:
    """Read a scenario (name, path or loaded document), apply overrides (``{node: {param: value}}``, node
    ``shared`` for shared values), duration, mode and seed, and resolve and check every node's parameters
    (``check=False``: resolve what can be resolved and raise nothing about the parameters)."""
    doc, path, text = read_document(source)
    where = str(path) if path is not None else "scenario"
    sc = doc.get("scenario")
    if not isinstance(sc, dict):
        raise ScenarioError(f"{where}: missing `scenario:` section")
    nodes_cfg = sc.get("nodes") or []
    if not isinstance(nodes_cfg, list) or not nodes_cfg:
        raise ScenarioError(f"{where}: `scenario: nodes:` must be a non-empty list")
    nodes = [_node_spec(where, entry) for entry in nodes_cfg]
    names = [n.name for n in nodes]
    if len(set(names)) != len(names) or any(r in names for r in RESERVED_NODE_NAMES):
        raise ScenarioError(f"{where}: node names must be unique and not {' or '.join(RESERVED_NODE_NAMES)}: "
                            f"{names}")
    try:
        run_mode = mode or Mode(str(sc.get("mode", "lockstep")))
    except ValueError:
        raise ScenarioError(f"{where}: mode must be one of {[m.value for m in Mode]}") from None
    final_time = float(duration if duration is not None else sc.get("final_time", 0.0))
    if not final_time > 0:
        raise ScenarioError(f"{where}: final_time must be > 0 (or give --duration)")
    sim_node = str(sc["sim_node"]) if "sim_node" in sc else _guess_sim_node(nodes)
    by_component = {n.component: n.name for n in nodes if n.component}
    errors: list[str] = []

    # ---- shared values: written once, given to every node that takes them
    shared = dict(doc.get("shared") or {})
    shared_set = dict((overrides or {}).get("shared", {}))
    for key in [*shared, *shared_set]:
        if key not in SHARED:
            errors.append(f"shared.{key}: unknown shared value (nearest: {_nearest(key, list(SHARED))})")
    params: dict[str, dict[str, Any]] = {}
    given_by: dict[tuple[str, str], str] = {}  # (node, param) -> where it was given (for messages)
    for key, value in shared.items():
        for component, param in SHARED.get(key, ()):
            if component in by_component:
                params.setdefault(by_component[component], {})[param] = copy.deepcopy(value)
                given_by[(by_component[component], param)] = f"shared.{key}"
    # ---- the file's parameters (realtime_parameters in real-time runs)
    sections = ["parameters"] + (["realtime_parameters"] if run_mode is Mode.REALTIME else [])
    for key in sections:
        for node, section in (doc.get(key) or {}).items():
            node = str(node)
            rp = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else None
            if not isinstance(rp, dict):
                raise ScenarioError(f"{where}: {key}.{node} must hold a `ros__parameters:` mapping")
            if node not in names and node != WILDCARD:
                errors.append(f"{key}.{node}: no such node (nodes: {', '.join(names)}; nearest: "
                              f"{_nearest(node, names, 1)})")
                continue
            for param, value in rp.items():
                origin = given_by.get((node, param))
                if key == "parameters" and origin is not None and not _same(params[node][param], value):
                    errors.append(f"node {node}, parameter {param}: {value!r} in `parameters:` differs from "
                                  f"{origin} = {params[node][param]!r} (write it once, in `shared:`)")
                params.setdefault(node, {})[str(param)] = value
    # ---- overrides (--set shared.NAME=VALUE: for every node that takes it)
    for key, value in shared_set.items():
        for component, param in SHARED.get(key, ()):
            if component in by_component:
                params.setdefault(by_component[component], {})[param] = copy.deepcopy(value)
    for node, values in (overrides or {}).items():
        if node == "shared":
            continue
        if node not in names and node != WILDCARD:
            errors.append(f"--set {node}.*: no such node (nodes: {', '.join(names)}; nearest: "
                          f"{_nearest(node, names, 1)})")
            continue
        params.setdefault(node, {}).update(values)
    # ---- what the run gives the sim node
    from msv_tools.node_parameters import node_parameter_sets

    if sim_node in names:
        sp = params.setdefault(sim_node, {})
        spec = nodes[names.index(sim_node)]
        sets = node_parameter_sets(spec.component, sp) if spec.component else None
        takes = set(parameter_names(sets)) if sets is not None else {"mode", "final_time", "wait_for_start", "seed"}
        if "mode" in takes:
            sp["mode"] = run_mode.value
        if "final_time" in takes:
            if duration is not None or "final_time" not in sp:
                sp["final_time"] = final_time
            elif not _same(sp["final_time"], final_time):
                errors.append(f"node {sim_node}, parameter final_time: {sp['final_time']!r} differs from the "
                              f"scenario's final_time {final_time!r} (give it once, in `scenario: final_time`, "
                              f"or use --duration)")
        if "wait_for_start" in takes:
            sp.setdefault("wait_for_start", bool(sc.get("start_gate", True)))
        if seed is not None:
            if "seed" not in takes:
                errors.append(f"--seed: node {sim_node} has no parameter seed")
            sp["seed"] = int(seed)

    # ---- resolve and check each node with the dataclasses it declares

    wildcard = params.get(WILDCARD, {})
    resolved: dict[str, dict[str, Any]] = {}
    configs: dict[str, list[tuple[str, Any]]] = {}
    unchecked: list[str] = []
    failed: set[str] = set()
    known_anywhere: set[str] = set(ROS_BUILTIN_PARAMETERS)
    for spec in nodes:
        given = {**wildcard, **params.get(spec.name, {})}
        sets = node_parameter_sets(spec.component, given) if spec.component else None
        if sets is None:
            unchecked.append(spec.name)
            resolved[spec.name] = {**given, "use_sim_time": spec.use_sim_time}
            continue
        known = parameter_names(sets)
        known_anywhere.update(known)
        for name in params.get(spec.name, {}):
            if name not in known and name not in ROS_BUILTIN_PARAMETERS:
                new = RENAMED.get(name)
                errors.append(f"node {spec.name}, parameter {name}: " + (
                    f"renamed, use {new}" if new is not None and new.split()[0] in known else
                    f"unknown parameter (nearest known: {_nearest(name, known)})"))
        res = resolve_parameters(sets, given)
        for param, rule in res.errors:
            errors.append(f"node {spec.name}, parameter {param or '?'}: {rule}")
        if res.errors:
            failed.add(spec.name)
        resolved[spec.name] = {**res.values, "use_sim_time": bool(given.get("use_sim_time", spec.use_sim_time))}
        configs[spec.name] = [(s.prefix, c) for s, c in zip(sets, res.configs, strict=True) if c is not None]
    for name in wildcard:
        if name not in known_anywhere and len(unchecked) < len(nodes):
            errors.append(f"{WILDCARD}, parameter {name}: no node has it (nearest known: "
                          f"{_nearest(name, sorted(known_anywhere))})")
    # ---- shared values must agree after resolution (a --set of one of them alone is refused)
    for key, members in SHARED.items():
        present = [(by_component[c], p) for c, p in members if c in by_component and by_component[c] in configs
                   and by_component[c] not in failed]
        if len(present) < 2 or not any(p in params.get(n, {}) for n, p in present):
            continue
        vals = [(f"{n}.{p}", resolved[n].get(p)) for n, p in present]
        if any(not _same(v, vals[0][1]) for _, v in vals[1:]):
            errors.append(f"shared value {key} disagrees: " + ", ".join(f"{n} = {v!r}" for n, v in vals)
                          + f" (set it once: `shared: {key}:` or --set shared.{key}=...)")
    if errors and check:
        raise ScenarioError("\n".join(errors))
    return Scenario(
        name=str(sc.get("name", path.stem if path is not None else "scenario")), path=path, text=text,
        final_time=final_time, mode=run_mode, sim_node=sim_node, record=bool(sc.get("record", True)),
        namespace=str(sc.get("namespace", "/msv")), nodes=nodes, parameters=params, resolved=resolved,
        configs=configs, summary=str(sc.get("summary", "msv_tools.summary:summarize")), raw=dict(sc),
        document=doc, compose=bool(sc.get("compose", False)), unchecked=unchecked,
    )


def _same(a: Any, b: Any) -> bool:
    """Equal as parameter values (numbers compared as floats, lists element by element)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    return bool(a == b)


def _node_spec(where: str, entry: Any) -> NodeSpec:
    if not isinstance(entry, dict) or "name" not in entry:
        raise ScenarioError(f"{where}: every node needs a `name` ({entry!r})")
    name = str(entry["name"])
    if not entry.get("executable") and not entry.get("module"):
        raise ScenarioError(f"{where}: node {name!r}: needs `executable` or `module`")
    return NodeSpec(name=name, executable=str(entry.get("executable") or ""), module=str(entry.get("module") or ""),
                    args=tuple(str(a) for a in entry.get("args", []) or []),
                    use_sim_time=bool(entry.get("use_sim_time", True)), component=_component_of(entry))


def _component_of(entry: Mapping[str, Any]) -> str:
    """The node class of a scenario entry: its ``component`` key, else its executable's name (registered in the
    ``msv_gnc.components`` entry points), else the registered component of its module."""
    if entry.get("component"):
        return str(entry["component"])
    if entry.get("executable"):
        return str(entry["executable"])
    from msv_ros.container import registered_components

    module = str(entry.get("module", ""))
    for name, target in registered_components().items():
        if target.partition(":")[0] == module:
            return name
    return ""


def _guess_sim_node(nodes: Sequence[NodeSpec]) -> str:
    """The node owning time when the scenario does not name it: ``sim``/``msv_sim``, or the one running
    ``msv-sim``, or the first node."""
    for n in nodes:
        if n.name in ("sim", "msv_sim"):
            return n.name
    for n in nodes:
        if n.executable == "msv-sim" or n.module == "msv_sim.node" or n.component == "msv-sim":
            return n.name
    return nodes[0].name


def scenario_of_bag(metadata: Mapping[str, Mapping[str, str]]) -> str | None:
    """The scenario name a bag's metadata records (None if none)."""
    return next((md.get("scenario") for md in metadata.values() if "scenario" in md), None)


def node_parameters_of(source: str | Path | Mapping[str, Any], node: str) -> dict[str, Any]:
    """Every resolved parameter of ``node`` in a scenario (name, path or document); {} if it has no such node.
    For tools that read an old bag without recorded parameters (the scenario as it is now)."""
    sc = load_scenario(source, check=False)
    return dict(sc.resolved.get(node, {}))


__all__ = [
    "Mode",
    "NodeSpec",
    "SCENARIO_PATH_ENV",
    "SHARED",
    "Scenario",
    "ScenarioError",
    "available",
    "find_scenario",
    "load_scenario",
    "node_parameters_of",
    "parse_set",
    "read_document",
    "scenario_of_bag",
    "search_path",
]
