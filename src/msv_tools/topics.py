"""The topics of the graph with their types and QoS (docs/INTERFACES.md, "Topics").

The recorder subscribes to these from its start (so that nothing published before discovery is lost),
the docs list them, and integration tests check that they are present. Names are relative to the graph's
namespace (``/msv``) unless they start with ``/``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from rclpy.qos import QoSProfile, qos_profile_parameter_events

from msv_ros import qos


class QosKind(enum.Enum):
    """Which profile of :mod:`msv_ros.qos` a topic uses."""

    SENSOR = "sensor"
    COMMAND = "command"
    LATCHED = "latched"
    CLOCK = "clock"
    PARAMETER_EVENTS = "parameter_events"

    @property
    def profile(self) -> QoSProfile:
        """The profile the topic's publishers offer (and the recorder records where discovery leaves history
        and depth unknown)."""
        return {"sensor": qos.SENSOR, "command": qos.COMMAND, "latched": qos.LATCHED, "clock": qos.CLOCK,
                "parameter_events": qos_profile_parameter_events}[self.value]


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type: str
    qos: QosKind
    description: str

    def resolved(self, namespace: str = "/msv") -> str:
        """Absolute topic name in ``namespace``."""
        if self.name.startswith("/"):
            return self.name
        return f"{namespace.rstrip('/')}/{self.name}"


_S, _C, _L, _K = QosKind.SENSOR, QosKind.COMMAND, QosKind.LATCHED, QosKind.CLOCK

TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("/clock", "rosgraph_msgs/msg/Clock", _K, "simulated time, one message per simulator step"),
    TopicSpec("sim/pose_measurement", "geometry_msgs/msg/PoseWithCovarianceStamped", _S,
              "noisy pose y (9.4d), covariance = true R"),
    TopicSpec("sim/wind_measurement", "geometry_msgs/msg/Vector3Stamped", _S,
              "measured apparent wind velocity (5.59) in base_link"),
    TopicSpec("sim/ground_truth", "nav_msgs/msg/Odometry", _C, "true state (evaluation only)"),
    TopicSpec("sim/disturbance", "geometry_msgs/msg/WrenchStamped", _C, "true lumped disturbance in map"),
    TopicSpec("sim/wind_force", "geometry_msgs/msg/WrenchStamped", _C, "true wind force (5.56) in base_link"),
    TopicSpec("sim/wind_true", "geometry_msgs/msg/Vector3Stamped", _C, "true wind velocity (5.58) in map"),
    TopicSpec("sim/actuators_applied", "sensor_msgs/msg/JointState", _C, "u after saturation and rate limits"),
    TopicSpec("estimator/odometry", "nav_msgs/msg/Odometry", _C, "estimated state with covariance"),
    TopicSpec("estimator/disturbance", "geometry_msgs/msg/WrenchStamped", _C, "estimated disturbance (map)"),
    TopicSpec("estimator/wind", "geometry_msgs/msg/Vector3Stamped", _C, "estimated true wind velocity (map)"),
    TopicSpec("estimator/updates", "diagnostic_msgs/msg/DiagnosticArray", _C,
              "per measurement update: NIS, dof, gate, innovation, adaptive R std"),
    TopicSpec("guidance/reference", "trajectory_msgs/msg/MultiDOFJointTrajectory", _L, "eta*, eta_dot*, eta_ddot*"),
    TopicSpec("guidance/path", "nav_msgs/msg/Path", _L, "waypoints"),
    TopicSpec("controller/tau", "geometry_msgs/msg/WrenchStamped", _C, "commanded tau*_c (base_link)"),
    TopicSpec("controller/tau_feedback", "geometry_msgs/msg/WrenchStamped", _C, "tau_fb before feed-forward"),
    TopicSpec("controller/prediction", "nav_msgs/msg/Path", _C, "MPC predicted trajectory"),
    TopicSpec("controller/culling", "visualization_msgs/msg/MarkerArray", _C,
              "MPC culling per solve: obstacle / own faces kept or culled by rule, p(theta_k), radar range"),
    TopicSpec("allocation/actuators", "sensor_msgs/msg/JointState", _C, "actuator commands u*"),
    TopicSpec("allocation/tau_realized", "geometry_msgs/msg/WrenchStamped", _C, "g(x_hat, u*)"),
    TopicSpec("ais/obstacles", "visualization_msgs/msg/MarkerArray", _C, "AIS targets: footprints, velocities"),
    TopicSpec("launcher/start", "std_msgs/msg/Empty", _L, "start signal of msv-launch (sim: wait_for_start)"),
    TopicSpec("launcher/matched", "diagnostic_msgs/msg/DiagnosticStatus", _L,
              "per node: publishers matched by each subscription (msv-launch's start gate), one publisher per node"),
    TopicSpec("/parameter_events", "rcl_interfaces/msg/ParameterEvent", QosKind.PARAMETER_EVENTS,
              "parameter changes of every node (rclpy's parameter events: runtime `ros2 param set` in the bag)"),
)

# Nodes publishing <node>/diagnostics (diagnostic_msgs/DiagnosticArray, COMMAND QoS).
_NODES = ("sim", "estimator", "controller", "mpc", "allocation", "guidance", "ais_bridge")
DIAGNOSTIC_NODES = _NODES + tuple(f"msv_{n}" for n in _NODES)

DIAGNOSTICS: tuple[TopicSpec, ...] = tuple(
    TopicSpec(f"{n}/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", _C, f"diagnostics of {n}")
    for n in DIAGNOSTIC_NODES
)

ALL_TOPICS: tuple[TopicSpec, ...] = TOPICS + DIAGNOSTICS


def known_topics(namespace: str = "/msv") -> dict[str, TopicSpec]:
    """Absolute name -> spec of every known topic in ``namespace``."""
    return {t.resolved(namespace): t for t in ALL_TOPICS}


def markdown_table() -> str:
    """The topic table of docs/TOOLS.md."""
    rows = ["| topic | type | QoS | content |", "|---|---|---|---|"]
    for t in TOPICS:
        rows.append(f"| `{t.resolved()}` | `{t.type}` | {t.qos.value} | {t.description} |")
    rows.append("| `/msv/<node>/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | command | "
                f"per node ({', '.join(_NODES)}) |")
    return "\n".join(rows)


__all__ = ["ALL_TOPICS", "DIAGNOSTICS", "TOPICS", "QosKind", "TopicSpec", "known_topics", "markdown_table"]
