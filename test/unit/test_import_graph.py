"""The package import graph of ``src/`` is layered and acyclic (read with the standard library's ``ast``).

Layers, lowest first; a module may import its own package and any lower layer, never a higher one:

0. ``msv_numeric`` — CasADi call buffers, shared by models, solvers and codecs;
1. ``msv_model`` — the vessel models, frames and obstacles, used by everyone; and beside it, not importing it,
   ``msv_nlp`` — the interior-point SQP solver;
2. the pure cores: ``msv_sim``, ``msv_estimator``, ``msv_allocation``, ``msv_guidance``, ``msv_controller``,
   ``msv_ais_bridge`` (their modules never import rclpy or ``msv_ros``);

below ``msv_ros`` no package imports another of its own layer (no core imports another core);
3. ``msv_ros`` — message conversion, QoS, parameter binding, node machinery;
4. the ROS glue inside the core packages (:data:`GLUE_MODULES`: the nodes and their message builders), which may
   import any core and ``msv_ros``;
5. ``msv_tools`` — launcher, recorder, replay, reports, campaigns.

:data:`KNOWN` lists the imports that break these rules today, each with where its target belongs. The test fails
on any import that breaks them and is not listed (a new upward import, a new core-to-core import, rclpy in a
core), on a package-level cycle, and on a listed import that no longer exists (so the list only shrinks).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

LAYER = {
    "msv_numeric": 0,
    "msv_model": 1,
    "msv_nlp": 1,
    "msv_sim": 2,
    "msv_estimator": 2,
    "msv_allocation": 2,
    "msv_guidance": 2,
    "msv_controller": 2,
    "msv_ais_bridge": 2,
    "msv_ros": 3,
    "msv_tools": 5,
}
GLUE = 4
ROS_PACKAGES = ("rclpy", "msv_ros")

# ROS glue inside a core package: the node modules and the modules that turn their numbers into messages.
GLUE_MODULES = {
    "msv_sim.node",
    "msv_estimator.node",
    "msv_allocation.node",
    "msv_guidance.node",
    "msv_controller.node",
    "msv_controller.mpc_node",
    "msv_controller.culling_msg",
    "msv_ais_bridge.node",
    "msv_ais_bridge.msg",
}

# (importing module, imported package): the rule it breaks and where it belongs. Remove an entry with its fix.
KNOWN: dict[tuple[str, str], str] = {
    ("msv_controller.nmpc", "msv_guidance"): "core to core: the waypoint path the NMPC follows",
}


def _modules() -> dict[str, Path]:
    return {".".join(f.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__"): f
            for f in SRC.rglob("*.py")}


def _imports(path: Path) -> set[str]:
    """Absolute imports of project packages and rclpy anywhere in a module (function-level ones too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        out.update(n.split(".")[0] for n in names if n.split(".")[0] in LAYER or n.split(".")[0] == "rclpy")
    return out


def _layer(module: str) -> int:
    return GLUE if module in GLUE_MODULES else LAYER[module.split(".")[0]]


def _violation(module: str, target: str) -> str | None:
    own = module.split(".")[0]
    if target == own:
        return None
    layer = _layer(module)
    if target in ROS_PACKAGES and layer == 2:
        return f"{module} (pure core) imports {target}"
    if target == "rclpy":
        return None if layer >= 3 else f"{module} (layer {layer}) imports rclpy"
    if LAYER[target] > layer:
        return f"{module} (layer {layer}) imports {target} (layer {LAYER[target]}): upward"
    if layer <= 2 and LAYER[target] == layer:
        return f"{module} (layer {layer}) imports another package of its layer, {target}"
    return None


def _edges() -> dict[tuple[str, str], str]:
    """Every (module, imported package) that breaks a rule, with why."""
    bad: dict[tuple[str, str], str] = {}
    for module, path in _modules().items():
        for target in _imports(path):
            why = _violation(module, target)
            if why is not None:
                bad[(module, target)] = why
    return bad


def test_every_package_has_a_layer() -> None:
    packages = {p.name for p in SRC.iterdir() if (p / "__init__.py").exists()}
    assert packages == set(LAYER), f"give the new package a layer in this test: {packages ^ set(LAYER)}"
    assert all(m in _modules() for m in GLUE_MODULES), "a glue module was renamed: update GLUE_MODULES"


def test_no_new_upward_core_to_core_or_ros_in_core_import() -> None:
    new = {k: v for k, v in _edges().items() if k not in KNOWN}
    assert not new, "imports against the layering:\n" + "\n".join(sorted(new.values()))


def test_known_violations_still_exist() -> None:
    gone = set(KNOWN) - set(_edges())
    assert not gone, f"fixed (remove from KNOWN): {sorted(gone)}"


def test_package_graph_has_no_cycle_apart_from_the_known_imports() -> None:
    graph: dict[str, set[str]] = defaultdict(set)
    for module, path in _modules().items():
        for target in _imports(path):
            own = module.split(".")[0]
            if target != own and target in LAYER and (module, target) not in KNOWN:
                graph[own].add(target)
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(p: str, stack: list[str]) -> None:
        state[p] = 1
        for q in sorted(graph[p]):
            assert state.get(q) != 1, "import cycle: " + " -> ".join([*stack, p, q])
            if q not in state:
                visit(q, [*stack, p])
        state[p] = 2

    for p in sorted(LAYER):
        if p not in state:
            visit(p, [])


def test_the_checker_sees_a_violation() -> None:
    """The rules themselves: an upward import, a core importing a core or rclpy are refused; a node may."""
    assert _violation("msv_model.frames", "msv_ros") is not None
    assert _violation("msv_sim.core", "rclpy") is not None
    assert _violation("msv_sim.core", "msv_estimator") is not None
    assert _violation("msv_ros.convert", "msv_tools") is not None
    assert _violation("msv_sim.node", "rclpy") is None
    assert _violation("msv_sim.node", "msv_estimator") is None
    assert _violation("msv_tools.report", "msv_estimator") is None
    assert _violation("msv_nlp.problem", "msv_model") is not None  # the solver does not know the vessel models
    assert _violation("msv_nlp.problem", "msv_numeric") is None


def test_the_in_process_runners_do_not_load_rclpy() -> None:
    """The ROS-free runners (DP loop, campaigns) build their cores from configs that live outside node modules."""
    import subprocess
    import sys

    code = ("import sys, msv_tools.inprocess, msv_tools.campaign_core; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"loaded by the in-process runners: {out}"
