"""Nonlinear MPC for predictive path following with dual collision avoidance (thesis Sec. 6.3, Ch. 7, Ch. 10).

The OCP (6.74) with running cost (10.5) ``l = ||e||^2 + ||s||_S^2``, path error (10.6)-(10.8) and timing law
(10.9) is transcribed by direct multiple shooting (6.73) on the grid (6.67) ``t_k = t_i + k dt``,
``dt = t_hor / N``, with

- the augmented state ``x_ext = [x, theta]`` (7 per node) and the trapezoidal propagation (10.10)
  ``x_ext,k+1 = x_ext,k + dt/2 (f_ext(x_ext,k, u_k) + f_ext(x_ext,k+1, u_k+1))``;
- the piece-wise linear continuous input (6.69) ``w_u = [u_0 ... u_N]``;
- the trapezoidal cost quadrature (6.72);
- the rudder bounds and rate constraints (10.2): ``u^- <= u_k <= u^+``, ``|u_k+1 - u_k| <= dt udot^max``,
  and ``u_0`` = the command that is being applied at ``t_i`` (so the applied command stays continuous and
  rate-limited while the solve runs);
- collision avoidance per stage ``k = 1..N`` and obstacle with any constraint form of Tab. 7.1
  (:mod:`msv_controller.collision`), obstacles as convex polygons moved along their predicted tracks, the
  scalar collision condition softened by a slack ``s >= 0`` weighted in the cost.

The NLP is built **once** (casadi + IPOPT); everything that changes between iterations is a parameter (initial
state, path, obstacle polygons) or a bound (fixed initial node, culled dual variables fixed to zero, unused
obstacle slots switched off), so culling never rebuilds the problem and IPOPT removes the fixed variables
(``fixed_variable_treatment = make_parameter``).

Slot-sized NLPs (``slot_variants``, on by default): IPOPT removes fixed variables but not the rows of an
obstacle slot that is switched off everywhere (they stay in the KKT system as free rows), and CasADi evaluates
every slot. So the same NLP is also built with k = 0 .. k_max - 1 slots (each once, on first use), and an
iteration whose culling (or empty slots) leaves only k slots with any free dual solves the k-slot NLP on those
slots. Every variable of a dropped slot is fixed and its rows are unbounded, so both NLPs have the same
solutions; the result is written back into the full layout (warm start, diagnostics unchanged).

Pair-sized NLPs (``pair_variants``, off by default): a kept slot's pairs that culling disables still have their
(unbounded) rows and fixed variables in the slot-sized NLP. With the option, such an iteration solves an NLP of only
the enabled (stage, slot) pairs, one per number of enabled pairs (culling's exact pattern hardly ever repeats, its
count does), each pair's dual block on a pose copy whose 3 linear rows pick its stage through one-hot parameters
(:meth:`~msv_controller.nmpc_collision.CollisionBlock.pair_terms`, :class:`PairSelection`). Measured on the
``pf_kiel`` encounters it is slower than the slot-sized NLP (the links couple the stages in IPOPT's KKT system;
docs/MPC.md), hence off.

Each iteration is warm-started from the previous solution shifted by one step. A CPU-time budget
(``max_cpu_time``) bounds a solve. If IPOPT fails, the result is infeasible, or the collision slack exceeds
its tolerance, the controller falls back to the previous feasible plan shifted in time or, when that has run
out, to holding the rudder, and says so in the result.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from msv_controller.collision import IPOPT_OPTIONS, ConstraintForm
from msv_controller.culling_view import CullingView
from msv_controller.nlp_compile import compiled_nlpsol
from msv_controller.nmpc_collision import CollisionBlock, shift_stages
from msv_controller.nmpc_stagewise import StagewiseSolver
from msv_guidance.path import SEG_PARAMS, PathWindow, WaypointPath, path_error_ca, path_point_ca, timing_law
from msv_model.capabilities import PlanningModel
from msv_model.mariner import Mariner
from msv_numeric.fastcall import BufferedSolver

log = logging.getLogger(__name__)

N_X = 6  # vessel state
N_XE = 7  # augmented by theta


class MPCStatus(enum.Enum):
    """Outcome of one MPC iteration."""

    OPTIMAL = "optimal"  # IPOPT converged, collision constraints met
    SUBOPTIMAL = "suboptimal"  # stopped early (CPU budget / iterations / acceptable) at a feasible point
    SOFTENED = "softened"  # feasible, the safety margin softened by a slack <= slack_accept (no overlap)
    UNAVOIDABLE = "collision_unavoidable"  # no collision-free plan and the previous one is no better: best effort
    FALLBACK_SHIFTED = "fallback_shifted"  # no usable solution: the previous feasible plan, shifted
    FALLBACK_HOLD = "fallback_hold"  # no usable solution and no previous plan left: hold the rudder
    INVALID_INPUT = "invalid_input"  # state estimate / path unusable: rudder hold (or previous plan)


USABLE = (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL, MPCStatus.SOFTENED)


@dataclass
class NMPCConfig:
    """Controller parameters; defaults are the thesis's numbers (Tab. 10.2, Sec. 10.1.2)."""

    t_hor: float = 32.0  # s, prediction horizon
    N: int = 13  # discretisation steps
    sigma: float = 1.0  # tuning parameter of the timing law (10.9)
    S_diag: tuple[float, ...] = (800.0, 800.0, 800.0)  # slack weight S = 100 diag(8, 8, 8)
    # additional linear (exact-penalty) slack weight per stage and metre; the quadratic S alone lets the
    # optimum trade ~1 m of the safety distance for path error (the cost is in m^2 s); 0 = thesis (10.5) only
    slack_l1: float = 1.0e5
    slack_tol: float = 0.05  # slack up to this (m or constraint units) counts as met
    # the collision slack of a usable plan (stages k = 1..N) may be at most slack_accept (m for the distance
    # type forms; the indicator form uses slack_accept / d_safe * epsilon in its own units): such a plan eats
    # into d_safe (status SOFTENED); a larger slack means the best plan found overlaps an obstacle (or, for
    # the distance / indicator forms, which cannot measure penetration, may overlap): no collision-free plan
    # -> fallback. slack_max bounds the slack in the NLP (>= 0); < 0 (default): slack_accept for the indicator and
    # distance forms (they cannot measure penetration: an unbounded slack would let the trivial dual "give
    # up" at a bounded price; infeasible then means IPOPT fails -> fallback), inf for the signed-distance
    # forms (soft constraint as in Sec. 10.1.2: the NLP stays feasible when an obstacle is already closer
    # than d_safe and the best effort plan minimises the penetration).
    slack_accept: float = 2.7
    slack_max: float = -1.0
    d_safe: float = 3.0  # m, safety distance
    constraint_form: ConstraintForm = ConstraintForm.SIGNED_DISTANCE  # Tab. 7.1; Tab. 10.2: (7.56)
    full_body: bool = True  # vessel as polygon (True) or singleton (False)
    culling: bool = True  # Sec. 7.5 before each solve
    k_max: int = 4  # obstacle slots of the NLP
    n_faces_max: int = 8  # faces per obstacle polygon slot
    # path segment slots of the NLP: each solve passes the window of the path that the horizon can reach (theta_0
    # - path_window_margin .. theta_0 + u0 t_hor [+ u0 terminal_lookahead if "extrapolated"] + the margin; theta
    # advances at most u0 (10.9)), so a path of any length fits; fewer slots, a smaller NLP (docs/MPC.md)
    n_seg_window: int = 4
    path_window_margin: float = 50.0  # m (a corner this far outside the window moves p(theta) by < eps e^-10)
    path_eps: float = 5.0  # m, corner smoothing width of p(theta)
    theta_back: float = 50.0  # m, how far behind the previous theta the projection may search
    theta_ahead: float = 50.0  # m, and ahead of it (plus twice the distance sailed at u0 since)
    w_rate: float = 0.0  # optional weight on (u_k+1 - u_k)^2 (thesis: 0)
    # optional terminal cost phi (6.74a): ||p_N + T pdot_N - p(theta_N + T thetadot_N)||^2 * T, the path error
    # extrapolated T s beyond the horizon (damps the heading at the horizon end); the thesis names none
    # (terminal_cost "none" or T = 0 reproduces it literally; without one the 32 s horizon of a 161 m ship
    # overshoots, see docs/MPC.md)
    terminal_lookahead: float = 45.0
    # "tangent": the same, but the path's point extrapolated along its tangent at theta_N (corners beyond the
    # horizon do not pull the plan); "extrapolated": along the path itself; "lyapunov": a cost-to-go (below);
    # "none": the thesis. Over 16 seeds of pf_kiel (docs/MPC.md): tangent 45 s RMS 18.9 m on average, no
    # collision; extrapolated 90 s 25.1 m, 1 collision; lyapunov 16.4 m, 15 contacts (the blocker)
    terminal_cost: str = "tangent"
    terminal_tau: float = 30.0  # s, "lyapunov": time constant of the assumed return to the path
    terminal_order: int = 2  # "lyapunov": 2 (e, edot) or 3 (e, edot, eddot)
    # optional: collision constraints also at this many poses extrapolated straight on from x_N (a terminal set
    # (6.74d) in the spirit of "can still evade"); their slack does not count as a violation. Off by default:
    # over 16 seeds of pf_kiel (scripts/bench_pf_seeds.py, docs/MPC.md) 2 such poses over 60 s gave
    # collisions in 4 runs and RMS 31.5 m on average (a pose 60 s straight on crosses banks and crossing
    # traffic and bends the plan), none gave 1 collision and 25.1 m (both with the extrapolated 90 s tail)
    terminal_collision_stages: int = 0
    terminal_collision_lookahead: float = 60.0  # s, the last of these poses; the others evenly before it
    # obstacles at those poses: False -> where the linear prediction for the horizon time leaves them (Sec. 10.2:
    # a crossing ship extrapolated further sweeps the whole canal); True -> moved on for the same T_j
    terminal_obstacle_extrapolation: bool = False
    max_cpu_time: float = 0.5  # s, IPOPT budget per solve
    max_iter: int = 200
    tol: float = 1e-6
    acceptable_tol: float = 1e-3
    constr_viol_tol: float = 1e-4  # accepted primal infeasibility of an early-stopped iterate
    print_level: int = 0
    # IPOPT's multipliers of the previous solve, shifted, into a collision-free NLP with the same path window
    # (docs/MPC.md: median solve -23 %, same p95, the same plans on the recorded pf_kiel situations)
    warm_start_duals: bool = True
    mu_strategy: str = "adaptive"  # IPOPT barrier update ("adaptive" or "monotone")
    linear_solver: str = "mumps"  # IPOPT linear solver bundled with casadi: "mumps" or "spral"
    certificate_guess: bool = True  # dual guess of a new obstacle from the geometry (LPs, ~12 ms per obstacle)
    # and of a known one whose shifted dual guess has more than this fraction on faces culled in this solve
    # (nmpc_collision.CollisionBlock._recertify_culled); 1: never
    recertify_fraction: float = 0.05
    # a solve from the shifted duals that ends needing collision slack > slack_accept is solved once more from
    # geometric dual certificates of every pair (the primal-dual NLP is nonconvex: a dual guess can hold IPOPT
    # in a plan through the obstacle, docs/COLLISION.md); the better of the two is used
    retry_fresh_duals: bool = True
    radar_range: float = 1500.0  # m, obstacles farther than this from the vessel are ignored
    # culling (Tab. 10.2)
    view_angle_deg: float = 45.0
    far_plane: float = 200.0
    side_offset: float = 50.0
    solid_angle_min: float = 15.0
    cull_guard_margin: float = 40.0  # m, culling's proximity guard radius L_oa/2 + d_safe + this (guard_radius)
    # the rules of Sec. 7.5, each on or off: view frustum (7.58), occlusion (7.59)-(7.60), backface culling of
    # the obstacle faces (7.61a) and of the vessel faces (7.61b); all on, as in the thesis
    cull_frustum: bool = True
    cull_occlusion: bool = True
    cull_backface_obstacle: bool = True
    cull_backface_vessel: bool = True
    # solve an NLP with only the slots that have a free dual variable this iteration (see the module docstring);
    # False: always the NLP with all k_max slots
    slot_variants: bool = True
    # solve an NLP with only the enabled (stage, slot) pairs (the pair-sized NLPs, one per number of enabled pairs,
    # built on first use, ~0.2 s each; see the module docstring): a pair that culling disables costs the solve no
    # row, variable or function evaluation, each enabled pair 3 pose-copy variables and 3 linear rows that pick its
    # stage. IPOPT only (fatrop solves the slot-sized NLPs). Off by default: on the encounter phase of pf_kiel the
    # solves took longer than with the slot-sized NLPs (docs/MPC.md)
    pair_variants: bool = False
    # directory of compiled NLPs (nlp_compile.py): "" = CasADi's SX virtual machine evaluates the functions; a
    # directory = each NLP is compiled to C once (cached there; 16-50 s each at -O1) and solves take ~23 % less
    # time, same iterations; no compiler or a failed compile -> the symbolic NLP, with a warning
    compiled_nlp_dir: str = ""
    compile_flags: str = "-O1"
    # NLP solver: "ipopt" (the reference) or "fatrop" (CasADi's structure-exploiting interior-point solver on the
    # stage-wise form of the same NLP, nmpc_stagewise.py); a fatrop solve that is not usable is solved again by
    # IPOPT from the same guess (MPCResult.solver_fallback). fatrop is for study only: slower here, and it has
    # hung on recorded pf_kiel situations (docs/MPC.md)
    solver: str = "ipopt"

    def __post_init__(self) -> None:
        if self.N < 1 or self.t_hor <= 0.0:
            raise ValueError(f"need N >= 1 and t_hor > 0, got N={self.N}, t_hor={self.t_hor}")
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"sigma must lie in [0, 1] (10.9), got {self.sigma}")
        if not 0.0 <= self.recertify_fraction <= 1.0:
            raise ValueError(f"recertify_fraction must lie in [0, 1], got {self.recertify_fraction}")
        if self.max_cpu_time <= 0.0:
            raise ValueError("max_cpu_time must be positive")
        if self.n_seg_window < 1 or not self.path_window_margin >= 0.0:
            raise ValueError(f"need n_seg_window >= 1 and path_window_margin >= 0, got {self.n_seg_window}, "
                             f"{self.path_window_margin}")
        self.constraint_form = ConstraintForm(self.constraint_form)  # accepts the value string too
        if self.terminal_cost not in ("extrapolated", "tangent", "lyapunov", "none"):
            raise ValueError("terminal_cost must be extrapolated, tangent, lyapunov or none, "
                             f"got {self.terminal_cost!r}")
        if self.terminal_order not in (2, 3) or self.terminal_tau <= 0.0:
            raise ValueError("terminal_order must be 2 or 3 and terminal_tau > 0")
        if self.solver not in ("ipopt", "fatrop"):
            raise ValueError(f"solver must be ipopt or fatrop, got {self.solver!r}")
        if self.solver == "fatrop" and (self.terminal_collision_stages or self.w_rate > 0.0):
            raise ValueError("solver fatrop needs terminal_collision_stages = 0 and w_rate = 0 (both couple "
                             "stages beyond the stage-wise form)")

    @property
    def dt(self) -> float:
        """MPC step t_hor / N (6.67), s; also the MPC sample time."""
        return self.t_hor / self.N


@dataclass
class MPCResult:
    """What one iteration produced.

    Attributes
    ----------
    t0 : iteration time t_i (s)
    t_plan : (N+1,) absolute times of the input nodes (s)
    u_plan : (N+1, n_u) planned rudder angles (rad), piece-wise linear in between (6.69)
    x_pred : (N+1, 6) predicted states (NED / FRD)
    theta_pred : (N+1,) predicted path parameter (m)
    status : MPCStatus
    solver_status : IPOPT's return status (or the reason of the fallback)
    solve_time : wall time of the NLP solve (s); cull_time: of the culling (s)
    """

    t0: float
    t_plan: np.ndarray
    u_plan: np.ndarray
    x_pred: np.ndarray
    theta_pred: np.ndarray
    status: MPCStatus
    solver_status: str = ""
    message: str = ""
    solve_time: float = 0.0
    cull_time: float = 0.0
    iterations: int = 0
    cost: float = float("nan")
    max_slack: float = 0.0
    n_obstacles_before: int = 0
    n_obstacles_after: int = 0
    n_dual_before: int = 0
    n_dual_after: int = 0
    n_dual_lambda_before: int = 0
    n_dual_lambda_after: int = 0
    n_dual_mu_before: int = 0
    n_dual_mu_after: int = 0
    culled_by: dict[str, int] = field(default_factory=dict)
    n_decision_vars: int = 0
    n_free_vars: int = 0
    n_nlp_vars: int = 0  # variables of the NLP that was solved (fewer than n_decision_vars with slot_variants)
    path_segments: tuple[int, int] = (0, 0)  # first and last path segment in the NLP's window (path_window)
    path_window_covers: bool = True  # False: the horizon could reach beyond the window (n_seg_window too small)
    retried: bool = False  # solved a second time from fresh dual certificates (retry_fresh_duals)
    solver: str = ""  # the NLP solver whose solution this is ("ipopt" or "fatrop"; "" for a fallback before a solve)
    # solver "fatrop": its solve was not usable (or unsafe) and IPOPT solved too; pair_variants: the pair-sized NLP's
    # solve was not usable and the slot-sized NLP solved too
    solver_fallback: bool = False

    @property
    def fallback_used(self) -> bool:
        """True unless the plan is a regular (collision-free) solution of this iteration."""
        return self.status not in USABLE

    def command(self, t: float) -> np.ndarray:
        """Planned input at time ``t`` by piece-wise linear interpolation (6.69), held beyond the ends."""
        return np.array([np.interp(t, self.t_plan, self.u_plan[:, j]) for j in range(self.u_plan.shape[1])])


@dataclass(frozen=True)
class SlotSelection:
    """A k-slot NLP inside the full one: indices of its decision variables ``iw``, rows ``ig`` and parameters
    ``ip`` in those of the full NLP (the core's first, then the kept slots' blocks stage by stage)."""

    n_slots: int
    iw: np.ndarray
    ig: np.ndarray
    ip: np.ndarray

    @property
    def variant(self) -> int:
        """Key of the NLP solved (:meth:`PathFollowingNMPC._variant`): its number of slots."""
        return self.n_slots

    @property
    def n_vars(self) -> int:
        return int(self.iw.size)

    def restrict(self, args: dict[str, Any]) -> dict[str, Any]:
        """The full NLP's solver arguments for the k-slot NLP."""
        idx = {"x0": self.iw, "lbx": self.iw, "ubx": self.iw, "lam_x0": self.iw, "p": self.ip, "lbg": self.ig,
               "ubg": self.ig, "lam_g0": self.ig}
        return {key: np.asarray(v, dtype=float).ravel()[idx[key]] for key, v in args.items()}

    def expand(self, sol: dict[str, Any], w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, n_w: int,
               n_g: int) -> dict[str, Any]:
        """The k-slot solution in the full layout: the dropped slots' variables at their fixed values (all of
        them are fixed), their rows' values and multipliers 0 (their bounds are infinite)."""
        x = np.where(lbx == ubx, lbx, w0)
        x[self.iw] = np.asarray(sol["x"], dtype=float).ravel()
        out: dict[str, Any] = {"x": x, "f": float(sol["f"])}
        for key, n, idx in (("g", n_g, self.ig), ("lam_g", n_g, self.ig), ("lam_x", n_w, self.iw)):
            v = np.zeros(n)
            v[idx] = np.asarray(sol[key], dtype=float).ravel()
            out[key] = v
        return out


@dataclass(frozen=True)
class PairSelection:
    """A pair-sized NLP (only the enabled (stage, slot) pairs, each on a pose copy linked to its stage,
    :meth:`~msv_controller.nmpc_collision.CollisionBlock.pair_terms`) inside the full one, for one solve.

    ``w_pos``/``w_src``: positions of the pair NLP's variables that the full NLP has (core, then the pairs' dual
    blocks) and their indices in the full NLP; ``q_pos``/``q_val``: the pose copies and their guess (the stage
    poses of the warm start). The same for rows (``g_pos``/``g_src``; the link rows, equalities, are the rest) and
    parameters (``p_pos``/``p_src``; ``s_pos``/``s_val`` the one-hot stage selectors).
    """

    n_pairs: int
    n_w: int
    n_g: int
    n_p: int
    w_pos: np.ndarray
    w_src: np.ndarray
    q_pos: np.ndarray
    q_val: np.ndarray
    g_pos: np.ndarray
    g_src: np.ndarray
    p_pos: np.ndarray
    p_src: np.ndarray
    s_pos: np.ndarray
    s_val: np.ndarray
    key: tuple[Any, ...] = ()  # the NLP's key if not ("pairs", n_pairs) (scripts/bench_mpc.py: exact patterns)

    @property
    def variant(self) -> tuple[Any, ...]:
        return self.key or ("pairs", self.n_pairs)

    @property
    def n_vars(self) -> int:
        return self.n_w

    def restrict(self, args: dict[str, Any]) -> dict[str, Any]:
        """The full NLP's solver arguments for the pair NLP (pose copies free, link rows = 0)."""
        out: dict[str, Any] = {}
        for key, v in args.items():
            v = np.asarray(v, dtype=float).ravel()
            if key in ("x0", "lbx", "ubx", "lam_x0"):
                o = np.zeros(self.n_w)
                o[self.w_pos] = v[self.w_src]
                q: np.ndarray | float = {"lbx": -np.inf, "ubx": np.inf, "lam_x0": 0.0}.get(key, 0.0)
                o[self.q_pos] = self.q_val if key == "x0" else q
            elif key == "p":
                o = np.zeros(self.n_p)
                o[self.p_pos] = v[self.p_src]
                o[self.s_pos] = self.s_val
            else:  # lbg, ubg, lam_g0
                o = np.zeros(self.n_g)
                o[self.g_pos] = v[self.g_src]
            out[key] = o
        return out

    def expand(self, sol: dict[str, Any], w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, n_w: int,
               n_g: int) -> dict[str, Any]:
        """The pair NLP's solution in the full layout: a disabled pair's variables at their fixed values (0), its
        rows' values and multipliers 0 (their bounds are infinite); the pose copies and links dropped."""
        x = np.where(lbx == ubx, lbx, w0)
        x[self.w_src] = np.asarray(sol["x"], dtype=float).ravel()[self.w_pos]
        out: dict[str, Any] = {"x": x, "f": float(sol["f"])}
        for key, n, pos, src in (("g", n_g, self.g_pos, self.g_src), ("lam_g", n_g, self.g_pos, self.g_src),
                                 ("lam_x", n_w, self.w_pos, self.w_src)):
            v = np.zeros(n)
            v[src] = np.asarray(sol[key], dtype=float).ravel()[pos]
            out[key] = v
        return out


def pair_stage_ranges(n_pairs: int, n_stages: int, per_stage: int) -> list[tuple[int, int]]:
    """Stages ``[lo, hi)`` that pair j of ``n_pairs`` can be at when the pairs are ordered stage-major with at most
    ``per_stage`` per stage: at least j // per_stage stages before it, (n_pairs - 1 - j) // per_stage after it."""
    return [(j // per_stage, n_stages - (n_pairs - 1 - j) // per_stage) for j in range(n_pairs)]


def next_mpc_time(t: float, dt: float) -> float:
    """The MPC time after a solve at ``t``: the next point of the grid t_i = i dt (Sec. 6.3, dt = t_hor / N).

    Solves happen at the first loop step at or after t_i; scheduling from the grid (not t + dt) keeps a loop
    whose step does not divide dt (pf_kiel: 0.05 s vs 32/13 s) at one solve per dt on average instead of
    drifting to a multiple of the loop step (2.50 s)."""
    return (math.floor(t / dt + 1e-9) + 1) * dt


def terminal_lyapunov_weight(tau: float, order: int) -> np.ndarray:
    """P of the ``lyapunov`` terminal cost: A^T P + P A = -diag(1, 0, ...) for the companion matrix A of
    (s + 1/tau)^order, so that z^T P z = integral_0^inf e(t)^2 dt along z' = A z, z = (e, edot, ...)."""
    w = 1.0 / tau
    coeff = np.poly(np.full(order, -w))[1:][::-1]  # a_0 .. a_{n-1} of s^n + a_{n-1} s^{n-1} + ... + a_0
    A = np.eye(order, k=1)
    A[-1, :] = -coeff
    Q = np.zeros((order, order))
    Q[0, 0] = 1.0
    return np.asarray(scipy.linalg.solve_continuous_lyapunov(A.T, -Q))


@dataclass
class _Solve:
    """One solve and how it is judged (:meth:`PathFollowingNMPC._solve`)."""

    sol: Any
    stats: dict[str, Any]
    solve_time: float
    status: str
    w: np.ndarray = field(default_factory=lambda: np.zeros(0))
    viol: float = math.inf
    max_slack: float = math.inf
    feasible: bool = False
    safe: bool = False
    usable: bool = False
    solver: str = "ipopt"  # which solver produced it
    fallback: bool = False  # fatrop's (or the pair-sized NLP's) solve was not usable, IPOPT's slot NLP solved too
    nlp_vars: int = 0  # variables of the NLP that gave this solution
    retried: bool = False  # solved once more from fresh dual certificates (retry_fresh_duals)


@dataclass
class _Prepared:
    """An iteration's NLP data (:meth:`PathFollowingNMPC._prepare`), for its solve and its judgement."""

    t: float
    x_hat: np.ndarray
    u_applied: np.ndarray
    tau: np.ndarray
    theta0: float
    win: Any  # the path window (PathWindow)
    args: dict[str, Any]  # x0, p, lbx, ubx, lbg, ubg (and the multipliers, if warm-started)
    sel: SlotSelection | PairSelection | None
    shifted_duals: Any
    cull_time: float
    stats: dict[str, Any]


class PathFollowingNMPC:
    """The NMPC of Sec. 10.1.2 for a vessel model with one rudder (the Mariner of Tab. 10.1).

    Parameters
    ----------
    config : controller parameters
    model : the vessel model, a :class:`~msv_model.capabilities.PlanningModel` (default
        :class:`~msv_model.mariner.Mariner`)
    """

    def __init__(self, config: NMPCConfig | None = None, model: PlanningModel | None = None) -> None:
        self.cfg = config or NMPCConfig()
        self.model = model or Mariner()
        self.n_u = self.model.n_u
        self.path: WaypointPath | None = None
        self._prev_w: np.ndarray | None = None
        self._prev_lam: tuple[np.ndarray, np.ndarray] | None = None
        self._prev_structure: tuple[Any, ...] | None = None
        self._prev_t: float | None = None
        self._last_feasible: MPCResult | None = None
        self._last: MPCResult | None = None
        self._theta_prev: float | None = None
        self._collision: Any = None
        if self.cfg.solver == "fatrop":
            log.warning("mpc.solver fatrop: for study only; it is slower than IPOPT here and has hung on recorded "
                        "pf_kiel situations (no time limit of its own, so the IPOPT fallback cannot catch a hang; "
                        "docs/MPC.md)")
        self._build()

    # ---------------------------------------------------------------------------------------------- build
    def _build(self) -> None:
        cfg, m = self.cfg, self.model
        N, dt, nu = cfg.N, cfg.dt, self.n_u
        f = m.casadi_dynamics()
        L = m.L_oa
        u0 = m.u0
        # parameters
        p_first = ca.SX.sym("p_first", 2)
        p_seg = ca.SX.sym("p_seg", cfg.n_seg_window * SEG_PARAMS)
        p_tau = ca.SX.sym("p_tau", 3)  # constant external force over the horizon (e.g. a wind estimate)
        params = [p_first, p_seg, p_tau]
        # decision variables, interleaved per node: X_k (7), U_k (n_u)
        X = [ca.SX.sym(f"X{k}", N_XE) for k in range(N + 1)]
        U = [ca.SX.sym(f"U{k}", nu) for k in range(N + 1)]
        w: list[ca.SX] = []
        for k in range(N + 1):
            w += [X[k], U[k]]
        g: list[ca.SX] = []
        lbg: list[float] = []
        ubg: list[float] = []

        def f_ext(xe: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
            e = path_error_ca(xe[0:2], xe[6], p_first, p_seg, cfg.n_seg_window, cfg.path_eps)  # (10.6)
            qd = timing_law(e, u0, cfg.sigma, L)  # (10.9)
            return ca.vertcat(f(xe[0:N_X], u, p_tau), qd), e

        fe, es = zip(*(f_ext(X[k], U[k]) for k in range(N + 1)), strict=True)
        # trapezoidal defects (10.10)
        for k in range(N):
            g.append(X[k + 1] - X[k] - dt / 2 * (fe[k] + fe[k + 1]))
            lbg += [0.0] * N_XE
            ubg += [0.0] * N_XE
        # rudder rate (10.2): |u_k+1 - u_k| <= dt udot_max
        du_max = dt * np.asarray(m.u_rate_max, dtype=float)
        for k in range(N):
            g.append(U[k + 1] - U[k])
            lbg += list(-du_max)
            ubg += list(du_max)
        # running cost (10.5), trapezoidal quadrature (6.72)
        lk = [ca.sumsqr(es[k]) for k in range(N + 1)]
        cost: Any = 0
        for k in range(N):
            cost += dt / 2 * (lk[k] + lk[k + 1])
            if cfg.w_rate > 0.0:
                cost += cfg.w_rate * ca.sumsqr(U[k + 1] - U[k])
        cost += self._terminal_cost(X[N], fe[N], p_first, p_seg)
        self.n_core_w = int(sum(v.numel() for v in w))  # decision variables without obstacle slots
        self._n_core_g = int(sum(v.numel() for v in g))
        self._n_core_p = int(sum(v.numel() for v in params))
        self._core = (list(w), list(g), list(params), cost, X)  # for the slot-sized NLPs (_variant)
        # collision avoidance (Ch. 7) adds variables, parameters, constraints and the slack cost
        self._collision = CollisionBlock(cfg, m, X, dt, w_offset=self.n_core_w, g_offset=self._n_core_g)
        w += self._collision.w
        g += self._collision.g
        lbg += self._collision.lbg
        ubg += self._collision.ubg
        params += self._collision.params
        cost += self._collision.cost
        self._w = ca.vertcat(*w)
        self._p = ca.vertcat(*params)
        self._g = ca.vertcat(*g)
        self._lbg = np.array(lbg, dtype=float)
        self._ubg = np.array(ubg, dtype=float)
        self.n_w = int(self._w.numel())
        self.n_p = int(self._p.numel())
        self._param_sizes = [int(p.numel()) for p in params]
        opts: dict[str, Any] = {
            "ipopt.print_level": cfg.print_level,
            "print_time": False,
            "ipopt.max_cpu_time": cfg.max_cpu_time,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.tol": cfg.tol,
            "ipopt.acceptable_tol": cfg.acceptable_tol,
            "ipopt.acceptable_iter": 5,
            "ipopt.fixed_variable_treatment": "make_parameter",
            "ipopt.mu_strategy": cfg.mu_strategy,
            "ipopt.linear_solver": cfg.linear_solver,
            "ipopt.max_wall_time": cfg.max_cpu_time,
            "ipopt.sb": "yes",
            "error_on_fail": False,
            "calc_lam_p": False,  # the parameters' multipliers are not used: no extra gradient evaluation per solve
        }
        opts.update(IPOPT_OPTIONS)  # what the dual constraints need (collision.py)
        nlp = {"x": self._w, "p": self._p, "f": cost, "g": self._g}
        self._nlp_opts = opts
        # warm_start_duals: a second IPOPT instance that starts from given multipliers (_variant(k, warm=True)),
        # for the solves that get the previous solve's shifted multipliers (step: a collision-free NLP)
        self._nlp_opts_warm = {**opts, "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                               "ipopt.warm_start_mult_bound_push": 1e-6}
        self._nlp_full = nlp
        self.compiled_libraries: list[Any] = []  # the compiled NLPs in use (compiled_nlp_dir)
        self._solver = self._nlpsol("nmpc", nlp)
        self._variants: dict[tuple[Any, Any], Any] = {(cfg.k_max, False): self._solver}
        # index helpers into w
        stride = N_XE + nu
        self._ix = np.array([[k * stride + i for i in range(N_XE)] for k in range(N + 1)])
        self._iu = np.array([[k * stride + N_XE + j for j in range(nu)] for k in range(N + 1)])
        self._lbx0 = np.full(self.n_w, -np.inf)
        self._ubx0 = np.full(self.n_w, np.inf)
        self._lbx0[self._iu] = np.broadcast_to(m.u_min, self._iu.shape)
        self._ubx0[self._iu] = np.broadcast_to(m.u_max, self._iu.shape)
        self._collision.set_default_bounds(self._lbx0, self._ubx0)

    def _terminal_cost(self, xN: ca.SX, xdN: ca.SX, p_first: ca.SX, p_seg: ca.SX) -> ca.SX:
        """phi(T_i, x(T_i)) of (6.74a); the thesis names none (``terminal_cost: none``).

        ``extrapolated``: T ||p_N + T pdot_N - p(theta_N + T thetadot_N)||^2 with T = terminal_lookahead.
        ``tangent``: T ||p_N + T pdot_N - (p(theta_N) + T thetadot_N t(theta_N))||^2, t the unit tangent.
        ``lyapunov``: the running cost's cross-track part integrated to infinity along a linear return to the
        path's tangent at theta_N, e^(n) = -sum_j a_j e^(j) with the poles of (s + 1/tau)^n (n =
        terminal_order, tau = terminal_tau): z^T P z with z = (e, edot[, eddot]) the cross-track error at x_N
        and its derivatives, and A^T P + P A = -diag(1, 0[, 0]) (a cost-to-go in the sense of Sec. 6.3).
        """
        cfg = self.cfg
        if cfg.terminal_cost == "none":
            return ca.SX(0)
        if cfg.terminal_cost == "extrapolated":
            T = cfg.terminal_lookahead
            e_T = path_error_ca(xN[0:2] + T * xdN[0:2], xN[6] + T * xdN[6], p_first, p_seg, cfg.n_seg_window,
                                cfg.path_eps)
            return T * ca.sumsqr(e_T)
        th = xN[6]
        p_th = path_point_ca(th, p_first, p_seg, cfg.n_seg_window, cfg.path_eps)
        tan = ca.jacobian(p_th, th)
        tan = tan / ca.sqrt(ca.sumsqr(tan) + 1e-9)
        if cfg.terminal_cost == "tangent":
            T = cfg.terminal_lookahead
            return T * ca.sumsqr(xN[0:2] + T * xdN[0:2] - p_th - T * xdN[6] * tan)
        nrm = ca.vertcat(-tan[1], tan[0])  # left-hand normal of the path direction (NED)
        z = [ca.dot(nrm, xN[0:2] - p_th), ca.dot(nrm, xdN[0:2])]
        if cfg.terminal_order == 3:
            acc = ca.jtimes(xdN[0:2], xN, xdN)  # d/dt pdot along the dynamics (input held)
            z.append(ca.dot(nrm, acc))
        P = terminal_lyapunov_weight(cfg.terminal_tau, cfg.terminal_order)
        zv = ca.vertcat(*z)
        return ca.bilin(ca.DM(P), zv, zv)

    # -------------------------------------------------------------------------------------------- public
    def set_path(self, path: WaypointPath) -> None:
        """Set a new reference path (resets theta's monotone memory); any number of segments (the NLP gets the
        window of it that each horizon reaches, :meth:`path_window`)."""
        self.path = path
        self._theta_prev = None

    def reset(self) -> None:
        """Forget warm start and plans."""
        self._prev_w = None
        self._prev_lam = None
        self._prev_structure = None
        self._last_feasible = None
        self._last = None
        self._theta_prev = None

    @property
    def last_result(self) -> MPCResult | None:
        return self._last

    @property
    def obstacle_slots(self) -> dict[int, int]:
        """MMSI -> NLP obstacle slot of the last iteration."""
        return self._collision.slots

    @property
    def stage_polygons(self) -> list:
        """Predicted obstacle polygons per stage and slot of the last iteration (for figures, Fig. 10.4)."""
        return self._collision.stage_polygons

    @property
    def last_culling(self) -> Any:
        """The ``culling.CullingResult`` of the last iteration (per slot), or None."""
        return self._collision.last_culling

    def culling_view(self, result: MPCResult) -> CullingView | None:
        """What the culling of ``result``'s iteration kept and removed, as geometry, with the reference points
        p(theta_k) (10.7) and the radar range (:mod:`msv_controller.culling_view`; thesis Fig. 10.4, 10.5).
        Call it before the next :meth:`step`. None without obstacle slots, or for an iteration that fell back
        before its obstacles were prepared."""
        if self._collision is None or self.path is None or result.x_pred.shape[0] != self.cfg.N + 1:
            return None
        theta = np.asarray(result.theta_pred, dtype=float)
        ref = self.path.point(theta) if theta.size and np.all(np.isfinite(theta)) else None
        return self._collision.view(result.t0, result.x_pred, ref)

    def current_command(self, t: float) -> np.ndarray:
        """The command of the latest plan at time t (rudder hold at 0 before the first plan)."""
        if self._last is None:
            return np.zeros(self.n_u)
        return self._last.command(t)

    def step(self, t: float, x_hat: np.ndarray, obstacles: Sequence[Any] = (),
             tau_ext: np.ndarray | None = None) -> MPCResult:
        """Run one MPC iteration at time ``t`` from the estimate ``x_hat`` (6,) with AIS ``obstacles``:
        :meth:`_prepare` the NLP's data, :meth:`_solve_iteration`, :meth:`_judge` the solution.

        Never raises on bad input or solver failure: the result's status says what happened.
        """
        prep = self._prepare(t, x_hat, obstacles, tau_ext)
        if isinstance(prep, MPCResult):
            return prep
        return self._judge(prep, self._solve_iteration(prep))

    def _prepare(self, t: float, x_hat: np.ndarray, obstacles: Sequence[Any],
                 tau_ext: np.ndarray | None) -> _Prepared | MPCResult:
        """The iteration's NLP data: theta_i on the path, the path window, x_0 = x_hat_i and u_0 fixed (6.73b),
        the warm start, the obstacles' parameters after culling; a fallback result for bad input."""
        cfg = self.cfg
        u_applied = self.current_command(t)
        x_hat = np.asarray(x_hat, dtype=float).reshape(-1)
        tau = np.zeros(3) if tau_ext is None else np.asarray(tau_ext, dtype=float).reshape(-1)
        problem = self._check_inputs(x_hat, tau)
        if problem:
            return self._fallback(t, x_hat, u_applied, MPCStatus.INVALID_INPUT, problem)
        assert self.path is not None
        # theta_i from the estimate (Sec. 10.1.2), monotone over iterations
        if self._theta_prev is None:
            lo, hi = -np.inf, np.inf
        else:  # search near the previous theta: no jumps to a far segment when off the path
            lo = self._theta_prev - cfg.theta_back
            hi = self._theta_prev + cfg.theta_ahead + 2.0 * self.model.u0 * max(0.0, t - (self._prev_t or t))
        theta0 = self.path.project(x_hat[0:2], theta_lo=lo, theta_hi=hi)
        if self._theta_prev is not None:
            theta0 = max(theta0, self._theta_prev)
        # parameters
        win = self.path_window(theta0)
        p_core = [win.p_first, win.params, tau]
        lbx, ubx = self._lbx0.copy(), self._ubx0.copy()
        x0e = np.concatenate([x_hat, [theta0]])
        lbx[self._ix[0]] = x0e  # (6.73b) x_0 = x_hat_i (fixed: IPOPT treats it as a parameter)
        ubx[self._ix[0]] = x0e
        u_fix = np.clip(u_applied, self.model.u_min, self.model.u_max)
        lbx[self._iu[0]] = u_fix
        ubx[self._iu[0]] = u_fix
        w0, shifted_duals = self._initial_guess(t, x0e, u_fix)
        t_c = time.perf_counter()
        try:
            p_col, lbg_c, ubg_c, stats = self._collision.prepare(
                t, x_hat, u_fix, w0[self._ix], obstacles, lbx, ubx, tau_ext=tau)
        except Exception as exc:  # noqa: BLE001 - a bad obstacle must never stop the controller
            log.warning("obstacle preparation failed: %s", exc)
            return self._fallback(t, x_hat, u_applied, MPCStatus.INVALID_INPUT, f"obstacles rejected: {exc}")
        self._collision.initial_guess(w0, w0[self._ix][:, 0:3], shifted_duals)
        cull_time = time.perf_counter() - t_c  # obstacle preparation, culling and dual guess
        p = np.concatenate([np.asarray(v, dtype=float).ravel() for v in p_core] + [p_col])
        lbg = np.concatenate([self._lbg[: self._n_core_g], lbg_c])
        ubg = np.concatenate([self._ubg[: self._n_core_g], ubg_c])
        args: dict[str, Any] = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        return _Prepared(t=t, x_hat=x_hat, u_applied=u_applied, tau=tau, theta0=theta0, win=win, args=args,
                         sel=self._selection(w0[self._ix]), shifted_duals=shifted_duals, cull_time=cull_time,
                         stats=stats)

    def _solve_iteration(self, prep: _Prepared) -> _Solve:
        """Solve the prepared NLP (multipliers warm-started where they help); once more from fresh dual
        certificates if the shifted duals leave it needing collision slack (``retry_fresh_duals``)."""
        cfg, t, args, sel, win = self.cfg, prep.t, prep.args, prep.sel, prep.win
        lbg, ubg = args["lbg"], args["ubg"]
        if cfg.warm_start_duals and cfg.solver == "ipopt":
            # IPOPT's multipliers, shifted, only into an NLP without obstacle rows (every slot culled or empty)
            # whose path window is that of the previous solve: warm-started multipliers of the dual collision
            # constraints, or of another path segment, made such solves slower (docs/MPC.md)
            structure = (tuple(self._collision.kept_slots.tolist()), win.first_segment, win.last_segment)
            same = structure == self._prev_structure and not structure[0]
            lam = self._shifted_multipliers(t) if same else None
            self._prev_structure = structure
            if lam is not None:
                args["lam_x0"], args["lam_g0"] = lam
        a = self._solve(args, sel, lbg, ubg)
        a.retried = False
        if a.usable and not a.safe and prep.shifted_duals is not None and cfg.retry_fresh_duals:
            # trapped in a plan that needs the collision slack: the shifted duals may be what holds it there (the
            # primal-dual NLP is nonconvex), so solve once more from geometric certificates of every pair
            w1 = args["x0"].copy()
            self._collision.initial_guess(w1, w1[self._ix][:, 0:3], None)
            b = self._solve({**args, "x0": w1}, sel, lbg, ubg)
            log.info("MPC at t=%.2f: slack %.3g from the shifted duals, %.3g from fresh certificates", t,
                     a.max_slack, b.max_slack)
            both = a.solve_time + b.solve_time
            if b.usable and (b.safe or b.max_slack < a.max_slack):
                a = b
            a.solve_time = both
            a.retried = True
        return a

    def _judge(self, prep: _Prepared, a: _Solve) -> MPCResult:
        """The iteration's result from its solve: accepted (optimal, suboptimal, softened, unavoidable) or a
        fallback (the previous plan shifted, or holding the rudder), with the solve's figures."""
        cfg, t, x_hat, u_applied, tau, theta0 = self.cfg, prep.t, prep.x_hat, prep.u_applied, prep.tau, prep.theta0
        sol, st, solve_time, status_str = a.sol, a.stats, a.solve_time, a.status
        if sol is None:
            res = self._fallback(t, x_hat, u_applied, MPCStatus.FALLBACK_HOLD, status_str, tau)
            res.solve_time, res.cull_time = solve_time, prep.cull_time
            return res
        lbx, ubx, win = prep.args["lbx"], prep.args["ubx"], prep.win
        wopt, viol, max_slack, feasible, safe = a.w, a.viol, a.max_slack, a.feasible, a.safe
        common = dict(solver_status=status_str, solve_time=solve_time, cull_time=prep.cull_time,
                      iterations=int(st.get("iter_count", 0)), max_slack=max_slack, **prep.stats,
                      n_decision_vars=self.n_w, n_free_vars=int(np.sum(lbx < ubx)),
                      n_nlp_vars=a.nlp_vars,
                      path_segments=(win.first_segment, win.last_segment), path_window_covers=win.covers,
                      retried=a.retried, solver=a.solver, solver_fallback=a.fallback)
        usable = a.usable
        if usable and not safe:
            # no collision-free plan: keep the previous feasible plan (shifted) if it still keeps clear of the
            # obstacles as now predicted, else apply this best effort (least-penetration) plan
            prev = self._last_feasible
            why = (f"no collision-free plan: best plan needs collision slack {max_slack:.3g} > "
                   f"{cfg.slack_accept}")
            if prev is not None and prev.t_plan[-1] > t + 1e-9 and \
                    self._plan_clearance(prev, t, x_hat, tau) >= cfg.d_safe - cfg.slack_accept:
                self._theta_prev = theta0
                res = self._fallback(t, x_hat, u_applied, MPCStatus.FALLBACK_SHIFTED, why, tau)
                for k, v in common.items():
                    setattr(res, k, v)
                return res
            common["message"] = why + "; applying it (the previous plan is no better)"
            res = self._accept(t, wopt, MPCStatus.UNAVOIDABLE, float(sol["f"]), theta0, sol, common)
            log.warning("MPC at t=%.2f: %s", t, res.message)
            return res
        if usable:
            status = MPCStatus.OPTIMAL if status_str == "Solve_Succeeded" else MPCStatus.SUBOPTIMAL
            if max_slack > cfg.slack_tol:
                status = MPCStatus.SOFTENED
                common["message"] = f"collision constraint softened by slack {max_slack:.3g} (<= {cfg.slack_accept})"
            return self._accept(t, wopt, status, float(sol["f"]), theta0, sol, common)
        name = "fatrop" if a.solver == "fatrop" else "IPOPT"
        why = f"{name} '{status_str}'" + ("" if feasible else f", constraint violation {viol:.3g}")
        self._theta_prev = theta0
        res = self._fallback(t, x_hat, u_applied, MPCStatus.FALLBACK_SHIFTED, why, tau)
        for k, v in common.items():
            setattr(res, k, v)
        return res

    def _solve(self, args: dict[str, Any], sel: SlotSelection | PairSelection | None, lbg: np.ndarray,
               ubg: np.ndarray) -> _Solve:
        """One solve of the full NLP's ``args`` (the slot- or pair-sized NLP of ``sel`` if given), judged; with
        multipliers in ``args`` by the IPOPT instance that starts from them. A pair-sized NLP (``pair_variants``)
        that is not usable is solved again as the slot-sized NLP (``_Solve.fallback``). With ``solver: fatrop`` the
        stage-wise NLP is solved by fatrop first; if that is not usable (failed, infeasible, an exception) or needs
        more collision slack than ``slack_accept``, IPOPT solves the same NLP from the same guess
        (``_Solve.fallback``) and the better of the two is kept; the time of both counts."""
        if self.cfg.solver == "fatrop":
            a = self._solve_with(args, sel, lbg, ubg, "fatrop")
            if a.usable and a.safe:
                return a
            log.info("fatrop '%s'%s: IPOPT solves the same NLP", a.status,
                     f", collision slack {a.max_slack:.3g}" if a.usable else "")
            b = self._solve_with({k: v for k, v in args.items() if k not in ("lam_x0", "lam_g0")}, sel, lbg, ubg,
                                 "ipopt")
            a.fallback = b.fallback = True
            keep = b if b.usable and (b.safe or not a.usable or b.max_slack < a.max_slack) else a
            keep.solve_time = a.solve_time + b.solve_time
            return keep
        a = self._solve_with(args, sel, lbg, ubg, "ipopt")
        if isinstance(sel, PairSelection) and not a.usable:
            # the pair-sized NLP failed (an exception, infeasible, not converged): the slot-sized NLP of the same
            # solve, the reference formulation, from the same guess; the time of both counts
            log.info("pair-sized NLP '%s': the slot-sized NLP solves the same problem", a.status)
            b = self._solve_with(args, self._slot_selection(), lbg, ubg, "ipopt")
            b.fallback = True
            b.solve_time += a.solve_time
            return b
        return a

    def _solve_with(self, args: dict[str, Any], sel: SlotSelection | PairSelection | None, lbg: np.ndarray,
                    ubg: np.ndarray, which: str) -> _Solve:
        cfg = self.cfg
        warm = "lam_g0" in args and which == "ipopt"
        if which == "fatrop":
            args = {k: v for k, v in args.items() if k not in ("lam_x0", "lam_g0")}
        k = cfg.k_max if sel is None else sel.variant  # the slot- or pair-sized NLP of sel (same solutions)
        solver = self._variant(k, warm, which)  # built on first use (not counted in the solve time)
        run_args = args if sel is None else sel.restrict(args)
        t_s = time.perf_counter()
        try:
            sol = solver(**run_args)
            st = solver.stats()
            if sel is not None:
                sol = sel.expand(sol, args["x0"], args["lbx"], args["ubx"], self.n_w, lbg.size)
        except Exception as exc:  # noqa: BLE001 - casadi raises RuntimeError on evaluation errors
            st = {"return_status": f"exception: {exc}", "success": False}
            sol = None
        out = _Solve(sol=sol, stats=st, solve_time=time.perf_counter() - t_s,
                     status=str(st.get("return_status", "unknown")), solver=which,
                     nlp_vars=self.n_w if sel is None else sel.n_vars)
        if sol is None:
            return out
        out.w = np.asarray(sol["x"], dtype=float).ravel()
        gval = np.asarray(sol["g"], dtype=float).ravel()
        with np.errstate(invalid="ignore"):
            out.viol = float(np.nanmax(np.concatenate([lbg - gval, gval - ubg, [0.0]])))
        out.max_slack = self._collision.max_slack(out.w)
        converged = out.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        early = out.status in ("Maximum_CpuTime_Exceeded", "Maximum_Iterations_Exceeded",
                               "Maximum_WallTime_Exceeded", "Maximum_Wall_Time_Exceeded")
        out.feasible = bool(np.all(np.isfinite(out.w))) and out.viol <= cfg.constr_viol_tol
        out.safe = out.max_slack <= self._collision.slack_accept + 1e-6
        out.usable = out.feasible and (converged or early)
        return out

    def path_window(self, theta0: float) -> PathWindow:
        """The segments of the path that a horizon from ``theta0`` can reach, as the NLP's path parameters.

        theta advances at most u0 (10.9) with sigma in [0, 1], so the horizon's theta stays in [theta0,
        theta0 + u0 t_hor] (and the "extrapolated" terminal cost looks u0 terminal_lookahead further); the window
        adds ``path_window_margin`` on both sides. With more segments there than ``n_seg_window`` it ends early
        (``covers`` False; the node reports it) and the path runs straight on along its last segment.
        """
        cfg = self.cfg
        assert self.path is not None
        reach = cfg.t_hor + (cfg.terminal_lookahead if cfg.terminal_cost == "extrapolated" else 0.0)
        return self.path.window(theta0 - cfg.path_window_margin,
                                theta0 + self.model.u0 * reach + cfg.path_window_margin, cfg.n_seg_window)

    def _variant(self, k: int | tuple[Any, ...], warm: bool = False, which: str = "ipopt") -> Any:
        """The NLP with k obstacle slots (k = k_max: the full one; k = ("pairs", P): the pair-sized NLP of P enabled
        pairs), built once on first use; ``warm``: the IPOPT instance that starts from given multipliers
        (``warm_start_duals``); ``which``: "fatrop" for its stage-wise form
        (:class:`msv_controller.nmpc_stagewise.StagewiseSolver`)."""
        key: tuple[Any, Any] = (k, warm) if which == "ipopt" else (k, which)
        solver = self._variants.get(key)
        if solver is None and isinstance(k, tuple):  # the pair-sized NLP (IPOPT only; symbolic: up to N k_max of them)
            solver = self._variants[key] = self._nlpsol(f"nmpc_p{len(self._variants)}", self._pair_nlp_of(k), warm,
                                                        compiled=False)
        elif solver is None and isinstance(k, int):
            nlp = self._slot_nlp(k)
            name = f"nmpc_k{k}" if k < self.cfg.k_max else "nmpc"  # one name: a compiled library serves both
            if which == "fatrop":
                solver = self._variants[key] = self._stagewise(name + "_fatrop", nlp, k)
            else:
                solver = self._variants[key] = self._nlpsol(name, nlp, warm)
        return solver

    def _slot_nlp(self, k: int) -> dict[str, Any]:
        """The reference NLP with k obstacle slots (symbolic)."""
        if k == self.cfg.k_max:
            return self._nlp_full
        w, g, params, cost, X = self._core
        blk = CollisionBlock(self.cfg, self.model, X, self.cfg.dt, self.n_core_w, self._n_core_g, n_slots=k)
        return {"x": ca.vertcat(*w, *blk.w), "p": ca.vertcat(*params, *blk.params), "f": cost + blk.cost,
                "g": ca.vertcat(*g, *blk.g)}

    def _pair_nlp_of(self, key: tuple[Any, ...]) -> dict[str, Any]:
        """The pair-sized NLP of a :attr:`PairSelection.variant` key: ("pairs", P), or ("exact", stages) for the NLP
        of one pattern (the pairs' stages; no pose copies)."""
        if key[0] == "exact":
            return self._pair_nlp(len(key[1]), [(k, k + 1) for k in key[1]], copies=False)
        return self._pair_nlp(int(key[1]))

    def _pair_nlp(self, n_pairs: int, ranges: Sequence[tuple[int, int]] | None = None,
                  copies: bool = True) -> dict[str, Any]:
        """The reference NLP with ``n_pairs`` enabled (stage, slot) pairs on pose copies (symbolic,
        :meth:`~msv_controller.nmpc_collision.CollisionBlock.pair_terms`); ``ranges`` default
        :func:`pair_stage_ranges`."""
        w, g, params, cost, _ = self._core
        col = self._collision
        if ranges is None:
            ranges = pair_stage_ranges(n_pairs, col.n_stages, self.cfg.k_max)
        pw, pg, pp, pc = col.pair_terms(n_pairs, ranges, copies)
        return {"x": ca.vertcat(*w, *pw), "p": ca.vertcat(*params, *pp), "f": cost + pc, "g": ca.vertcat(*g, *pg)}

    def _stagewise(self, name: str, nlp: dict[str, Any], k: int) -> StagewiseSolver:
        """fatrop on the stage-wise form of the k-slot NLP, with the IPOPT budget's tolerances."""
        cfg, cs = self.cfg, self._collision.cs
        opts = {"tol": cfg.tol, "tol_acceptable": cfg.acceptable_tol, "acceptable_iter": 5, "max_iter": cfg.max_iter,
                "theta_max_fact": IPOPT_OPTIONS["ipopt.theta_max_fact"],
                "print_level": cfg.print_level if cfg.print_level > 0 else -1}  # -1: not even its timing table
        return StagewiseSolver(name, nlp, cfg.N, float(cfg.dt * self.model.u_rate_max[0]), k * cs.block_w,
                               k * cs.block_g, opts)

    def _nlpsol(self, name: str, nlp: dict[str, Any], warm: bool = False, compiled: bool = True) -> BufferedSolver:
        """IPOPT on ``nlp``: its functions compiled (``compiled_nlp_dir``), else evaluated by CasADi's SX VM;
        called on numpy buffers (:class:`msv_numeric.fastcall.BufferedSolver`: the same solve without the DM
        conversion of each argument and result, 0.5-1 ms per solve).

        The objective and constraints go through CasADi's common subexpression elimination first (``ca.cse``):
        the same functions with fewer operations (the Lagrangian Hessian of the NLP without obstacle slots
        28034 -> 24176 instructions), hence the same iterates and slightly cheaper evaluations.
        """
        cfg = self.cfg
        opts = self._nlp_opts_warm if warm else self._nlp_opts
        nlp = {**nlp, "f": ca.cse(nlp["f"]), "g": ca.cse(nlp["g"])}
        if cfg.compiled_nlp_dir and compiled:
            try:
                solver, lib = compiled_nlpsol(name, nlp, opts, cfg.compiled_nlp_dir, cfg.compile_flags)
                self.compiled_libraries.append(lib)
                return BufferedSolver(solver)
            except Exception as exc:  # noqa: BLE001 - slower, not broken: the symbolic NLP solves the same
                log.warning("compiled NLP %s unavailable (%s): CasADi evaluates it symbolically", name, exc)
        return BufferedSolver(ca.nlpsol(name, "ipopt", nlp, opts))

    @property
    def n_nlps(self) -> int:
        """How many NLPs this controller uses: the full one and, with ``slot_variants``, one per k < k_max (the
        pair-sized NLPs of ``pair_variants`` not counted: they are never compiled)."""
        return 1 + (self.cfg.k_max if self.cfg.slot_variants else 0)

    def prebuild(self) -> None:
        """Build every slot-sized NLP now (~0.5 s each) instead of on first use: for a real-time loop that solves
        in line (a first use would hold that solve up; a background solve does not block), and for benchmarks. With
        ``pair_variants`` also the pair-sized NLPs (P = 1 .. N k_max - 1 enabled pairs, 0.15-0.4 s each)."""
        if self.cfg.slot_variants:
            for k in range(self.cfg.k_max):
                self._variant(k)
        if self.cfg.warm_start_duals and self.cfg.solver == "ipopt":  # only the NLP without obstacle rows (step)
            self._variant(0 if self.cfg.slot_variants else self.cfg.k_max, warm=True)
        if self.cfg.solver == "fatrop":  # its stage-wise NLPs (IPOPT's, the fallback, are built on first use)
            for k in (range(self.cfg.k_max + 1) if self.cfg.slot_variants else [self.cfg.k_max]):
                self._variant(k, which="fatrop")
        if self.cfg.pair_variants and self.cfg.solver == "ipopt":  # one per number of enabled pairs (~10 s in all)
            for n in range(1, self._collision.n_stages * self.cfg.k_max):
                self._variant(("pairs", n))

    def _selection(self, x_guess: np.ndarray) -> SlotSelection | PairSelection | None:
        """What this solve solves: the pair-sized NLP of the enabled pairs (``pair_variants``, IPOPT) when some
        pair of a kept slot is disabled, else the slot-sized NLP of the kept slots, else (None) the full one."""
        cfg, col = self.cfg, self._collision
        kept = col.kept_slots
        if not (cfg.pair_variants and cfg.solver == "ipopt" and kept.size and col.cs.block_w):
            return self._slot_selection()
        enabled = col.enabled_pairs()
        n_st, K = enabled.shape
        if enabled.sum() == n_st * kept.size:  # every pair of the kept slots enabled: nothing to drop
            return self._slot_selection()
        return self._pair_selection(enabled, col.stage_poses(x_guess))

    def _pair_selection(self, enabled: np.ndarray, poses: np.ndarray, exact: bool = False) -> PairSelection:
        """Index maps of the pair-sized NLP for the ``enabled`` (n_stages, k_max) pairs; ``poses`` (n_stages, 3)
        the stage poses of the guess (the pose copies' guess). ``exact``: the NLP of this one pattern instead, each
        block on its stage's pose (no copies; one NLP per pattern, for measurements: the patterns hardly repeat)."""
        cs = self._collision.cs
        bw, bg, bp = cs.block_w, cs.block_g, cs.block_p
        n_st, K = enabled.shape
        stage, slot = np.nonzero(enabled)  # stage-major, as pair_stage_ranges assumes
        P = int(stage.size)
        ranges = [(int(k), int(k) + 1) for k in stage] if exact else pair_stage_ranges(P, n_st, K)
        blocks = stage * K + slot
        nw0, ng0, np0 = self.n_core_w, self._n_core_g, self._n_core_p
        # per pair: variables [q (3), block (bw)], rows [link (3), block (bg)], parameters [block (bp), s (range)]
        j = np.arange(P)
        nq = 0 if exact else 3  # the pose copy
        w_start = nw0 + j * (nq + bw)
        g_start = ng0 + j * (nq + bg)
        s_len = np.array([0 if exact else hi - lo for lo, hi in ranges], dtype=int)
        p_start = np0 + j * bp + np.concatenate([[0], np.cumsum(s_len)[:-1]]).astype(int)
        w_pos = np.concatenate([np.arange(nw0), (w_start[:, None] + nq + np.arange(bw)).ravel()])
        w_src = np.concatenate([np.arange(nw0), (nw0 + blocks[:, None] * bw + np.arange(bw)).ravel()])
        g_pos = np.concatenate([np.arange(ng0), (g_start[:, None] + nq + np.arange(bg)).ravel()])
        g_src = np.concatenate([np.arange(ng0), (ng0 + blocks[:, None] * bg + np.arange(bg)).ravel()])
        p_pos = np.concatenate([np.arange(np0), (p_start[:, None] + np.arange(bp)).ravel()])
        p_src = np.concatenate([np.arange(np0), (np0 + blocks[:, None] * bp + np.arange(bp)).ravel()])
        s_pos = np.concatenate([p_start[i] + bp + np.arange(s_len[i]) for i in range(P)]) if P else np.zeros(0, int)
        s_val = np.concatenate([(np.arange(lo, hi) == stage[i]).astype(float) for i, (lo, hi) in enumerate(ranges)]
                               ) if P and not exact else np.zeros(0)
        return PairSelection(n_pairs=P, n_w=nw0 + P * (nq + bw), n_g=ng0 + P * (nq + bg),
                             n_p=np0 + P * bp + int(s_len.sum()), w_pos=w_pos, w_src=w_src,
                             q_pos=(w_start[:, None] + np.arange(nq)).ravel(), q_val=poses[stage, :nq].ravel(),
                             g_pos=g_pos, g_src=g_src, p_pos=p_pos, p_src=p_src, s_pos=s_pos.astype(int),
                             s_val=s_val, key=("exact", tuple(stage.tolist())) if exact else ())

    def _slot_selection(self) -> SlotSelection | None:
        """The slots with a free variable at any stage (``CollisionBlock.kept_slots`` of this solve), as a
        :class:`SlotSelection` into the full NLP; None when every slot has one (or ``slot_variants`` is off):
        then the full NLP is solved."""
        K = self.cfg.k_max
        cs = self._collision.cs
        bw, bg, bp = cs.block_w, cs.block_g, cs.block_p
        kept = self._collision.kept_slots
        if not self.cfg.slot_variants or K == 0 or bw == 0 or kept.size == K:
            return None
        n_st = self._collision.n_stages
        blocks = (np.arange(n_st)[:, None] * K + kept[None, :]).ravel()  # (stage, kept slot), stage-major

        def index(n_core: int, size: int) -> np.ndarray:
            return np.concatenate([np.arange(n_core), n_core + (blocks[:, None] * size + np.arange(size)).ravel()])

        return SlotSelection(int(kept.size), index(self.n_core_w, bw), index(self._n_core_g, bg),
                             index(self._n_core_p, bp))

    def _accept(self, t: float, wopt: np.ndarray, status: MPCStatus, cost: float, theta0: float, sol: Any,
                common: dict[str, Any]) -> MPCResult:
        res = self._result_from_w(t, wopt, status, cost, **common)
        self._prev_w = wopt
        self._prev_t = t
        if self.cfg.warm_start_duals:
            self._prev_lam = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        self._theta_prev = theta0
        if status is not MPCStatus.UNAVOIDABLE:
            self._last_feasible = res
        self._last = res
        return res

    def _rollout(self, plan: MPCResult, t: float, x_hat: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """(N+1, 6) states of the plan's inputs applied from the current estimate at t (held beyond its end)."""
        u = np.array([plan.command(t + self.cfg.dt * k)[0] for k in range(self.cfg.N + 1)])  # the rudder
        return np.asarray(self._collision.rollout(x_hat, u, tau), dtype=float).T

    def _plan_clearance(self, plan: MPCResult, t: float, x_hat: np.ndarray, tau: np.ndarray) -> float:
        """Smallest exact signed distance to the current obstacle stages of the hulls that the plan's remaining
        inputs give when applied from the current estimate (not of its stale prediction: the vessel has left it);
        -inf when that rollout is not finite (the plan cannot be checked, so it does not count as clear)."""
        from msv_controller.geometry import signed_distance, transform_points

        polys = self._collision.stage_polygons
        fp = self.model.geometry.footprint
        xs = self._rollout(plan, t, x_hat, tau)
        if not np.all(np.isfinite(xs)):
            return -math.inf
        best = np.inf
        for k in range(self.cfg.N):
            if t + self.cfg.dt * (k + 1) > plan.t_plan[-1]:
                break
            pose = xs[k + 1, 0:3]
            hull = transform_points(fp, pose) if self.cfg.full_body else pose[None, :2]
            for poly in polys[k] if k < len(polys) else []:
                if poly is not None:
                    best = min(best, signed_distance(hull, poly.vertices))
        return float(best)

    # ------------------------------------------------------------------------------------------- helpers
    def _check_inputs(self, x_hat: np.ndarray, tau: np.ndarray) -> str:
        if self.path is None:
            return "no path set"
        if x_hat.shape != (N_X,):
            return f"state estimate has shape {x_hat.shape}, expected (6,)"
        if not np.all(np.isfinite(x_hat)):
            return "state estimate contains NaN/inf"
        if tau.shape != (3,) or not np.all(np.isfinite(tau)):
            return "external force is not a finite 3-vector"
        if x_hat[3] < 0.2 * self.model.u0:
            return f"surge speed {x_hat[3]:.2f} m/s far below the model's service speed (prime model invalid)"
        return ""

    def _initial_guess(self, t: float, x0e: np.ndarray, u_fix: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Warm start: the previous solution shifted by the elapsed steps, else a rollout at u_fix.

        Returns the guess and the shifted previous collision duals (None on a cold start).
        """
        cfg = self.cfg
        N = cfg.N
        w0 = np.zeros(self.n_w)
        if self._prev_w is not None and self._prev_t is not None:
            shift = int(round((t - self._prev_t) / cfg.dt))
            if 0 <= shift <= N:
                Xp = self._prev_w[self._ix]
                Up = self._prev_w[self._iu]
                idx = np.minimum(np.arange(N + 1) + shift, N)
                Xs, Us = Xp[idx].copy(), Up[idx].copy()
                # extrapolate beyond the old horizon with the last velocity
                for k in range(N + 1):
                    extra = np.arange(N + 1)[k] + shift - N
                    if extra > 0:
                        xdot = self._xdot_ext(Xp[N], Up[N])
                        Xs[k] = Xp[N] + extra * cfg.dt * xdot
                # unwrap heading to the new initial state and move the prediction onto it
                Xs[:, 2] += 2 * np.pi * np.round((x0e[2] - Xs[0, 2]) / (2 * np.pi))
                Xs += (x0e - Xs[0])[None, :] * np.linspace(1.0, 0.0, N + 1)[:, None]
                w0[self._ix] = Xs
                w0[self._iu] = Us
                w0[self._iu[0]] = u_fix
                return w0, self._collision.shifted_duals(self._prev_w, shift)
        # cold start: forward-Euler rollout holding the rudder
        xk = x0e.copy()
        for k in range(N + 1):
            w0[self._ix[k]] = xk
            w0[self._iu[k]] = u_fix
            xk = xk + cfg.dt * self._xdot_ext(xk, u_fix)
        return w0, None

    def _shifted_multipliers(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """IPOPT's multipliers of the previous solve (bounds ``lam_x``, constraints ``lam_g``) moved by the MPC
        steps elapsed since it, stage by stage like the primal warm start (:meth:`_initial_guess`; the last stage
        repeated); None without a previous solve or after a jump of more than a horizon."""
        if self._prev_lam is None or self._prev_t is None:
            return None
        cfg, col = self.cfg, self._collision
        N = cfg.N
        shift = int(round((t - self._prev_t) / cfg.dt))
        if not 0 <= shift <= N:
            return None
        lam_x, lam_g = self._prev_lam
        lx, lg = lam_x.copy(), lam_g.copy()
        nodes = np.minimum(np.arange(N + 1) + shift, N)
        lx[self._ix] = lam_x[self._ix][nodes]
        lx[self._iu] = lam_x[self._iu][nodes]
        if col.n_w:
            lx[col.w_off:col.w_off + col.n_w] = col.shifted_duals(lam_x, shift)
        n_def = N * N_XE  # (10.10) defects, then the rudder-rate rows (10.2), one block per interval
        lg[:n_def] = shift_stages(lam_g[:n_def], N, shift)
        lg[n_def:self._n_core_g] = shift_stages(lam_g[n_def:self._n_core_g], N, shift)
        if col.n_g:
            lg[col.g_off:col.g_off + col.n_g] = col.shifted_rows(lam_g, shift)
        return lx, lg

    def _xdot_ext(self, xe: np.ndarray, u: np.ndarray) -> np.ndarray:
        xd = self.model.dynamics(xe[:N_X], u, np.zeros(3))
        assert self.path is not None
        e = xe[0:2] - self.path.point_smooth(xe[6], self.cfg.path_eps)
        return np.concatenate([xd, [timing_law(e, self.model.u0, self.cfg.sigma, self.model.L_oa)]])

    def _result_from_w(self, t: float, w: np.ndarray, status: MPCStatus, cost: float, **kw: Any) -> MPCResult:
        Xs = w[self._ix]
        return MPCResult(t0=t, t_plan=t + self.cfg.dt * np.arange(self.cfg.N + 1), u_plan=w[self._iu].copy(),
                         x_pred=Xs[:, :N_X].copy(), theta_pred=Xs[:, N_X].copy(), status=status, cost=cost, **kw)

    def _fallback(self, t: float, x_hat: np.ndarray, u_applied: np.ndarray, status: MPCStatus,
                  why: str, tau: np.ndarray | None = None) -> MPCResult:
        """Previous feasible plan shifted (if it still covers t), else rudder hold at the applied command."""
        cfg = self.cfg
        t_plan = t + cfg.dt * np.arange(cfg.N + 1)
        prev = self._last_feasible
        if prev is not None and prev.t_plan[-1] > t + 1e-9:
            u_plan = np.stack([prev.command(tk) for tk in t_plan])
            if tau is not None:  # valid estimate: predict from it
                x_pred = self._rollout(prev, t, x_hat, tau)
            else:
                x_pred = np.stack([np.interp(t_plan, prev.t_plan, prev.x_pred[:, i]) for i in range(N_X)], axis=1)
            th = np.interp(t_plan, prev.t_plan, prev.theta_pred)
            st: MPCStatus = status if status is not MPCStatus.FALLBACK_HOLD else MPCStatus.FALLBACK_SHIFTED
            msg = f"{why}; using the previous feasible plan of t={prev.t0:.2f} s shifted"
        else:  # rudder hold: back to midships at the rate limit (a steady course, never a held hard-over turn)
            u_a = np.clip(u_applied, self.model.u_min, self.model.u_max)
            step = self.model.u_rate_max * (t_plan - t)[:, None]
            u_plan = np.sign(u_a) * np.maximum(np.abs(u_a) - step, 0.0)
            xs = x_hat if x_hat.shape == (N_X,) and np.all(np.isfinite(x_hat)) else np.full(N_X, np.nan)
            x_pred = np.tile(xs, (cfg.N + 1, 1))
            th = np.full(cfg.N + 1, np.nan if self._theta_prev is None else self._theta_prev)
            st = MPCStatus.FALLBACK_HOLD if status is not MPCStatus.INVALID_INPUT else status
            msg = f"{why}; holding the rudder (from {np.rad2deg(u_plan[0, 0]):.2f} deg back to midships)"
        log.warning("MPC fallback at t=%.2f: %s", t, msg)
        res = MPCResult(t0=t, t_plan=t_plan, u_plan=u_plan, x_pred=x_pred, theta_pred=th, status=st,
                        solver_status=why, message=msg, n_decision_vars=self.n_w)
        self._last = res
        return res
