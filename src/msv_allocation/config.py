"""Parameters of the control allocation (6.24): thesis Tab. 9.2 ("Control Allocation" block) and solver settings.

Every field is a ROS parameter of the ``msv_allocation`` node (declared from this dataclass by
:func:`msv_ros.params.declare_dataclass_parameters`); :func:`validate` is the one check of a new set.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

DEG = math.pi / 180.0


class FallbackSolver(enum.Enum):
    """Solver of the nonlinear allocation (the thesis used SNOPT, Sec. 9.1.3)."""

    IPOPT = "ipopt"  #: CasADi ``nlpsol('ipopt')``, built once
    IPSQP = "ipsqp"  #: the project's interior-point SQP of Sec. 6.2.2 (:mod:`msv_nlp`)


@dataclass(frozen=True)
class AllocationConfig:
    """Control allocation settings; defaults are Tab. 9.2 where it gives a value.

    Attributes
    ----------
    dt : float
        Fundamental step time Δt of (6.20)/(6.24d) [s]: the controller period (100 Hz in the DP loop,
        Δt_ekf of Tab. 9.2, one τ* per estimator tick).
    W_tau : tuple of 3 float
        Diagonal of the input weighting W_τ on the slack s of (6.24a): Tab. 9.2 diag(1, 10, 10) — sway force
        and yaw moment matter more than surge (Sec. 9.1.3).
    W_u : tuple of 5 float
        Diagonal of the controls weighting W_u on u − u_ref of (6.24a): Tab. 9.2 diag(1, 4, 1, 4, 2) — keep the
        rudders in place (Sec. 9.1.3).
    gamma : float
        Control allocation weight γ ≫ 1 of (6.24a): Tab. 9.2, 1e4.
    u0 : tuple of 5 float
        Initial controls u_0 (thesis order [ω_pr,l, δ_pr,l, ω_pr,r, δ_pr,r, ω_tt]): Tab. 9.2
        [15, 0.1°, 15, 0.1°, −10]. The simulator starts from the same u_0.
    ref_tracks_previous : tuple of 5 bool
        u_ref,k of Tab. 9.2 = [ω_pr,l,k−1, 0, ω_pr,r,k−1, 0, ω_tt,k−1]: True where the entry is the previous
        command, False where it is ``ref_fixed``.
    ref_fixed : tuple of 5 float
        Fixed reference values (used where ``ref_tracks_previous`` is False; rudders 0).
    osqp_eps_abs, osqp_eps_rel : float
        OSQP termination tolerances (with solution polishing, which makes the active-set solution exact).
    osqp_max_iter : int
        OSQP iteration limit.
    linearization_tol : float
        Relative linearization error ‖g(x, u*) − (g(x, u₋₁) + B (u* − u₋₁))‖_Wτ / max(‖τ*‖_Wτ, tau_floor)
        above which the linear step is not trusted and the nonlinear allocation is solved (Sec. 9.1.3).
    tau_floor : float
        Floor of ‖τ*‖_Wτ in the relative errors [N], so that τ* ≈ 0 does not divide by zero.
    slack_tol : float
        Relative slack ‖τ* − g(x̂, u*)‖_Wτ / max(‖τ*‖_Wτ, tau_floor) above which the result is reported
        SATURATED when a bound or rate limit is active (the demand is beyond what the actuators can do in this
        step). Below an active limit the residual is the γ-weighted trade-off of (6.24a): ≈ 1/(1 + γ W_τ b²) of
        each step's change of demand (b: actuator effectiveness), a few per cent for the bow thruster.
    slack_tol_free : float
        Relative slack above which the result is SATURATED even with no limit active (e.g. no actuator can
        produce a force component at this state: rudders without inflow, thruster on a stationary point).
    stationary_tol : float
        A column of B(x) with ‖B_j‖ below this (N per unit of u_j) is a stationary point of the thrust map
        (e.g. ω = 0 in |ω|ω): the linearization says the actuator has no effect there.
    fallback_enabled : bool
        Solve the nonlinear allocation where the linearization fails.
    fallback_solver : FallbackSolver
        IPOPT (default) or the project's IPSQP.
    nlp_max_iter : int
        Iteration limit of the nonlinear solve.
    nlp_tol : float
        Optimality tolerance of the nonlinear solve.
    nlp_max_cpu_time : float
        CPU-time limit of one IPOPT solve [s] (IPSQP has none; it is bounded by ``nlp_max_iter``).
    nlp_deadline : float
        Wall-time budget of all nonlinear solves of one allocation [s], 0 = none: once it has passed, no
        further starting point is tried (the best solve so far, or the QP, is used). For real-time runs, where
        an answer after the step is worth nothing; lockstep runs keep 0 so that their result does not depend
        on the machine's load.
    nlp_all_starts : bool
        Solve from every starting point of :meth:`Allocator._starts` and keep the best (True), or stop at the
        first one IPOPT/IPSQP solves (False, default). Measured on the 3501 recorded demands of a dp_lumped run:
        of the 46 allocations that tried both starts (the stationary-actuator case), the second start's cost
        was never lower than the first's by more than 2e-14 relative (equal within 1e-9 in 44, higher by up
        to 5e-5 in 2); it doubled the fallback's time (about 6 ms per IPOPT solve on this machine).
    """

    dt: float = 0.01
    W_tau: tuple[float, ...] = (1.0, 10.0, 10.0)
    W_u: tuple[float, ...] = (1.0, 4.0, 1.0, 4.0, 2.0)
    gamma: float = 1e4
    u0: tuple[float, ...] = (15.0, 0.1 * DEG, 15.0, 0.1 * DEG, -10.0)
    ref_tracks_previous: tuple[bool, ...] = (True, False, True, False, True)
    ref_fixed: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    osqp_eps_abs: float = 1e-6
    osqp_eps_rel: float = 1e-6
    osqp_max_iter: int = 4000
    linearization_tol: float = 0.05
    tau_floor: float = 0.05
    slack_tol: float = 1e-2
    slack_tol_free: float = 0.1
    stationary_tol: float = 1e-6
    fallback_enabled: bool = True
    fallback_solver: FallbackSolver = FallbackSolver.IPOPT
    nlp_max_iter: int = 100
    nlp_tol: float = 1e-8
    nlp_max_cpu_time: float = 0.05
    nlp_deadline: float = 0.0
    nlp_all_starts: bool = False


def validate(cfg: AllocationConfig, n_u: int = 5) -> None:
    """Raise ``ValueError`` naming the offending field if ``cfg`` is not usable."""

    def check_len(name: str, value: tuple, n: int) -> None:
        if len(value) != n:
            raise ValueError(f"{name}: expected {n} values, got {len(value)}")

    for name, n in (("W_tau", 3), ("W_u", n_u), ("u0", n_u), ("ref_tracks_previous", n_u), ("ref_fixed", n_u)):
        check_len(name, getattr(cfg, name), n)
    for name in ("W_tau", "W_u"):
        w = np.asarray(getattr(cfg, name), dtype=float)
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"{name}: weights must be finite and > 0 (positive definite), got {w.tolist()}")
    for name in ("dt", "gamma", "osqp_eps_abs", "osqp_eps_rel", "linearization_tol", "tau_floor", "slack_tol",
                 "slack_tol_free", "stationary_tol", "nlp_tol", "nlp_max_cpu_time"):  # fmt: skip
        v = float(getattr(cfg, name))
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name}: must be finite and > 0, got {v}")
    if not (math.isfinite(float(cfg.nlp_deadline)) and cfg.nlp_deadline >= 0):
        raise ValueError(f"nlp_deadline: must be finite and >= 0, got {cfg.nlp_deadline}")
    for name in ("osqp_max_iter", "nlp_max_iter"):
        if int(getattr(cfg, name)) < 1:
            raise ValueError(f"{name}: must be >= 1, got {getattr(cfg, name)}")
    if not all(math.isfinite(float(v)) for v in (*cfg.u0, *cfg.ref_fixed)):
        raise ValueError("u0 / ref_fixed: non-finite value")
