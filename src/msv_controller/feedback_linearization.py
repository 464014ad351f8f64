"""Feedback linearization with pole placement for dynamic positioning (thesis Sec. 6.1, 9.1.2, 9.1.4).

With the flat output lambda(x) = eta (relative degree r = [2, 2, 2], Sec. 6.1) the CyberShip II model (5.74)

    eta_dot = R(psi) nu,   M nu_dot = -n(x) + tau,   n(x) = (C(nu) + D(nu)) nu              (5.72)

has eta_ddot = a(x) + D(x) tau with

    a(x) = dR/dpsi r nu - R M^-1 n(x)                                                        (6.9)
    D(x) = R M^-1,  D^-1(x) = M R^T                                                           (6.10)

and the control law

    tau_fb = -M R^T dR/dpsi r nu + n(x) + M R^T v                                             (6.11)
    v      = eta_ddot* - p1 (eta_dot - eta_dot*) - p0 (eta - eta*)      (per DOF)            (6.12)

gives the decoupled error dynamics e_ddot + p1 e_dot + p0 e = 0 with e = eta - eta*. The coefficients come from
the poles: (s - l1)(s - l2) = s^2 + p1 s + p0, p1 = -(l1 + l2), p0 = l1 l2 (Tab. 9.2: x, y at -0.2 (double),
psi at -0.6, -0.7). The heading error is wrapped to [-pi, pi) (shortest rotation).

Disturbance feed-forward (Sec. 9.1.4, Fig. 9.7a):

    tau*_c = tau_fb - R(psi_hat)^T d_hat [- tau_w(x_hat, x_hat_w)]

with the lumped NED disturbance d_hat of the estimator (9.4b) and, for the combined model (9.10), the wind force
(5.56)/(9.12) of the estimated true wind x_w = [V_wt, beta_wt].

Flatness (Remark 3, (6.14)-(6.16)): the input along a twice differentiable reference z = eta*(t) is

    nu* = R(z3)^T z_dot,   nu_dot* = (dR/dz3)^T z3_dot z_dot + R(z3)^T z_ddot,
    tau = theta_u(z, z_dot, z_ddot) = M nu_dot* + n(nu*).                                     (6.16)

((6.16) as printed writes ``M R^T z_dot - M dR/dz3 z3_dot z_dot``; differentiating nu = R^T z_dot gives the form
above, which the unit test checks against the model.) With ``flatness_feedforward`` on, the compensation of
(6.11) is evaluated on the reference instead of the (noisy) estimate:

    tau_fb = theta_u(eta*, eta_dot*, eta_ddot*) + M R(psi)^T (-p1 e_dot - p0 e),

which equals (6.11)-(6.12) on the reference (x = theta_x(z*), (6.15)) and differs from it only to first order
in the tracking error.

Everything is written once as casadi Functions (numbers in, numbers out; also composable with the model's
symbolic dynamics for exact closed-loop simulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from msv_model.base import rotation_ca
from msv_model.capabilities import ForceModel, require_force_model
from msv_numeric.fastcall import BufferedFunction


def _drotation_ca(psi: ca.SX) -> ca.SX:
    """dR_z,psi / dpsi of (5.41a)."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(ca.horzcat(-s, -c, 0), ca.horzcat(c, -s, 0), ca.horzcat(0, 0, 0))


def wrap_angle_ca(a: ca.SX) -> ca.SX:
    """Angle wrapped to (-pi, pi] by atan2(sin a, cos a) (smooth, works on casadi symbols)."""
    return ca.atan2(ca.sin(a), ca.cos(a))


def hurwitz_coefficients(poles: tuple[float, float] | list[float]) -> tuple[float, float]:
    """Coefficients (p0, p1) of (s - l1)(s - l2) = s^2 + p1 s + p0 for the pole placement (6.12).

    Parameters
    ----------
    poles : sequence of 2 floats
        Real closed-loop poles l1, l2 [1/s] of one DOF (relative degree 2); must be finite and < 0.

    Returns
    -------
    p0, p1 : float
        p0 = l1 l2 [1/s^2], p1 = -(l1 + l2) [1/s].

    Raises
    ------
    ValueError
        If there are not exactly two poles or one is not finite and strictly negative (not Hurwitz).
    """
    p = [float(v) for v in poles]
    if len(p) != 2:
        raise ValueError(f"poles: expected 2 real poles per DOF (relative degree 2), got {len(p)}")
    if not all(math.isfinite(v) and v < 0.0 for v in p):
        raise ValueError(f"poles: {p} must be finite and strictly negative (Hurwitz)")
    return p[0] * p[1], -(p[0] + p[1])


@dataclass(frozen=True)
class FeedbackLinearizationConfig:
    """Parameters of the DP controller (Tab. 9.2 "Controller", Sec. 9.1.4).

    Attributes
    ----------
    poles_x, poles_y, poles_psi : tuple of 2 floats
        Closed-loop poles [1/s] of the north, east and heading error dynamics (Tab. 9.2: -[0.2, 0.2],
        -[0.2, 0.2], -[0.6, 0.7]).
    disturbance_feedforward : bool
        Subtract R(psi_hat)^T d_hat from tau_fb (Sec. 9.1.4).
    wind_feedforward : bool
        Also subtract the wind force tau_w(x_hat, x_hat_w) (5.56) (combined model, Fig. 9.7a / Tab. 9.3).
    flatness_feedforward : bool
        Evaluate the compensation on the reference with theta_u (6.16) instead of on the estimate (6.11).
    """

    poles_x: tuple[float, float] = (-0.2, -0.2)
    poles_y: tuple[float, float] = (-0.2, -0.2)
    poles_psi: tuple[float, float] = (-0.6, -0.7)
    disturbance_feedforward: bool = True
    wind_feedforward: bool = False
    flatness_feedforward: bool = False

    def __post_init__(self) -> None:
        for name in ("poles_x", "poles_y", "poles_psi"):
            try:
                hurwitz_coefficients(getattr(self, name))
            except ValueError as e:
                raise ValueError(f"{name}: {e}") from None

    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(p0, p1), each (3,) for [x, y, psi], of (6.12)."""
        c = [hurwitz_coefficients(p) for p in (self.poles_x, self.poles_y, self.poles_psi)]
        return np.array([ci[0] for ci in c]), np.array([ci[1] for ci in c])


@dataclass(frozen=True)
class ReferencePoint:
    """eta*, eta_dot*, eta_ddot* at one time (NED world-frame derivatives), each (3,) [m, m, rad] per s^k."""

    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray

    @classmethod
    def stationary(cls, eta: np.ndarray) -> ReferencePoint:
        """A set-point (9.1)-(9.2): eta* = ``eta``, zero derivatives."""
        return cls(np.asarray(eta, dtype=float).copy(), np.zeros(3), np.zeros(3))

    def stacked(self) -> np.ndarray:
        """[eta*, eta_dot*, eta_ddot*] (9,)."""
        return np.concatenate([self.eta, self.eta_dot, self.eta_ddot]).astype(float)


@dataclass(frozen=True)
class ControlOutput:
    """Result of one evaluation of the DP controller (all body FRD [N, N, N m] unless noted).

    Attributes
    ----------
    tau_fb : (3,) feedback-linearizing input (6.11) (or its flatness form).
    tau_c : (3,) commanded input tau*_c = tau_fb + tau_d + tau_w (Sec. 9.1.4, Fig. 9.7a), before any saturation.
    tau_d : (3,) disturbance feed-forward -R(psi_hat)^T d_hat (0 when off or unavailable).
    tau_w : (3,) wind feed-forward -tau_w(x_hat, x_hat_w) (0 when off or unavailable).
    error : (3,) e = eta - eta* [m, m, rad], heading wrapped.
    error_dot : (3,) e_dot = R(psi) nu - eta_dot* [m/s, m/s, rad/s].
    """

    tau_fb: np.ndarray
    tau_c: np.ndarray
    tau_d: np.ndarray
    tau_w: np.ndarray
    error: np.ndarray
    error_dot: np.ndarray


class FeedbackLinearizationController:
    """The DP control law (6.11)-(6.12) with disturbance/wind feed-forward and optional flatness form (6.16).

    Parameters
    ----------
    model : ForceModel
        The shared vessel model, a force model (:mod:`msv_model.capabilities`: M, n(x) = (C + D) nu, wind
        force (5.56)).
    config : FeedbackLinearizationConfig
        Poles and feed-forward switches.
    """

    def __init__(self, model: ForceModel, config: FeedbackLinearizationConfig | None = None) -> None:
        self.model = require_force_model(model, "the DP controller (feedback linearization (6.11))")
        self.config = config if config is not None else FeedbackLinearizationConfig()
        self._zeros3, self._zeros2 = np.zeros(3), np.zeros(2)
        self._build()

    # ---------------------------------------------------------------- symbolic
    def _build(self) -> None:
        M = ca.DM(self.model.M)
        x = ca.SX.sym("x", 6)
        ref = ca.SX.sym("ref", 9)  # [eta*, eta_dot*, eta_ddot*]
        gains = ca.SX.sym("gains", 6)  # [p0 (3), p1 (3)]
        eta, nu, psi, r = x[0:3], x[3:6], x[2], x[5]
        eta_s, etad_s, etadd_s = ref[0:3], ref[3:6], ref[6:9]
        p0, p1 = gains[0:3], gains[3:6]
        R = rotation_ca(psi)
        e = ca.vertcat(eta[0] - eta_s[0], eta[1] - eta_s[1], wrap_angle_ca(eta[2] - eta_s[2]))
        e_dot = ca.mtimes(R, nu) - etad_s  # (6.8a): eta_dot = R nu
        n_x = self.model.n(x)  # (C(nu) + D(nu)) nu
        # (6.12): v = eta_ddot* - p1 e_dot - p0 e (per DOF)
        v = etadd_s - p1 * e_dot - p0 * e
        # (6.11): tau_fb = -M R^T dR/dpsi r nu + (C + D) nu + M R^T v
        tau_fl = -ca.mtimes(M, ca.mtimes(R.T, ca.mtimes(_drotation_ca(psi), nu))) * r + n_x + ca.mtimes(
            M, ca.mtimes(R.T, v)
        )
        self.feedback_function = ca.Function(
            "tau_fb_fl", [x, ref, gains], [tau_fl], ["x", "ref", "gains"], ["tau_fb"]
        )
        self.error_function = ca.Function("fl_error", [x, ref], [e, e_dot], ["x", "ref"], ["e", "e_dot"])

        # (6.15)-(6.16): flat parameterization of the input
        z, zd, zdd = ca.SX.sym("z", 3), ca.SX.sym("z_dot", 3), ca.SX.sym("z_ddot", 3)
        Rz = rotation_ca(z[2])
        nu_s = ca.mtimes(Rz.T, zd)  # (6.15)
        nud_s = ca.mtimes(_drotation_ca(z[2]).T, zd) * zd[2] + ca.mtimes(Rz.T, zdd)
        theta_u = ca.mtimes(M, nud_s) + self.model.n(ca.vertcat(z, nu_s))  # (6.16)
        self.flatness_function = ca.Function(
            "theta_u", [z, zd, zdd], [theta_u], ["z", "z_dot", "z_ddot"], ["tau_c"]
        )
        self.flat_state_function = ca.Function("theta_x", [z, zd], [ca.vertcat(z, nu_s)], ["z", "z_dot"], ["x"])
        # flatness form of the feedback: compensation on the reference, linear feedback through D^-1(x) = M R^T
        tau_flat = self.flatness_function(eta_s, etad_s, etadd_s) + ca.mtimes(
            M, ca.mtimes(R.T, -p1 * e_dot - p0 * e)
        )
        self.feedback_flatness_function = ca.Function(
            "tau_fb_flat", [x, ref, gains], [tau_flat], ["x", "ref", "gains"], ["tau_fb"]
        )
        # Sec. 9.1.4, Fig. 9.7a: tau*_c = tau_fb - R^T d_hat - tau_w(x_hat, x_w_hat); each term switched by a 0/1
        # input (off, or no estimate yet)
        d_hat, x_w, use = ca.SX.sym("d_hat", 3), ca.SX.sym("x_w_hat", 2), ca.SX.sym("use", 2)
        tau_d = ca.if_else(use[0] > 0, -ca.mtimes(R.T, d_hat), ca.DM.zeros(3))
        tau_w = ca.if_else(use[1] > 0, -self.model.wind_force_ca(x, x_w[0], x_w[1]), ca.DM.zeros(3))
        # one call per control step (each casadi call from Python costs microseconds, each numpy operation ~1)
        ins = [x, ref, gains, d_hat, x_w, use]
        names_in = ["x", "ref", "gains", "d_hat", "x_w_hat", "use"]
        names_out = ["tau_fb", "e", "e_dot", "tau_d", "tau_w", "tau_c"]
        self._step_fl, self._step_flat = (
            ca.Function(name, ins, [fb, e, e_dot, tau_d, tau_w, fb + tau_d + tau_w], names_in, names_out)
            for name, fb in (("fl_step", tau_fl), ("flat_step", tau_flat))
        )
        self._num_fl = BufferedFunction(self._step_fl, copy=True)
        self._num_flat = BufferedFunction(self._step_flat, copy=True)

    # ---------------------------------------------------------------- numeric
    @property
    def gains(self) -> np.ndarray:
        """[p0_x, p0_y, p0_psi, p1_x, p1_y, p1_psi] of (6.12)."""
        if not hasattr(self, "_gains"):
            p0, p1 = self.config.gains()
            self._gains = np.concatenate([p0, p1])
        return self._gains.copy()

    def feedback(self, x: np.ndarray, ref: ReferencePoint) -> np.ndarray:
        """tau_fb (3,) [N, N, N m] for the state x = [eta, nu] (6,) and the reference ``ref``.

        (6.11)-(6.12), or the flatness form when ``config.flatness_feedforward``.
        """
        f = self.feedback_flatness_function if self.config.flatness_feedforward else self.feedback_function
        return np.asarray(f(np.asarray(x, dtype=float), ref.stacked(), self.gains)).ravel()

    def flatness_feedforward(self, eta: np.ndarray, eta_dot: np.ndarray, eta_ddot: np.ndarray) -> np.ndarray:
        """theta_u(z, z_dot, z_ddot) (6.16): the input that makes the model follow z = eta(t) exactly."""
        return np.asarray(self.flatness_function(eta, eta_dot, eta_ddot)).ravel()

    def error(self, x: np.ndarray, ref: ReferencePoint) -> tuple[np.ndarray, np.ndarray]:
        """(e, e_dot): tracking error eta - eta* (heading wrapped) and its rate R nu - eta_dot*."""
        e, ed = self.error_function(np.asarray(x, dtype=float), ref.stacked())
        return np.asarray(e).ravel(), np.asarray(ed).ravel()

    def compute(
        self,
        x_hat: np.ndarray,
        ref: ReferencePoint,
        d_hat: np.ndarray | None = None,
        x_w_hat: np.ndarray | None = None,
    ) -> ControlOutput:
        """One evaluation of the DP controller.

        Parameters
        ----------
        x_hat : (6,) estimated state [x m, y m, psi rad, u m/s, v m/s, r rad/s] (NED/FRD).
        ref : reference eta*, eta_dot*, eta_ddot* at the time of ``x_hat``.
        d_hat : (3,) estimated lumped disturbance in NED [N, N, N m] (9.4b), or None (no compensation).
        x_w_hat : (2,) estimated true wind [V_wt m/s, beta_wt rad] (9.10d), or None.

        Returns
        -------
        ControlOutput
            tau_fb and tau*_c = tau_fb - R(psi_hat)^T d_hat [- tau_w(x_hat, x_w_hat)] (switches of ``config``).

        Raises
        ------
        ValueError
            If an input has the wrong shape or is not finite.
        """
        cfg = self.config
        use_d = cfg.disturbance_feedforward and d_hat is not None
        use_w = cfg.wind_feedforward and x_w_hat is not None
        inputs: list[tuple[str, object, tuple[int, ...]]] = [
            ("x_hat", x_hat, (6,)), ("eta*", ref.eta, (3,)), ("eta_dot*", ref.eta_dot, (3,)),
            ("eta_ddot*", ref.eta_ddot, (3,))]  # fmt: skip
        if use_d:
            inputs.append(("d_hat", d_hat, (3,)))
        if use_w:
            inputs.append(("x_w_hat", x_w_hat, (2,)))
        arrays = [_shaped(name, a, shape) for name, a, shape in inputs]
        if not np.isfinite(sum(float(a.sum()) for a in arrays)):  # a NaN or Inf anywhere: name it
            for (name, _, shape), a in zip(inputs, arrays, strict=True):
                _finite(name, a, shape)
        step = self._num_flat if cfg.flatness_feedforward else self._num_fl
        tau_fb, e, ed, tau_d, tau_w, tau_c = step(
            arrays[0], ref.stacked(), self.gains, d_hat if use_d else self._zeros3, x_w_hat if use_w else self._zeros2,
            (float(use_d), float(use_w)),
        )  # fmt: skip
        if not np.isfinite(tau_c).all():
            raise ValueError(f"tau*_c is not finite: {tau_c.tolist()}")
        return ControlOutput(tau_fb=tau_fb, tau_c=tau_c, tau_d=tau_d, tau_w=tau_w, error=e, error_dot=ed)


def saturate(tau: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise saturation of a generalized force.

    Returns
    -------
    tau_sat : (3,) clipped to [tau_min, tau_max].
    saturated : (3,) bool, True where a limit was active.
    """
    tau = np.asarray(tau, dtype=float)
    tau_sat = np.minimum(np.maximum(tau, tau_min), tau_max)  # = np.clip, at a third of its cost on 3 values
    return tau_sat, tau_sat != tau


def _shaped(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def _finite(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    a = _shaped(name, value, shape)
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: non-finite value in {a.tolist()}")
    return a
