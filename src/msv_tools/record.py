"""``msv-record``: record topics of the ROS graph to a bag (in place of ``ros2 bag record``).

The bag is what ``ros2 bag record -s mcap`` (Jazzy) writes: a directory ``<name>/`` with ``<name>_0.mcap``
and ``metadata.yaml`` (``-o x.mcap`` writes the single MCAP file). Each channel carries the publishers'
offered QoS profiles, one per publisher as discovered when the topic's first message arrived, in rosbag2's
text form, and the type's RIHS01 hash (``topic_type_hash``) as the publishers announce it; see
:mod:`msv_tools.bag`.

Raw subscriptions (``raw=True``): messages are never deserialized, their CDR bytes go straight into the
bag, so the recorder costs the graph little. ``log_time`` is the receive time (DDS reception timestamp,
wall clock ns), ``publish_time`` the header stamp (sim time) for types that start with a Header or a
Time, else the receive time.

Topics: the ones given on the command line (``name`` or ``name:pkg/msg/Type``), with ``--known`` every
topic of :mod:`msv_tools.topics` in ``--namespace`` (subscribed at start, so nothing published before
discovery is lost; ``/parameter_events`` among them, so runtime parameter changes are in the bag), and with
``--all`` (the default without topics) every topic discovered on the domain but ``/rosout``, polled every
``--discover-period`` seconds, subscribed with the advertised type and a QoS compatible with its publishers
(TRANSIENT_LOCAL if they all are, BEST_EFFORT if any is).

The run's parameters: ``--run-params FILE`` (every node's resolved parameters, a params file) and
``--scenario-file FILE`` are written at start as metadata records (see :meth:`BagWriter.add_run_parameters`).

The bag is finished (summary, index, ``metadata.yaml``) on Ctrl-C, SIGTERM and normal exit. Chunks are
closed and written every ``--flush-period`` seconds of wall time (1 s) or when they reach ``--chunk-size``,
so a SIGKILL loses at most the messages of the last ``--flush-period`` (plus up to 50 ms of the loop):
``msv-bag recover`` rewrites such a bag with its summary. On exit it prints the per-topic message counts.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from msv_ros import qos as msv_qos
from msv_tools.bag import (
    BagError,
    BagWriter,
    has_leading_stamp,
    header_stamp_ns,
    message_class,
    normalize_type,
    type_hash,
)
from msv_tools.topics import known_topics

DEFAULT_EXCLUDE = r"^/rosout$"


def utc_stamp() -> str:
    """UTC time for file names, e.g. 20261214T181500Z."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def default_bag_path(bag_dir: str | Path, name: str) -> Path:
    """``<bag_dir>/<name>-<UTC time>``: a bag directory as ``ros2 bag record`` makes one (``metadata.yaml`` and
    ``<name>-<UTC time>_0.mcap`` inside); a numeric suffix if it exists already."""
    base = Path(bag_dir) / f"{name}-{utc_stamp()}"
    path = base
    k = 1
    while path.exists():
        path = Path(f"{base}-{k}")
        k += 1
    return path


def adapted_qos(publisher_profiles: list[QoSProfile], depth: int = msv_qos.RECORDER_DEPTH) -> QoSProfile:
    """A subscription QoS compatible with every given publisher, with a deep KEEP_LAST history."""
    durability = DurabilityPolicy.VOLATILE
    reliability = ReliabilityPolicy.RELIABLE
    if publisher_profiles:
        if all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
        if any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in publisher_profiles):
            reliability = ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


def offered_profiles(infos: list[Any], spec: QoSProfile | None = None) -> list[QoSProfile]:
    """The publishers' offered profiles as discovered (one per publisher, as ``ros2 bag record`` stores them),
    with history and depth filled from ``spec`` (the project's topic table) where discovery reports them
    UNKNOWN and the discovered reliability and durability are the table's: DDS discovery does not carry
    history and depth (a local policy of the writer), and the project's publishers take their profile from
    the table."""
    out = []
    for info in infos:
        p = info.qos_profile
        if (spec is not None and p.history == HistoryPolicy.UNKNOWN and p.reliability == spec.reliability
                and p.durability == spec.durability):
            p.history, p.depth = spec.history, spec.depth
        out.append(p)
    return out


def announced_type_hash(infos: list[Any], type_name: str) -> str:
    """The RIHS01 type hash the publishers announce (as rosbag2's recorder: one hash if all agree, '' if they
    conflict); the installed type's when no publisher announces one."""
    hashes = {str(i.topic_type_hash) for i in infos if str(i.topic_type_hash).startswith("RIHS01_")}
    if len(hashes) > 1:
        return ""
    return hashes.pop() if hashes else type_hash(type_name)


class Recorder(Node):
    """Subscribes raw to topics and writes every message to a :class:`BagWriter`."""

    def __init__(
        self,
        writer: BagWriter,
        topics: dict[str, str | None],
        known: dict[str, tuple[str, QoSProfile]] | None = None,
        specs: dict[str, QoSProfile] | None = None,
        discover: bool = True,
        discover_period: float = 0.5,
        flush_period: float = 1.0,
        exclude: str = DEFAULT_EXCLUDE,
        node_name: str = "recorder",
        status_file: str | Path | None = None,
    ):
        super().__init__(node_name)
        self.writer = writer
        self._exclude = re.compile(exclude) if exclude else None
        self._subs: dict[str, Subscription | None] = {}
        self._pending: dict[str, None] = {}  # explicit topics whose type is not known yet
        self._version = 0  # bumped when subscriptions change
        self._specs = dict(specs or {})  # topic -> the publishers' profile by the project's topic table
        for name, (type_name, profile) in (known or {}).items():
            self._subscribe(name, type_name, profile)
        for name, explicit_type in topics.items():
            if explicit_type:
                self._subscribe(name, explicit_type, msv_qos.RECORDER)
            else:
                self._pending[name] = None
        self._discover_all = discover
        self._discover_period = discover_period if (discover or self._pending) else None
        self._flush_period = flush_period
        self._status_file = Path(status_file) if status_file else None
        if self._discover_period is not None:
            self._discover()

    def spin(self) -> None:
        """Record until the context is shut down (SIGINT/SIGTERM via rclpy's handlers).

        A lean loop instead of an rclpy executor, which costs ~100 us per message in Python: one wait set
        over the raw subscriptions, reused while they do not change, and every ready subscription drained
        completely per wake-up (the lockstep graph publishes in bursts). Flushing and topic discovery run
        from the same loop on the wall clock.
        """
        ctx = self.context
        next_flush = time.monotonic() + self._flush_period
        next_discover = time.monotonic() + (self._discover_period or 0.0)
        next_status = time.monotonic()
        version = -1
        stack = contextlib.ExitStack()
        wait_set = None
        entries: list[tuple[Any, Any, Any]] = []
        try:
            while ctx.ok():
                if version != self._version:  # (re)build the wait set after new subscriptions
                    stack.close()
                    stack = contextlib.ExitStack()
                    entries = [(sub.handle, sub.msg_type, sub.callback) for sub in self._subs.values()
                               if sub is not None]
                    for h, _, _ in entries:
                        stack.enter_context(h)
                    assert ctx.handle is not None
                    stack.enter_context(ctx.handle)
                    wait_set = _rclpy.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle) if entries else None
                    version = self._version
                ready: set[int] = set()
                if entries:
                    assert wait_set is not None
                    wait_set.clear_entities()
                    for h, _, _ in entries:
                        wait_set.add_subscription(h)
                    wait_set.wait(50_000_000)  # 50 ms: also the latency of noticing a shutdown
                    if not ctx.ok():
                        break
                    ready = set(wait_set.get_ready_entities("subscription"))
                else:
                    time.sleep(0.05)
                if ready:
                    for h, cls, cb in entries:
                        if h.pointer in ready:
                            while (taken := h.take_message(cls, True)) is not None:
                                cb(taken[0], taken[1])
                now = time.monotonic()
                if now >= next_flush:
                    self.writer.flush()
                    next_flush = now + self._flush_period
                if self._status_file is not None and now >= next_status:
                    self.write_status()
                    next_status = now + 0.2
                if self._discover_period is not None and now >= next_discover:
                    self._discover()
                    next_discover = now + self._discover_period
        finally:
            stack.close()

    @property
    def subscribed(self) -> list[str]:
        return sorted(self._subs)

    def _subscribe(self, topic: str, type_name: str, profile: QoSProfile) -> None:
        if topic in self._subs:
            return
        try:
            cls = message_class(type_name)
        except BagError as e:
            self.get_logger().warning(f"not recording {topic}: {e}")
            self._subs[topic] = None  # do not retry
            return
        stamped = has_leading_stamp(cls)
        self._subs[topic] = self.create_subscription(
            cls, topic, self._make_callback(topic, type_name, stamped),  # type: ignore[arg-type]
            profile, raw=True,
        )
        self._version += 1
        self.get_logger().debug(f"subscribed to {topic} [{type_name}]")

    def register_topic(self, topic: str, type_name: str) -> None:
        """Create the topic's channel with the offered profiles and type hash of its publishers as discovered
        now (the first message has arrived, so its publisher is known)."""
        infos = self.get_publishers_info_by_topic(topic)
        spec = self._specs.get(topic)
        profiles = offered_profiles(infos, spec)
        if not profiles and spec is not None:  # not discovered (yet): the table's profile
            profiles = [spec]
        self.writer.add_topic(topic, type_name, profiles, announced_type_hash(infos, type_name))

    def _make_callback(self, topic: str, type_name: str, stamped: bool) -> Callable[[bytes, dict], None]:
        write = self.writer.write_raw
        registered = False

        def on_message(data: bytes, info: dict) -> None:
            nonlocal registered
            if not registered:  # channels are created on the first message: no empty topics in the bag
                self.register_topic(topic, type_name)
                registered = True
            received = info.get("received_timestamp", 0) or time.time_ns()
            write(topic, data, received, header_stamp_ns(data) if stamped else None)

        return on_message

    def matched_publishers(self) -> dict[str, int]:
        """Topic -> number of publishers this recorder's subscription has matched."""
        return {t: s.get_publisher_count() for t, s in self._subs.items() if s is not None}

    def write_status(self) -> None:
        """Write :meth:`matched_publishers` as JSON to the status file (atomically; read by msv-launch to
        know that the recorder hears every publisher before the simulation starts)."""
        assert self._status_file is not None
        tmp = self._status_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.matched_publishers()))
        os.replace(tmp, self._status_file)

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or not types:
                continue
            if not self._discover_all and name not in self._pending:
                continue
            if self._exclude is not None and self._exclude.search(name) and name not in self._pending:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"{name} has several types {types}; recording {types[0]}")
            profiles = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
            self._subscribe(name, normalize_type(types[0]), adapted_qos(profiles))
            self._pending.pop(name, None)


def parse_topics(items: list[str]) -> dict[str, str | None]:
    """``["/a", "/b:std_msgs/msg/String"]`` -> ``{"/a": None, "/b": "std_msgs/msg/String"}``."""
    out: dict[str, str | None] = {}
    for item in items:
        name, _, type_name = item.partition(":")
        out[name] = normalize_type(type_name) if type_name else None
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="msv-record", description=__doc__.split("\n\n")[0])
    p.add_argument("topics", nargs="*", help="topics to record, NAME or NAME:pkg/msg/Type")
    p.add_argument("-o", "--output", help="bag directory (rosbag2 layout; default <bag-dir>/<name>-<UTC>), or a "
                                          "path ending in .mcap for a single MCAP file without metadata.yaml")
    p.add_argument("--bag-dir", default="bags")
    p.add_argument("--name", default="record", help="file name prefix")
    p.add_argument("-a", "--all", action="store_true", help="record every discovered topic (default without topics)")
    p.add_argument("--known", action="store_true", help="subscribe to the known topics of --namespace at start")
    p.add_argument("--namespace", default="/msv")
    p.add_argument("--exclude", default=DEFAULT_EXCLUDE, help="regex of discovered topics not to record")
    p.add_argument("--discover-period", type=float, default=0.5, help="s between topic discoveries")
    p.add_argument("--flush-period", type=float, default=1.0, help="s of wall time between chunk flushes")
    p.add_argument("--chunk-size", type=int, default=256 * 1024)
    p.add_argument("--ready-file", help="touch this file once subscribed (used by msv-launch)")
    p.add_argument("--status-file", help="keep the matched publisher count per topic here (JSON, msv-launch)")
    p.add_argument("--metadata", action="append", default=[], metavar="KEY=VALUE",
                   help="stored in the bag's 'msv_record' metadata record")
    p.add_argument("--run-params", metavar="FILE",
                   help="params file (YAML, 'node: {ros__parameters: ...}') of every node's resolved parameters: "
                        "written at start as one metadata record per node ('msv_params:<node>')")
    p.add_argument("--scenario-file", metavar="FILE",
                   help="scenario file whose text is stored at start (metadata record 'msv_scenario')")
    p.add_argument("--scenario-name", default="", help="scenario name stored with --scenario-file")
    return p


def load_run_params(path: str | Path) -> dict[str, dict[str, Any]]:
    """``{node: {param: value}}`` from a params file (``node: {ros__parameters: {...}}``)."""
    import yaml

    doc = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not a params file (a mapping node -> ros__parameters)")
    out = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get("ros__parameters", {}), dict):
            raise ValueError(f"{path}: {node}: expected 'ros__parameters:' mapping")
        out[str(node)] = dict(body.get("ros__parameters") or {})
    return out


def write_run_metadata(writer: BagWriter, run_params: str | Path | None, scenario_file: str | Path | None,
                       scenario_name: str = "") -> None:
    """The run's parameters, scenario text and project version, written into the bag at start."""
    if run_params:
        writer.add_run_parameters(load_run_params(run_params))
    writer.add_run_info(scenario_name, scenario_file)


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    from rclpy.utilities import remove_ros_args

    opts = build_parser().parse_args(remove_ros_args(["msv-record", *argv])[1:])
    topics = parse_topics(opts.topics)
    discover = opts.all or not (topics or opts.known)
    path = Path(opts.output) if opts.output else default_bag_path(opts.bag_dir, opts.name)
    try:
        writer = BagWriter(path, chunk_size=opts.chunk_size)
    except (BagError, OSError) as e:
        print(f"msv-record: {e}", file=sys.stderr)
        return 2
    meta = dict(kv.partition("=")[::2] for kv in opts.metadata)
    try:
        write_run_metadata(writer, opts.run_params, opts.scenario_file,
                           opts.scenario_name or meta.get("scenario", ""))
    except (OSError, ValueError) as e:
        writer.finish()
        print(f"msv-record: {e}", file=sys.stderr)
        return 2
    started = time.time()
    rclpy.init(args=["msv-record", *argv])
    node = None
    try:
        known = None
        table = known_topics(opts.namespace)
        if opts.known:
            known = {name: (spec.type, adapted_qos([spec.qos.profile])) for name, spec in table.items()}
        node = Recorder(writer, topics, known=known, specs={n: t.qos.profile for n, t in table.items()},
                        discover=discover, discover_period=opts.discover_period,
                        flush_period=opts.flush_period, exclude=opts.exclude, status_file=opts.status_file)
        node.get_logger().info(f"recording to {path}")
        if opts.ready_file:
            Path(opts.ready_file).write_text(str(path))
        node.spin()
    except KeyboardInterrupt:
        pass
    finally:
        wall = time.time() - started
        try:
            writer.add_metadata("msv_record", {**meta, "wall_time_s": f"{wall:.3f}",
                                               **{f"count:{k}": str(v) for k, v in writer.counts.items()}})
        finally:
            writer.finish()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    total = sum(writer.counts.values())
    lines = [f"msv-record: {total} messages on {sum(1 for c in writer.counts.values() if c)} topics "
             f"in {wall:.1f} s -> {path}"]
    lines += [f"  {n:<45} {c:>8}" for n, c in sorted(writer.counts.items()) if c]
    print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
