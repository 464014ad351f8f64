"""Vessels as plug-ins: the registry, the actuator layouts the models carry, the capability checks, and a third
vessel (test/toy_vessel.py, registered here and nowhere else) running DP in process."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from toy_vessel import ToyVessel, make_toy

from msv_allocation.core import Allocator
from msv_controller.feedback_linearization import FeedbackLinearizationController
from msv_guidance.config import build_reference
from msv_model.capabilities import (
    ForceModel,
    PlanningModel,
    VesselCapabilityError,
    require_force_model,
    require_planning_model,
)
from msv_model.cybership2 import CyberShip2
from msv_model.layout import Actuator, ActuatorKind, ActuatorLayout
from msv_model.mariner import Mariner
from msv_model.params import DATA_DIR
from msv_model.registry import make_vessel, register_vessel, unregister_vessel, vessel_names
from msv_ros import convert
from msv_tools.inprocess import load_scenario, resolve, run_inprocess

DP_NODES = ("msv_sim", "msv_estimator", "msv_controller", "msv_allocation")


@pytest.fixture
def toy() -> Iterator[None]:
    register_vessel("toy", make_toy)
    yield
    unregister_vessel("toy")


# ------------------------------------------------------------------------------------------------ registry


def test_a_registered_vessel_is_built_by_name_and_from_its_yaml_file(toy: None, tmp_path: Path) -> None:
    assert "toy" in vessel_names() and {"cybership2", "mariner"} <= set(vessel_names())
    assert isinstance(make_vessel("toy"), ToyVessel)
    f = tmp_path / "heavy_toy.yaml"
    f.write_text(yaml.safe_dump({"model": "toy", "m": 30.0}))
    heavy = make_vessel(str(f))
    assert isinstance(heavy, ToyVessel) and heavy.M[0, 0] == 30.0 + 2.0  # m - X_udot
    with pytest.raises(ValueError, match="already registered"):
        register_vessel("toy", lambda path: ToyVessel())


def test_a_yaml_file_names_its_factory_by_model_or_by_name(tmp_path: Path) -> None:
    doc = yaml.safe_load((DATA_DIR / "cybership2.yaml").read_text())
    doc["name"] = "cybership2_heavy"
    doc["general"]["m"] = 30.0
    f = tmp_path / "heavy.yaml"
    f.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=r"heavy\.yaml.*unknown vessel 'cybership2_heavy'.*cybership2, mariner"):
        make_vessel(str(f))  # the name alone is no registered vessel: picked by exact name, not by prefix
    doc["model"] = "cybership2"
    f.write_text(yaml.safe_dump(doc))
    heavy = make_vessel(str(f))
    assert isinstance(heavy, CyberShip2) and heavy.name == "cybership2_heavy" and heavy.params.general.m == 30.0
    with pytest.raises(ValueError, match="unknown vessel 'toy'"):
        make_vessel("toy")  # not registered outside the fixture


# ------------------------------------------------------------------------------------------------ layouts


def test_every_model_carries_its_actuator_layout() -> None:
    cs, mar = CyberShip2(), Mariner()
    assert cs.actuators.names == cs.actuator_names and cs.actuators.kinds == (
        ActuatorKind.SPEED, ActuatorKind.ANGLE, ActuatorKind.SPEED, ActuatorKind.ANGLE, ActuatorKind.SPEED)
    assert cs.actuators.units == ("rad/s", "rad", "rad/s", "rad", "rad/s")
    for m in (cs, mar):
        np.testing.assert_array_equal(m.actuators.u_min, m.u_min)
        np.testing.assert_array_equal(m.actuators.u_max, m.u_max)
        np.testing.assert_array_equal(m.actuators.u_rate_max, m.u_rate_max)
    assert mar.actuators.names == ("rudder",) and mar.actuators.kinds == (ActuatorKind.ANGLE,)
    # the message layouts are the models' own (interned: one object per distinct layout)
    assert convert.CYBERSHIP2_ACTUATORS is cs.actuators and convert.MARINER_ACTUATORS is mar.actuators


def test_joint_fields_follow_the_layout_kinds_not_the_names() -> None:
    layout = ActuatorLayout.of([Actuator("rudder_pump", ActuatorKind.SPEED, -5.0, 5.0, 1.0),
                                Actuator("flap", ActuatorKind.ANGLE, -0.5, 0.5, 0.1)])
    msg = convert.actuators_msg(1.0, np.array([3.0, 0.25]), layout)
    assert list(msg.name) == ["rudder_pump", "flap"]
    assert list(msg.velocity) == [3.0, 0.0] and list(msg.position) == [0.0, 0.25]
    _, u = convert.from_actuators(msg, layout)
    assert u.tolist() == [3.0, 0.25]
    toy = ToyVessel()
    msg = convert.actuators_msg(0.0, np.array([1.0, -2.0, 3.0]), toy.actuators)
    assert list(msg.name) == ["stern", "bow_tunnel", "stern_tunnel"] and list(msg.velocity) == [1.0, -2.0, 3.0]


def test_a_layout_refuses_what_the_limits_cannot_apply() -> None:
    with pytest.raises(ValueError, match="finite bounds"):
        Actuator("a", ActuatorKind.SPEED, 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="rate limit"):
        Actuator("a", ActuatorKind.SPEED, -1.0, 1.0, float("inf"))
    with pytest.raises(ValueError, match="unique names"):
        ActuatorLayout.of([Actuator("a", ActuatorKind.SPEED, -1.0, 1.0, 1.0)] * 2)


# ------------------------------------------------------------------------------------------------ capabilities


def test_capabilities_are_checked_with_a_message_naming_what_is_missing() -> None:
    toy, mar = ToyVessel(), Mariner()
    assert isinstance(toy, ForceModel) and isinstance(CyberShip2(), ForceModel)
    assert isinstance(mar, PlanningModel)
    assert require_force_model(toy, "x") is toy and require_planning_model(mar, "x") is mar
    with pytest.raises(VesselCapabilityError, match=r"vessel 'mariner' .* the DP controller .*missing: M, M_inv, n"):
        FeedbackLinearizationController(mar)  # type: ignore[arg-type]
    with pytest.raises(VesselCapabilityError, match=r"'mariner' .* the control allocation: .*, g, propulsion_ca"):
        Allocator(mar)  # type: ignore[arg-type]
    with pytest.raises(VesselCapabilityError, match=r"'toy' .* NMPC.*missing: u0, geometry, one rudder angle .*"
                                                    r"stern \(speed, rad/s\)"):
        require_planning_model(toy, "the path-following NMPC")


def test_an_allocation_config_of_another_vessel_names_the_vessel_and_its_actuators() -> None:
    with pytest.raises(ValueError, match=r"vessel 'toy' with 3 actuators \(stern \(speed, rad/s\), .*W_u: expected "
                                         r"3 values, got 5"):
        Allocator(ToyVessel())  # the default AllocationConfig is CyberShip II's (Tab. 9.2)


# ------------------------------------------------------------------------------------------------ DP on the toy


def _toy_scenario() -> dict:
    doc = load_scenario("dp_lumped")
    doc["shared"]["u0"] = [5.0, 5.0, 5.0]  # the three thrusters turning (|omega| omega has no slope at 0)
    for node in DP_NODES:
        doc["parameters"][node]["ros__parameters"]["vessel"] = "toy"
    doc["parameters"]["msv_allocation"]["ros__parameters"].update(
        W_u=[1.0, 1.0, 1.0], ref_tracks_previous=[True, True, True], ref_fixed=[0.0, 0.0, 0.0])
    return doc


def test_dp_runs_in_process_on_a_registered_third_vessel(toy: None) -> None:
    doc = _toy_scenario()
    r = run_inprocess(doc)
    model = ToyVessel()
    # the closed loop is the designed one: feedback linearization with the toy's own model makes the position
    # error follow e(t) = e(0) (1 + p t) exp(-p t) of the double pole -p = -0.2 (Tab. 9.2; zero initial speed);
    # a controller or allocation built on another model than the plant's would not
    reference = build_reference(resolve(doc).config("msv_guidance"))
    eta_s = np.array([reference.evaluate(t)[0][:3] for t in r.t])
    e = r.x[:, :2] - eta_s[:, :2]
    design = np.outer((1.0 + 0.2 * r.t) * np.exp(-0.2 * r.t), e[0])
    assert np.hypot(*e[0]) == pytest.approx(np.sqrt(2.0))
    assert np.max(np.abs(e - design)) < 0.1  # 0.07 m: pose noise through the estimator (1.41 m at t = 0)
    assert np.hypot(*e[-1]) < 0.05 and abs(np.degrees(r.x[-1, 2] - eta_s[-1, 2])) < 1.5
    # the allocation used all three thrusters within their bounds and rate limits
    assert np.all(r.u >= model.u_min) and np.all(r.u <= model.u_max)
    assert np.all(np.abs(np.diff(r.u, axis=0)) <= model.u_rate_max * 0.01 * (1 + 1e-9) + 1e-12)
    assert np.all(np.ptp(r.u, axis=0) > 5.0)
