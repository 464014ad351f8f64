"""MCAP bags with the ROS 2 profile: writing (raw CDR or messages) and reading into numpy.

Files follow what rosbag2's MCAP storage writes, so that Foxglove, ``ros2 bag play|info`` and the
``rosbags`` library read them unchanged:

- header profile ``ros2``; one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``,
  holding the complete message definition: the type's ``.msg`` text followed by every dependency, each
  preceded by a line of 80 ``=`` and ``MSG: pkg/Type`` (rosbag2 ``LocalMessageDefinitionSource``, see
  rosbag2 ``docs/message_definition_encoding.md``);
- channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (YAML list, rosbag2 form);
- messages with ``log_time`` = receive time (ns since the epoch, wall clock, as ``ros2 bag record``) and
  ``publish_time`` = the header stamp (sim time) where the message has one.

Crash safety: messages are grouped in ZSTD chunks; each finished chunk is written and flushed to the file
at once, and :meth:`BagWriter.flush` closes the current chunk early (the recorder calls it every second of
wall time). A process killed with SIGKILL therefore leaves a file without summary section that
:func:`read_bag` reads up to its last complete chunk (``Bag.truncated`` is then True). ``finish()`` (on
normal exit, Ctrl-C, SIGTERM) writes the summary and index.
"""

from __future__ import annotations

import importlib
import os
import re
import struct
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import McapReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

DEFAULT_CHUNK_SIZE = 256 * 1024
_DELIMITER = "=" * 80 + "\n"
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)
# a field line: optional whitespace, the type (pkg/Type, Type or primitive), optional array bounds, whitespace
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")


class BagError(RuntimeError):
    """A bag that cannot be written or read (unknown type, missing definition, not an MCAP file)."""


# ----------------------------------------------------------------------------------------- types


def normalize_type(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3:
        return type_name
    raise BagError(f"not a ROS message type name: {type_name!r}")


def message_class(type_name: str) -> type:
    """The Python class of a ROS message type (``nav_msgs/msg/Odometry``)."""
    pkg, ns, name = normalize_type(type_name).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError) as e:
        raise BagError(f"message type {type_name!r} is not installed: {e}") from None


def type_name_of(msg_or_cls: Any) -> str:
    """``pkg/msg/Type`` of a message instance or class."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    module = cls.__module__.split(".")  # e.g. nav_msgs.msg._odometry
    return f"{module[0]}/{module[1]}/{cls.__name__}"


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _msg_text(type_name: str) -> str:
    pkg, ns, name = normalize_type(type_name).split("/")
    for share in _share_dirs():
        f = share / pkg / ns / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    raise BagError(f"no .msg definition of {type_name} under AMENT_PREFIX_PATH/share (set AMENT_PREFIX_PATH)")


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of a type, as rosbag2 writes it into the MCAP schema.

    The type's ``.msg`` text first, then each dependency (depth first, each type once):
    ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + text``.
    """
    seen: set[str] = set()

    def append(t: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"recursion too deep resolving {type_name}")
        text = _msg_text(t)
        out = text
        for dep in _dependencies(text, normalize_type(t).split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


# ----------------------------------------------------------------------------------- run metadata

PARAMS_PREFIX = "msv_params:"  # + node name: that node's resolved parameters (key "yaml": a params file)
SCENARIO_RECORD = "msv_scenario"  # keys "name", "file", "text" (the scenario file's text)
VERSION_RECORD = "msv_version"  # keys "version", "git_revision"


def yaml_text(doc: Any) -> str:
    """YAML without anchors/aliases (rcl's params-file parser refuses them; a value object used twice, e.g. a
    shared ``u0`` list, would otherwise be written as ``&id001`` / ``*id001``)."""
    import yaml

    class _NoAliases(yaml.SafeDumper):
        def ignore_aliases(self, data: Any) -> bool:
            return True

    return yaml.dump(doc, Dumper=_NoAliases, sort_keys=False)


def params_yaml(node: str, values: dict[str, Any]) -> str:
    """``{node: {ros__parameters: values}}`` as YAML (the form ``--params-file`` reads)."""
    return yaml_text({node: {"ros__parameters": values}})


def project_version() -> dict[str, str]:
    """``{"version": installed msv-gnc version, "git_revision": HEAD of the source tree ('' if unknown, with
    '-dirty' if it has uncommitted changes)}``."""
    import subprocess
    from importlib import metadata

    try:
        version = metadata.version("msv-gnc")
    except metadata.PackageNotFoundError:
        version = ""
    rev = ""
    src = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        if rev and dirty:
            rev += "-dirty"
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return {"version": version, "git_revision": rev}


# rosbag2's QoS strings (rmw ``rmw_qos_*_policy_to_str``; rosbag2_storage ``qos.cpp``, metadata version 9),
# one table per policy: the enums' integer values overlap (RELIABLE == KEEP_LAST == 1)
_HISTORY = {HistoryPolicy.SYSTEM_DEFAULT: "system_default", HistoryPolicy.KEEP_LAST: "keep_last",
            HistoryPolicy.KEEP_ALL: "keep_all", HistoryPolicy.UNKNOWN: "unknown"}
_RELIABILITY = {ReliabilityPolicy.SYSTEM_DEFAULT: "system_default", ReliabilityPolicy.RELIABLE: "reliable",
                ReliabilityPolicy.BEST_EFFORT: "best_effort", ReliabilityPolicy.UNKNOWN: "unknown",
                ReliabilityPolicy.BEST_AVAILABLE: "best_available"}
_DURABILITY = {DurabilityPolicy.SYSTEM_DEFAULT: "system_default", DurabilityPolicy.TRANSIENT_LOCAL: "transient_local",
               DurabilityPolicy.VOLATILE: "volatile", DurabilityPolicy.UNKNOWN: "unknown",
               DurabilityPolicy.BEST_AVAILABLE: "best_available"}
_LIVELINESS = {LivelinessPolicy.SYSTEM_DEFAULT: "system_default", LivelinessPolicy.AUTOMATIC: "automatic",
               LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic", LivelinessPolicy.UNKNOWN: "unknown",
               LivelinessPolicy.BEST_AVAILABLE: "best_available"}
ROS_DISTRO = "jazzy"
METADATA_VERSION = 9  # rosbag2_storage BagMetadata::version of Jazzy


def _duration_dict(d: Any) -> dict[str, int]:
    """An rclpy Duration as rosbag2 writes an ``rmw_time_t``: ``{sec, nsec}`` (infinite = 9223372036 s 854775807 ns,
    RMW_DURATION_INFINITE)."""
    ns = int(d.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_dict(p: QoSProfile) -> dict[str, Any]:
    """One QoS profile in rosbag2's metadata-version-9 form (``convert<rclcpp::QoS>::encode``), keys in its order."""
    return {
        "history": _HISTORY.get(HistoryPolicy(int(p.history)), "unknown"),
        "depth": int(p.depth),
        "reliability": _RELIABILITY.get(ReliabilityPolicy(int(p.reliability)), "unknown"),
        "durability": _DURABILITY.get(DurabilityPolicy(int(p.durability)), "unknown"),
        "deadline": _duration_dict(p.deadline),
        "lifespan": _duration_dict(p.lifespan),
        "liveliness": _LIVELINESS.get(LivelinessPolicy(int(p.liveliness)), "unknown"),
        "liveliness_lease_duration": _duration_dict(p.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(p.avoid_ros_namespace_conventions),
    }


def qos_yaml(profiles: Iterable[QoSProfile]) -> str:
    """``offered_qos_profiles`` channel metadata: the YAML text rosbag2 Jazzy writes
    (``serialize_rclcpp_qos_vector``, version 9: policy names as strings, durations as ``sec``/``nsec``), one
    list entry per publisher."""

    items = [qos_dict(p) for p in profiles]
    return yaml_text(items).rstrip("\n") if items else "[]"


def _policy(table: dict[Any, str], value: Any, what: str) -> Any:
    """The policy enum member of a recorded value: a rosbag2 string (version 9) or the enum's integer (<= 8)."""
    if isinstance(value, int) and not isinstance(value, bool):
        member = next((k for k in table if int(k) == value), None)
        if member is None:
            raise BagError(f"offered_qos_profiles: unknown {what} {value!r}")
        return member
    inverse = {v: k for k, v in table.items()}
    if str(value).lower() not in inverse:
        raise BagError(f"offered_qos_profiles: unknown {what} {value!r}")
    return inverse[str(value).lower()]


def parse_qos_yaml(text: str) -> list[QoSProfile]:
    """The profiles of an ``offered_qos_profiles`` text (rosbag2's string form, version 9, or <= 8 integers);
    ``history: unknown`` (what discovery reports: DDS does not carry history and depth) is kept as UNKNOWN."""
    import yaml
    from rclpy.duration import Duration

    if not text.strip():
        return []
    try:
        items = yaml.safe_load(text) or []
    except yaml.YAMLError as e:
        raise BagError(f"offered_qos_profiles is not YAML: {e}") from None
    out = []
    for item in items:
        def dur(key: str, item: dict = item) -> Duration:
            d = item.get(key) or {"sec": 0, "nsec": 0}
            return Duration(nanoseconds=int(d["sec"]) * 1_000_000_000 + int(d["nsec"]))

        history = _policy(_HISTORY, item.get("history", "unknown"), "history")
        p = QoSProfile(history=history, depth=max(int(item.get("depth", 0)), 0))
        p.reliability = _policy(_RELIABILITY, item.get("reliability", "unknown"), "reliability")
        p.durability = _policy(_DURABILITY, item.get("durability", "unknown"), "durability")
        p.liveliness = _policy(_LIVELINESS, item.get("liveliness", "unknown"), "liveliness")
        p.deadline, p.lifespan = dur("deadline"), dur("lifespan")
        p.liveliness_lease_duration = dur("liveliness_lease_duration")
        p.avoid_ros_namespace_conventions = bool(item.get("avoid_ros_namespace_conventions", False))
        out.append(p)
    return out


def type_hash(type_name: str) -> str:
    """The type's RIHS01 hash (REP 2011) as rosidl generated it for the installed package
    (``share/<pkg>/msg/<Type>.json``, the value the type support hands to the middleware and that
    ``get_publishers_info_by_topic`` reports); '' if not installed."""
    import json

    pkg, ns, name = normalize_type(type_name).split("/")
    for share in _share_dirs():
        f = share / pkg / ns / f"{name}.json"
        if f.is_file():
            for h in json.loads(f.read_text()).get("type_hashes", []):
                if h.get("type_name") == f"{pkg}/{ns}/{name}":
                    return str(h["hash_string"])
    return ""


def header_stamp_ns(data: bytes) -> int | None:
    """Stamp (ns) of a CDR message whose first field is a Header or a Time (bytes 4..12), else None.

    Only valid for types for which :func:`has_leading_stamp` is True.
    """
    if len(data) < 12 or data[1] != 0x01:  # CDR little endian encapsulation
        return None
    sec = int.from_bytes(data[4:8], "little", signed=True)
    nsec = int.from_bytes(data[8:12], "little", signed=False)
    return sec * 1_000_000_000 + nsec


def has_leading_stamp(cls: Any) -> bool:
    """True if the message's first field is ``std_msgs/Header`` or ``builtin_interfaces/Time``."""
    fields = cls.get_fields_and_field_types()
    if not fields:
        return False
    first = next(iter(fields.values()))
    return first in ("std_msgs/Header", "builtin_interfaces/Time")


# ---------------------------------------------------------------------------------------- writing


class _FlushingStream:
    """File wrapper that flushes after every write: the MCAP writer writes whole records/chunks."""

    def __init__(self, f: IO[bytes]):
        self._f = f

    def write(self, b: bytes) -> int:
        n = self._f.write(b)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        self._f.close()


def bag_file(path: str | Path) -> Path:
    """The MCAP file of a bag given as its directory (rosbag2 layout: ``metadata.yaml``'s first relative file
    path, else the directory's only ``*.mcap``) or as the file itself."""
    path = Path(path)
    if not path.is_dir():
        return path
    meta = path / "metadata.yaml"
    if meta.is_file():
        import yaml

        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information") or {}
            files = [path / Path(f).name for f in info.get("relative_file_paths") or []]
        except (yaml.YAMLError, AttributeError) as e:
            raise BagError(f"{meta}: not a rosbag2 metadata file: {e}") from None
        if len(files) > 1:
            raise BagError(f"{path}: split bags ({len(files)} files) are not supported")
        if files:
            return files[0]
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"{path}: not a bag directory (no metadata.yaml and {len(files)} .mcap files)")
    return files[0]


class BagWriter:
    """Write a bag: rosbag2's layout and MCAP with the ROS 2 profile.

    Parameters
    ----------
    path : str or Path
        A bag directory (rosbag2's layout: ``<dir>/<dir name>_0.mcap`` and, on :meth:`finish`,
        ``<dir>/metadata.yaml``; the directory must not exist or be empty, as for ``ros2 bag record -o``), or a
        path ending in ``.mcap``: that single file, without ``metadata.yaml``. Parents are created.
    chunk_size : int
        Bytes of messages per chunk (a SIGKILL loses at most the current chunk, and at most the time since
        the last :meth:`flush`).
    compression : CompressionType
        Chunk compression (ZSTD; rosbag2 and Foxglove read ZSTD and LZ4).
    """

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: CompressionType = CompressionType.ZSTD,
    ):
        self.path = Path(path)
        if self.path.suffix == ".mcap":
            self.directory: Path | None = None
            self.mcap_path = self.path
            self.path.parent.mkdir(parents=True, exist_ok=True)
        else:
            if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
                raise BagError(f"{self.path}: exists and is not an empty directory")
            self.path.mkdir(parents=True, exist_ok=True)
            self.directory = self.path
            self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._stream = _FlushingStream(open(self.mcap_path, "wb"))
        self._writer = McapWriter(
            self._stream,  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=compression,
            index_types=IndexType.ALL,
        )
        self._writer.start(profile="ros2", library="msv_tools.bag (mcap-python)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._qos: dict[str, list[dict[str, Any]]] = {}
        self._hashes: dict[str, str] = {}
        self._seq: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.custom_data: dict[str, str] = {}  # rosbag2 metadata ``custom_data``
        self.file_name = self.mcap_path.name  # the storage file's name in the rosbag2 metadata
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._finished = False

    def add_topic(self, topic: str, type_name: str, qos: Iterable[QoSProfile] = (),
                  topic_type_hash: str | None = None, definition: str | None = None) -> int:
        """Register a channel (and its schema); returns the channel id. Idempotent per topic.

        ``qos``: the publishers' offered profiles, one per publisher (rosbag2 records each publisher's
        profile as discovered); ``topic_type_hash``: the RIHS01 hash the publishers announce (default: the
        installed type's, :func:`type_hash`); ``definition``: the schema text (default: the installed type's,
        :func:`message_definition`).
        """
        if topic in self._channels:
            if self._types[topic] != normalize_type(type_name):
                raise BagError(f"{topic}: type {type_name} differs from {self._types[topic]}")
            return self._channels[topic]
        t = normalize_type(type_name)
        if t not in self._schemas:
            self._schemas[t] = self._writer.register_schema(
                name=t, encoding=SchemaEncoding.ROS2,
                data=(message_definition(t) if definition is None else definition).encode()
            )
        profiles = list(qos)
        digest = type_hash(t) if topic_type_hash is None else topic_type_hash
        metadata = {"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": digest}
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.CDR, schema_id=self._schemas[t], metadata=metadata
        )
        self._channels[topic] = cid
        self._types[topic] = t
        self._qos[topic] = [qos_dict(p) for p in profiles]
        self._hashes[topic] = digest
        self._seq[cid] = 0
        self.counts[topic] = 0
        return cid

    def write_raw(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one CDR-serialized message (as rclpy's raw subscriptions deliver it)."""
        cid = self._channels[topic]
        seq = self._seq[cid] = self._seq[cid] + 1
        self._writer.add_message(
            channel_id=cid,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=seq,
        )
        self.counts[topic] += 1
        if self._t_min is None or log_time_ns < self._t_min:
            self._t_min = log_time_ns
        if self._t_max is None or log_time_ns > self._t_max:
            self._t_max = log_time_ns

    def write(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize and write a message; registers the topic on first use. publish_time defaults to the
        header stamp when the message has one."""
        from rclpy.serialization import serialize_message

        if topic not in self._channels:
            self.add_topic(topic, type_name_of(msg))
        data = serialize_message(msg)
        if publish_time_ns is None and has_leading_stamp(type(msg)):
            publish_time_ns = header_stamp_ns(data)
        self.write_raw(topic, data, log_time_ns, publish_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an MCAP metadata record (string key/values) now, e.g. the run's scenario and counts.

        The record goes straight to the file (between chunks), so it survives a later SIGKILL.
        """
        if self._finished:
            raise BagError(f"{self.path}: add_metadata({name!r}) after finish()")
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_run_parameters(self, parameters: dict[str, dict[str, Any]]) -> None:
        """One metadata record per node (``msv_params:<node>``) holding that node's resolved parameters as a
        params file (``<node>: {ros__parameters: {...}}``), which ``--ros-args --params-file`` takes back."""
        for node, values in parameters.items():
            self.add_metadata(PARAMS_PREFIX + node, {"node": node, "yaml": params_yaml(node, values)})

    def add_run_info(self, scenario_name: str = "", scenario_file: str | Path | None = None,
                     scenario_text: str | None = None) -> None:
        """The scenario (name, file, text) as record ``msv_scenario``, the project's version and git revision
        as ``msv_version``."""
        if scenario_text is None and scenario_file is not None:
            scenario_text = Path(scenario_file).read_text()
        if scenario_text is not None or scenario_name:
            self.add_metadata(SCENARIO_RECORD, {"name": scenario_name,
                                                "file": "" if scenario_file is None else str(scenario_file),
                                                "text": scenario_text or ""})
        self.add_metadata(VERSION_RECORD, project_version())

    def flush(self) -> None:
        """Close the current chunk now and write it to disk (bounds what a SIGKILL can lose)."""
        if self._finished:
            return
        # mcap 1.6 has no public method for this; the name-mangled private one does exactly it.
        finalize = getattr(self._writer, "_Writer__finalize_chunk", None)
        if finalize is not None:
            finalize()

    def rosbag2_metadata(self) -> dict[str, Any]:
        """rosbag2's ``BagMetadata`` of what was written (``rosbag2_storage/yaml.hpp`` encode, version 9)."""
        start = self._t_min or 0
        duration = (self._t_max - start) if self._t_max is not None else 0
        total = sum(self.counts.values())
        name = self.file_name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": topic, "type": self._types[topic], "serialization_format": "cdr",
                                    "offered_qos_profiles": self._qos[topic],
                                    "type_description_hash": self._hashes[topic]},
                 "message_count": self.counts[topic]}
                for topic in self._channels
            ],
            "compression_format": "",  # MCAP chunk compression is the storage's, not rosbag2's file/message mode
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": total}],
            "custom_data": dict(self.custom_data),
            "ros_distro": ROS_DISTRO,
        }

    def finish(self) -> None:
        """Write the ``rosbag2`` metadata record, the summary section and close the file; in a bag directory
        write ``metadata.yaml`` (idempotent)."""

        if self._finished:
            return
        meta = self.rosbag2_metadata()
        try:
            # as rosbag2's MCAP storage (update_metadata at close): name "rosbag2", key "serialized_metadata"
            self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml_text(meta)})
            self._finished = True
            self._writer.finish()
        finally:
            self._finished = True
            self._stream.close()
        if self.directory is not None:
            tmp = self.directory / "metadata.yaml.tmp"
            tmp.write_text(yaml_text({"rosbag2_bagfile_information": meta}))
            os.replace(tmp, self.directory / "metadata.yaml")

    close = finish

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()


# ---------------------------------------------------------------------------------------- reading


@dataclass
class TopicInfo:
    """One recorded topic."""

    name: str
    type: str
    count: int = 0
    qos: str = ""  # offered_qos_profiles (rosbag2's YAML text)
    type_hash: str = ""  # topic_type_hash (RIHS01)


@dataclass
class RawMessage:
    """One recorded message: times in ns, CDR bytes."""

    log_time: int
    publish_time: int
    data: bytes


@dataclass
class Bag:
    """Contents of an MCAP bag, per topic.

    Attributes
    ----------
    path : Path
    topics : dict
        Topic name -> :class:`TopicInfo`.
    truncated : bool
        True if the file had no valid end (recorder killed); everything up to the last complete chunk is
        here, ``error`` says what stopped the reading.
    """

    path: Path
    file: Path | None = None  # the MCAP file (``path`` itself, or the one in the bag directory)
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    raw: dict[str, list[RawMessage]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    error: str = ""
    _decoded: dict[str, list[Any]] = field(default_factory=dict, repr=False)

    def run_parameters(self) -> dict[str, dict[str, Any]]:
        """Every node's resolved parameters as recorded at the start of the run: ``{node: {name: value}}``
        (node names as the launcher wrote them, e.g. ``/msv/msv_sim``); ``{}`` for a bag without them."""
        import yaml

        out: dict[str, dict[str, Any]] = {}
        for name, rec in self.metadata.items():
            if not name.startswith(PARAMS_PREFIX):
                continue
            doc = yaml.safe_load(rec.get("yaml", "")) or {}
            for node, body in doc.items():
                out[str(node)] = dict((body or {}).get("ros__parameters") or {})
        return out

    def node_parameters(self, node: str) -> dict[str, Any] | None:
        """The recorded parameters of one node by its name (``msv_sim``) or full name (``/msv/msv_sim``), with
        the ``/**`` wildcard entries under it; None if the bag has no parameters of that node."""
        params = self.run_parameters()
        key = next((k for k in params if k == node or k.rsplit("/", 1)[-1] == node.rsplit("/", 1)[-1]), None)
        if key is None:
            return None
        return {**params.get("/**", {}), **params[key]}

    @property
    def scenario_text(self) -> str | None:
        """The scenario file's text recorded with the run (None for a bag without it)."""
        rec = self.metadata.get(SCENARIO_RECORD)
        return None if rec is None else rec.get("text")

    @property
    def version(self) -> dict[str, str]:
        """``{"version", "git_revision"}`` of the project that recorded the bag (``{}`` if not recorded)."""
        return dict(self.metadata.get(VERSION_RECORD, {}))

    def resolve(self, topic: str) -> str:
        """Full topic name: ``topic`` itself, or ``/msv/<topic>``, or ``/<topic>``."""
        for name in (topic, f"/msv/{topic}", f"/{topic}"):
            if name in self.topics:
                return name
        raise KeyError(f"topic {topic!r} not in bag {self.path.name} (has {sorted(self.topics)})")

    def count(self, topic: str) -> int:
        return len(self.raw[self.resolve(topic)])

    def messages(self, topic: str) -> list[tuple[int, Any]]:
        """``[(log_time_ns, msg), ...]`` of a topic, deserialized into the rclpy message classes."""
        from rclpy.serialization import deserialize_message

        name = self.resolve(topic)
        if name not in self._decoded:
            cls = message_class(self.topics[name].type)
            self._decoded[name] = [deserialize_message(r.data, cls) for r in self.raw[name]]
        return [(r.log_time, m) for r, m in zip(self.raw[name], self._decoded[name], strict=True)]

    def msgs(self, topic: str) -> list[Any]:
        """The messages of a topic without times."""
        return [m for _, m in self.messages(topic)]

    def log_times(self, topic: str) -> np.ndarray:
        """Receive times [s since epoch] of a topic's messages."""
        return np.array([r.log_time for r in self.raw[self.resolve(topic)]], dtype=np.int64) * 1e-9

    def publish_times(self, topic: str) -> np.ndarray:
        """publish_time [s] (= header stamp, sim time, where the type has one) of a topic's messages."""
        return np.array([r.publish_time for r in self.raw[self.resolve(topic)]], dtype=np.int64) * 1e-9

    def extract(self, topic: str, fn: Callable[[Any], Any]) -> Any:
        """Apply a reader (e.g. ``msv_ros.convert.from_odometry``) to every message and stack the results.

        A reader returning a tuple gives a tuple of arrays (numbers/arrays stacked along a new first
        axis; other values, e.g. enums, as lists): ``t, eta, nu, P = bag.extract(topic, from_odometry)``.
        """
        results = [fn(m) for m in self.msgs(topic)]
        if not results:
            return results
        if isinstance(results[0], tuple):
            return tuple(_stack([r[i] for r in results]) for i in range(len(results[0])))
        return _stack(results)


def _canonical(value: Any, out: list[bytes]) -> None:
    """Append a byte representation of a message's field values (not its CDR bytes, whose alignment padding
    rclpy leaves uninitialized) to ``out``."""
    if hasattr(value, "get_fields_and_field_types"):
        for name in value.get_fields_and_field_types():
            _canonical(getattr(value, name), out)
    elif isinstance(value, np.ndarray):
        out.append(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, bytes | bytearray):
        out.append(bytes(value))
    elif isinstance(value, str):
        out.append(value.encode() + b"\0")
    elif isinstance(value, float):
        out.append(np.float64(value).tobytes())
    elif isinstance(value, bool | int):
        out.append(int(value).to_bytes(8, "little", signed=True))
    else:  # sequences (list, array.array)
        seq = list(value)
        out.append(len(seq).to_bytes(4, "little"))
        for v in seq:
            _canonical(v, out)


def content_digest(
    bag: Bag, topics: Iterable[str] | None = None, exclude: str = r"/diagnostics$"
) -> dict[str, str]:
    """Per-topic SHA-256 of the message contents (field values and publish times, in order), without
    receive times: two runs with the same seed in lockstep mode must give equal digests.

    The messages are deserialized and their field values hashed: the CDR bytes of equal messages can differ
    in alignment padding. ``exclude`` (regex) drops topics whose content is not deterministic by nature
    (diagnostics hold solve times); ``topics`` restricts the comparison.
    """
    import hashlib

    names = [bag.resolve(t) for t in topics] if topics is not None else sorted(bag.topics)
    pattern = re.compile(exclude) if exclude else None
    out = {}
    for name in names:
        if pattern is not None and pattern.search(name):
            continue
        h = hashlib.sha256()
        for (_, msg), r in zip(bag.messages(name), bag.raw[name], strict=True):
            parts: list[bytes] = [r.publish_time.to_bytes(8, "little", signed=True)]
            _canonical(msg, parts)
            h.update(b"".join(parts))
        out[name] = h.hexdigest()
    return out


def _stack(values: list[Any]) -> Any:
    first = values[0]
    if isinstance(first, np.ndarray | float | int | np.floating | np.integer):
        return np.asarray(values)
    return values


def _iter_records(path: Path) -> Iterator[Any]:
    with open(path, "rb") as f:
        yield from StreamReader(f, validate_crcs=True).records


def read_bag(path: str | Path) -> Bag:
    """Read a whole MCAP bag (ours or rosbag2's) into a :class:`Bag`.

    Reads the records sequentially, so a file without summary (recorder killed) is read up to its last
    complete record; ``Bag.truncated`` tells. Raises :class:`BagError` if the file is not MCAP at all.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    file = bag_file(path)
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no such file (the bag directory's metadata.yaml names it)")
    size = file.stat().st_size
    if size == 0:
        raise BagError(f"{file}: empty file (0 bytes), not an MCAP bag")
    bag = Bag(path=path, file=file)
    schemas: dict[int, Schema] = {}
    seen_header = False
    channels: dict[int, Channel] = {}
    seen_footer = False
    try:
        for rec in _iter_records(file):
            seen_header = True
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                bag.raw[ch.topic].append(RawMessage(rec.log_time, rec.publish_time, rec.data))
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.id in channels:
                    continue
                channels[rec.id] = rec
                schema = schemas.get(rec.schema_id)
                type_name = schema.name if schema is not None else ""
                if schema is not None:
                    bag.schemas[type_name] = schema.data.decode()
                bag.topics.setdefault(rec.topic, TopicInfo(rec.topic, type_name, 0,
                                                           rec.metadata.get("offered_qos_profiles", ""),
                                                           rec.metadata.get("topic_type_hash", "")))
                bag.raw.setdefault(rec.topic, [])
            elif isinstance(rec, Metadata):
                bag.metadata[rec.name] = dict(rec.metadata)
            elif type(rec).__name__ == "Footer":
                seen_footer = True
    except FileNotFoundError:
        raise
    except Exception as e:  # truncated or corrupt tail: keep what was read
        if isinstance(e, InvalidMagic) or not seen_header or not (
                bag.topics or isinstance(e, McapError | EOFError)):
            raise BagError(f"{file}: not a readable MCAP file: {type(e).__name__}: {e}") from e
        bag.truncated = True
        if isinstance(e, EOFError | struct.error):
            bag.error = "the file ends inside a record"
        else:
            bag.error = f"{type(e).__name__}: {e}"
    if not seen_footer:
        bag.truncated = True
    for name, msgs in bag.raw.items():
        msgs.sort(key=lambda r: r.log_time)
        bag.topics[name].count = len(msgs)
    return bag


def mcap_reader(path: str | Path) -> McapReader:
    """An ``mcap`` seeking reader with the ``mcap_ros2`` decoder (for ``iter_decoded_messages``).

    The caller closes nothing: the file handle lives as long as the reader.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    return make_reader(open(bag_file(path), "rb"), decoder_factories=[DecoderFactory()])


__all__ = [
    "Bag",
    "BagError",
    "BagWriter",
    "PARAMS_PREFIX",
    "SCENARIO_RECORD",
    "VERSION_RECORD",
    "RawMessage",
    "TopicInfo",
    "bag_file",
    "content_digest",
    "has_leading_stamp",
    "header_stamp_ns",
    "mcap_reader",
    "message_class",
    "message_definition",
    "normalize_type",
    "params_yaml",
    "parse_qos_yaml",
    "qos_dict",
    "type_hash",
    "project_version",
    "qos_yaml",
    "read_bag",
    "type_name_of",
    "yaml_text",
]
