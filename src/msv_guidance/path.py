"""Waypoint polyline path for predictive path following (Sec. 10.1.2).

The path (10.7) is the polyline through the waypoints ``p_1 ... p_M`` (NED, m), parameterised by its arc length
``theta`` (10.8), extended straight beyond both ends (the first segment backwards, the last one forwards) so that
the MPC's prediction never runs off the path. For the NLP the piece-wise linear map is written as a sum of
saturated ramps,

    p(theta) = p_1 + sum_j t_j sat_j(theta - s_j),     sat_j(z) = clip(z, lo_j, l_j),

with the unit direction ``t_j``, start arc length ``s_j`` and length ``l_j`` of segment ``j`` (``lo_1 = -inf``,
``l_M-1 = +inf``). The clip is replaced by a soft-plus difference of width ``eps`` so that ``p(theta)`` is smooth
over segment switches (the thesis switches the segment index ``i`` in (10.7)/(10.8) between iterations; a smooth
map gives IPOPT exact, continuous derivatives and rounds each corner within ~eps of the waypoint).
Segments are passed to the NLP as a fixed-size parameter vector (unused slots are zero and contribute nothing).
The NLP need not carry the whole path: :meth:`WaypointPath.window` gives the few segments that an arc-length
interval touches, written as the same map started at the window's first waypoint (its first segment extended
backwards, its last one forwards). On that interval it is the path's map: the corners outside it are left out,
and a corner d away from the interval moves p(theta) by at most eps e^(-d/eps). So one NLP with a few segment
slots serves a path of any length (the MPC passes the window its horizon can reach).

Also here: the path error (10.6), the timing law (10.9) and the cross-track error (10.13)-(10.14) used for
evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

#: number of parameters per segment in :meth:`WaypointPath.parameters` (t_x, t_y, s, lo, hi)
SEG_PARAMS = 5
#: stands in for an infinite segment end in the smooth map (m)
_BIG = 1e6


@dataclass(frozen=True)
class WaypointPath:
    """A polyline path through waypoints (NED, m) with arc-length parameter theta (10.8).

    Build with :meth:`from_waypoints`, which validates the input.
    """

    waypoints: np.ndarray  # (M, 2)

    @classmethod
    def from_waypoints(cls, waypoints: np.ndarray | list[list[float]], min_spacing: float = 1e-3) -> WaypointPath:
        """Validate and build a path; consecutive duplicate waypoints (closer than ``min_spacing``) are dropped.

        Raises
        ------
        ValueError
            If the array is not (M, 2), holds non-finite values, or fewer than 2 distinct waypoints remain.
        """
        w = np.asarray(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 2:
            raise ValueError(f"waypoints must have shape (M, 2), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("waypoints contain non-finite values")
        keep = [0]
        for i in range(1, len(w)):
            if np.linalg.norm(w[i] - w[keep[-1]]) > min_spacing:
                keep.append(i)
        if len(keep) < 2:
            raise ValueError("a path needs at least 2 distinct waypoints")
        return cls(waypoints=w[keep].copy())

    # -- geometry of the segments ---------------------------------------------------------------------------
    @property
    def n_seg(self) -> int:
        return len(self.waypoints) - 1

    @property
    def seg_len(self) -> np.ndarray:
        """(M-1,) segment lengths ||p_{j+1} - p_j|| (m)."""
        return np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)

    @property
    def seg_start(self) -> np.ndarray:
        """(M-1,) arc length at the start of each segment, sum_{j<i} ||p_{j+1} - p_j|| of (10.8)."""
        return np.concatenate([[0.0], np.cumsum(self.seg_len)[:-1]])

    @property
    def seg_dir(self) -> np.ndarray:
        """(M-1, 2) unit directions of the segments."""
        return np.diff(self.waypoints, axis=0) / self.seg_len[:, None]

    @property
    def length(self) -> float:
        """Total arc length, the upper end theta^+ of (10.8) (m)."""
        return float(self.seg_len.sum())

    def seg_heading(self) -> np.ndarray:
        """(M-1,) desired heading psi_i^wp (10.14) of each segment (rad, NED)."""
        d = np.diff(self.waypoints, axis=0)
        return np.arctan2(d[:, 1], d[:, 0])

    def segment_of(self, theta: float) -> int:
        """Index i of the segment that holds arc length ``theta`` (clipped to the first / last segment)."""
        return int(np.clip(np.searchsorted(self.seg_start, theta, side="right") - 1, 0, self.n_seg - 1))

    # -- exact piece-wise linear map (10.7)-(10.8) --------------------------------------------------------------
    def point(self, theta: float | np.ndarray) -> np.ndarray:
        """p(theta) (10.7) with alpha (10.8), exact polyline, extended beyond both ends; shape (..., 2)."""
        th = np.asarray(theta, dtype=float)
        i = np.clip(np.searchsorted(self.seg_start, th, side="right") - 1, 0, self.n_seg - 1)
        alpha = (th - self.seg_start[i]) / self.seg_len[i]  # (10.8)
        p_i = self.waypoints[i]
        return p_i + alpha[..., None] * (self.waypoints[i + 1] - p_i)  # (10.7)

    def point_smooth(self, theta: float | np.ndarray, eps: float) -> np.ndarray:
        """The smoothed map of the NLP (numpy evaluation of :func:`path_point_ca`), shape (..., 2)."""
        return _smooth_map(np.asarray(theta, dtype=float), self.waypoints[0], self.parameters(self.n_seg), eps)

    def project(self, p: np.ndarray, theta_lo: float = -np.inf, theta_hi: float = np.inf) -> float:
        """Arc length of the point of the (extended) path closest to ``p``, searched in [theta_lo, theta_hi].

        Used to initialise theta_i from the estimate x_i (Sec. 10.1.2).
        """
        p = np.asarray(p, dtype=float).reshape(2)
        best_d, best_th = np.inf, float(np.clip(0.0, theta_lo, theta_hi))
        s0, ln, dr = self.seg_start, self.seg_len, self.seg_dir
        for j in range(self.n_seg):
            lo = -np.inf if j == 0 else s0[j]
            hi = np.inf if j == self.n_seg - 1 else s0[j] + ln[j]
            lo, hi = max(lo, theta_lo), min(hi, theta_hi)
            if lo > hi:
                continue
            th = float(np.clip(s0[j] + dr[j] @ (p - self.waypoints[j]), lo, hi))
            d = float(np.linalg.norm(self.waypoints[j] + (th - s0[j]) * dr[j] - p))
            if d < best_d:
                best_d, best_th = d, th
        return best_th

    def cross_track_error(self, p: np.ndarray, segment: int | None = None) -> float:
        """e_cte (10.13) of position ``p`` (NED) w.r.t. segment ``segment`` (default: the closest one).

        Positive when the vessel is to the right (starboard side) of the path direction.
        """
        p = np.asarray(p, dtype=float).reshape(2)
        i = self.segment_of(self.project(p)) if segment is None else int(segment)
        psi = self.seg_heading()[i]  # (10.14)
        x_wp, y_wp = self.waypoints[i]
        return float(np.cos(psi) * (p[1] - y_wp) - np.sin(psi) * (p[0] - x_wp))  # (10.13)

    def cross_track_errors(self, positions: np.ndarray) -> np.ndarray:
        """(T,) cross-track errors (10.13) of a (T, 2) position series (closest segment per sample)."""
        return np.array([self.cross_track_error(q) for q in np.asarray(positions, dtype=float)])

    def rms_cross_track_error(self, positions: np.ndarray) -> float:
        """e_rms = sqrt(mean(e_cte^2)) of Sec. 10.2."""
        e = self.cross_track_errors(positions)
        return float(np.sqrt(np.mean(e**2)))

    # -- parameters of the NLP --------------------------------------------------------------------------------
    def parameters(self, n_seg_max: int) -> np.ndarray:
        """Flat parameter vector (n_seg_max * SEG_PARAMS,) of the smooth map of the whole path; unused slots zero.

        Per segment: unit direction (2), start arc length s_j, lower clip lo_j, upper clip hi_j (m).

        Raises
        ------
        ValueError
            If the path has more than ``n_seg_max`` segments (:meth:`window` takes a part of it).
        """
        if self.n_seg > n_seg_max:
            raise ValueError(f"path has {self.n_seg} segments, the NLP was built for at most {n_seg_max}")
        return self._segment_parameters(0, self.n_seg - 1, n_seg_max)

    def window(self, theta_lo: float, theta_hi: float, n_slots: int) -> PathWindow:
        """The segments that the arc lengths [theta_lo, theta_hi] touch, as the NLP's path parameters.

        The map is started at the first of them (``p_first``), which is extended backwards, and the last one is
        extended forwards: on [theta_lo, theta_hi] it equals the whole path's smooth map up to the corners
        outside the interval (see the module docstring). At most ``n_slots`` segments: if the interval touches
        more, the window keeps the first ``n_slots`` and ``covers`` is False (the map runs straight on along the
        last of them beyond ``theta_end``).
        """
        if n_slots < 1:
            raise ValueError(f"need n_slots >= 1, got {n_slots}")
        if not (math.isfinite(theta_lo) and math.isfinite(theta_hi)) or theta_hi < theta_lo:
            raise ValueError(f"need finite theta_lo <= theta_hi, got [{theta_lo}, {theta_hi}]")
        i0, i1 = self.segment_of(theta_lo), self.segment_of(theta_hi)
        covers = i1 - i0 < n_slots
        if not covers:
            i1 = i0 + n_slots - 1
        end = math.inf if i1 == self.n_seg - 1 else float(self.seg_start[i1] + self.seg_len[i1])
        return PathWindow(p_first=self.waypoints[i0].copy(), params=self._segment_parameters(i0, i1, n_slots),
                          first_segment=i0, last_segment=i1, covers=covers, theta_end=end)

    def _segment_parameters(self, i0: int, i1: int, n_slots: int) -> np.ndarray:
        """Segments i0..i1 in the first slots of (n_slots * SEG_PARAMS,), the first one extended backwards and
        the last one forwards; the map they give starts at waypoint i0."""
        n = i1 - i0 + 1
        P = np.zeros((n_slots, SEG_PARAMS))
        P[:n, 0:2] = self.seg_dir[i0 : i1 + 1]
        P[:n, 2] = self.seg_start[i0 : i1 + 1]
        P[:n, 4] = self.seg_len[i0 : i1 + 1]
        P[0, 3] = -_BIG  # extend the first segment backwards
        P[n - 1, 4] = _BIG  # and the last one forwards
        return P.reshape(-1)


@dataclass(frozen=True)
class PathWindow:
    """A part of a path as the NLP's path parameters (:meth:`WaypointPath.window`): the map
    ``p_first + sum_j t_j sat_j(theta - s_j)`` over ``params``, which holds segments ``first_segment`` ..
    ``last_segment``; ``covers`` False if the requested interval reached beyond them (past ``theta_end``, the
    arc length where the last segment ends, the window runs straight on)."""

    p_first: np.ndarray  # (2,) NED, m
    params: np.ndarray  # (n_slots * SEG_PARAMS,)
    first_segment: int
    last_segment: int
    covers: bool
    theta_end: float

    def point(self, theta: float | np.ndarray, eps: float) -> np.ndarray:
        """The window's smooth map (numpy evaluation of :func:`path_point_ca`), shape (..., 2)."""
        return _smooth_map(np.asarray(theta, dtype=float), self.p_first, self.params, eps)


def _smooth_map(theta: np.ndarray, p_first: np.ndarray, params: np.ndarray, eps: float) -> np.ndarray:
    P = params.reshape(-1, SEG_PARAMS)
    z = theta[..., None] - P[:, 2]
    sat = _softplus_np(z - P[:, 3], eps) + P[:, 3] - _softplus_np(z - P[:, 4], eps)
    return p_first + sat @ P[:, 0:2]


def _softplus_np(z: np.ndarray, eps: float) -> np.ndarray:
    return np.maximum(z, 0.0) + eps * np.log1p(np.exp(-np.abs(z) / eps))


def _softplus_ca(z: Any, eps: float) -> Any:
    return ca.fmax(z, 0) + eps * ca.log(1 + ca.exp(-ca.fabs(z) / eps))


def path_point_ca(theta: Any, p_first: Any, seg_params: Any, n_seg_max: int, eps: float) -> Any:
    """Smoothed p(theta) (10.7)-(10.8) as a casadi expression (2,).

    Parameters
    ----------
    theta : path parameter (m), casadi scalar
    p_first : (2,) first waypoint (NED, m), casadi parameter
    seg_params : (n_seg_max * SEG_PARAMS,) from :meth:`WaypointPath.parameters`, casadi parameter
    n_seg_max : number of segment slots
    eps : corner smoothing width (m)
    """
    p = p_first
    for j in range(n_seg_max):
        o = j * SEG_PARAMS
        z = theta - seg_params[o + 2]
        lo, hi = seg_params[o + 3], seg_params[o + 4]
        sat = _softplus_ca(z - lo, eps) + lo - _softplus_ca(z - hi, eps)
        p = p + seg_params[o : o + 2] * sat
    return p


def path_error_ca(p_vessel: Any, theta: Any, p_first: Any, seg_params: Any, n_seg_max: int, eps: float) -> Any:
    """Path error e = p^V - p(theta) (10.6), casadi (2,)."""
    return p_vessel - path_point_ca(theta, p_first, seg_params, n_seg_max, eps)


def timing_law(e: Any, u0: float, sigma: float, L_oa: float) -> Any:
    """Timing law (10.9): theta_dot = u0 [1 - sigma tanh(e^T e / L_oa^2)] (numpy or casadi)."""
    if isinstance(e, ca.SX | ca.MX | ca.DM):
        ee = ca.sumsqr(e)
        return u0 * (1 - sigma * ca.tanh(ee / L_oa**2))
    ee_np = float(np.sum(np.asarray(e, dtype=float) ** 2))
    return u0 * (1.0 - sigma * np.tanh(ee_np / L_oa**2))
