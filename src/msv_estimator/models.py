"""Observer models of the estimators, built with casadi from the shared vessel models (never re-written).

Three models:

- lumped (9.4)-(9.6): x_ext = [eta, nu, d] (9 states), y = eta (9.4d);
- combined lumped + wind (9.10)-(9.15): x_ext = [eta, nu, d, V_wt, beta_wt] (11 states),
  y_ext = [eta, V_wa, gamma_wa] with h_w of (9.11);
- Mariner (10.11)-(10.12): x = [eta, nu] (6 states), y = eta, G = I.

The lumped disturbance d is a NED force [N, N, N m] and enters the kinetics as M^-1 R(psi)^T d (9.4b).
tau_c = g(x, u) is the shared propulsion model (5.64)-(5.71) evaluated at the estimate, so the input of the
observer is the actuator vector u of ``allocation/actuators``.

Discretization
--------------
Euler forward at dt (8.2), as in Tab. 9.2: F(x, u) = x + dt f_ext(x, u). Its Jacobian A = dF/dx
= I + dt df_ext/dx is exact (casadi, (A.31)-(A.34)); C = dh/dx likewise ((A.33), (A.35)-(A.36)).
The discrete process noise covariance is the first-order (Euler) discretization of the continuous white
noise G w, w ~ N(0, Q_c):

    Q_k = G Q_c G^T dt,

which is what (8.3b) calls G Q G^T with Q = Q_c dt. It is consistent with the Euler step (both are first
order in dt) and exact in the limit dt -> 0 (Van Loan's integral to first order).

One casadi Function returns F and A together (one call per prediction step); one returns h and C. Both are
evaluated through casadi's ``FunctionBuffer`` (:class:`BufferedFunction`): inputs and outputs are numpy arrays
bound once, so a call costs about a microsecond instead of the ~50-100 us of a ``Function.__call__`` with
numpy -> DM -> numpy conversions.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from msv_estimator.config import EstimatorConfig, ModelKind
from msv_model import wind
from msv_model.base import VesselModel, rotation_ca
from msv_model.capabilities import ForceModel, require_force_model, require_vessel
from msv_model.frames import wrap_angle
from msv_model.registry import make_vessel
from msv_numeric.fastcall import BufferedFunction


class Channel(enum.Enum):
    """A measurement source: rows of the model's measurement vector y_ext."""

    POSE = "pose"  # eta (9.4d), (9.10e), (10.11c)
    WIND = "wind"  # [V_wa, gamma_wa] (9.10f)


@dataclass
class ObserverModel:
    """A discrete observer model x_{k+1} = F(x_k, u_k) + G w_k, y = h(x) + v (8.2).

    Attributes
    ----------
    kind : ModelKind
    state_names : tuple of str, length n_x
    n_u : int, number of inputs (actuators)
    G : ndarray (n_x, n_w), process noise gain
    Qc : ndarray (n_w, n_w), continuous process noise covariance
    fa : casadi Function ``(x[n_x], u[n_u], dt) -> (F[n_x], A[n_x, n_x])``
    hc : casadi Function ``(x[n_x]) -> (h[n_y], C[n_y, n_x])`` of the full measurement vector
    f : casadi Function ``(x, u) -> x_dot`` (continuous drift, without noise)
    channels : rows of each measurement channel in y
    y_angle : bool (n_y,), which measurement rows are angles (innovation wrapped to [-pi, pi))
    x_angle : indices of the angle states (psi, beta_wt)
    """

    kind: ModelKind
    state_names: tuple[str, ...]
    n_u: int
    G: np.ndarray
    Qc: np.ndarray
    fa: ca.Function
    hc: ca.Function
    f: ca.Function
    channels: dict[Channel, np.ndarray]
    y_angle: np.ndarray
    x_angle: tuple[int, ...]
    idx_d: slice | None = None
    idx_wind: slice | None = None
    vessel: VesselModel | None = field(default=None, repr=False)
    _G_Qc_Gt: np.ndarray = field(init=False, repr=False)
    _fa: BufferedFunction = field(init=False, repr=False)
    _hc: BufferedFunction = field(init=False, repr=False)
    jacobian_fallbacks: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._G_Qc_Gt = self.G @ self.Qc @ self.G.T
        self._fa = BufferedFunction(self.fa)
        self._hc = BufferedFunction(self.hc)

    @property
    def n_x(self) -> int:
        return len(self.state_names)

    @property
    def n_y(self) -> int:
        return int(self.y_angle.size)

    def disturbance_of(self, x: np.ndarray) -> np.ndarray | None:
        """d_hat of the state ``x`` (NED force [N, N, N m], a new array), or None without a disturbance state."""
        return None if self.idx_d is None else x[self.idx_d].copy()

    def wind_velocity_of(self, x: np.ndarray) -> np.ndarray | None:
        """True wind velocity v_w,t (5.58) (air motion, NED [m/s, m/s]) of the wind state [V_wt, beta_wt] of
        ``x``, or None without a wind state."""
        if self.idx_wind is None:
            return None
        s = x[self.idx_wind]
        return np.array(wind.true_wind_velocity(float(s[0]), float(s[1])), dtype=float)

    def Q(self, dt: float) -> np.ndarray:
        """Discrete process noise covariance Q_k = G Q_c G^T dt (module docstring)."""
        return self._G_Qc_Gt * dt

    def propagate(self, x: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """F(x, u) (8.2a) with Euler step ``dt`` and its Jacobian A = dF/dx (8.7); numpy (n_x,), (n_x, n_x).

        Where the exact Jacobian is not finite although F is (e.g. d sqrt / d arg at the clipped slipstream
        argument 0 of (5.70): 0 * inf), A falls back to central differences of F; counted in
        ``jacobian_fallbacks``.
        """
        F, A = self._fa(x, u, dt)
        F, A = F.copy(), A.copy()
        if not np.isfinite(A).all() and np.isfinite(F).all():
            A = self._fd(lambda z: self._fa(z, u, dt)[0], np.asarray(x, dtype=float), A)
        return F, A

    def measure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(x) (8.2b) and C = dh/dx (8.7) of the full measurement vector (same fallback as :meth:`propagate`)."""
        h, C = self._hc(x)
        h, C = h.copy(), C.copy()
        if not np.isfinite(C).all() and np.isfinite(h).all():
            C = self._fd(lambda z: self._hc(z)[0], np.asarray(x, dtype=float), C)
        return h, C

    def _fd(self, fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, J: np.ndarray) -> np.ndarray:
        """Central differences of ``fun`` at ``x`` for the columns of ``J`` that hold non-finite entries."""
        self.jacobian_fallbacks += 1
        J = J.copy()
        for j in np.flatnonzero(~np.isfinite(J).all(axis=0)):
            h = 1e-6 * max(1.0, abs(float(x[j])))
            e = np.zeros_like(x)
            e[j] = h
            J[:, j] = (fun(x + e).copy() - fun(x - e)) / (2.0 * h)
        if not np.isfinite(J).all():
            J[~np.isfinite(J)] = 0.0
        return J

    def rows(self, channels: tuple[Channel, ...]) -> np.ndarray:
        """Measurement rows of the given channels, in order."""
        return np.concatenate([self.channels[c] for c in channels])

    def innovation(self, y: np.ndarray, h: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """y - h with the angle rows wrapped to [-pi, pi) (psi, gamma_wa)."""
        e = np.asarray(y, dtype=float) - h
        mask = self.y_angle[rows]
        if mask.any():
            e[mask] = wrap_angle(e[mask])
        return e


def _diag_sq(std: list[float]) -> np.ndarray:
    return np.diag(np.square(np.asarray(std, dtype=float)))


def _build_fa(f_ext: ca.SX, x: ca.SX, u: ca.SX) -> ca.Function:
    """One Function (x, u, dt) -> (F, A) of the Euler step F = x + dt f (8.2) and A = dF/dx (8.7)."""
    dt = ca.SX.sym("dt")
    F = x + dt * f_ext
    A = ca.jacobian(F, x)
    return ca.Function("FA", [x, u, dt], [F, A], ["x", "u", "dt"], ["F", "A"])


def _build_hc(h: ca.SX, x: ca.SX) -> ca.Function:
    return ca.Function("hC", [x], [h, ca.jacobian(h, x)], ["x"], ["h", "C"])


def lumped_model(cfg: EstimatorConfig, vessel: ForceModel | None = None) -> ObserverModel:
    """Lumped disturbance model (9.4)-(9.7): x_ext = [eta, nu, d], d in NED (``vessel``: default ``cfg.vessel``
    through :func:`msv_model.registry.make_vessel`; a force model)."""
    cs = require_force_model(vessel if vessel is not None else make_vessel(cfg.vessel),
                             "the lumped observer model (9.4)")
    x = ca.SX.sym("x", 9)
    u = ca.SX.sym("u", cs.n_u)
    xs, d = x[0:6], x[6:9]
    R = rotation_ca(x[2])
    tau = cs.propulsion_ca(xs, u) + ca.mtimes(R.T, d)  # tau_c + R^T d, so M^-1 (..) is (9.4b)
    f_ext = ca.vertcat(cs.f_tau(xs, tau), ca.SX.zeros(3))  # (9.6): f_ext + B_tau,ext g(x, u), d_dot = 0
    h = x[0:3]  # (9.4d)
    # (9.6): G = [0 (3x6); diag(G_nu, G_d)], G_nu = M^-1, G_d = I (Tab. 9.2)
    G = np.zeros((9, 6))
    G[3:6, 0:3] = cs.M_inv
    G[6:9, 3:6] = np.eye(3)
    Qc = np.diag(np.square(np.r_[cfg.q_nu_std, cfg.q_d_std]))
    return ObserverModel(
        kind=ModelKind.LUMPED,
        state_names=("x", "y", "psi", "u", "v", "r", "d_X", "d_Y", "d_N"),
        n_u=cs.n_u,
        G=G,
        Qc=Qc,
        fa=_build_fa(f_ext, x, u),
        hc=_build_hc(h, x),
        f=ca.Function("f_ext", [x, u], [f_ext]),
        channels={Channel.POSE: np.arange(3)},
        y_angle=np.array([False, False, True]),
        x_angle=(2,),
        idx_d=slice(6, 9),
        vessel=cs,
    )


def wind_measurement_ca(x: ca.SX) -> ca.SX:
    """h_w(x_ext) = [V_wa, gamma_wa] (9.11) with the apparent wind of (5.60)-(5.62) (``msv_model.wind``)."""
    V_wa, gamma_wa = wind.apparent_wind(x[0:3], x[3:6], x[9], x[10])
    return ca.vertcat(V_wa, gamma_wa)


def combined_model(cfg: EstimatorConfig, vessel: ForceModel | None = None) -> ObserverModel:
    """Combined lumped + wind model (9.10)-(9.15): x_ext = [eta, nu, d, V_wt, beta_wt] (``vessel``: as
    :func:`lumped_model`)."""
    cs = require_force_model(vessel if vessel is not None else make_vessel(cfg.vessel),
                             "the combined observer model (9.10)")
    x = ca.SX.sym("x", 11)
    u = ca.SX.sym("u", cs.n_u)
    xs, d = x[0:6], x[6:9]
    R = rotation_ca(x[2])
    tau_w = cs.wind_force_ca(xs, x[9], x[10])  # (9.12)
    tau = cs.propulsion_ca(xs, u) + tau_w + ca.mtimes(R.T, d)  # (9.10b), (9.14)
    f_ext = ca.vertcat(cs.f_tau(xs, tau), ca.SX.zeros(5))  # (9.10c)-(9.10d)
    h = ca.vertcat(x[0:3], wind_measurement_ca(x))  # (9.13b): h_ext = [h, h_w]
    # (9.15): G = [0 (3x8); diag(G_nu, G_d, G_w)], G_nu = M^-1, G_d = I, G_w = I (Tab. 9.3)
    G = np.zeros((11, 8))
    G[3:6, 0:3] = cs.M_inv
    G[6:9, 3:6] = np.eye(3)
    G[9:11, 6:8] = np.eye(2)
    Qc = np.diag(np.square(np.r_[cfg.q_nu_std, cfg.q_d_std, cfg.q_w_std]))
    return ObserverModel(
        kind=ModelKind.COMBINED,
        state_names=("x", "y", "psi", "u", "v", "r", "d_X", "d_Y", "d_N", "V_wt", "beta_wt"),
        n_u=cs.n_u,
        G=G,
        Qc=Qc,
        fa=_build_fa(f_ext, x, u),
        hc=_build_hc(h, x),
        f=ca.Function("f_ext", [x, u], [f_ext]),
        channels={Channel.POSE: np.arange(3), Channel.WIND: np.arange(3, 5)},
        y_angle=np.array([False, False, True, False, True]),
        x_angle=(2, 10),
        idx_d=slice(6, 9),
        idx_wind=slice(9, 11),
        vessel=cs,
    )


def mariner_model(cfg: EstimatorConfig, vessel: VesselModel | None = None) -> ObserverModel:
    """Mariner EKF model (10.11)-(10.12): x = [eta, nu] (total surge speed u = u0 + u~), G = I.

    ``x_dot = f(x, u)`` is the vessel's own model without external force: the shared Mariner model (10.1)
    (``msv_model.mariner``) for ``cfg.vessel = mariner`` (``vessel``: default ``cfg.vessel`` through
    :func:`msv_model.registry.make_vessel`).
    """
    mv = require_vessel(vessel if vessel is not None else make_vessel(cfg.vessel), "the Mariner observer model (10.11)")
    fm = mv.casadi_dynamics()
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", mv.n_u)
    f_ext = fm(x, u, ca.SX.zeros(3))  # (10.11a)-(10.11b)
    h = x[0:3]  # (10.11c)
    G = np.eye(6)  # "chosen to be a unit matrix", Sec. 10.1.3
    Qc = np.diag(np.square(np.r_[cfg.q_eta_std, cfg.q_nu_std]))
    return ObserverModel(
        kind=ModelKind.MARINER,
        state_names=("x", "y", "psi", "u", "v", "r"),
        n_u=mv.n_u,
        G=G,
        Qc=Qc,
        fa=_build_fa(f_ext, x, u),
        hc=_build_hc(h, x),
        f=ca.Function("f_ext", [x, u], [f_ext]),
        channels={Channel.POSE: np.arange(3)},
        y_angle=np.array([False, False, True]),
        x_angle=(2,),
        vessel=mv,
    )


def build_model(cfg: EstimatorConfig, vessel: VesselModel | None = None) -> ObserverModel:
    """The observer model named by ``cfg.model`` of ``vessel`` (default: ``cfg.vessel`` from the registry)."""
    if cfg.model is ModelKind.LUMPED:
        return lumped_model(cfg, None if vessel is None else require_force_model(vessel, "the lumped model (9.4)"))
    if cfg.model is ModelKind.COMBINED:
        return combined_model(cfg, None if vessel is None else require_force_model(vessel, "the combined model (9.10)"))
    if cfg.model is ModelKind.MARINER:
        return mariner_model(cfg, vessel)
    raise ValueError(f"unknown observer model {cfg.model}")


def initial_covariance(cfg: EstimatorConfig) -> np.ndarray:
    """P_0 = diag(P_0,x, P_0,d[, P_0,w]) from the standard deviations of Tab. 9.2 / 9.3."""
    std = list(cfg.p0_state_std)
    if cfg.model in (ModelKind.LUMPED, ModelKind.COMBINED):
        std += list(cfg.p0_disturbance_std)
    if cfg.model is ModelKind.COMBINED:
        std += list(cfg.p0_wind_std)
    return _diag_sq(std)


def initial_mean(cfg: EstimatorConfig) -> np.ndarray:
    """E[x_hat_0] = [x_0, d_0[, x_w,0]] (Tab. 9.2 / 9.3)."""
    m = list(cfg.x0)
    if cfg.model in (ModelKind.LUMPED, ModelKind.COMBINED):
        m += list(cfg.initial_disturbance)
    if cfg.model is ModelKind.COMBINED:
        m += list(cfg.initial_wind)
    return np.asarray(m, dtype=float)


def measurement_covariance(cfg: EstimatorConfig, model: ObserverModel) -> dict[Channel, np.ndarray]:
    """Initial R per channel from the standard deviations (Tab. 9.2 / 9.3)."""
    out = {Channel.POSE: _diag_sq(cfg.r_pose_std)}
    if Channel.WIND in model.channels:
        out[Channel.WIND] = _diag_sq(cfg.r_wind_std)
    return out
