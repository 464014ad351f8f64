"""What every plant model offers the simulator, the estimators and the controllers."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from msv_model.layout import ActuatorLayout

# State of every 3-DOF plant: x = [x_n, y_e, psi, u, v, r] (NED pose, FRD body velocity).
N_X = 6
IDX_ETA = slice(0, 3)
IDX_NU = slice(3, 6)


@runtime_checkable
class VesselModel(Protocol):
    """A 3-DOF surface vessel x_dot = f(x, u, tau_ext).

    ``u`` is the actuator vector, described by ``actuators`` (:class:`~msv_model.layout.ActuatorLayout`: names
    in thesis order, kinds, units, bounds, rate limits; ``n_u``, ``actuator_names``, ``u_min``, ``u_max`` and
    ``u_rate_max`` are the same numbers); ``tau_ext`` (3,) is an external body-frame (FRD) force such as the
    wind force (5.56) or a disturbance. What a user needs beyond this (the DP controller a force model, the
    NMPC a model it can plan with) is a capability, :mod:`msv_model.capabilities`.
    """

    name: str
    actuators: ActuatorLayout
    n_u: int
    actuator_names: tuple[str, ...]
    u_min: np.ndarray
    u_max: np.ndarray
    u_rate_max: np.ndarray
    L_oa: float
    rho_air: float

    def dynamics(self, x: np.ndarray, u: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
        """x_dot (numpy)."""
        ...

    def casadi_dynamics(self) -> ca.Function:
        """``f(x[6], u[n_u], tau_ext[3]) -> x_dot[6]`` as a casadi Function."""
        ...

    def wind_force(self, x: np.ndarray, V_wt: float, beta_wt: float) -> np.ndarray:
        """Wind force (5.56) on the vessel in state ``x`` for a true wind (V_wt, beta_wt)."""
        ...

    def wind_force_ca(self, x: Any, V_wt: Any, beta_wt: Any) -> Any:
        """:meth:`wind_force` for casadi symbols."""
        ...


def rotation(psi: float) -> np.ndarray:
    """R_z,psi of (5.41a): body FRD -> NED."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_ca(psi: Any) -> Any:
    """R_z,psi of (5.41a) for casadi symbols."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
