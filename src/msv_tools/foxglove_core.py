"""Bookkeeping of the Foxglove bridge (``msv-foxglove``), free of rclpy: which topics become channels, which
clients want what, which topics a client may publish on, and how ROS parameters travel as Foxglove parameters.

The bridge (:mod:`msv_tools.foxglove`) advertises every topic of the graph as a channel with encoding ``cdr``
and its ``ros2msg`` schema (the complete message definition, as rosbag2 writes it into MCAP), and forwards the
raw CDR bytes of the ROS messages: it never deserializes them. A ROS subscription exists only while at least
one client subscribes to the channel (:class:`Subscriptions`), so the bridge costs the graph nothing while no
client is connected.

Parameters are named ``<fully qualified node>.<parameter>`` (``/msv/msv_guidance.setpoints``), as
``foxglove_bridge`` names them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: topics a client may publish on (relative to the bridge's namespace) and their type
CLIENT_TOPICS: dict[str, str] = {
    "guidance/goal_pose": "geometry_msgs/msg/PoseStamped",
    "guidance/waypoints_in": "nav_msgs/msg/Path",
}

#: topics not advertised: the launcher's start gate and the nodes' match reports concern the launcher only
DEFAULT_EXCLUDE: tuple[str, ...] = ("/launcher/", "/matched")


def resolve(topic: str, namespace: str) -> str:
    """Absolute topic name of ``topic`` (relative names are in ``namespace``)."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}" if ns else f"/{topic}"


class PublishRefused(ValueError):
    """A client channel that may not publish into the graph; the message is the reason."""


def check_client_channel(topic: str, encoding: str, schema_name: str, namespace: str,
                         allowed: Mapping[str, str] = CLIENT_TOPICS) -> tuple[str, str]:
    """(absolute topic, type) a client channel may publish, else :class:`PublishRefused` with the reason.

    A client may publish only on the topics of ``allowed`` (relative to ``namespace``, or given absolute), in
    encoding ``cdr`` and with the topic's type (``pkg/msg/Type``; ``pkg/Type`` is accepted too).
    """
    absolute = {resolve(t, namespace): ty for t, ty in allowed.items()}
    name = resolve(topic, namespace)
    if name not in absolute:
        raise PublishRefused(f"publishing on {name} is not allowed (allowed: {', '.join(sorted(absolute))})")
    want = absolute[name]
    if encoding != "cdr":
        raise PublishRefused(f"{name}: encoding '{encoding}' is not supported (only cdr)")
    given = schema_name if "/msg/" in schema_name else schema_name.replace("/", "/msg/", 1)
    if given != want:
        raise PublishRefused(f"{name}: schema '{schema_name}' is not {want}")
    return name, want


def excluded(topic: str, patterns: Iterable[str] = DEFAULT_EXCLUDE) -> bool:
    """Whether a topic stays off the bridge (its name contains one of ``patterns``)."""
    return any(p in topic for p in patterns)


@dataclass
class Subscriptions:
    """Which clients subscribe to which channel: the bridge holds a ROS subscription for a channel exactly while
    :meth:`wanted` is true for it."""

    _clients: dict[int, set[int]] = field(default_factory=dict)  # channel id -> client ids

    def subscribe(self, channel: int, client: int) -> bool:
        """Record a subscription; True if it is the channel's first (the ROS subscription must be created)."""
        s = self._clients.setdefault(channel, set())
        first = not s
        s.add(client)
        return first

    def unsubscribe(self, channel: int, client: int) -> bool:
        """Forget a subscription; True if it was the channel's last (the ROS subscription must go)."""
        s = self._clients.get(channel)
        if not s or client not in s:
            return False
        s.discard(client)
        if not s:
            del self._clients[channel]
            return True
        return False

    def wanted(self, channel: int) -> bool:
        return bool(self._clients.get(channel))

    @property
    def channels(self) -> list[int]:
        return sorted(self._clients)


def split_parameter_name(name: str) -> tuple[str, str]:
    """``/msv/msv_guidance.setpoints`` -> (``/msv/msv_guidance``, ``setpoints``); ValueError if malformed.

    The node is everything before the first dot after the last slash (parameter names may hold dots:
    ``mpc.N`` of ``/msv/msv_mpc.mpc.N``)."""
    slash = name.rfind("/")
    dot = name.find(".", slash + 1)
    if slash < 0 or dot < 0 or dot == len(name) - 1:
        raise ValueError(f"parameter name '{name}' is not '/<namespace>/<node>.<parameter>'")
    return name[:dot], name[dot + 1 :]


# rcl_interfaces/msg/ParameterType values
P_NOT_SET, P_BOOL, P_INTEGER, P_DOUBLE, P_STRING, P_BYTE_ARRAY = 0, 1, 2, 3, 4, 5
P_BOOL_ARRAY, P_INTEGER_ARRAY, P_DOUBLE_ARRAY, P_STRING_ARRAY = 6, 7, 8, 9


def coerce_for_ros(value: Any, ros_type: int) -> Any:
    """A value from a client, converted to the declared ROS type of the parameter (JSON does not tell 3 from
    3.0); ValueError if it cannot be."""
    try:
        if ros_type == P_BOOL and isinstance(value, bool):
            return value
        if ros_type == P_INTEGER and not isinstance(value, bool) and float(value) == int(value):
            return int(value)
        if ros_type == P_DOUBLE and not isinstance(value, bool | str):
            return float(value)
        if ros_type == P_STRING and isinstance(value, str):
            return value
        if ros_type == P_BOOL_ARRAY and all(isinstance(v, bool) for v in value):
            return [bool(v) for v in value]
        if ros_type == P_INTEGER_ARRAY and all(not isinstance(v, bool) and float(v) == int(v) for v in value):
            return [int(v) for v in value]
        if ros_type == P_DOUBLE_ARRAY and all(not isinstance(v, bool | str) for v in value):
            out = [float(v) for v in value]
            return out
        if ros_type == P_STRING_ARRAY and all(isinstance(v, str) for v in value):
            return [str(v) for v in value]
        if ros_type == P_BYTE_ARRAY and isinstance(value, bytes | bytearray):
            return bytes(value)
    except (TypeError, ValueError, OverflowError):
        pass
    raise ValueError(f"value {value!r} does not fit the parameter's type ({_TYPE_NAMES.get(ros_type, ros_type)})")


_TYPE_NAMES = {P_NOT_SET: "not set", P_BOOL: "bool", P_INTEGER: "integer", P_DOUBLE: "double", P_STRING: "string",
               P_BYTE_ARRAY: "byte array", P_BOOL_ARRAY: "bool array", P_INTEGER_ARRAY: "integer array",
               P_DOUBLE_ARRAY: "double array", P_STRING_ARRAY: "string array"}


def finite_or_str(value: Any) -> Any:
    """JSON has no NaN/inf: such doubles travel as their text."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, list):
        return [finite_or_str(v) for v in value]
    return value


def hull_outline(L_oa: float, beam: float) -> list[tuple[float, float]]:
    """Footprint of the own hull in body FRD [m] about the CO: a pointed-bow pentagon of ``L_oa`` x ``beam``
    (bow, starboard shoulder 0.19 L_oa aft of the bow, starboard stern, port stern, port shoulder; the shape of
    the Mariner's footprint in msv_model/data/mariner.yaml), closed (first vertex repeated)."""
    if not (L_oa > 0 and beam > 0):
        raise ValueError(f"hull: need L_oa > 0 and beam > 0, got {L_oa}, {beam}")
    h, b = L_oa / 2.0, beam / 2.0
    s = h - 0.19 * L_oa
    pts = [(h, 0.0), (s, b), (-h, b), (-h, -b), (s, -b)]
    return [*pts, pts[0]]
