"""Configuration of guidance (the ROS parameters of ``msv_guidance``) and the cores it builds, without ROS: the
in-process runners and the launcher's parameter check use it as the node does."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from msv_guidance.goal import GoalLimits, waypoints_from_geodetic
from msv_guidance.path import WaypointPath
from msv_guidance.reference import (
    ReferenceFilterConfig,
    ReferenceGenerator,
    ReferenceTrajectory,
    parse_setpoints,
    sample_reference,
)


@dataclass(frozen=True)
class GuidanceNodeConfig:
    """ROS parameters of ``msv_guidance`` (see the module docstring).

    Attributes
    ----------
    setpoints : flat list [t0, x0, y0, psi0_deg, t1, ...] of set-points in NED (s, m, m, deg), times strictly
        increasing, on the node's clock (simulated time in simulation).
    omega_n : natural frequencies [rad/s] of the reference filter per DOF [x, y, psi].
    zeta : relative damping of the reference filter per DOF [x, y, psi].
    duration : s of reference sampled and published when window is 0 (the whole reference in one message).
    sample_period : s between two samples of the published reference.
    window : s of reference ahead of the clock in each guidance/reference message; 0: the whole duration once.
    window_back : s of past samples each window message keeps (a consumer a little behind the clock is covered).
    republish_period : s of the clock between two window messages (less than window - window_back).
    publish_reference : publish guidance/reference (false for path following: the MPC needs only the path).
    waypoints : flat list [x1, y1, x2, y2, ...] of path waypoints in NED [m]; empty: no path published.
    waypoints_geodetic : flat list [lat1, lon1, lat2, lon2, ...] of path waypoints [deg], converted once to NED
        about geodetic_origin (used when waypoints is empty).
    geodetic_origin : [lat0, lon0] [deg] of the local NED frame (the scenario origin) for waypoints_geodetic.
    goal_max_distance : m, a goal farther than this from the current reference position is refused.
    goal_max_future : s, a goal stamped further ahead of the clock is refused (stamp 0 means now).
    goal_quaternion_tolerance : a goal whose quaternion norm differs from 1, or whose roll/pitch [rad] exceed,
        this is refused.
    """

    setpoints: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    omega_n: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().omega_n))
    zeta: list[float] = field(default_factory=lambda: list(ReferenceFilterConfig().zeta))
    duration: float = 35.0
    sample_period: float = 0.05
    window: float = 10.0
    window_back: float = 1.0
    republish_period: float = 2.0
    publish_reference: bool = True
    waypoints: list[float] = field(default_factory=list)
    waypoints_geodetic: list[float] = field(default_factory=list)
    geodetic_origin: list[float] = field(default_factory=list)
    goal_max_distance: float = GoalLimits().max_distance
    goal_max_future: float = GoalLimits().max_future
    goal_quaternion_tolerance: float = GoalLimits().quaternion_tolerance

    def filter_config(self) -> ReferenceFilterConfig:
        return ReferenceFilterConfig(omega_n=tuple(self.omega_n), zeta=tuple(self.zeta))  # type: ignore[arg-type]

    def goal_limits(self) -> GoalLimits:
        return GoalLimits(max_distance=self.goal_max_distance, max_future=self.goal_max_future,
                          quaternion_tolerance=self.goal_quaternion_tolerance)


def build_reference(cfg: GuidanceNodeConfig) -> ReferenceTrajectory:
    """The sampled reference of a configuration over ``duration`` (ValueError if the configuration is invalid)."""
    return sample_reference(parse_setpoints(cfg.setpoints), cfg.filter_config(), cfg.duration, cfg.sample_period)


def build_generator(cfg: GuidanceNodeConfig, t0: float = 0.0) -> ReferenceGenerator:
    """The on-line reference of a configuration (window mode), its grid starting at ``t0`` [s]."""
    return ReferenceGenerator(parse_setpoints(cfg.setpoints), cfg.filter_config(), cfg.sample_period, t0=t0)


def build_path(cfg: GuidanceNodeConfig) -> WaypointPath | None:
    """The waypoint path (10.7) of a configuration, ``None`` without waypoints (ValueError if invalid).
    ``waypoints`` (NED) if given, else ``waypoints_geodetic`` converted about ``geodetic_origin``."""
    if cfg.waypoints:
        if len(cfg.waypoints) % 2:
            raise ValueError(f"waypoints: need pairs [x1, y1, x2, y2, ...] (NED), got {len(cfg.waypoints)} values")
        return WaypointPath.from_waypoints(np.reshape(np.asarray(cfg.waypoints, dtype=float), (-1, 2)))
    if cfg.waypoints_geodetic:
        return WaypointPath.from_waypoints(waypoints_from_geodetic(cfg.waypoints_geodetic, cfg.geodetic_origin))
    return None


def validate_config(cfg: GuidanceNodeConfig) -> None:
    build_path(cfg)
    parse_setpoints(cfg.setpoints)
    cfg.filter_config()
    if not cfg.duration > 0:
        raise ValueError(f"duration must be > 0, got {cfg.duration}")
    if not 0 < cfg.sample_period <= cfg.duration:
        raise ValueError(f"sample_period must be in (0, duration], got {cfg.sample_period}")
    n = cfg.duration / cfg.sample_period
    if cfg.window == 0 and n > 200_000:
        raise ValueError(f"duration / sample_period = {n:.0f} points is too many for one message (max 200000)")
    if not (math.isfinite(cfg.window) and cfg.window >= 0):
        raise ValueError(f"window must be >= 0 (0: the whole duration in one message), got {cfg.window}")
    if cfg.window > 0:
        if not (math.isfinite(cfg.window_back) and cfg.window_back >= 0):
            raise ValueError(f"window_back must be >= 0, got {cfg.window_back}")
        if not 0 < cfg.republish_period < cfg.window:
            raise ValueError(f"republish_period must be in (0, window = {cfg.window}), got {cfg.republish_period}")
        if (cfg.window + cfg.window_back) / cfg.sample_period > 20_000:
            raise ValueError("(window + window_back) / sample_period is too many points for one message (max 20000)")
    for name in ("goal_max_distance", "goal_max_future", "goal_quaternion_tolerance"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v}")
