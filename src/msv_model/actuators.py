"""What the plant can apply of an actuator command: bounds and rate limits of a vessel model.

One expression, used by the simulator's plant (inside its compiled step, ``msv_sim.core``) and by the estimator
(which must propagate with the input the plant applied, not with the command it was sent):

    u_k+1 = sat_[u_min, u_max]( u_k + sat_[-du, du](u_cmd - u_k) ),   du = u_rate_max * dt

the rate limit first, then the bounds (Tab. 9.1's omega/delta bounds and rates; (6.24c)-(6.24d) are the same
limits as constraints of the allocation). ``u_k`` is the actuator state (what was applied over the last step).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from msv_model.base import VesselModel
from msv_numeric.fastcall import BufferedFunction


def limited_ca(model: VesselModel, u: Any, u_cmd: Any, dt: Any) -> Any:
    """The applied actuators after one step of ``dt`` from the actuator state ``u`` towards ``u_cmd`` (casadi).

    ``dt`` may be a number (the plant's fixed step: ``u_rate_max * dt`` is then a constant) or a symbol.
    """
    if isinstance(dt, int | float):
        du = ca.DM(np.asarray(model.u_rate_max, dtype=float) * float(dt))
    else:
        du = ca.DM(model.u_rate_max) * dt
    step = ca.fmin(ca.fmax(u_cmd - u, -du), du)
    return ca.fmin(ca.fmax(u + step, ca.DM(model.u_min)), ca.DM(model.u_max))


def within_bounds(model: VesselModel, u: np.ndarray) -> np.ndarray:
    """``u`` saturated to [u_min, u_max] (an initial actuator state)."""
    return np.clip(np.asarray(u, dtype=float), model.u_min, model.u_max)


def out_of_bounds(model: VesselModel, u: np.ndarray) -> bool:
    """True if a command asks for more than the actuators' bounds (it will be saturated)."""
    a = np.asarray(u, dtype=float)
    return bool(np.any(a > model.u_max) or np.any(a < model.u_min))


class ActuatorLimits:
    """Numeric :func:`limited_ca`: ``limits(u, u_cmd, dt)`` -> applied actuators (a new array).

    Compiled once (casadi Function, evaluated through buffers): the same IEEE operations as the plant's step, so
    an estimator that steps with the plant's dt applies bit for bit what the plant applied.
    """

    def __init__(self, model: VesselModel) -> None:
        n = model.n_u
        u, u_cmd, dt = ca.SX.sym("u", n), ca.SX.sym("u_cmd", n), ca.SX.sym("dt")
        self.model = model
        self._fn = BufferedFunction(ca.Function("actuator_limits", [u, u_cmd, dt], [limited_ca(model, u, u_cmd, dt)]))

    def __call__(self, u: np.ndarray, u_cmd: np.ndarray, dt: float) -> np.ndarray:
        return self._fn.first(u, u_cmd, dt)
