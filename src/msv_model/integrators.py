"""Fixed-step integrators built once as casadi Functions (one call per step from Python)."""

from __future__ import annotations

import casadi as ca


def rk4_step(f: ca.Function, dt: float, n_sub: int = 1) -> ca.Function:
    """Classic 4th-order Runge-Kutta step of ``f(x, u, p) -> x_dot`` with zero-order-hold inputs.

    Returns ``step(x, u, p) -> x_next`` after ``dt`` seconds in ``n_sub`` sub-steps.
    """
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    h = dt / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = f(xk, u, p)
        k2 = f(xk + h / 2 * k1, u, p)
        k3 = f(xk + h / 2 * k2, u, p)
        k4 = f(xk + h * k3, u, p)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_step", [x, u, p], [xk], ["x", "u", "p"], ["x_next"])

