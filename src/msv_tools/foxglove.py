"""``msv-foxglove``: a live view of the running graph in Foxglove (WebSocket server, foxglove-sdk).

What ``foxglove_bridge`` does for C++ users, for this graph (docs/FOXGLOVE.md):

- a WebSocket server on ``host:port`` (default ``127.0.0.1:8765``: loopback only) speaking the Foxglove
  WebSocket protocol (subprotocol ``foxglove.sdk.v1``, the same protocol as ``foxglove.websocket.v1``);
- every topic of the graph advertised as a channel with encoding ``cdr`` and its ``ros2msg`` schema; the raw
  CDR bytes of the ROS messages are forwarded unchanged (raw subscriptions: never deserialized). A ROS
  subscription exists only while a client subscribes to the channel: no client, no cost to the graph;
- client publishing (``clientPublish``) on ``guidance/goal_pose`` (geometry_msgs/msg/PoseStamped) and
  ``guidance/waypoints_in`` (nav_msgs/msg/Path) only, in ``cdr``; a message is checked to deserialize as its
  type before it goes into the graph (the guidance node then checks its content);
- the nodes' parameters (``parameters`` capability), named ``/msv/<node>.<parameter>``, read and set through
  the nodes' own parameter services (a refused set is reported to the client with the node's reason);
- ``sim/hull`` (visualization_msgs/MarkerArray, ``map``): the own hull's footprint and heading from
  ``hull_source`` (default ``sim/ground_truth``), published at ``hull_rate`` while a client subscribes to it
  (or always with ``hull_always``, e.g. to record it).

Run by ``msv-launch SCENARIO --foxglove`` or on its own: ``msv-foxglove --ros-args -r __ns:=/msv``.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import foxglove
import numpy as np
import rclpy
from foxglove.websocket import Capability, ChannelView, Client, ClientChannel, ServerListener
from rcl_interfaces.msg import Parameter as RosParameter
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from msv_model.frames import pose_ned_to_enu, yaw_to_quaternion
from msv_model.registry import make_vessel
from msv_ros import convert, qos, wire
from msv_ros.params import declare_dataclass_parameters
from msv_tools.bag import BagError, message_class, message_definition, normalize_type
from msv_tools.foxglove_core import (
    DEFAULT_EXCLUDE,
    P_BOOL,
    P_BOOL_ARRAY,
    P_BYTE_ARRAY,
    P_DOUBLE,
    P_DOUBLE_ARRAY,
    P_INTEGER,
    P_INTEGER_ARRAY,
    P_STRING,
    P_STRING_ARRAY,
    PublishRefused,
    Subscriptions,
    check_client_channel,
    coerce_for_ros,
    excluded,
    finite_or_str,
    hull_outline,
    resolve,
    split_parameter_name,
)
from msv_tools.record import adapted_qos


@dataclass(frozen=True)
class FoxgloveNodeConfig:
    """ROS parameters of ``msv_foxglove`` (all used at start only).

    Attributes
    ----------
    host : address the WebSocket server listens on (127.0.0.1: this host only).
    port : TCP port of the WebSocket server (0: any free port, logged).
    discovery_period : s (wall) between two looks for new topics.
    hull_source : nav_msgs/Odometry topic the sim/hull marker follows.
    hull_rate : Hz (wall) at most of sim/hull.
    hull_always : publish sim/hull also without a Foxglove client (for recording it).
    vessel : vessel model (cybership2, mariner or a YAML file) whose length and beam draw the hull.
    parameter_timeout : s a parameter service call of a client's request may take.
    exclude : topics whose name contains one of these strings are not advertised.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    discovery_period: float = 1.0
    hull_source: str = "sim/ground_truth"
    hull_rate: float = 10.0
    hull_always: bool = False
    vessel: str = "cybership2"
    parameter_timeout: float = 2.0
    exclude: list[str] = field(default_factory=lambda: list(DEFAULT_EXCLUDE))


def _validate(cfg: FoxgloveNodeConfig) -> None:
    if not 0 <= cfg.port <= 65535:
        raise ValueError(f"port must be in [0, 65535], got {cfg.port}")
    for name in ("discovery_period", "hull_rate", "parameter_timeout"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v}")


def _model_dimensions(vessel: str) -> tuple[float, float]:
    m: Any = make_vessel(vessel)
    p = m.params
    beam = p.general.B if hasattr(p, "general") else p.geometry.beam
    return float(m.L_oa), float(beam)


def hull_markers(stamp: Any, eta: np.ndarray, outline: list[tuple[float, float]], L_oa: float) -> MarkerArray:
    """MarkerArray of the hull (ns ``hull``): id 0 the footprint as a closed LINE_STRIP, id 1 a heading ARROW of
    length L_oa from the CO; pose of the vessel ``eta`` (NED) in ``map`` (ENU)."""
    x, y, yaw = pose_ned_to_enu(np.asarray(eta, dtype=float))
    qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
    out = MarkerArray()
    for mid, kind in ((0, Marker.LINE_STRIP), (1, Marker.ARROW)):
        m = convert.marker("hull", mid, kind, stamp)
        m.pose.position.x, m.pose.position.y = float(x), float(y)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.6, 1.0, 1.0
        if kind == Marker.LINE_STRIP:
            m.scale.x = 0.02 * L_oa
            m.points = convert.body_points_msg(np.asarray(outline, dtype=float))  # body FRD -> the marker's FLU
        else:
            m.scale.x, m.scale.y, m.scale.z = L_oa, 0.06 * L_oa, 0.06 * L_oa
            m.color.r, m.color.g, m.color.b = 1.0, 0.5, 0.0
        out.markers.append(m)
    return out


class _Listener(ServerListener):
    """The SDK calls these from its own thread: everything is handed to the node's executor thread."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self.bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.post(self.bridge._subscribe, channel.id, client.id)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.post(self.bridge._unsubscribe, channel.id, client.id)

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        self.bridge.post(self.bridge._client_advertise, client.id, channel.id, channel.topic, channel.encoding,
                         channel.schema_name)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        self.bridge.post(self.bridge._client_unadvertise, client.id, client_channel_id)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        self.bridge.post(self.bridge._client_message, client.id, client_channel_id, bytes(data))

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        return self.bridge.params.get(param_names)

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        return self.bridge.params.set(parameters)


class ParameterProxy:
    """The nodes' parameters through their services, for the SDK's thread: its own node and executor, used
    under a lock by that thread only (the bridge's executor never waits for a service)."""

    def __init__(self, context: Any, namespace: str, timeout: float, report: Callable[[str], None]) -> None:
        self.node = Node("msv_foxglove_parameters", namespace=namespace, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.namespace = namespace.rstrip("/")
        self.timeout = timeout
        self.report = report
        self._lock = threading.Lock()
        self._clients: dict[tuple[str, str], Any] = {}

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()

    _SERVICES = (("get_parameters", GetParameters), ("list_parameters", ListParameters),
                 ("set_parameters", SetParameters))

    def _client(self, node: str, kind: str, srv: Any) -> Any:
        key = (node, kind)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv, f"{node}/{kind}")
        return self._clients[key]

    def prepare(self) -> None:
        """Create the service clients of every node of the graph ahead of a client's request (called on each
        discovery), so that DDS has matched them by the time a request waits on them: creating one on the
        first request costs that request the endpoints' discovery, seconds on a loaded host. Never blocks:
        skipped while a request holds the lock."""
        if not self._lock.acquire(blocking=False):
            return
        try:
            for node in self._nodes():
                for kind, srv in self._SERVICES:
                    self._client(node, kind, srv)
        finally:
            self._lock.release()

    def _call(self, node: str, kind: str, srv: Any, request: Any) -> Any:
        cli = self._client(node, kind, srv)
        if not cli.wait_for_service(timeout_sec=self.timeout):
            raise TimeoutError(f"{node}/{kind} not available")
        fut = cli.call_async(request)
        self.executor.spin_until_future_complete(fut, timeout_sec=self.timeout)
        if not fut.done() or fut.result() is None:
            raise TimeoutError(f"{node}/{kind}: no answer within {self.timeout} s")
        return fut.result()

    def _nodes(self) -> list[str]:
        out = []
        for name, ns in self.node.get_node_names_and_namespaces():
            ns = ns.rstrip("/")
            if ns == self.namespace and not name.startswith("msv_foxglove") and not name.startswith("_"):
                out.append(f"{ns}/{name}")
        return sorted(set(out))

    def _get(self, node: str, names: list[str]) -> list[tuple[str, ParameterValue]]:
        req = GetParameters.Request()
        req.names = names
        res = self._call(node, "get_parameters", GetParameters, req)
        return list(zip(names, res.values, strict=False))

    def get(self, names: list[str]) -> list[foxglove.Parameter]:
        with self._lock:
            wanted: dict[str, list[str]] = {}
            try:
                if not names:
                    for node in self._nodes():
                        req = ListParameters.Request()
                        wanted[node] = list(self._call(node, "list_parameters", ListParameters, req).result.names)
                else:
                    for n in names:
                        node, p = split_parameter_name(n)
                        wanted.setdefault(node, []).append(p)
            except (ValueError, TimeoutError) as e:
                self.report(f"parameters: {e}")
            out: list[foxglove.Parameter] = []
            for node, ps in wanted.items():
                try:
                    values = self._get(node, ps)
                except TimeoutError as e:
                    self.report(f"parameters: {e}")
                    continue
                out.extend(_to_foxglove(f"{node}.{p}", v) for p, v in values if v.type != 0)
            return out

    def set(self, parameters: list[foxglove.Parameter]) -> list[foxglove.Parameter]:
        with self._lock:
            by_node: dict[str, list[tuple[str, Any]]] = {}
            for prm in parameters:
                try:
                    node, p = split_parameter_name(prm.name)
                except ValueError as e:
                    self.report(str(e))
                    continue
                by_node.setdefault(node, []).append((p, prm.get_value()))
            names: list[str] = []
            for node, items in by_node.items():
                try:
                    current = dict(self._get(node, [p for p, _ in items]))
                    req = SetParameters.Request()
                    for p, value in items:
                        ros_type = current[p].type
                        if ros_type == 0:
                            self.report(f"{node}.{p}: no such parameter")
                            continue
                        rp = RosParameter()
                        rp.name = p
                        rp.value = _ros_value(coerce_for_ros(value, ros_type), ros_type)
                        req.parameters.append(rp)
                        names.append(f"{node}.{p}")
                    res = self._call(node, "set_parameters", SetParameters, req)
                    for rp, r in zip(req.parameters, res.results, strict=False):
                        if not r.successful:
                            self.report(f"{node}.{rp.name} refused: {r.reason}")
                except (ValueError, TimeoutError, KeyError) as e:
                    self.report(f"{node}: {e}")
        return self.get(names) if names else []


def _to_foxglove(name: str, v: ParameterValue) -> foxglove.Parameter:
    t = v.type
    if t == P_BOOL:
        return foxglove.Parameter(name, value=bool(v.bool_value))
    if t == P_INTEGER:
        return foxglove.Parameter(name, value=int(v.integer_value))
    if t == P_DOUBLE:
        x = finite_or_str(float(v.double_value))
        if isinstance(x, str):
            return foxglove.Parameter(name, value=x)
        return foxglove.Parameter(name, value=x, type=foxglove.ParameterType.Float64)
    if t == P_STRING:
        return foxglove.Parameter(name, value=str(v.string_value))
    if t == P_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(v.byte_array_value), type=foxglove.ParameterType.ByteArray)
    if t == P_BOOL_ARRAY:
        return foxglove.Parameter(name, value=[bool(b) for b in v.bool_array_value])
    if t == P_INTEGER_ARRAY:
        return foxglove.Parameter(name, value=[int(i) for i in v.integer_array_value])
    if t == P_DOUBLE_ARRAY:
        vals = [float(d) for d in v.double_array_value]
        if all(math.isfinite(d) for d in vals):
            return foxglove.Parameter(name, value=vals, type=foxglove.ParameterType.Float64Array)  # type: ignore[arg-type]
        return foxglove.Parameter(name, value=[str(d) for d in vals])
    return foxglove.Parameter(name, value=[str(s) for s in v.string_array_value])


def _ros_value(value: Any, t: int) -> ParameterValue:
    pv = ParameterValue()
    pv.type = t
    attr = {P_BOOL: "bool_value", P_INTEGER: "integer_value", P_DOUBLE: "double_value", P_STRING: "string_value",
            P_BYTE_ARRAY: "byte_array_value", P_BOOL_ARRAY: "bool_array_value",
            P_INTEGER_ARRAY: "integer_array_value", P_DOUBLE_ARRAY: "double_array_value",
            P_STRING_ARRAY: "string_array_value"}[t]
    if t == P_BYTE_ARRAY:
        value = [bytes([b]) for b in value]
    setattr(pv, attr, value)
    return pv


class FoxgloveBridge(Node):
    """The bridge node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("msv_foxglove", **kwargs)
        self.cfg = declare_dataclass_parameters(self, FoxgloveNodeConfig(), validate=_validate,
                                                fixed="the WebSocket server starts with it").config
        self.ns = self.get_namespace()
        self._jobs: queue.SimpleQueue[tuple[Callable[..., None], tuple[Any, ...]]] = queue.SimpleQueue()
        self._wake = self.create_guard_condition(self._drain)
        self.ctx = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}  # topic -> channel
        self._topic_of: dict[int, tuple[str, str]] = {}  # channel id -> (topic, type)
        self._ros_subs: dict[int, Any] = {}
        self._subs = Subscriptions()
        self._client_pubs: dict[tuple[int, int], tuple[Any, type, str]] = {}
        self.counts = {"forwarded": 0, "client_messages": 0, "client_refused": 0, "hull": 0}
        L_oa, beam = _model_dimensions(self.cfg.vessel)
        self._outline, self._L = hull_outline(L_oa, beam), L_oa
        self._hull_topic = resolve("sim/hull", self.ns)
        self.pub_hull = self.create_publisher(MarkerArray, "sim/hull", qos.COMMAND)
        self._hull_sub: Any = None
        self._hull_next = 0.0
        self.server = foxglove.start_server(
            name="msv-gnc", host=self.cfg.host, port=self.cfg.port,
            capabilities=[Capability.ClientPublish, Capability.Parameters], supported_encodings=["cdr"],
            server_listener=_Listener(self), context=self.ctx)
        self.port = self.server.port
        self.params = ParameterProxy(self.context, self.ns, self.cfg.parameter_timeout, self._status)
        if self.cfg.host not in ("127.0.0.1", "localhost", "::1"):
            self.get_logger().warning(f"listening on {self.cfg.host}: reachable from other hosts")
        self.create_timer(self.cfg.discovery_period, self._discover)
        self._discover()
        if self.cfg.hull_always:
            self._hull_wanted(True)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{self.cfg.host}:{self.port} "
                               f"(open Foxglove, 'Open connection', Foxglove WebSocket, this URL)")

    # ------------------------------------------------------------------ thread hand-over
    def post(self, fn: Callable[..., None], *args: Any) -> None:
        """Run ``fn(*args)`` on the executor's thread (called from the SDK's thread)."""
        self._jobs.put((fn, args))
        self._wake.trigger()

    def _drain(self) -> None:
        while True:
            try:
                fn, args = self._jobs.get_nowait()
            except queue.Empty:
                return
            try:
                fn(*args)
            except Exception as e:  # noqa: BLE001 - a client's request must never stop the bridge
                self.get_logger().error(f"{fn.__name__}{args[:3]}: {type(e).__name__}: {e}")

    def _status(self, text: str) -> None:
        self.get_logger().warning(text)
        self.server.publish_status(text, foxglove.StatusLevel.Warning)

    # ------------------------------------------------------------------ channels
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._channels or not types or excluded(topic, self.cfg.exclude):
                continue
            type_name = normalize_type(types[0])
            try:
                schema = message_definition(type_name)
            except BagError as e:
                self.get_logger().warning(f"not advertising {topic}: {e}")
                self._channels[topic] = None  # type: ignore[assignment]
                continue
            ch = foxglove.Channel(topic, schema=foxglove.Schema(name=type_name, encoding="ros2msg",
                                                               data=schema.encode()),
                                  message_encoding="cdr", context=self.ctx)
            self._channels[topic] = ch
            self._topic_of[ch.id()] = (topic, type_name)
        self.params.prepare()

    def _subscribe(self, channel_id: int, client_id: int) -> None:
        if not self._subs.subscribe(channel_id, client_id) or channel_id not in self._topic_of:
            return
        topic, type_name = self._topic_of[channel_id]
        ch = self._channels[topic]
        profiles = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        log = ch.log

        def forward(data: bytes) -> None:
            log(data, log_time=time.time_ns())
            self.counts["forwarded"] += 1

        self._ros_subs[channel_id] = self.create_subscription(message_class(type_name), topic, forward,
                                                              adapted_qos(profiles, depth=10), raw=True)
        if topic == self._hull_topic:
            self._hull_wanted(True)
        self.get_logger().info(f"client {client_id} subscribed {topic}")

    def _unsubscribe(self, channel_id: int, client_id: int) -> None:
        if not self._subs.unsubscribe(channel_id, client_id):
            return
        sub = self._ros_subs.pop(channel_id, None)
        if sub is not None:
            self.destroy_subscription(sub)
        topic = self._topic_of.get(channel_id, ("", ""))[0]
        if topic == self._hull_topic and not self.cfg.hull_always:
            self._hull_wanted(False)
        self.get_logger().info(f"client {client_id} unsubscribed {topic}")

    @property
    def ros_subscriptions(self) -> int:
        """ROS subscriptions the bridge holds for clients (0 without a client)."""
        return len(self._ros_subs) + (self._hull_sub is not None)

    # ------------------------------------------------------------------ client publishing
    def _client_advertise(self, client_id: int, channel_id: int, topic: str, encoding: str, schema: str) -> None:
        try:
            name, type_name = check_client_channel(topic, encoding, schema, self.ns)
        except PublishRefused as e:
            self.counts["client_refused"] += 1
            self._status(f"client channel {topic}: {e}")
            return
        cls = message_class(type_name)
        self._client_pubs[(client_id, channel_id)] = (self.create_publisher(cls, name, qos.COMMAND), cls, name)
        self.get_logger().info(f"client {client_id} publishes on {name} [{type_name}]")

    def _client_unadvertise(self, client_id: int, channel_id: int) -> None:
        entry = self._client_pubs.pop((client_id, channel_id), None)
        if entry is not None:
            self.destroy_publisher(entry[0])

    def _client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        entry = self._client_pubs.get((client_id, channel_id))
        if entry is None:
            self.counts["client_refused"] += 1
            self._status(f"client {client_id}: message on channel {channel_id}, which is not (or not allowed to "
                         "be) advertised; dropped")
            return
        pub, cls, name = entry
        try:
            deserialize_message(data, cls)
        except Exception as e:  # noqa: BLE001 - any malformed CDR
            self.counts["client_refused"] += 1
            self._status(f"{name}: message does not deserialize as {cls.__name__} ({type(e).__name__}); dropped")
            return
        pub.publish(data)
        self.counts["client_messages"] += 1

    # ------------------------------------------------------------------ hull
    def _hull_wanted(self, on: bool) -> None:
        if on and self._hull_sub is None:
            self._hull_sub = self.create_subscription(message_class("nav_msgs/msg/Odometry"), self.cfg.hull_source,
                                                      self._on_pose, qos.COMMAND, raw=True)
        elif not on and self._hull_sub is not None:
            self.destroy_subscription(self._hull_sub)
            self._hull_sub = None

    def _on_pose(self, data: bytes) -> None:
        now = time.monotonic()
        if now < self._hull_next:
            return
        self._hull_next = now + 1.0 / self.cfg.hull_rate
        try:
            t, eta, _, _ = wire.decode_odometry(data)
        except convert.MessageError as e:
            self.get_logger().warning(f"{self.cfg.hull_source}: {e}", throttle_duration_sec=5.0)
            return
        self.pub_hull.publish(hull_markers(convert.to_stamp(t), eta, self._outline, self._L))
        self.counts["hull"] += 1

    def destroy_node(self) -> None:
        self.server.stop()
        self.params.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        node = FoxgloveBridge()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
