"""Mariner-class cargo ship: 3-DOF manoeuvring model (10.1), third-order force polynomials of Tab. 10.1.

State ``x = [x_n, y_n, psi, u, v, r]`` (NED position in m, heading in rad, body FRD velocities in m/s,
rad/s), where ``u`` is the *total* surge speed ``u0 + du``. Input ``[delta]``: the rudder angle in rad, used
directly in the force polynomials of Tab. 10.1 as the thesis does in (10.1b): ``Y_delta > 0``,
``N_delta < 0``, so a **positive rudder angle turns the ship to port** (negative yaw rate). Bounds and rate
limit (10.2): ``|delta| <= 30 deg``, ``|delta_dot| <= 5 deg/s`` (enforced by the simulator / MPC, not inside
``dynamics``).

The hydrodynamic coefficients are in Fossen's prime system (Chislett & Stroem-Tejsen 1965): with the
instantaneous speed ``U = sqrt(u^2 + v^2)`` the non-dimensional velocities are ``u' = du/U``, ``v' = v/U``,
``r' = r L/U`` and the dimensional accelerations (10.1b) ``nu_dot = M^-1 tau`` are recovered as

    u_dot = (U^2/L) X'/m11,  v_dot = (U^2/L) (m33 Y' - m23 N')/det,  r_dot = (U^2/L^2) (-m32 Y' + m22 N')/det,

with ``det = m22 m33 - m23 m32`` and the prime masses ``m11 = m - X_udot``, ``m22 = m - Y_vdot``,
``m23 = m xg - Y_rdot``, ``m32 = m xg - N_vdot``, ``m33 = Izz - N_rdot`` (non-symmetric sway-yaw block).
An external body force ``tau_ext = [X, Y, N]`` (N, N, N m, FRD; e.g. wind (5.56)) is added in prime form,
``X'_ext = X / (1/2 rho L^2 U^2)``, ``N'_ext = N / (1/2 rho L^3 U^2)``.

One implementation: the casadi expression built by :func:`_build_dynamics`; :meth:`Mariner.dynamics`
evaluates the same casadi function numerically.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import yaml

from msv_model import wind
from msv_model.layout import Actuator, ActuatorKind, ActuatorLayout
from msv_model.params import WindCoefficients

DATA_FILE = Path(__file__).resolve().parent / "data" / "mariner.yaml"

#: speed floor in the non-dimensionalisation (m/s); the prime model is singular at U = 0
_U_EPS = 1e-3


@dataclass(frozen=True)
class MarinerGeometry:
    """Hull geometry and wind-load data of (5.56) (areas m^2, lengths m)."""

    L_oa: float
    beam: float
    A_t: float
    A_l: float
    c_x: float
    c_y: float
    c_n: float
    rho_air: float
    footprint: np.ndarray = field(repr=False)  # (n_v, 2) convex polygon in body FRD (m), counter-clockwise


@dataclass(frozen=True)
class MarinerParams:
    """All numbers of the Mariner model (Tab. 10.1), loaded from ``data/mariner.yaml``."""

    u0: float
    rho_water: float
    u_min: np.ndarray
    u_max: np.ndarray
    u_rate_max: np.ndarray
    geometry: MarinerGeometry
    mass: dict[str, float]
    added_mass: dict[str, float]
    surge: dict[str, float]
    sway: dict[str, float]
    yaw: dict[str, float]

    @property
    def prime_masses(self) -> dict[str, float]:
        """Prime mass matrix entries m11, m22, m23, m32, m33 (see module docstring)."""
        m, iz, xg = self.mass["m"], self.mass["Izz"], self.mass["xg"]
        a = self.added_mass
        return {
            "m11": m - a["X_udot"],
            "m22": m - a["Y_vdot"],
            "m23": m * xg - a["Y_rdot"],
            "m32": m * xg - a["N_vdot"],
            "m33": iz - a["N_rdot"],
        }


def load_mariner_params(path: str | Path | None = None) -> MarinerParams:
    """Load the Mariner parameters from YAML (default: the packaged ``data/mariner.yaml``).

    Raises
    ------
    ValueError
        If a required coefficient is missing or not finite.
    """
    raw: dict[str, Any] = yaml.safe_load(Path(path or DATA_FILE).read_text())
    required = {
        "surge": ("X_u", "X_uu", "X_uuu", "X_vv", "X_rr", "X_rv", "X_dd", "X_udd", "X_vd", "X_uvd"),
        "sway": (
            "Y_0",
            "Y_0u",
            "Y_0uu",
            "Y_v",
            "Y_r",
            "Y_vvv",
            "Y_vvr",
            "Y_vu",
            "Y_ru",
            "Y_d",
            "Y_ddd",
            "Y_ud",
            "Y_uud",
            "Y_vdd",
            "Y_vvd",
        ),
        "yaw": (
            "N_0",
            "N_0u",
            "N_0uu",
            "N_v",
            "N_r",
            "N_vvv",
            "N_vvr",
            "N_vu",
            "N_ru",
            "N_d",
            "N_ddd",
            "N_ud",
            "N_uud",
            "N_vdd",
            "N_vvd",
        ),
        "mass": ("m", "Izz", "xg"),
        "added_mass": ("X_udot", "Y_vdot", "Y_rdot", "N_vdot", "N_rdot"),
    }
    groups: dict[str, dict[str, float]] = {}
    for group, keys in required.items():
        section = raw.get(group) or {}
        missing = [k for k in keys if k not in section]
        if missing:
            raise ValueError(f"mariner parameters: section '{group}' lacks {missing}")
        vals = {k: float(section[k]) for k in keys}
        bad = [k for k, v in vals.items() if not np.isfinite(v)]
        if bad:
            raise ValueError(f"mariner parameters: non-finite coefficients {bad}")
        groups[group] = vals
    g = raw["geometry"]
    geometry = MarinerGeometry(
        L_oa=float(g["L_oa"]),
        beam=float(g["beam"]),
        A_t=float(g["A_t"]),
        A_l=float(g["A_l"]),
        c_x=float(g["c_x"]),
        c_y=float(g["c_y"]),
        c_n=float(g["c_n"]),
        rho_air=float(g["rho_air"]),
        footprint=np.asarray(raw["footprint"], dtype=float),
    )
    return MarinerParams(
        u0=float(raw["u0"]),
        rho_water=float(raw["rho_water"]),
        u_min=np.deg2rad(np.asarray(raw["u_min_deg"], dtype=float)),
        u_max=np.deg2rad(np.asarray(raw["u_max_deg"], dtype=float)),
        u_rate_max=np.deg2rad(np.asarray(raw["u_rate_max_deg"], dtype=float)),
        geometry=geometry,
        **groups,
    )


def _sway_yaw_force(C: Any, k: str, up: Any, vp: Any, rp: Any, d: Any) -> Any:
    """Y' or N' of Tab. 10.1 (prime system): coefficients ``C[k + "_v"]`` etc., ``k`` = ``"Y"`` or ``"N"``."""
    return (
        C[f"{k}_v"] * vp
        + C[f"{k}_r"] * rp
        + C[f"{k}_vvv"] * vp**3
        + C[f"{k}_vvr"] * vp**2 * rp
        + C[f"{k}_vu"] * vp * up
        + C[f"{k}_ru"] * rp * up
        + C[f"{k}_d"] * d
        + C[f"{k}_ddd"] * d**3
        + C[f"{k}_ud"] * up * d
        + C[f"{k}_uud"] * up**2 * d
        + C[f"{k}_vdd"] * vp * d**2
        + C[f"{k}_vvd"] * vp**2 * d
        + (C[f"{k}_0"] + C[f"{k}_0u"] * up + C[f"{k}_0uu"] * up**2)
    )


def prime_forces(up: Any, vp: Any, rp: Any, d: Any, p: MarinerParams) -> tuple[Any, Any, Any]:
    """Non-dimensional hydrodynamic forces X', Y', N' of Tab. 10.1 (third-order polynomials, (10.1b)).

    Works on numpy arrays and casadi expressions alike.

    Parameters
    ----------
    up, vp, rp : prime surge perturbation du/U, sway v/U, yaw rate r L/U (-)
    d : rudder angle delta (rad), sign as in the module docstring
    p : the model parameters
    """
    X, Y, N = p.surge, p.sway, p.yaw
    xp = (
        X["X_u"] * up
        + X["X_uu"] * up**2
        + X["X_uuu"] * up**3
        + X["X_vv"] * vp**2
        + X["X_rr"] * rp**2
        + X["X_rv"] * rp * vp
        + X["X_dd"] * d**2
        + X["X_udd"] * up * d**2
        + X["X_vd"] * vp * d
        + X["X_uvd"] * up * vp * d
    )
    # Y' and N' share one polynomial (mariner.m writes them with the same terms), each with its own coefficients
    yp = _sway_yaw_force(Y, "Y", up, vp, rp, d)
    n_p = _sway_yaw_force(N, "N", up, vp, rp, d)
    return xp, yp, n_p


def _build_dynamics(p: MarinerParams) -> ca.Function:
    """casadi Function ``f(x[6], u[1], tau_ext[3]) -> xdot[6]`` of (10.1)."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 1)
    tau = ca.SX.sym("tau_ext", 3)
    psi, us, v, r = x[2], x[3], x[4], x[5]
    L = p.geometry.L_oa
    U = ca.sqrt(us**2 + v**2 + _U_EPS**2)
    du = us - p.u0  # (10.1): u = u0 + du
    up, vp, rp = du / U, v / U, r * L / U  # prime velocities
    xp, yp, n_p = prime_forces(up, vp, rp, u[0], p)
    q = 0.5 * p.rho_water * U**2  # external force in the prime system
    xp = xp + tau[0] / (q * L**2)
    yp = yp + tau[1] / (q * L**2)
    n_p = n_p + tau[2] / (q * L**3)
    mm = p.prime_masses
    det = mm["m22"] * mm["m33"] - mm["m23"] * mm["m32"]
    u_dot = U**2 / L * xp / mm["m11"]  # (10.1b)
    v_dot = U**2 / L * (mm["m33"] * yp - mm["m23"] * n_p) / det
    r_dot = U**2 / L**2 * (-mm["m32"] * yp + mm["m22"] * n_p) / det
    c, s = ca.cos(psi), ca.sin(psi)
    eta_dot = ca.vertcat(c * us - s * v, s * us + c * v, r)  # (10.1a) R(psi)([u0,0,0] + nu~)
    xdot = ca.vertcat(eta_dot, u_dot, v_dot, r_dot)
    return ca.Function("f", [x, u, tau], [xdot], ["x", "u", "tau_ext"], ["xdot"])


def actuator_layout(params: MarinerParams | None = None) -> ActuatorLayout:
    """u = [delta]: the rudder angle (rad) with the bounds and rate limit (10.2) of ``params`` (default: the
    packaged numbers)."""
    p = params or load_mariner_params()
    return ActuatorLayout.of([Actuator("rudder", ActuatorKind.ANGLE, float(p.u_min[0]), float(p.u_max[0]),
                                       float(p.u_rate_max[0]))])


class Mariner:
    """The Mariner-class vessel model (10.1), Tab. 10.1.

    Parameters
    ----------
    params : model numbers; default: the packaged ``data/mariner.yaml``
    """

    name = "mariner"
    n_u = 1
    actuator_names: tuple[str, ...] = ("rudder",)

    def __init__(self, params: MarinerParams | None = None) -> None:
        self.params = params or load_mariner_params()
        self.actuators = actuator_layout(self.params)
        self.u_min = self.params.u_min.copy()
        self.u_max = self.params.u_max.copy()
        self.u_rate_max = self.params.u_rate_max.copy()
        self.geometry = self.params.geometry
        self.u0 = self.params.u0
        self.L_oa = self.geometry.L_oa
        self.rho_air = self.geometry.rho_air
        g = self.geometry
        self.wind_coefficients = WindCoefficients(c_x=g.c_x, c_y=g.c_y, c_n=g.c_n, A_t=g.A_t, A_l=g.A_l)
        self._f = _build_dynamics(self.params)
        xs, vw, bw = ca.SX.sym("x", 6), ca.SX.sym("V_wt"), ca.SX.sym("beta_wt")
        self.tau_wind = ca.Function("tau_wind", [xs, vw, bw], [self.wind_force_ca(xs, vw, bw)])

    def wind_force_ca(self, x: ca.SX, V_wt: ca.SX, beta_wt: ca.SX) -> ca.SX:
        """Wind force tau_w (5.56) with the apparent wind (5.58)-(5.62), Sec. 10.1.1 (casadi)."""
        V_wa, gamma_wa = wind.apparent_wind(x[0:3], x[3:6], V_wt, beta_wt)
        return ca.vertcat(*wind.wind_force(V_wa, gamma_wa, self.wind_coefficients, self.L_oa, self.rho_air))

    def wind_force(self, x: np.ndarray, V_wt: float, beta_wt: float) -> np.ndarray:
        """Wind force tau_w (5.56) (3,) in FRD (N, N, N m) for the true wind (V_wt m/s, beta_wt rad)."""
        return np.asarray(self.tau_wind(np.asarray(x, dtype=float), V_wt, beta_wt), dtype=float).reshape(3)

    def casadi_dynamics(self) -> ca.Function:
        """``f(x[6], u[1], tau_ext[3]) -> xdot[6]`` as a casadi Function (SX, exact derivatives)."""
        return self._f

    def dynamics(self, x: np.ndarray, u: np.ndarray, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """Evaluate xdot (6,) of (10.1) numerically (calls the casadi function).

        Raises
        ------
        ValueError
            On wrong shapes.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        t = np.zeros(3) if tau_ext is None else np.asarray(tau_ext, dtype=float).reshape(-1)
        if x.shape != (6,) or u.shape != (1,) or t.shape != (3,):
            raise ValueError(
                f"mariner dynamics expects x (6,), u (1,), tau_ext (3,); got {x.shape}, {u.shape}, {t.shape}"
            )
        return np.asarray(self._f(x, u, t), dtype=float).reshape(6)

    def initial_state(self, north: float = 0.0, east: float = 0.0, psi: float = 0.0) -> np.ndarray:
        """State at service speed with nu~ = 0 (Tab. 10.2: u = u0, v = r = 0)."""
        return np.array([north, east, psi, self.u0, 0.0, 0.0])
