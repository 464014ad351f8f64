"""Vessel parameters as data: dataclasses filled from ``src/msv_model/data/<vessel>.yaml``.

One source for each vessel's numbers: the YAML files hold the thesis tables (Tab. 9.1 for CyberShip II);
code never repeats them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

DATA_DIR = Path(__file__).resolve().parent / "data"

T = TypeVar("T")


@dataclass(frozen=True)
class General:
    L_oa: float  # m, length over all
    B: float  # m, beam
    m: float  # kg, mass
    J_zz: float  # kg m^2, yaw moment of inertia
    x_g: float  # m, longitudinal centre of gravity


@dataclass(frozen=True)
class AddedMass:
    X_udot: float
    Y_vdot: float
    Y_rdot: float
    N_vdot: float
    N_rdot: float


@dataclass(frozen=True)
class Damping:
    X_u: float
    X_absu_u: float
    X_uuu: float
    Y_v: float
    Y_absv_v: float
    Y_absv_r: float
    Y_r: float
    Y_absr_v: float
    Y_absr_r: float
    N_v: float
    N_absv_v: float
    N_absv_r: float
    N_r: float
    N_absr_v: float
    N_absr_r: float


@dataclass(frozen=True)
class PropellerRudder:
    l_x: float
    l_y_abs: float
    k_u: float
    d_pr: float
    T_absn_n_pos: float
    T_absn_u_pos: float
    T_absn_n_neg: float
    T_absn_u_neg: float
    L_delta_pos: float
    L_absdelta_delta_pos: float
    L_delta_neg: float
    L_absdelta_delta_neg: float
    omega_max: float
    omega_min: float
    omega_rate_max: float
    delta_max: float
    delta_min: float
    delta_rate_max: float


@dataclass(frozen=True)
class TunnelThruster:
    l_x: float
    l_y: float
    T_absn_n: float
    omega_max: float
    omega_min: float
    omega_rate_max: float


@dataclass(frozen=True)
class Environment:
    rho_water: float  # kg/m^3
    rho_air: float  # kg/m^3


@dataclass(frozen=True)
class WindCoefficients:
    """Coefficients and areas of the simplified wind model (5.56)."""

    c_x: float
    c_y: float
    c_n: float
    A_t: float  # m^2, transversal (frontal) projected area
    A_l: float  # m^2, lateral projected area


@dataclass(frozen=True)
class CyberShip2Params:
    name: str
    general: General
    added_mass: AddedMass
    damping: Damping
    propeller_rudder: PropellerRudder
    tunnel_thruster: TunnelThruster
    environment: Environment
    wind: WindCoefficients


def _build(cls: type[T], data: dict[str, Any], where: str) -> T:
    """Build a (nested) frozen dataclass from a mapping, with errors that name the missing/unknown key."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}")
    missing = set(fields) - set(data)
    if missing:
        raise ValueError(f"{where}: missing key(s) {sorted(missing)}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        value = data[name]
        ftype = f.type if isinstance(f.type, type) else globals().get(str(f.type), None)
        if ftype is not None and dataclasses.is_dataclass(ftype):
            kwargs[name] = _build(ftype, value, f"{where}.{name}")
        elif str(f.type) == "float":
            kwargs[name] = float(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def resolve(name_or_path: str | Path) -> Path:
    """Path of a vessel file: a bundled name such as ``"cybership2"`` or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    candidate = DATA_DIR / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    raise FileNotFoundError(f"no vessel parameter file for {name_or_path!r} (looked in {DATA_DIR})")


def load_yaml(name_or_path: str | Path) -> dict[str, Any]:
    with resolve(name_or_path).open() as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ValueError(f"{name_or_path}: vessel file must hold a mapping")
    return data


def load_cybership2(name_or_path: str | Path = "cybership2") -> CyberShip2Params:
    """Load CyberShip II parameters (Tab. 9.1) from YAML (an optional ``model:`` key is the registry's,
    :mod:`msv_model.registry`)."""
    data = {k: v for k, v in load_yaml(name_or_path).items() if k != "model"}
    return _build(CyberShip2Params, data, str(name_or_path))
