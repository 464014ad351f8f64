"""Test and benchmark problems of thesis App. A.1, Hock-Schittkowski classics and the allocation NLP.

Every builder returns a :class:`Problem`: the :class:`~msv_nlp.problem.NLP`, a start point (the same for every
solver compared), parameter values and, where the literature gives it, the known optimum.

Hock-Schittkowski problems are from W. Hock, K. Schittkowski, "Test Examples for Nonlinear Programming Codes",
Lecture Notes in Economics and Mathematical Systems 187, Springer 1981 (problem numbers as there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from msv_nlp.problem import NLP


@dataclass(frozen=True)
class Problem:
    """A problem instance with its start point.

    Attributes
    ----------
    name : str
    nlp : NLP
    w0 : numpy.ndarray, shape (n_w,)
        Start point used by every solver.
    p : numpy.ndarray, shape (n_p,)
        Parameter values.
    f_star : float or None
        Optimal cost from the literature (None if not published).
    w_star : numpy.ndarray or None
        Optimal point from the literature.
    info : dict
        Problem data (e.g. pendulum parameters, time grid) used by plots and reports.
    """

    name: str
    nlp: NLP
    w0: np.ndarray
    p: np.ndarray = field(default_factory=lambda: np.zeros(0))
    f_star: float | None = None
    w_star: np.ndarray | None = None
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------- Hock-Schittkowski
def hs006() -> Problem:
    """HS6: min (1 − x1)² s.t. 10(x2 − x1²) = 0; f* = 0 at (1, 1)."""
    x = ca.SX.sym("x", 2)
    nlp = NLP.from_casadi(x, (1 - x[0]) ** 2, g=10 * (x[1] - x[0] ** 2), name="hs006")
    return Problem("HS6", nlp, np.array([-1.2, 1.0]), f_star=0.0, w_star=np.array([1.0, 1.0]))


def hs007() -> Problem:
    """HS7: min log(1 + x1²) − x2 s.t. (1 + x1²)² + x2² − 4 = 0; f* = −√3 at (0, √3)."""
    x = ca.SX.sym("x", 2)
    nlp = NLP.from_casadi(x, ca.log(1 + x[0] ** 2) - x[1], g=(1 + x[0] ** 2) ** 2 + x[1] ** 2 - 4, name="hs007")
    return Problem("HS7", nlp, np.array([2.0, 2.0]), f_star=-np.sqrt(3.0), w_star=np.array([0.0, np.sqrt(3.0)]))


def hs035() -> Problem:
    """HS35 (convex QP): f* = 1/9 at (4/3, 7/9, 4/9)."""
    x = ca.SX.sym("x", 3)
    f = 9 - 8 * x[0] - 6 * x[1] - 4 * x[2] + 2 * x[0] ** 2 + 2 * x[1] ** 2 + x[2] ** 2 + 2 * x[0] * x[1]
    f = f + 2 * x[0] * x[2]
    h = ca.vertcat(x[0] + x[1] + 2 * x[2] - 3, -x)
    nlp = NLP.from_casadi(x, f, h=h, name="hs035")
    return Problem("HS35", nlp, np.full(3, 0.5), f_star=1.0 / 9.0, w_star=np.array([4 / 3, 7 / 9, 4 / 9]))


def hs039() -> Problem:
    """HS39: min −x1 s.t. x2 − x1³ − x3² = 0, x1² − x2 − x4² = 0; f* = −1 at (1, 1, 0, 0)."""
    x = ca.SX.sym("x", 4)
    g = ca.vertcat(x[1] - x[0] ** 3 - x[2] ** 2, x[0] ** 2 - x[1] - x[3] ** 2)
    nlp = NLP.from_casadi(x, -x[0], g=g, name="hs039")
    return Problem("HS39", nlp, np.full(4, 2.0), f_star=-1.0, w_star=np.array([1.0, 1.0, 0.0, 0.0]))


def hs040() -> Problem:
    """HS40: min −x1x2x3x4 s.t. three polynomial equalities; f* = −0.25."""
    x = ca.SX.sym("x", 4)
    g = ca.vertcat(x[0] ** 3 + x[1] ** 2 - 1, x[0] ** 2 * x[3] - x[2], x[3] ** 2 - x[1])
    nlp = NLP.from_casadi(x, -x[0] * x[1] * x[2] * x[3], g=g, name="hs040")
    w_star = np.array([2 ** (-1 / 3), 2 ** (-1 / 2), 2 ** (-11 / 12), 2 ** (-1 / 4)])
    return Problem("HS40", nlp, np.full(4, 0.8), f_star=-0.25, w_star=w_star)


def hs043() -> Problem:
    """HS43 (Rosen-Suzuki): f* = −44 at (0, 1, 2, −1)."""
    x = ca.SX.sym("x", 4)
    f = x[0] ** 2 + x[1] ** 2 + 2 * x[2] ** 2 + x[3] ** 2 - 5 * x[0] - 5 * x[1] - 21 * x[2] + 7 * x[3]
    h = ca.vertcat(
        x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[0] - x[1] + x[2] - x[3] - 8,
        x[0] ** 2 + 2 * x[1] ** 2 + x[2] ** 2 + 2 * x[3] ** 2 - x[0] - x[3] - 10,
        2 * x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + 2 * x[0] - x[1] - x[3] - 5,
    )
    nlp = NLP.from_casadi(x, f, h=h, name="hs043")
    return Problem("HS43", nlp, np.zeros(4), f_star=-44.0, w_star=np.array([0.0, 1.0, 2.0, -1.0]))


def hs071() -> Problem:
    """HS71: f* = 17.0140173 at (1, 4.7429994, 3.8211503, 1.3794082)."""
    x = ca.SX.sym("x", 4)
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]
    h = ca.vertcat(25 - x[0] * x[1] * x[2] * x[3], 1 - x, x - 5)
    nlp = NLP.from_casadi(x, f, g=ca.sumsqr(x) - 40, h=h, name="hs071")
    w_star = np.array([1.0, 4.7429994, 3.8211503, 1.3794082])
    return Problem("HS71", nlp, np.array([1.0, 5.0, 5.0, 1.0]), f_star=17.0140173, w_star=w_star)


def hs100() -> Problem:
    """HS100: 7 variables, 4 nonlinear inequalities; f* = 680.6300573."""
    x = ca.SX.sym("x", 7)
    f = (
        (x[0] - 10) ** 2 + 5 * (x[1] - 12) ** 2 + x[2] ** 4 + 3 * (x[3] - 11) ** 2 + 10 * x[4] ** 6
        + 7 * x[5] ** 2 + x[6] ** 4 - 4 * x[5] * x[6] - 10 * x[5] - 8 * x[6]
    )  # fmt: skip
    h = -ca.vertcat(
        127 - 2 * x[0] ** 2 - 3 * x[1] ** 4 - x[2] - 4 * x[3] ** 2 - 5 * x[4],
        282 - 7 * x[0] - 3 * x[1] - 10 * x[2] ** 2 - x[3] + x[4],
        196 - 23 * x[0] - x[1] ** 2 - 6 * x[5] ** 2 + 8 * x[6],
        -4 * x[0] ** 2 - x[1] ** 2 + 3 * x[0] * x[1] - 2 * x[2] ** 2 - 5 * x[5] + 11 * x[6],
    )
    nlp = NLP.from_casadi(x, f, h=h, name="hs100")
    w_star = np.array([2.330499, 1.951372, -0.4775414, 4.365726, -0.6244870, 1.038131, 1.594227])
    return Problem("HS100", nlp, np.array([1.0, 2.0, 0.0, 4.0, 0.0, 1.0, 1.0]), f_star=680.6300573, w_star=w_star)


def hock_schittkowski() -> list[Problem]:
    """All Hock-Schittkowski problems of this module."""
    return [hs006(), hs007(), hs035(), hs039(), hs040(), hs043(), hs071(), hs100()]


# ---------------------------------------------------------------------------------------- App. A.1.1
@dataclass(frozen=True)
class ChainParameters:
    """Hanging chain (A.1)-(A.4) data; the thesis does not print its numbers, these are ours.

    Attributes
    ----------
    lengths : numpy.ndarray, shape (n_s,)
        Segment lengths L_i in m.
    p0, pn : tuple of float
        Suspension points p_0 and p_{n_s} (x, y) in m.
    floor : tuple of (m_j, b_j)
        Floor lines y >= m_j x + b_j of (A.3).
    """

    lengths: np.ndarray
    p0: tuple[float, float] = (0.0, 0.0)
    pn: tuple[float, float] = (1.0, -0.3)
    floor: tuple[tuple[float, float], ...] = ((-1.0, -0.25), (0.0, -0.45), (1.0, -1.4))


def hanging_chain(n_s: int = 5, with_floor: bool = True, params: ChainParameters | None = None) -> Problem:
    """Hanging chain (A.1)-(A.4): minimize the potential energy of n_s rigid segments above a floor.

    w = [x_1 … x_{n_s}, y_1 … y_{n_s}]; the last point is pinned to p_{n_s} by the two linear equalities at the
    end of (A.4b). The start is the infeasible straight line from p_0 to p_{n_s} lowered by 0.6 m in its middle
    (below the floor, wrong segment lengths), as in Fig. A.1.

    For n_s = 5 the segment lengths are 0.4, 0.3, 0.25, 0.2, 0.4 m; for other n_s, n_s equal segments of the same
    total length 1.55 m. The floor is the three lines of :class:`ChainParameters`.
    """
    if params is None:
        lengths = np.array([0.4, 0.3, 0.25, 0.2, 0.4]) if n_s == 5 else np.full(n_s, 1.55 / n_s)
        params = ChainParameters(lengths=lengths)
    L = np.asarray(params.lengths, dtype=float)
    n_s = L.size
    w = ca.SX.sym("w", 2 * n_s)
    xs = ca.vertcat(params.p0[0], w[:n_s])
    ys = ca.vertcat(params.p0[1], w[n_s:])
    energy = ca.sum1(L * (ys[1:] + ys[:-1]) / 2)  # (A.1)
    seg = (xs[1:] - xs[:-1]) ** 2 + (ys[1:] - ys[:-1]) ** 2 - L**2  # (A.2)
    g = ca.vertcat(seg, xs[-1] - params.pn[0], ys[-1] - params.pn[1])  # (A.4b)
    h = None
    if with_floor:
        h = ca.vertcat(*[m * xs[1:] + b - ys[1:] for m, b in params.floor])  # (A.3), (A.4c)
    nlp = NLP.from_casadi(w, energy, g=g, h=h, name=f"chain{n_s}")
    t = np.arange(1, n_s + 1) / n_s
    x0 = params.p0[0] + t * (params.pn[0] - params.p0[0])
    y0 = params.p0[1] + t * (params.pn[1] - params.p0[1]) - 0.6 * np.sin(np.pi * t)
    name = f"chain n_s={n_s}" + (f", n_f={len(params.floor)}" if with_floor else "")
    return Problem(name, nlp, np.concatenate([x0, y0]), info={"params": params})


# ---------------------------------------------------------------------------------------- App. A.1.2
@dataclass(frozen=True)
class PendulumParameters:
    """Cart-pole data of (A.6). The thesis does not give them; these are our choice.

    The symbols are those of the Univ. of Michigan CTMS "Inverted Pendulum" model; its values (M = 0.5 kg,
    m = 0.2 kg, l = 0.3 m, J = 0.006 kg m²) make the t_f = 1 s, |u| <= 10 N swing-up infeasible (the
    unconstrained optimum already costs 50.5 > ½·10²·1 = 50, the largest cost any |u| <= 10 can reach), so a
    lighter cart and a slender rod (J = m l²/3) are used: both thesis cases are then feasible with active bounds.
    Note that the thesis's reported 58.73 for t_f = 1 s, |u| <= 10 exceeds that bound of 50 for the cost
    (A.7a)/(A.10) as printed, so its implementation must have scaled the cost differently; its values cannot
    be reproduced and are not compared.

    Attributes
    ----------
    M : float
        Cart mass in kg.
    m : float
        Pendulum mass in kg.
    b : float
        Cart friction coefficient in N s/m.
    l : float
        Distance pivot to pendulum centre of mass in m.
    J : float
        Pendulum inertia about its centre of mass in kg m².
    g : float
        Gravity in m/s².
    """

    M: float = 0.3
    m: float = 0.1
    b: float = 0.1
    l: float = 0.3
    J: float = 0.003
    g: float = 9.81


def pendulum_dynamics(params: PendulumParameters) -> ca.Function:
    """f(x, u) of (A.6) as a CasADi function, x = [s, v, θ, ω], u = force on the cart in N."""
    M, m, b, l, J, g = params.M, params.m, params.b, params.l, params.J, params.g
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u")
    s3, c3 = ca.sin(x[2]), ca.cos(x[2])
    den = l**2 * m**2 * c3**2 - l**2 * m**2 + (-M * l**2 - J) * m - J * M
    dv = ((l**3 * m**2 + J * l * m) * s3 * x[3] ** 2 + g * l**2 * m**2 * c3 * s3
          + (-b * l**2 * m - J * b) * x[1] + (l**2 * m + J) * u) / den  # fmt: skip
    dw = (l**2 * m**2 * c3 * s3 * x[3] ** 2 + (g * l * m**2 + M * g * l * m) * s3
          + (l * m * u - b * l * m * x[1]) * c3) / den  # fmt: skip
    return ca.Function("pendulum_f", [x, u], [ca.vertcat(x[1], dv, x[3], dw)])


def pendulum_swing_up(
    t_f: float = 1.0, u_max: float = 10.0, N: int = 100, params: PendulumParameters | None = None
) -> Problem:
    """Energy-optimal swing-up (A.7) by trapezoidal multiple shooting (A.9)-(A.19).

    w = [x_0 … x_N, u_0 … u_N] (n_w = 5(N + 1)); g = [g_bc; g_ode] with boundary conditions (A.16) for
    x̂_0 = 0 and x_f = [−1, 0, π, 0] (A.8) and the defects (A.18); h = the input bounds (A.19).
    Start: states linearly interpolated between x̂_0 and x_f, u = 0.
    The multipliers of the defects are ``lam[8:]`` reshaped to (N, 4) (see ``info['defect_slice']``).
    """
    params = params if params is not None else PendulumParameters()
    f = pendulum_dynamics(params)
    n_x = 4
    w = ca.SX.sym("w", (N + 1) * (n_x + 1))
    X = ca.reshape(w[: (N + 1) * n_x], n_x, N + 1)
    U = w[(N + 1) * n_x :]
    x0 = np.zeros(n_x)
    xf = np.array([-1.0, 0.0, np.pi, 0.0])
    dt2 = t_f / (2 * N)
    F = f.map(N + 1)(X, U.T)
    defects = -X[:, 1:] + X[:, :-1] + dt2 * (F[:, :-1] + F[:, 1:])  # (A.18)
    g = ca.vertcat(X[:, 0] - x0, X[:, N] - xf, ca.vec(defects))  # (A.15)-(A.17)
    cost = dt2 * ca.sum1(0.5 * U[:-1] ** 2 + 0.5 * U[1:] ** 2)  # (A.10) with l = u²/2
    h = ca.vertcat(U - u_max, -u_max - U)  # (A.19)
    nlp = NLP.from_casadi(w, cost, g=g, h=h, name=f"pendulum_tf{t_f:g}_u{u_max:g}".replace(".", "p"))
    t = np.linspace(0.0, t_f, N + 1)
    X0 = x0[:, None] + (xf - x0)[:, None] * (t / t_f)[None, :]
    w0 = np.concatenate([X0.T.reshape(-1), np.zeros(N + 1)])
    info = {"params": params, "t": t, "N": N, "n_x": n_x, "defect_slice": slice(2 * n_x, 2 * n_x + N * n_x)}
    return Problem(f"pendulum t_f={t_f:g} s, |u|<={u_max:g}", nlp, w0, info=info)


def pendulum_trajectories(problem: Problem, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States (N+1, 4) and inputs (N+1,) of a pendulum solution vector."""
    N, n_x = problem.info["N"], problem.info["n_x"]
    return w[: (N + 1) * n_x].reshape(N + 1, n_x), w[(N + 1) * n_x :]


# ---------------------------------------------------------------------------------------- allocation (6.24)
def cybership_allocation(nonlinear: bool, dt: float | None = None) -> Problem:
    """Cybership II control allocation (6.24) as an NLP with parameters p = [x̂ (6), τ* (3), u_prev (5)].

    ``nonlinear=False``: the QP (6.24) on the successive linearization (6.20)-(6.22) about u_prev,
    v* = B(x̂) u + s with B = ∂g/∂u(x̂, u_prev). ``nonlinear=True``: the same cost with τ* = g(x̂, u) + s, the
    propulsion model (5.64)-(5.71) of :mod:`msv_model` itself. Bounds: (6.24c) ∩ (6.24d) as h(w) <= 0, the box
    computed from u_prev inside the NLP. Weights W_u, W_τ, γ, Δt and u_ref (Tab. 9.2: previous shaft speeds,
    zero rudders) come from :class:`msv_allocation.config.AllocationConfig`.

    w = [u (5), s (3)]; the start is u_prev with s = τ* − g(x̂, u_prev); ``p`` is the first case of
    :func:`allocation_cases`.
    """
    from msv_allocation.config import AllocationConfig
    from msv_model import CyberShip2

    cfg = AllocationConfig()
    dt = cfg.dt if dt is None else dt
    ship = CyberShip2()
    n_u = ship.n_u
    u, s = ca.SX.sym("u", n_u), ca.SX.sym("s", 3)
    x, tau, u_prev = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("u_prev", n_u)
    W_u, W_tau = ca.DM(cfg.W_u), ca.DM(cfg.W_tau)
    track = ca.DM([1.0 if t else 0.0 for t in cfg.ref_tracks_previous])
    u_ref = track * u_prev + (1 - track) * ca.DM(cfg.ref_fixed)
    du = u - u_ref
    cost = 0.5 * ca.dot(du, W_u * du) + 0.5 * cfg.gamma * ca.dot(s, W_tau * s)  # (6.24a)
    if nonlinear:
        g = tau - ship.g(x, u) - s  # (6.18) with slack
    else:
        B = ship.dg_du(x, u_prev)  # (6.20)
        v_star = tau - ship.g(x, u_prev) + ca.mtimes(B, u_prev)  # (6.22)
        g = v_star - ca.mtimes(B, u) - s  # (6.24b)
    rate = dt * ca.DM(ship.u_rate_max)
    lb = ca.fmax(ca.DM(ship.u_min), u_prev - rate)  # (6.24c) ∩ (6.24d)
    ub = ca.fmin(ca.DM(ship.u_max), u_prev + rate)
    h = ca.vertcat(lb - u, u - ub)
    p = ca.vertcat(x, tau, u_prev)
    name = "allocation_nl" if nonlinear else "allocation_qp"
    nlp = NLP.from_casadi(ca.vertcat(u, s), cost, g=g, h=h, p=p, name=name)
    cases = allocation_cases(1)
    info = {"ship": ship, "config": cfg, "dt": dt, "n_u": n_u}
    prob = Problem(f"Cybership II allocation ({'nonlinear' if nonlinear else 'QP'})", nlp, np.zeros(0), info=info)
    return allocation_instance(prob, cases[0])


def allocation_instance(problem: Problem, p: np.ndarray) -> Problem:
    """The allocation problem with parameters ``p`` and its start w0 = [u_prev, τ* − g(x̂, u_prev)]."""
    ship, n_u = problem.info["ship"], problem.info["n_u"]
    x, tau, u_prev = p[:6], p[6:9], p[9 : 9 + n_u]
    s0 = tau - np.asarray(ship.g(x, u_prev)).reshape(-1)
    return Problem(problem.name, problem.nlp, np.concatenate([u_prev, s0]), np.asarray(p, float), info=problem.info)


def allocation_cases(n: int, seed: int = 4) -> list[np.ndarray]:
    """``n`` seeded parameter vectors p = [x̂, τ*, u_prev] of DP-like situations.

    x̂: η = 0, surge 0..0.3 m/s, sway and yaw rate small; τ* within Fx ∈ [−1, 2] N, Fy ∈ [−1, 1] N,
    N ∈ [−0.5, 0.5] N m; u_prev around the Tab. 9.2 start u_0 = [15, 0.1°, 15, 0.1°, −10].
    """
    from msv_allocation.config import AllocationConfig

    rng = np.random.default_rng(seed)
    u0 = np.asarray(AllocationConfig().u0)
    out = []
    for _ in range(n):
        x = np.array([0.0, 0.0, 0.0, rng.uniform(0.0, 0.3), rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)])
        tau = np.array([rng.uniform(-1.0, 2.0), rng.uniform(-1.0, 1.0), rng.uniform(-0.5, 0.5)])
        u_prev = u0 + np.array([rng.uniform(-3, 3), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3),
                                rng.uniform(-0.2, 0.2), rng.uniform(-5, 5)])  # fmt: skip
        out.append(np.concatenate([x, tau, u_prev]))
    return out
