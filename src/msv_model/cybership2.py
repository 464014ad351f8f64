"""CyberShip II: the 3-DOF maneuvering model (5.72)-(5.75) with its propulsion (5.64)-(5.71) and wind (5.56).

Kinetics, with Fossen-sign hydrodynamic derivatives (negative damping and added-mass coefficients):

    eta_dot = R(psi) nu                                              (5.72a)
    M nu_dot = -(C(nu) + D(nu)) nu + tau                             (5.72b)
    M = M_rb - M_am (5.73a),  C = C_rb - C_am (5.42), (5.52), (5.73b)
    D(nu) = -(D_l + D_nl(nu))  (5.51a), (5.54), (5.73c)

(5.72b) writes ``-(C + D) nu``; with the negative coefficients of Tab. 9.1 the dissipative matrix there is
``-(D_l + D_nl)`` (docs/MODEL.md, Sources). ``tau`` = tau_c + tau_ext, where tau_c = g(x, u) is the
propulsion model and tau_ext holds wind and other disturbances.

Actuators u = [omega_pr,l, delta_pr,l, omega_pr,r, delta_pr,r, omega_tt] (Sec. 9.1.1), l = port (l_y < 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from msv_model import propulsion, wind
from msv_model.base import rotation_ca
from msv_model.layout import Actuator, ActuatorKind, ActuatorLayout
from msv_model.params import CyberShip2Params, load_cybership2
from msv_numeric.fastcall import BufferedFunction

ACTUATOR_NAMES = ("propeller_port", "rudder_port", "propeller_starboard", "rudder_starboard", "tunnel_bow")
_KINDS = (ActuatorKind.SPEED, ActuatorKind.ANGLE, ActuatorKind.SPEED, ActuatorKind.ANGLE, ActuatorKind.SPEED)


def actuator_layout(params: CyberShip2Params | str | Path = "cybership2") -> ActuatorLayout:
    """u = [omega_pr,l, delta_pr,l, omega_pr,r, delta_pr,r, omega_tt] (shaft speeds rad/s, rudder angles rad)
    with the bounds and rate limits of ``params`` (Tab. 9.1; parameters, a bundled name or a YAML path)."""
    p = params if isinstance(params, CyberShip2Params) else load_cybership2(params)
    pr, tt = p.propeller_rudder, p.tunnel_thruster
    lo = (pr.omega_min, pr.delta_min, pr.omega_min, pr.delta_min, tt.omega_min)
    hi = (pr.omega_max, pr.delta_max, pr.omega_max, pr.delta_max, tt.omega_max)
    rate = (pr.omega_rate_max, pr.delta_rate_max, pr.omega_rate_max, pr.delta_rate_max, tt.omega_rate_max)
    return ActuatorLayout.of(Actuator(*a) for a in zip(ACTUATOR_NAMES, _KINDS, lo, hi, rate, strict=True))


@dataclass(frozen=True)
class AutopilotModel:
    """Linearized sway-yaw model about a forward speed u0, Sec. 5.4."""

    u0: float
    M_bar: np.ndarray  # (2, 2) sway-yaw mass matrix
    N: np.ndarray  # (2, 2) N(u0) of (5.77a)
    a: float  # (5.81a)
    b: float  # (5.81b)
    c: float  # (5.81c) course-stability coefficient
    eigenvalues: np.ndarray  # of M_bar^-1 N(u0); all Re < 0 <=> directionally stable


class CyberShip2:
    """The CyberShip II model, built once from Tab. 9.1 and shared by every package.

    Parameters
    ----------
    params : CyberShip2Params or str or Path, optional
        Parameters, a bundled vessel name or a YAML path; default Tab. 9.1 (``cybership2.yaml``).
    """

    n_u = 5
    actuator_names: tuple[str, ...] = ACTUATOR_NAMES

    def __init__(self, params: CyberShip2Params | str | Path = "cybership2") -> None:
        p = params if isinstance(params, CyberShip2Params) else load_cybership2(params)
        self.params = p
        self.name = p.name
        g, am = p.general, p.added_mass
        self.L_oa = g.L_oa
        self.rho_air = p.environment.rho_air
        # (5.42) rigid-body and (5.46) added-mass matrices, (5.73a)
        self.M_rb = np.array([[g.m, 0.0, 0.0], [0.0, g.m, g.m * g.x_g], [0.0, g.m * g.x_g, g.J_zz]])
        self.M_am = np.array([[am.X_udot, 0.0, 0.0], [0.0, am.Y_vdot, am.Y_rdot], [0.0, am.N_vdot, am.N_rdot]])
        self.M = self.M_rb - self.M_am
        self.M_inv = np.linalg.inv(self.M)
        pr, tt = p.propeller_rudder, p.tunnel_thruster
        self.actuators = actuator_layout(p)
        self.u_min, self.u_max, self.u_rate_max = self.actuators.u_min, self.actuators.u_max, self.actuators.u_rate_max
        # thrust configuration B_T (5.64): port unit, starboard unit, bow tunnel thruster
        self.B_T = np.hstack(
            [
                propulsion.thrust_configuration(pr.l_x, -pr.l_y_abs),
                propulsion.thrust_configuration(pr.l_x, pr.l_y_abs),
                propulsion.thrust_configuration(tt.l_x, tt.l_y),
            ]
        )
        self._build_functions()

    # ------------------------------------------------------------------ symbolic model
    def C_ca(self, nu: ca.SX) -> ca.SX:
        """C(nu) = C_rb(nu) - C_am(nu), (5.42), (5.52), (5.73b); skew-symmetric."""
        g, am = self.params.general, self.params.added_mass
        u, v, r = nu[0], nu[1], nu[2]
        c13 = -g.m * (v + g.x_g * r) - (-am.Y_vdot * v - am.Y_rdot * r)
        c23 = g.m * u - am.X_udot * u
        return ca.vertcat(ca.horzcat(0, 0, c13), ca.horzcat(0, 0, c23), ca.horzcat(-c13, -c23, 0))

    def D_ca(self, nu: ca.SX) -> ca.SX:
        """D(nu) = -(D_l + D_nl(nu)), (5.51a), (5.54), (5.73c); positive (dissipative) in the operating range."""
        d = self.params.damping
        u, v, r = nu[0], nu[1], nu[2]
        au, av, ar = ca.fabs(u), ca.fabs(v), ca.fabs(r)
        d11 = d.X_u + d.X_absu_u * au + d.X_uuu * u * u
        d22 = d.Y_v + d.Y_absv_v * av + d.Y_absr_v * ar
        d23 = d.Y_r + d.Y_absr_r * ar + d.Y_absv_r * av
        d32 = d.N_v + d.N_absv_v * av + d.N_absr_v * ar
        d33 = d.N_r + d.N_absr_r * ar + d.N_absv_r * av
        return -ca.vertcat(ca.horzcat(d11, 0, 0), ca.horzcat(0, d22, d23), ca.horzcat(0, d32, d33))

    def propulsion_ca(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """tau_c = g(x, u) = B_T T(x, u) (5.65)-(5.66) for the two propeller-rudder units and the tunnel thruster."""
        p = self.params
        surge = x[3]
        T_port = propulsion.propeller_rudder_thrust(u[0], u[1], surge, p.propeller_rudder, p.environment.rho_water)
        T_stbd = propulsion.propeller_rudder_thrust(u[2], u[3], surge, p.propeller_rudder, p.environment.rho_water)
        T_tt = propulsion.tunnel_thrust(u[4], p.tunnel_thruster)
        T = ca.vertcat(*T_port, *T_stbd, *T_tt)
        return ca.mtimes(ca.DM(self.B_T), T)

    def wind_force_ca(self, x: ca.SX, V_wt: ca.SX, beta_wt: ca.SX) -> ca.SX:
        """tau_w(x, x_w) (5.56)/(9.12) with the apparent wind (5.58)-(5.62)."""
        V_wa, gamma_wa = wind.apparent_wind(x[0:3], x[3:6], V_wt, beta_wt)
        return ca.vertcat(*wind.wind_force(V_wa, gamma_wa, self.params.wind, self.L_oa, self.rho_air))

    def _build_functions(self) -> None:
        x = ca.SX.sym("x", 6)
        u = ca.SX.sym("u", self.n_u)
        tau = ca.SX.sym("tau", 3)
        tau_ext = ca.SX.sym("tau_ext", 3)
        Vw, bw = ca.SX.sym("V_wt"), ca.SX.sym("beta_wt")
        nu = x[3:6]
        Minv = ca.DM(self.M_inv)
        n_of_nu = ca.mtimes(self.C_ca(nu) + self.D_ca(nu), nu)
        # (5.74)-(5.75): x_dot = f(x) + B_tau tau
        xdot = ca.vertcat(ca.mtimes(rotation_ca(x[2]), nu), ca.mtimes(Minv, tau - n_of_nu))
        self.f_tau = ca.Function("f_tau", [x, tau], [xdot], ["x", "tau"], ["xdot"])
        tau_c = self.propulsion_ca(x, u)
        self.g = ca.Function("g", [x, u], [tau_c], ["x", "u"], ["tau_c"])
        self.dg_du = ca.Function("dg_du", [x, u], [ca.jacobian(tau_c, u)], ["x", "u"], ["B"])
        self.f = ca.Function(
            "f", [x, u, tau_ext], [self.f_tau(x, tau_c + tau_ext)], ["x", "u", "tau_ext"], ["xdot"]
        )
        self.n = ca.Function("n", [x], [n_of_nu], ["x"], ["n"])  # (C(nu) + D(nu)) nu
        self.C_fun = ca.Function("C", [x], [self.C_ca(nu)])
        self.D_fun = ca.Function("D", [x], [self.D_ca(nu)])
        self.tau_wind = ca.Function("tau_wind", [x, Vw, bw], [self.wind_force_ca(x, Vw, bw)])
        # numeric evaluation through preallocated buffers (msv_numeric.fastcall): ~3 us instead of ~70 us a call
        self._num = {name: BufferedFunction(getattr(self, name))
                     for name in ("f", "f_tau", "g", "dg_du", "C_fun", "D_fun", "tau_wind")}

    # ------------------------------------------------------------------ numeric interface
    def casadi_dynamics(self) -> ca.Function:
        return self.f

    def dynamics(self, x: np.ndarray, u: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
        """x_dot of the full plant (propulsion + external force), numpy in/out."""
        return self._num["f"].first(x, u, tau_ext)

    def dynamics_tau(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """x_dot of (5.74) for a given total body force ``tau``."""
        return self._num["f_tau"].first(x, tau)

    def propulsion(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """tau_c = g(x, u) (6.17)."""
        return self._num["g"].first(x, u)

    def propulsion_jacobian(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dg/du (3, 5), the B(x) of the successive linearization (6.20)."""
        return self._num["dg_du"].first(x, u)

    def C(self, nu: np.ndarray) -> np.ndarray:
        return self._num["C_fun"].first(np.r_[0.0, 0.0, 0.0, nu])

    def D(self, nu: np.ndarray) -> np.ndarray:
        return self._num["D_fun"].first(np.r_[0.0, 0.0, 0.0, nu])

    def wind_force(self, x: np.ndarray, V_wt: float, beta_wt: float) -> np.ndarray:
        return self._num["tau_wind"].first(x, V_wt, beta_wt)

    def autopilot_model(self, u0: float) -> AutopilotModel:
        """Sway-yaw linearization about surge speed ``u0`` (5.76)-(5.81)."""
        g, am, d = self.params.general, self.params.added_mass, self.params.damping
        m, xg, J = g.m, g.x_g, g.J_zz
        Xud, Yvd, Yrd, Nvd, Nrd = am.X_udot, am.Y_vdot, am.Y_rdot, am.N_vdot, am.N_rdot
        M_bar = self.M[1:, 1:]
        N = np.array(  # (5.77a)
            [
                [d.Y_v, d.Y_r + (Xud - m) * u0],
                [d.N_v + (Yvd - Xud) * u0, d.N_r + (Yvd - m * xg) * u0],
            ]
        )
        a = (m - Yvd) * (J - Nrd) - (m * xg - Nvd) * (m * xg - Yrd)  # (5.81a)
        b = (  # (5.81b)
            (m - Yvd) * (d.N_r + (Yvd - m * xg) * u0)
            + d.Y_v * (J - Nrd)
            - (m * xg - Yrd) * (d.N_v + (Yvd - Xud) * u0)
            - (d.Y_r + (Xud - m) * u0) * (m * xg - Nvd)
        )
        c = d.Y_v * (d.N_r + (Yvd - m * xg) * u0) - (d.Y_r + (Xud - m) * u0) * (d.N_v + (Yvd - Xud) * u0)  # (5.81c)
        eig = np.linalg.eigvals(np.linalg.solve(M_bar, N))
        return AutopilotModel(u0=u0, M_bar=M_bar, N=N, a=a, b=b, c=c, eigenvalues=eig)
