"""A small third vessel as a plug-in: a fully actuated toy with three fixed thrusters, written only against
msv_model's public interfaces (VesselModel + ForceModel, the actuator layout, the wind model (5.56)), to show
that a new vessel needs its own module and one registry entry and nothing else.

Kinetics M nu_dot + (C(nu) + D(nu)) nu = tau_c + tau_ext (5.72b) with a diagonal M = M_rb - M_am, the
rigid-body and added-mass Coriolis terms of a diagonal M (5.42), (5.52), and linear + quadratic damping.
Actuators u = [omega_stern, omega_bow_tunnel, omega_stern_tunnel] (rad/s), each a fixed thruster with thrust
T = k |omega| omega (the form of (5.70) without inflow): the stern thruster pushes ahead along the centre line,
the two tunnel thrusters sideways at l_x = +0.4 m and -0.4 m, so X = T_1, Y = T_2 + T_3, N = 0.4 (T_2 - T_3):
every direction of tau can be produced (fully actuated).

``make_toy(path)`` is its factory: the defaults below, or those of a YAML file (``model: toy`` and any of the
numbers of :data:`DEFAULTS`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import yaml

from msv_model import wind
from msv_model.base import rotation_ca
from msv_model.layout import Actuator, ActuatorKind, ActuatorLayout
from msv_model.params import WindCoefficients

DEFAULTS: dict[str, float] = {
    "m": 20.0, "I_z": 2.0,  # kg, kg m^2
    "X_udot": -2.0, "Y_vdot": -10.0, "N_rdot": -1.0,  # added mass (Fossen sign)
    "X_u": -2.0, "Y_v": -7.0, "N_r": -0.5,  # linear damping
    "X_uu": -1.0, "Y_vv": -4.0, "N_rr": -0.2,  # quadratic damping
    "k_thrust": 3e-3,  # N / (rad/s)^2
    "l_tunnel": 0.4,  # m, |l_x| of the tunnel thrusters
    "omega_max": 40.0, "omega_rate_max": 20.0,  # rad/s, rad/s^2
    "L_oa": 1.0, "rho_air": 1.226,
}
WIND = WindCoefficients(c_x=0.5, c_y=0.8, c_n=0.1, A_t=0.05, A_l=0.15)


class ToyVessel:
    """The toy's model (module docstring); every member a DP node or runner uses."""

    def __init__(self, params: dict[str, float] | None = None) -> None:
        p = {**DEFAULTS, **(params or {})}
        self.params = p
        self.name = "toy"
        self.L_oa, self.rho_air = p["L_oa"], p["rho_air"]
        w, dw = p["omega_max"], p["omega_rate_max"]
        self.actuators = ActuatorLayout.of(
            Actuator(n, ActuatorKind.SPEED, -w, w, dw) for n in ("stern", "bow_tunnel", "stern_tunnel"))
        self.n_u = self.actuators.size
        self.actuator_names = self.actuators.names
        self.u_min, self.u_max, self.u_rate_max = self.actuators.u_min, self.actuators.u_max, self.actuators.u_rate_max
        self.M = np.diag([p["m"] - p["X_udot"], p["m"] - p["Y_vdot"], p["I_z"] - p["N_rdot"]])
        self.M_inv = np.linalg.inv(self.M)
        x, u, tau, tau_ext = ca.SX.sym("x", 6), ca.SX.sym("u", 3), ca.SX.sym("tau", 3), ca.SX.sym("tau_ext", 3)
        Vw, bw = ca.SX.sym("V_wt"), ca.SX.sym("beta_wt")
        nu = x[3:6]
        n_of_nu = self._n_ca(nu)
        xdot = ca.vertcat(ca.mtimes(rotation_ca(x[2]), nu), ca.mtimes(ca.DM(self.M_inv), tau - n_of_nu))
        self.f_tau = ca.Function("f_tau", [x, tau], [xdot])
        self.n = ca.Function("n", [x], [n_of_nu])
        self.g = ca.Function("g", [x, u], [self.propulsion_ca(x, u)])
        self.f = ca.Function("f", [x, u, tau_ext], [self.f_tau(x, self.propulsion_ca(x, u) + tau_ext)])
        self.tau_wind = ca.Function("tau_wind", [x, Vw, bw], [self.wind_force_ca(x, Vw, bw)])

    def _n_ca(self, nu: Any) -> Any:
        """(C(nu) + D(nu)) nu for the diagonal M (5.42), (5.52) and linear + quadratic damping."""
        p = self.params
        u, v, r = nu[0], nu[1], nu[2]
        m11, m22 = self.M[0, 0], self.M[1, 1]
        coriolis = ca.vertcat(-m22 * v * r, m11 * u * r, (m22 - m11) * u * v)
        damping = -ca.vertcat((p["X_u"] + p["X_uu"] * ca.fabs(u)) * u, (p["Y_v"] + p["Y_vv"] * ca.fabs(v)) * v,
                              (p["N_r"] + p["N_rr"] * ca.fabs(r)) * r)
        return coriolis + damping

    def propulsion_ca(self, x: Any, u: Any) -> Any:
        """tau_c = [T_1, T_2 + T_3, l (T_2 - T_3)], T_i = k |omega_i| omega_i."""
        k, lt = self.params["k_thrust"], self.params["l_tunnel"]
        T = [k * ca.fabs(u[i]) * u[i] for i in range(3)]
        return ca.vertcat(T[0], T[1] + T[2], lt * (T[1] - T[2]))

    def wind_force_ca(self, x: Any, V_wt: Any, beta_wt: Any) -> Any:
        V_wa, gamma_wa = wind.apparent_wind(x[0:3], x[3:6], V_wt, beta_wt)
        return ca.vertcat(*wind.wind_force(V_wa, gamma_wa, WIND, self.L_oa, self.rho_air))

    def casadi_dynamics(self) -> ca.Function:
        return self.f

    def dynamics(self, x: np.ndarray, u: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
        return np.asarray(self.f(x, u, tau_ext), dtype=float).reshape(6)

    def wind_force(self, x: np.ndarray, V_wt: float, beta_wt: float) -> np.ndarray:
        return np.asarray(self.tau_wind(x, V_wt, beta_wt), dtype=float).reshape(3)


def make_toy(path: str | None) -> ToyVessel:
    """The registry's factory: the defaults, or the numbers of a YAML file (``model: toy``, then any key of
    :data:`DEFAULTS`)."""
    if path is None:
        return ToyVessel()
    doc = yaml.safe_load(open(path).read())
    unknown = set(doc) - set(DEFAULTS) - {"model", "name"}
    if unknown:
        raise ValueError(f"{path}: unknown toy parameter(s) {sorted(unknown)}")
    return ToyVessel({k: float(v) for k, v in doc.items() if k in DEFAULTS})
