"""The parameter sets each of the project's nodes declares, for checking a run's configuration without ROS.

Each entry mirrors a node's ``declare_dataclass_parameters`` calls (same dataclasses, same validation, same
order): :func:`node_parameter_sets` gives them for a node's given values (the estimator's defaults depend on
its ``model``, the allocation's checks on its vessel). Keyed by the component names of the
``msv_gnc.components`` entry points (``msv-sim``, ...) and ``module:Class`` for the others. A test declares
every node for real and compares its parameters with these (test/unit/test_node_parameters.py).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any

from msv_ros.params import ParameterSet

Schema = Callable[[Mapping[str, Any]], list[ParameterSet]]


def _sim(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_sim.config import SimNodeConfig, validate_sim_config

    return [ParameterSet(SimNodeConfig(), validate_sim_config)]


def _estimator(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_estimator.config import EstimatorConfig, config_from_parameters
    from msv_estimator.node import EstimatorNodeConfig, validate_node_config

    # as EstimatorNode: the defaults of the other parameters are those of its model (Tab. 9.2, 9.3, Sec. 10.1.3)
    try:
        defaults = config_from_parameters({"model": given.get("model", "LUMPED")})
    except ValueError:
        defaults = EstimatorConfig()  # resolving reports the bad name
    node_defaults = EstimatorNodeConfig(**{f.name: getattr(defaults, f.name) for f in fields(EstimatorConfig)})
    return [ParameterSet(node_defaults, validate_node_config)]


def _guidance(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_guidance.config import GuidanceNodeConfig, validate_config

    return [ParameterSet(GuidanceNodeConfig(), validate_config)]


def _controller(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_controller.node import ControllerNodeConfig, validate_config

    return [ParameterSet(ControllerNodeConfig(), validate_config)]


def _allocation(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_allocation.config import AllocationConfig, validate
    from msv_allocation.node import NodeParams, _validate_node
    from msv_model.registry import make_vessel

    def check(cfg: AllocationConfig) -> None:
        vessel = str(given.get("vessel", NodeParams().vessel))
        try:
            n_u = make_vessel(vessel).n_u
        except Exception:  # noqa: BLE001 - a bad vessel is reported by its own check
            return
        validate(cfg, n_u)

    return [ParameterSet(NodeParams(), _validate_node), ParameterSet(AllocationConfig(), check)]


def _mpc(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_controller.mpc_node import MPCNodeParams, _validate_mpc, _validate_node
    from msv_controller.nmpc import NMPCConfig

    return [ParameterSet(MPCNodeParams(), _validate_node), ParameterSet(NMPCConfig(), _validate_mpc, "mpc.")]


def _bridge(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_ais_bridge.node import BridgeNodeConfig, _validate

    return [ParameterSet(BridgeNodeConfig(), _validate)]


def _smoke_sim(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_tools.smoke import SmokeSimConfig

    return [ParameterSet(SmokeSimConfig())]


def _smoke_listener(given: Mapping[str, Any]) -> list[ParameterSet]:
    from msv_tools.smoke import ListenerConfig

    return [ParameterSet(ListenerConfig())]


SCHEMAS: dict[str, Schema] = {
    "msv-sim": _sim,
    "msv-estimator": _estimator,
    "msv-guidance": _guidance,
    "msv-controller": _controller,
    "msv-allocation": _allocation,
    "msv-mpc": _mpc,
    "msv-ais-bridge": _bridge,
    "msv_tools.smoke:SmokeSim": _smoke_sim,
    "msv_tools.smoke:Listener": _smoke_listener,
}


def node_parameter_sets(component: str, given: Mapping[str, Any]) -> list[ParameterSet] | None:
    """The parameter sets of a node of ``component`` with the values ``given``; None for a node we do not know
    (its parameters cannot be checked before it starts)."""
    schema = SCHEMAS.get(component)
    if schema is None:
        from msv_ros.container import registered_components

        target = registered_components().get(component, component)
        schema = next((s for c, s in SCHEMAS.items() if registered_components().get(c, c) == target), None)
    return None if schema is None else schema(given)
