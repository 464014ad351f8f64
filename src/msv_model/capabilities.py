"""What a user of a vessel model needs from it beyond :class:`~msv_model.base.VesselModel`, and the one check.

- :class:`ForceModel`: the model written as ``M nu_dot + n(x) = tau`` with ``tau = g(x, u) + tau_ext``
  ((5.74)-(5.75), (6.17)): the DP controller's feedback linearization (6.16) needs ``M`` and ``n``, the control
  allocation (6.24) and the lumped / combined observer models (9.4), (9.10) need ``g(x, u)`` and ``f_tau``.
- :class:`PlanningModel`: what the path-following NMPC (Ch. 10) plans with: a service speed ``u0`` for the
  timing law (10.9), the hull ``geometry`` (footprint polygon, ``L_oa``) for the collision constraints, and one
  rudder as its only actuator.

A node or runner calls :func:`require_force_model`, :func:`require_planning_model` or :func:`require_vessel`
before it builds its core, so a vessel that lacks what it needs is refused at start with a message naming the
vessel, the user and every missing member.
"""

from __future__ import annotations

from typing import Any, Protocol, cast, runtime_checkable

import casadi as ca
import numpy as np

from msv_model.base import VesselModel
from msv_model.layout import ActuatorKind


class VesselCapabilityError(ValueError):
    """A vessel model lacks what a user needs (the message names the vessel, the user and what is missing)."""


@runtime_checkable
class ForceModel(VesselModel, Protocol):
    """A vessel model in force form, M nu_dot + (C(nu) + D(nu)) nu = g(x, u) + tau_ext (5.74)-(5.75)."""

    M: np.ndarray  # (3, 3) inertia incl. added mass (5.73a)
    M_inv: np.ndarray  # (3, 3)
    n: ca.Function  # x[6] -> (C(nu) + D(nu)) nu [3]
    f_tau: ca.Function  # (x[6], tau[3]) -> x_dot[6] for a total body force tau (5.74)
    g: ca.Function  # (x[6], u[n_u]) -> tau_c[3], the propulsion model (6.17)

    def propulsion_ca(self, x: Any, u: Any) -> Any:
        """tau_c = g(x, u) for casadi symbols."""
        ...


@runtime_checkable
class PlanningModel(VesselModel, Protocol):
    """A vessel model the path-following NMPC can plan with (one rudder, a service speed, a hull polygon)."""

    u0: float  # service speed (m/s) of the timing law (10.9)
    geometry: Any  # .footprint (n_v, 2) convex polygon in body FRD (m), .L_oa (m)


#: what each capability needs beyond the members of every VesselModel
_MEMBERS: dict[type, tuple[str, ...]] = {
    ForceModel: ("M", "M_inv", "n", "f_tau", "g", "propulsion_ca"),
    PlanningModel: ("u0", "geometry"),
}
_WHAT: dict[type, str] = {
    VesselModel: "a vessel model (msv_model.base.VesselModel)",
    ForceModel: "a force model M nu_dot + n(x) = g(x, u) + tau_ext (5.74)-(5.75)",
    PlanningModel: "a model the path-following NMPC plans with (service speed u0, hull geometry, one rudder)",
}
_BASE = ("name", "actuators", "n_u", "actuator_names", "u_min", "u_max", "u_rate_max", "L_oa", "rho_air",
         "dynamics", "casadi_dynamics", "wind_force", "wind_force_ca")


def missing(model: object, capability: type) -> list[str]:
    """What ``model`` lacks of ``capability`` (:class:`VesselModel`, :class:`ForceModel`, :class:`PlanningModel`):
    the members it does not have, and for planning an actuator layout other than one rudder."""
    m: Any = model
    out = [a for a in (*_BASE, *_MEMBERS.get(capability, ())) if not hasattr(m, a)]
    if capability is PlanningModel:
        if hasattr(m, "actuators") and m.actuators.kinds != (ActuatorKind.ANGLE,):
            out.append(f"one rudder angle as its only actuator (has {m.actuators.describe()})")
        if hasattr(m, "geometry"):
            out += [f"geometry.{a}" for a in ("footprint", "L_oa") if not hasattr(m.geometry, a)]
    return out


def _check(model: object, capability: type, user: str) -> None:
    lacking = missing(model, capability)
    if lacking:
        name = getattr(model, "name", type(model).__name__)
        raise VesselCapabilityError(f"vessel {name!r} ({type(model).__name__}) cannot be used by {user}: it needs "
                                    f"{_WHAT[capability]}; missing: {', '.join(lacking)}")


def require_vessel(model: object, user: str) -> VesselModel:
    """``model`` if it is a :class:`VesselModel`, else :class:`VesselCapabilityError` naming what it lacks."""
    _check(model, VesselModel, user)
    return cast(VesselModel, model)


def require_force_model(model: object, user: str) -> ForceModel:
    """``model`` if it is a :class:`ForceModel` (DP controller, allocation, lumped/combined observer), else
    :class:`VesselCapabilityError` naming the vessel, ``user`` (e.g. "the DP controller") and what it lacks."""
    _check(model, ForceModel, user)
    return cast(ForceModel, model)


def require_planning_model(model: object, user: str) -> PlanningModel:
    """``model`` if the NMPC can plan with it (:class:`PlanningModel`), else :class:`VesselCapabilityError`."""
    _check(model, PlanningModel, user)
    return cast(PlanningModel, model)
