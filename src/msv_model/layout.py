"""The actuator layout of a vessel model: what each entry of the actuator vector u is.

Every :class:`~msv_model.base.VesselModel` carries one (``model.actuators``): the names (thesis order of u), the
kind of each actuator (a shaft or thruster speed, or a rudder angle), its unit, and the bounds and rate limits
the plant applies (:mod:`msv_model.actuators`; the allocation's (6.24c)-(6.24d), the NMPC's (10.2)). The
message boundary (``msv_ros.convert``) writes a speed to a JointState's ``velocity`` and an angle to its
``position``, by this layout; the nodes take it from their model, so a new vessel brings its own.

Layouts are interned (:meth:`ActuatorLayout.of`): two models with the same actuators share one layout object.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


class ActuatorKind(enum.Enum):
    """What an actuator's value is (and so which JointState field carries it)."""

    SPEED = "speed"  # a shaft or thruster speed (rad/s): JointState velocity
    ANGLE = "angle"  # a rudder (or azimuth) angle (rad): JointState position


#: the unit of each kind's value
UNITS = {ActuatorKind.SPEED: "rad/s", ActuatorKind.ANGLE: "rad"}


@dataclass(frozen=True)
class Actuator:
    """One entry of u: name, kind, unit, bounds [u_min, u_max] and rate limit |u_dot| <= rate_max (unit/s)."""

    name: str
    kind: ActuatorKind
    u_min: float
    u_max: float
    rate_max: float

    @property
    def unit(self) -> str:
        return UNITS[self.kind]

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("actuator: empty name")
        if not isinstance(self.kind, ActuatorKind):
            raise ValueError(f"actuator {self.name}: kind must be an ActuatorKind, got {self.kind!r}")
        lo, hi, rate = float(self.u_min), float(self.u_max), float(self.rate_max)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"actuator {self.name}: needs finite bounds u_min < u_max, got [{lo}, {hi}]")
        if not (math.isfinite(rate) and rate > 0.0):
            raise ValueError(f"actuator {self.name}: needs a finite rate limit > 0, got {rate}")


@dataclass(frozen=True)
class ActuatorLayout:
    """The actuators of a vessel, in the order of the vector u."""

    actuators: tuple[Actuator, ...]

    def __post_init__(self) -> None:
        names = [a.name for a in self.actuators]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"ActuatorLayout: needs at least one actuator and unique names, got {names}")

    @classmethod
    def of(cls, actuators: Iterable[Actuator]) -> ActuatorLayout:
        """The layout of these actuators (one object per distinct layout: equal layouts are the same object)."""
        acts = tuple(actuators)
        key = tuple((a.name, a.kind, *(float(v).hex() for v in (a.u_min, a.u_max, a.rate_max))) for a in acts)
        return _INTERNED.setdefault(key, cls(acts))

    @property
    def size(self) -> int:
        return len(self.actuators)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    @property
    def kinds(self) -> tuple[ActuatorKind, ...]:
        return tuple(a.kind for a in self.actuators)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(a.unit for a in self.actuators)

    @property
    def u_min(self) -> np.ndarray:
        """Lower bounds (a new array)."""
        return np.array([a.u_min for a in self.actuators], dtype=float)

    @property
    def u_max(self) -> np.ndarray:
        """Upper bounds (a new array)."""
        return np.array([a.u_max for a in self.actuators], dtype=float)

    @property
    def u_rate_max(self) -> np.ndarray:
        """Rate limits (a new array)."""
        return np.array([a.rate_max for a in self.actuators], dtype=float)

    @functools.cached_property
    def speed_mask(self) -> np.ndarray:
        """True where u_i is a speed, False for an angle (read-only)."""
        m = np.array([a.kind is ActuatorKind.SPEED for a in self.actuators])
        m.flags.writeable = False
        return m

    def describe(self) -> str:
        """``name (kind, unit)`` of every actuator, for messages."""
        return ", ".join(f"{a.name} ({a.kind.value}, {a.unit})" for a in self.actuators)


#: the layouts made by ActuatorLayout.of, by their exact values (float.hex: 0.0 and -0.0 stay apart)
_INTERNED: dict[tuple[object, ...], ActuatorLayout] = {}
