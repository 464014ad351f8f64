"""Extended Kalman filters of Ch. 8: EKF (8.3), IEKF (8.8)-(8.10), AIEKF (IEKF + adaptive R, (8.20), (8.26)).

Two forms, as in filterpy: plain functions :func:`predict` / :func:`update` on (x, P), and the stateful
:class:`ExtendedKalmanFilter` that keeps the prior and posterior x and P, the innovation, S, K and the NIS of
the last update, gates outliers and adapts R. A test checks that both forms agree to 1e-12.

The covariance update is the Joseph form (8.3e)/(8.10), P+ = (I - K C) P- (I - K C)^T + K R K^T: it keeps P+
symmetric positive semi-definite under rounding and is correct for *any* gain K, not only the optimal one,
which matters here because the IEKF's gain K_i is computed at a linearization point other than x- and the
adaptive R changes between the gain and the next update.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from msv_estimator.models import Channel, ObserverModel

ArrayFn = Callable[[np.ndarray], np.ndarray]


def _as_fn(a: ArrayFn | np.ndarray) -> ArrayFn:
    """A callable x -> value; a matrix ``M`` becomes ``x -> M`` (Jacobian) ."""
    if callable(a):
        return a
    m = np.asarray(a, dtype=float)
    return lambda _x: m


def predict(
    x: np.ndarray, P: np.ndarray, F: ArrayFn, A: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction (8.3a)-(8.3b).

    Parameters
    ----------
    x : (n,) a posteriori estimate x+_{k-1}
    P : (n, n) its covariance P+_{k-1}
    F : callable ``x -> F(x, u_{k-1})`` (n,), the discrete propagation (8.2a) with the input bound in
    A : (n, n) Jacobian dF/dx at (x+_{k-1}, u_{k-1}) (8.7)
    Q : (n, n) discrete process noise covariance G Q_{k-1} G^T

    Returns
    -------
    x_prior : (n,) x-_k = F(x+_{k-1}, u_{k-1})  (8.3a)
    P_prior : (n, n) P-_k = A P+ A^T + G Q G^T  (8.3b)
    """
    x_prior = np.asarray(F(x), dtype=float)
    P_prior = A @ P @ A.T + Q  # (8.3b)
    return x_prior, 0.5 * (P_prior + P_prior.T)


@dataclass
class UpdateResult:
    """Everything an update computes (shapes: n states, m measurements).

    ``innovation`` (8.6) and ``S`` belong to the first iterate (at x-), ``K`` and ``C`` to the last one,
    ``residual`` is y - h(x+) (8.26).
    """

    x: np.ndarray  # (n,) a posteriori estimate
    P: np.ndarray  # (n, n) a posteriori covariance
    innovation: np.ndarray  # (m,) eps- = y - h(x-)  (8.6)
    S: np.ndarray  # (m, m) C P- C^T + R  (8.16)
    K: np.ndarray  # (n, m) gain of the last iteration
    C: np.ndarray  # (m, n) measurement Jacobian at the last linearization point
    nis: float  # eps-^T S^-1 eps-
    residual: np.ndarray  # (m,) eps+ = y - h(x+)
    C_post: np.ndarray  # (m, n) dh/dx at x+ (for (8.26))
    iterations: int


def _wrapped(resid: Callable[[np.ndarray, np.ndarray], np.ndarray] | None) -> Callable:
    return resid if resid is not None else (lambda y, hx: y - hx)


def update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    h: ArrayFn,
    C: ArrayFn | np.ndarray,
    R: np.ndarray,
    n_iter: int = 1,
    residual: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> UpdateResult:
    """Iterated EKF measurement update (8.8)-(8.10); ``n_iter = 1`` is the EKF correction (8.3c)-(8.3e).

    Parameters
    ----------
    x : (n,) a priori estimate x-_k
    P : (n, n) a priori covariance P-_k
    y : (m,) measurement
    h : callable ``x -> h(x)`` (m,)
    C : callable ``x -> dh/dx (m, n)`` or a constant (m, n) matrix
    R : (m, m) measurement noise covariance
    n_iter : N_iekf >= 1
    residual : ``(y, h) -> y - h`` with angles wrapped; default plain difference

    Returns
    -------
    UpdateResult
    """
    if n_iter < 1:
        raise ValueError(f"n_iter must be >= 1, got {n_iter}")
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    Cf = _as_fn(C)
    diff = _wrapped(residual)
    n = x.size
    eye = np.eye(n)
    x_i = x  # x_{k,1} = x-_k
    innovation = S0 = S0_inv = None
    for _ in range(n_iter):
        C_i = np.asarray(Cf(x_i), dtype=float)
        e_i = diff(y, np.asarray(h(x_i), dtype=float))  # y - h(x_{k,i})
        PCt = P @ C_i.T
        S = C_i @ PCt + R
        S_inv = np.linalg.inv(S)  # small (m <= 5) and symmetric positive definite
        K = PCt @ S_inv  # (8.8) K = P- C^T (C P- C^T + R)^-1
        if innovation is None:
            innovation, S0, S0_inv = e_i, S, S_inv
        x_i = x + K @ (e_i - C_i @ (x - x_i))  # (8.9)
    I_KC = eye - K @ C_i
    P_post = I_KC @ P @ I_KC.T + K @ R @ K.T  # (8.10) / (8.3e) Joseph form
    P_post = 0.5 * (P_post + P_post.T)
    assert innovation is not None and S0 is not None and S0_inv is not None
    nis = float(innovation @ S0_inv @ innovation)
    C_post = np.asarray(Cf(x_i), dtype=float)
    resid = diff(y, np.asarray(h(x_i), dtype=float))  # eps+ (8.26)
    return UpdateResult(x_i, P_post, innovation, S0, K, C_i, nis, resid, C_post, n_iter)


# ------------------------------------------------------------------------------------- adaptive R


@dataclass
class AdaptiveR:
    """Adaptive measurement noise covariance of one channel: EWMA (8.20) of residuals, estimate (8.26).

    Sigma+_k = alpha eps+ eps+^T + (1 - alpha) Sigma+_{k-1}  (8.20) with the residual eps+ = y - h(x+),
    R_k = Sigma+_k + C_k P+_k C_k^T  (8.26),  alpha = 2 / (N + 1)  (8.21).
    Sigma+ starts at the initial R (so the first estimate is R_0 + C P+ C^T).
    """

    R: np.ndarray
    alpha: float
    Sigma: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.R = np.array(self.R, dtype=float)
        self.Sigma = self.R.copy()

    def update(self, residual: np.ndarray, C: np.ndarray, P_post: np.ndarray) -> np.ndarray:
        """One EWMA step with an accepted measurement; returns the new R."""
        self.Sigma = self.alpha * np.outer(residual, residual) + (1.0 - self.alpha) * self.Sigma  # (8.20)
        R = self.Sigma + C @ P_post @ C.T  # (8.26)
        self.R = 0.5 * (R + R.T)
        return self.R


# ------------------------------------------------------------------------------------- the filter


@dataclass
class ChannelState:
    """Per-channel measurement bookkeeping of the stateful filter."""

    R: np.ndarray
    adaptive: AdaptiveR | None
    consecutive_rejections: int = 0
    rejected: int = 0
    accepted: int = 0


class ExtendedKalmanFilter:
    """Stateful EKF / IEKF / AIEKF on an :class:`~msv_estimator.models.ObserverModel`.

    Parameters
    ----------
    model : ObserverModel
    x0 : (n,) initial estimate x+_{-1}
    P0 : (n, n) its covariance
    R0 : initial measurement covariance per channel
    n_iter : N_iekf (1 = EKF)
    adaptive : adapt R by EWMA (8.20), (8.26)
    alpha : EWMA weight (8.21)
    gate_probability : chi-square gate on the NIS; ``None`` disables gating
    gate_max_consecutive : after this many consecutive rejections of a channel, the next measurement of that
        channel is accepted without gating (re-acquisition after a long dropout or a divergence)

    Attributes (filterpy-like)
    --------------------------
    x, P : current estimate and covariance
    x_prior, P_prior : after the last predict
    x_post, P_post : after the last update (equal to the prior at steps without a measurement)
    y, S, K, nis : innovation (8.6), its covariance, gain and normalized innovation squared of the last update
    """

    def __init__(
        self,
        model: ObserverModel,
        x0: np.ndarray,
        P0: np.ndarray,
        R0: dict[Channel, np.ndarray],
        n_iter: int = 1,
        adaptive: bool = False,
        alpha: float = 0.1,
        gate_probability: float | None = None,
        gate_max_consecutive: int = 20,
    ) -> None:
        n = model.n_x
        x0 = np.asarray(x0, dtype=float)
        P0 = np.asarray(P0, dtype=float)
        if x0.shape != (n,) or P0.shape != (n, n):
            raise ValueError(f"x0 must be ({n},) and P0 ({n}, {n}) for model {model.kind.name}; "
                             f"got {x0.shape}, {P0.shape}")
        if n_iter < 1:
            raise ValueError(f"n_iter must be >= 1, got {n_iter}")
        self.model = model
        self.n_iter = n_iter
        self.gate_probability = gate_probability
        self.gate_max_consecutive = gate_max_consecutive
        self.channels: dict[Channel, ChannelState] = {}
        for ch, R in R0.items():
            if ch not in model.channels:
                raise ValueError(f"model {model.kind.name} has no measurement channel {ch.name}")
            m = model.channels[ch].size
            R = np.asarray(R, dtype=float)
            if R.shape != (m, m):
                raise ValueError(f"R of channel {ch.name} must be ({m}, {m}), got {R.shape}")
            self.channels[ch] = ChannelState(R=R.copy(), adaptive=AdaptiveR(R, alpha) if adaptive else None)
        self.x = x0.copy()
        self.P = P0.copy()
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.A = np.eye(n)  # Jacobian of the last prediction step
        self.y = np.zeros(0)
        self.S = np.zeros((0, 0))
        self.K = np.zeros((n, 0))
        self.nis = float("nan")
        self.iterations = 0
        self._thresholds: dict[int, float] = {}

    # --------------------------------------------------------------------------- predict
    def predict(self, u: np.ndarray, dt: float) -> None:
        """x- = F(x+, u) (8.3a), P- = A P+ A^T + G Q_c G^T dt (8.3b); resets the posterior to the prior."""
        self.apply_prediction(*self.prediction(u, dt))

    def prediction(self, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x-, P-, A)`` of :meth:`predict` from the current estimate, without changing the filter."""
        F, A = self.model.propagate(self.x, u, dt)
        x, P = predict(self.x, self.P, lambda _x: F, A, self.model.Q(dt))
        return x, P, A

    def apply_prediction(self, x: np.ndarray, P: np.ndarray, A: np.ndarray) -> None:
        """Make ``(x-, P-, A)`` of :meth:`prediction` the filter's state, as :meth:`predict` does."""
        self.A = A
        self.x, self.P = x, P
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x_prior, self.P_prior  # no measurement yet (Remark 5 proxy)

    # --------------------------------------------------------------------------- update
    def threshold(self, dof: int) -> float:
        """Chi-square gate chi2.ppf(gate_probability, dof) on the NIS."""
        if dof not in self._thresholds:
            assert self.gate_probability is not None
            self._thresholds[dof] = float(chi2.ppf(self.gate_probability, dof))
        return self._thresholds[dof]

    def R_of(self, channels: tuple[Channel, ...]) -> np.ndarray:
        """Current (possibly adapted) block-diagonal R of the stacked channels."""
        blocks = [self.channels[c].R for c in channels]
        m = sum(b.shape[0] for b in blocks)
        R = np.zeros((m, m))
        i = 0
        for b in blocks:
            k = b.shape[0]
            R[i : i + k, i : i + k] = b
            i += k
        return R

    def update(self, y: np.ndarray, channels: tuple[Channel, ...]) -> bool:
        """Fuse the stacked measurement ``y`` of ``channels``; returns False if the gate rejected it.

        Raises
        ------
        ValueError
            If ``y`` has the wrong length or is not finite.
        """
        rows = self.model.rows(channels)
        y = np.asarray(y, dtype=float)
        if y.shape != rows.shape:
            raise ValueError(f"measurement of {[c.name for c in channels]} must have {rows.size} values, "
                             f"got shape {y.shape}")
        if not np.isfinite(y).all():
            raise ValueError(f"non-finite measurement {y.tolist()}")
        model = self.model

        memo: dict[str, np.ndarray] = {}

        def hc(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            # one casadi call per linearization point for both h and C
            if memo.get("x") is not x:  # update() asks for h and C at the same iterate object
                hx, Cx = model.measure(x)
                memo["x"], memo["h"], memo["C"] = x, hx[rows], Cx[rows]
            return memo["h"], memo["C"]

        def h(x: np.ndarray) -> np.ndarray:
            return hc(x)[0]

        def C(x: np.ndarray) -> np.ndarray:
            return hc(x)[1]

        def resid(yy: np.ndarray, hx: np.ndarray) -> np.ndarray:
            return model.innovation(yy, hx, rows)

        R = self.R_of(channels)
        x_prior, P_prior = self.x, self.P
        res = update(x_prior, P_prior, y, h, C, R, self.n_iter, resid)
        self.y, self.S, self.nis = res.innovation, res.S, res.nis
        states = [self.channels[c] for c in channels]
        if self.gate_probability is not None and res.nis > self.threshold(rows.size):
            if all(s.consecutive_rejections < self.gate_max_consecutive for s in states):
                for s in states:
                    s.consecutive_rejections += 1
                    s.rejected += 1
                self.iterations = 0
                return False
        for s in states:
            s.consecutive_rejections = 0
            s.accepted += 1
        self.x, self.P, self.K, self.iterations = res.x, res.P, res.K, res.iterations
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        # adaptive R per channel (8.20), (8.26) from the accepted measurement's residual
        i = 0
        for c, s in zip(channels, states, strict=True):
            k = self.model.channels[c].size
            if s.adaptive is not None:
                s.R = s.adaptive.update(res.residual[i : i + k], res.C_post[i : i + k], res.P)
            i += k
        return True

    def R_std(self, channel: Channel) -> np.ndarray:
        """Square roots of the diagonal of the channel's current R (as Fig. 9.4 plots them)."""
        return np.sqrt(np.diag(self.channels[channel].R))
