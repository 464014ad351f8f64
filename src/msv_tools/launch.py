"""``msv-launch SCENARIO``: run a named scenario as separate node processes (in place of ``ros2 launch``).

A scenario is a YAML file found by name (``config/scenarios/<name>.yaml``, the ``MSV_SCENARIO_PATH``
directories or the packaged scenarios) or given as a path; its format, how each node's parameters are resolved
(dataclass defaults, ``shared:`` values, ``parameters:``, ``--set``) and how they are checked are described in
:mod:`msv_tools.scenario`. Every node's resolved configuration is checked before anything starts: an unknown
parameter (with the nearest known names), a wrong type, a value out of range or refused by the node's own
validation, or shared values that disagree end the launch with one line per error and exit code 2.

Each node runs as ``<exe> [args] --ros-args -r __ns:=/msv -r __node:=NAME --params-file F
-p use_sim_time:=true`` with ``ROS_DOMAIN_ID`` (``--domain-id``; default: the lowest id of 1..39 no other
launcher or campaign run of this host holds, leased for the run, :mod:`msv_ros.domains`) and DDS on
loopback and shared memory only (:mod:`msv_ros.dds`; ``--network`` / ``MSV_DDS_NETWORK=1`` opens the graph to
the network for a multi-host run); each node's output goes to ``<log-dir>/<NAME>.log`` and,
prefixed with ``[NAME]``, to the console (unless ``--quiet``).

The run stops when ``/clock`` reaches the final time (once the sim node has exited, or after ``final_grace``),
when the sim node exits, when any node dies, on
Ctrl-C/SIGTERM, when ``/clock`` stalls (``--stall-timeout``), when another node starts publishing on ``/clock``
(another graph's time is not ours) or after ``--timeout`` s of wall time. Nodes
are stopped with SIGINT, then SIGTERM, then SIGKILL (with timeouts), the recorder last, so the bag is
complete. Exit code 0 for a normal run (final time reached or the sim ended normally), 1 if a node died,
2 for a bad scenario or parameters, a domain another graph uses (refused before anything starts) or a second
``/clock`` publisher appearing during the run, 3 on a stall/timeout, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import enum
import importlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from msv_ros import dds, domains
from msv_tools.record import default_bag_path, utc_stamp
from msv_tools.scenario import (
    Mode,
    NodeSpec,  # noqa: F401 (the launcher's API since before msv_tools.scenario)
    Scenario,
    ScenarioError,
    find_scenario,
    load_scenario,
    parse_set,
    search_path,  # noqa: F401
)

REPO = Path(__file__).resolve().parents[2]  # the source tree (default bag and log directories)
RECORDER = "recorder"
CONTAINER = "container"  # the process of --compose
START_TOPIC = "launcher/start"  # std_msgs/msg/Empty, latched: the sim's `wait_for_start` gate


class DomainInUseError(ScenarioError):
    """Another graph runs on the launcher's ROS_DOMAIN_ID (refused before anything starts, exit code 2)."""


class StopReason(enum.Enum):
    FINAL_TIME = "final time reached"
    SIM_EXITED = "sim node exited"
    NODE_DIED = "a node died"
    INTERRUPTED = "interrupted"
    STALLED = "simulated time stalled"
    TIMEOUT = "wall-time limit reached"
    FOREIGN_CLOCK = "another graph publishes on /clock"


@dataclass
class LaunchResult:
    """Outcome of :func:`launch_scenario`."""

    scenario: str
    returncode: int
    reason: StopReason
    bag_path: Path | None
    log_dir: Path
    wall_time: float
    sim_time: float | None
    domain_id: int
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    died: dict[str, int] = field(default_factory=dict)
    real_time_factor: float | None = None
    summary: str = ""


# ---------------------------------------------------------------------------------------- scenario


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a scenario name or path (:func:`msv_tools.scenario.find_scenario`)."""
    return find_scenario(name_or_path)


def write_params_file(scenario: Scenario, path: Path) -> None:
    """The params file of all nodes (the values given to them), keyed by fully qualified node names."""
    scenario.write_params_file(path)


def _summary_function(spec: str) -> Callable[[Path, Mapping[str, Any]], str]:
    module, _, func = spec.partition(":")
    return getattr(importlib.import_module(module), func or "summarize")


# --------------------------------------------------------------------------------------- processes


try:
    _LIBC: Any = ctypes.CDLL("libc.so.6", use_errno=True)  # loaded before any fork
except OSError:  # pragma: no cover - not glibc
    _LIBC = None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    # Children run in their own session (Ctrl-C reaches only the launcher, which stops them in order);
    # PR_SET_PDEATHSIG makes them get SIGTERM if the launcher itself is killed.
    if _LIBC is not None:
        _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


class _Proc:
    """A child process with its output pumped to a log file and (optionally) the console."""

    def __init__(self, name: str, cmd: Sequence[str], env: Mapping[str, str], log_dir: Path, quiet: bool,
                 console: IO[str], members: Sequence[str] = ()):
        self.name = name
        self.members = tuple(members) or (name,)  # the nodes it runs (several for a container)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self._log.write(" ".join(cmd) + "\n")
        self._log.flush()
        self.popen = subprocess.Popen(
            list(cmd), env=dict(env), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            text=True, bufsize=1, start_new_session=True, preexec_fn=_die_with_parent,
        )
        self._thread = threading.Thread(target=self._pump, args=(quiet, console), daemon=True)
        self._thread.start()
        self.expected_exit = False

    def _pump(self, quiet: bool, console: IO[str]) -> None:
        assert self.popen.stdout is not None
        prefix = f"[{self.name}] "
        for line in self.popen.stdout:
            self._log.write(line)
            self._log.flush()
            if not quiet:
                console.write(prefix + line)
                console.flush()
        self._log.close()

    def poll(self) -> int | None:
        return self.popen.poll()

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(sig)

    def join_output(self, timeout: float = 2.0) -> None:
        self._thread.join(timeout)


def stop_processes(
    procs: Sequence[_Proc],
    sigint_wait: float = 5.0,
    sigterm_wait: float = 3.0,
    hurry: threading.Event | None = None,
) -> list[str]:
    """Stop processes together: SIGINT, then SIGTERM, then SIGKILL. Returns the names that needed SIGKILL.

    With ``hurry`` set (a second Ctrl-C), each stage waits at most 0.5 s.
    """
    killed = []
    for sig, wait in ((signal.SIGINT, sigint_wait), (signal.SIGTERM, sigterm_wait)):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            p.expected_exit = True
            p.signal(sig)
        deadline = time.monotonic() + wait
        while any(p.poll() is None for p in alive):
            now = time.monotonic()
            if now >= deadline or (hurry is not None and hurry.is_set() and now >= deadline - wait + 0.5):
                break
            time.sleep(0.02)
    for p in procs:
        if p.poll() is None:
            p.signal(signal.SIGKILL)
            killed.append(p.name)
            p.popen.wait(5)
    return killed


# ------------------------------------------------------------------------------------------ launch


class _ClockWatch:
    """Follows /clock from the launcher's own rclpy context (domain of the run).

    Light, because every reader of ``/clock`` costs the graph a delivery per step and this process shares the
    cores with it: the subscription is raw (only the newest tick of a wake-up is deserialized) and it is spun
    by :class:`msv_ros.spin.LeanSpinner`, which drains all queued ticks per wake-up."""

    def __init__(self, domain_id: int, namespace: str = "/msv"):
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        from msv_ros import qos

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("launcher", context=self.context, start_parameter_services=False)
        self.sim_time: float | None = None
        self.last_advance = time.monotonic()
        self.first: tuple[float, float] | None = None  # (sim, wall) of the first tick
        self.last: tuple[float, float] | None = None
        self._clock_type = Clock
        self._newest: tuple[bytes, float] | None = None  # raw tick and its receive time, not yet read
        self.node.create_subscription(Clock, "/clock", self._on_clock, qos.CLOCK, raw=True)
        from std_msgs.msg import Empty

        self.namespace = namespace.rstrip("/") or "/"
        self.start_topic = f"{namespace.rstrip('/')}/{START_TOPIC}"
        self._start_pub = self.node.create_publisher(Empty, self.start_topic, qos.LATCHED)
        self._empty = Empty
        from diagnostic_msgs.msg import DiagnosticStatus

        from msv_ros.graph import MATCH_TOPIC

        #: node name -> {topic: matched publisher count}, from the nodes' MatchReporter
        self.matched: dict[str, dict[str, int]] = {}
        # one latched writer per node: qos.LATCHED_MANY keeps every node's report when they arrive together
        self.node.create_subscription(DiagnosticStatus, f"{namespace.rstrip('/')}/{MATCH_TOPIC}", self._on_matched,
                                      qos.LATCHED_MANY)
        from msv_ros.spin import LeanSpinner

        self._spinner = LeanSpinner(self.node)

    def foreign_graph(self, wait: float) -> str:
        """What of another graph this participant discovers within ``wait`` s ('' if nothing): nodes in the run's
        namespace, other launchers, publishers on ``/clock``."""
        deadline = time.monotonic() + wait
        me = self.node.get_name(), self.node.get_namespace()
        while True:
            self.spin(0.1)
            nodes = list(self.node.get_node_names_and_namespaces())
            if me in nodes:  # this launcher itself (another one has the same name: it stays in the list)
                nodes.remove(me)
            ours = sorted(f"{ns.rstrip('/')}/{n}" for n, ns in nodes if ns.rstrip("/") == self.namespace.rstrip("/"))
            launchers = sorted(f"{ns.rstrip('/')}/{n}" for n, ns in nodes if n == me[0])
            clock = self.node.count_publishers("/clock")
            parts = ([f"nodes {', '.join(ours)}"] if ours else []) + \
                ([f"launcher {', '.join(launchers)}"] if launchers else []) + \
                ([f"{clock} publisher(s) on /clock"] if clock else [])
            if parts or time.monotonic() >= deadline:
                return "; ".join(parts)

    def clock_publishers(self) -> list[str]:
        """The nodes publishing on ``/clock`` (fully qualified names; one per publisher)."""
        return sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                      for i in self.node.get_publishers_info_by_topic("/clock"))

    def release_start(self) -> None:
        """Publish the (latched) start signal the sim waits for with ``wait_for_start``."""
        self._start_pub.publish(self._empty())

    def graph_settled(self, node_names: Sequence[str], recorder_status: Mapping[str, int] | None) -> str:
        """'' when every launched node is visible and (with a recorder) the recorder has matched every
        publisher of every topic; else what is still missing."""
        ns_run = self.namespace.rstrip("/")
        seen = {n for n, ns in self.node.get_node_names_and_namespaces() if ns.rstrip("/") == ns_run}
        missing = [n for n in node_names if n not in seen]
        if missing:
            return f"nodes not discovered yet: {', '.join(missing)}"
        unmatched = self._unmatched(node_names)
        if unmatched:
            return unmatched
        if recorder_status is None:
            return ""
        for topic, _types in self.node.get_topic_names_and_types():
            if topic in ("/rosout", "/parameter_events"):
                continue
            n_pub = self.node.count_publishers(topic)
            if n_pub and recorder_status.get(topic, 0) < n_pub:
                return f"recorder has {recorder_status.get(topic, 0)}/{n_pub} publishers of {topic}"
        return ""

    def _on_matched(self, msg: Any) -> None:
        try:
            self.matched[str(msg.name)] = {kv.key: int(kv.value) for kv in msg.values}
        except ValueError:
            pass  # not one of ours

    def _unmatched(self, node_names: Sequence[str]) -> str:
        """'' when every launched node has reported (msv_ros.graph.MatchReporter) that each of its
        subscriptions has matched every publisher of its topic that the launcher sees; else the first gap."""
        for name in node_names:
            counts = self.matched.get(name)
            if counts is None:  # a node not started by msv_ros.spin.run_node never reports: settle_timeout starts
                return f"no match report from {name} yet"
            for topic, n in counts.items():
                if topic in ("/rosout", "/parameter_events"):
                    continue
                seen = self.node.count_publishers(topic)
                if n < seen:
                    return f"{name} has matched {n}/{seen} publishers of {topic}"
        return ""

    def _on_clock(self, raw: bytes) -> None:
        self._newest = (raw, time.monotonic())
        if self.first is None:  # the first tick itself, for the real-time factor
            self._read_newest()

    def _read_newest(self) -> None:
        from rclpy.serialization import deserialize_message

        from msv_ros import convert

        if self._newest is None:
            return
        raw, now = self._newest
        self._newest = None
        t = convert.from_clock(deserialize_message(raw, self._clock_type))
        if self.sim_time is None or t > self.sim_time:
            self.last_advance = now
        self.sim_time = t
        if self.first is None:
            self.first = (t, now)
        self.last = (t, now)

    def spin(self, timeout: float) -> None:
        self._spinner.spin_once(timeout)
        self._read_newest()

    @property
    def real_time_factor(self) -> float | None:
        if self.first is None or self.last is None or self.last[1] <= self.first[1]:
            return None
        return (self.last[0] - self.first[0]) / (self.last[1] - self.first[1])

    def close(self) -> None:
        import rclpy

        self._spinner.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def child_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    dds.apply(env)  # loopback + shared memory only, unless MSV_DDS_NETWORK=1 (msv_ros.dds)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    # launched nodes spin with msv_ros.spin.spin_lean (about half the CPU per callback of rclpy's
    # executor, which matters for the lockstep graph on 2 cores); MSV_SPIN=executor in the caller's env opts out
    env.setdefault("MSV_SPIN", "lean")
    # one BLAS / OpenMP thread per node: the nodes' linear algebra is small, five processes share 2 cores, and a
    # reduction split over threads can differ in the last bit between runs (a lockstep run must repeat exactly)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


@dataclass(frozen=True)
class Waits:
    """How long the launcher waits for what (seconds of wall time); see :func:`launch_scenario`."""

    timeout: float | None = None  # the whole run (None: no limit)
    stall: float = 30.0  # /clock not advancing (after it started)
    ready: float = 20.0  # the recorder's ready file
    settle: float = 30.0  # every node discovered and matched by the recorder
    settle_hold: float = 1.0  # ... and staying so before the start signal
    final_grace: float = 2.0  # the sim's exit after /clock reached the final time
    foreign: float = 3.0  # looking for another graph on the domain before anything starts (0: skip)


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of a launch: its name (log file ``<name>.log``), command and the nodes it runs."""

    name: str
    cmd: tuple[str, ...]
    members: tuple[str, ...] = ()


@dataclass(frozen=True)
class LaunchPlan:
    """What a launch will do, decided before anything runs (:func:`plan_launch`), then run by :func:`execute`.

    Building it checks the scenario and its parameters, finds every executable and each node's component (for
    ``compose``) and names every path; it starts nothing, writes nothing and does not touch DDS.
    ``msv-launch --dry-run`` prints it (:meth:`describe`).
    """

    scenario: Scenario
    domain_id: int | None  # None: execute() leases the lowest free id of msv_ros.domains.LAUNCH_RANGE
    log_dir: Path
    bag: Path | None
    composed: bool
    processes: tuple[ProcessSpec, ...]  # the nodes (or their container) and the Foxglove bridge, in start order
    recorder: ProcessSpec | None
    waits: Waits = Waits()
    summarize: bool = True
    foxglove_port: int | None = None  # the Foxglove bridge's WebSocket port (one of the processes)

    @property
    def params_file(self) -> Path:
        return self.log_dir / "params.yaml"  # what each node is given

    @property
    def run_params_file(self) -> Path:
        return self.log_dir / "run_params.yaml"  # every value each node will hold (into the bag's metadata)

    @property
    def scenario_file(self) -> Path:
        return self.scenario.path if self.scenario.path is not None else self.log_dir / "scenario.yaml"

    @property
    def status_file(self) -> Path:
        return self.log_dir / "recorder.status.json"

    @property
    def ready_file(self) -> Path:
        return self.log_dir / "recorder.ready"

    @property
    def sim_process(self) -> str:
        """The process that runs the sim node (its normal exit ends the run)."""
        sim = self.scenario.sim_node
        return next((p.name for p in self.processes if sim in (p.members or (p.name,))), sim)

    def describe(self) -> str:
        """The plan as text: domain, paths and each process's command line."""
        sc = self.scenario
        lines = [f"scenario {sc.name}: mode {sc.mode.value}, final time {sc.final_time:g} s, "
                 "ROS_DOMAIN_ID=" + (str(self.domain_id) if self.domain_id is not None else
                                     "the lowest free id of {}..{} at the start".format(*domains.LAUNCH_RANGE)),
                 f"logs: {self.log_dir}", f"bag: {self.bag if self.bag is not None else '(not recorded)'}"]
        for spec in ([self.recorder] if self.recorder is not None else []) + list(self.processes):
            members = f" (nodes {', '.join(spec.members)})" if len(spec.members) > 1 else ""
            lines.append(f"{spec.name}{members}: {' '.join(spec.cmd)}")
        return "\n".join(lines)


def plan_launch(
    name: str | Path,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    duration: float | None = None,
    mode: Mode | None = None,
    seed: int | None = None,
    domain_id: int | None = None,
    bag_dir: str | Path = REPO / "bags",
    bag_path: str | Path | None = None,
    record: bool | None = None,
    log_dir: str | Path | None = None,
    compose: bool | None = None,
    busy_poll: bool = False,
    foxglove: int | None = None,
    waits: Waits = Waits(),
    summarize: bool = True,
) -> LaunchPlan:
    """The :class:`LaunchPlan` of a scenario (arguments as :func:`launch_scenario`'s). Raises
    :class:`ScenarioError` for a bad scenario, parameters or option combination."""
    sc = load_scenario(name, overrides, duration=duration, mode=mode, seed=seed)
    commands = {spec.name: spec.command for spec in sc.nodes}  # every executable found before anything starts
    composed = sc.compose if compose is None else compose
    if busy_poll and not composed:
        raise ScenarioError("busy polling needs the nodes composed (--compose): one polling process per node "
                            "would keep every core busy")
    do_record = sc.record if record is None else record
    domain = None if domain_id is None else int(domain_id)
    stem = f"{sc.name}-{utc_stamp()}"
    bag: Path | None = None
    if do_record:
        bag = Path(bag_path) if bag_path is not None else default_bag_path(bag_dir, sc.name)
        stem = bag.stem
    logs = Path(log_dir) if log_dir is not None else REPO / "build" / "logs" / stem
    params_file = logs / "params.yaml"
    ros_args = ["--ros-args", "-r", f"__ns:={sc.namespace}", "--params-file", str(params_file)]
    procs: list[ProcessSpec] = []
    if composed:
        procs.append(ProcessSpec(CONTAINER, tuple(container_command(sc, ros_args, busy_poll=busy_poll)),
                                 tuple(s.name for s in sc.nodes)))
    else:
        for spec in sc.nodes:
            cmd = [*commands[spec.name], *ros_args, "-r", f"__node:={spec.name}"]
            if spec.use_sim_time:
                cmd += ["-p", "use_sim_time:=true"]
            procs.append(ProcessSpec(spec.name, tuple(cmd)))
    if foxglove is not None:
        vessel = str(sc.resolved.get(sc.sim_node, {}).get("vessel", "cybership2"))
        procs.append(ProcessSpec("msv_foxglove", (
            sys.executable, "-m", "msv_tools.foxglove", "--ros-args", "-r", f"__ns:={sc.namespace}",
            "-p", f"port:={int(foxglove)}", "-p", f"vessel:={vessel}")))
    plan = LaunchPlan(scenario=sc, domain_id=domain, log_dir=logs, bag=bag, composed=composed,
                      processes=tuple(procs), recorder=None, waits=waits, summarize=summarize,
                      foxglove_port=None if foxglove is None else int(foxglove))
    if bag is None:
        return plan
    recorder = ProcessSpec(RECORDER, (
        sys.executable, "-m", "msv_tools.record", "--known", "--all", "--namespace", sc.namespace,
        "-o", str(bag), "--ready-file", str(plan.ready_file), "--status-file", str(plan.status_file),
        "--metadata", f"scenario={sc.name}", "--metadata", f"mode={sc.mode.value}",
        "--metadata", f"seed={'' if seed is None else seed}",
        "--metadata", f"final_time={sc.final_time}",  # execute() adds domain_id
        "--run-params", str(plan.run_params_file), "--scenario-file", str(plan.scenario_file),
        "--scenario-name", sc.name))
    return dataclasses.replace(plan, recorder=recorder)


def launch_scenario(
    name: str | Path,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    duration: float | None = None,
    mode: Mode | None = None,
    seed: int | None = None,
    domain_id: int | None = None,
    bag_dir: str | Path = REPO / "bags",
    bag_path: str | Path | None = None,
    record: bool | None = None,
    log_dir: str | Path | None = None,
    quiet: bool = True,
    timeout: float | None = None,
    stall_timeout: float = 30.0,
    ready_timeout: float = 20.0,
    settle_timeout: float = 30.0,
    settle_hold: float = 1.0,
    console: IO[str] | None = None,
    stop_event: threading.Event | None = None,
    hurry_event: threading.Event | None = None,
    summarize: bool = True,
    compose: bool | None = None,
    final_grace: float = 2.0,
    busy_poll: bool = False,
    foreign_wait: float = 3.0,
    foxglove: int | None = None,
) -> LaunchResult:
    """Run a scenario to its end and return what happened (the Python API of ``msv-launch``):
    :func:`plan_launch`, then :func:`execute`.

    Parameters
    ----------
    name : str or Path
        Scenario name (``config/scenarios/<name>.yaml``) or path.
    overrides : mapping, optional
        ``{node: {param: value}}`` applied over the scenario's parameters.
    duration, mode, seed
        Override the final time [s], the sim mode and the sim's ``seed`` parameter.
    domain_id : int, optional
        ROS_DOMAIN_ID of the run (default: the lowest id of ``msv_ros.domains.LAUNCH_RANGE`` that no other
        process of this host holds, leased for the run; another graph found on it is skipped).
    timeout : float, optional
        Wall-time limit [s] (default: none).
    stall_timeout : float
        Stop with an error if ``/clock`` does not advance for this long [s] (after it started).
    settle_timeout : float
        Wait at most this long [s] for the graph to settle (every node discovered, every publisher matched
        by the recorder) before the start signal.
    settle_hold : float
        The graph must stay settled this long [s] before the start signal: node-to-node matching is not
        visible to the launcher, and discovery between two processes takes up to ~1.5 s here.
    stop_event : threading.Event, optional
        Set it to stop the run as if interrupted (used by the CLI's signal handlers).
    hurry_event : threading.Event, optional
        Set it (second Ctrl-C) to shorten the waits between SIGINT, SIGTERM and SIGKILL to 0.5 s.
    final_grace : float
        Once ``/clock`` has reached the final time, wait at most this long [s] for the sim node to finish its
        last step and exit by itself (``SIM_EXITED``) before stopping the nodes (``FINAL_TIME``).
    compose : bool, optional
        Run all nodes as components of one ``msv-container`` process (ROS 2 composition) instead of one process
        each (default: the scenario's ``compose`` key, else False). Same nodes, names, parameters and topics.
    foreign_wait : float
        Before anything starts, look this long [s] (discovery) for another graph on the domain: nodes in the
        scenario's namespace, another launcher or a publisher on ``/clock``. Found: :class:`DomainInUseError`
        (``msv-launch``: one line naming the domain, exit code 2). 0 skips the check.
    foxglove : int, optional
        Also start the Foxglove bridge (``msv_tools.foxglove``, process ``msv_foxglove``) with its WebSocket
        server on 127.0.0.1 and this port (0: any free port, in its log). Not part of the scenario's graph.
    busy_poll : bool
        With ``compose``: the container polls instead of sleeping between messages (``msv-container
        --busy-poll``): lower latency in real time, one core kept busy. Not for one process per node.
    """
    waits = Waits(timeout=timeout, stall=stall_timeout, ready=ready_timeout, settle=settle_timeout,
                  settle_hold=settle_hold, final_grace=final_grace, foreign=foreign_wait)
    plan = plan_launch(name, overrides, duration=duration, mode=mode, seed=seed, domain_id=domain_id,
                       bag_dir=bag_dir, bag_path=bag_path, record=record, log_dir=log_dir, compose=compose,
                       busy_poll=busy_poll, foxglove=foxglove, waits=waits, summarize=summarize)
    return execute(plan, quiet=quiet, console=console, stop_event=stop_event, hurry_event=hurry_event)


_RETURN_CODES = {StopReason.FINAL_TIME: 0, StopReason.SIM_EXITED: 0, StopReason.NODE_DIED: 1,
                 StopReason.STALLED: 3, StopReason.TIMEOUT: 3, StopReason.INTERRUPTED: 130,
                 StopReason.FOREIGN_CLOCK: 2}


def execute(plan: LaunchPlan, *, quiet: bool = True, console: IO[str] | None = None,
            stop_event: threading.Event | None = None, hurry_event: threading.Event | None = None) -> LaunchResult:
    """Run a :class:`LaunchPlan`: look for another graph on its domain, write the parameter files, start the
    recorder and wait until it is ready, start the processes, wait for the graph to settle, release the start
    gate, watch the run until it ends (see the module docstring), stop everything in order and summarize."""
    console = console or sys.stdout
    lease: domains.DomainLease | None = None
    dds.apply()  # the launcher's own participant (/clock, start gate) as the nodes
    if plan.domain_id is None:
        watch, lease = _leased_domain(plan)
        domain = lease.domain
    else:
        domain = plan.domain_id
        watch, foreign = _watch(plan, domain)
        if foreign:  # nothing started yet: a second graph on one domain mixes both (duplicate /clock, tau, ...)
            raise DomainInUseError(f"ROS_DOMAIN_ID={domain} is in use by another graph ({foreign}); stop it or "
                                   f"choose another --domain-id")
    try:
        return _execute(plan, domain, watch, quiet, console, stop_event, hurry_event)
    finally:
        if lease is not None:
            lease.release()


def _watch(plan: LaunchPlan, domain: int) -> tuple[_ClockWatch, str]:
    """The launcher's watch on ``domain`` and what other graph it found there ('' if none; the watch is then
    closed), looking for ``waits.foreign`` s."""
    watch = _ClockWatch(domain, plan.scenario.namespace)
    foreign = watch.foreign_graph(plan.waits.foreign) if plan.waits.foreign > 0 else ""
    if foreign:
        watch.close()
    return watch, foreign


def _leased_domain(plan: LaunchPlan) -> tuple[_ClockWatch, domains.DomainLease]:
    """The lowest free id of LAUNCH_RANGE, leased, with the watch on it; an id another graph uses without a
    lease (a run started with an explicit id, a foreign tool) is skipped."""
    skipped: list[int] = []
    while True:
        try:
            lease = domains.acquire(*domains.LAUNCH_RANGE, timeout=0.0, exclude=skipped)
        except TimeoutError as e:
            raise DomainInUseError(f"no free ROS_DOMAIN_ID: {e}; give one with --domain-id") from None
        watch, foreign = _watch(plan, lease.domain)
        if not foreign:
            return watch, lease
        lease.release()
        skipped.append(lease.domain)


def _execute(plan: LaunchPlan, domain: int, watch: _ClockWatch, quiet: bool, console: IO[str],
             stop_event: threading.Event | None, hurry_event: threading.Event | None) -> LaunchResult:
    sc, logs, bag, w = plan.scenario, plan.log_dir, plan.bag, plan.waits
    logs.mkdir(parents=True, exist_ok=True)
    write_params_file(sc, plan.params_file)
    sc.write_params_file(plan.run_params_file, resolved=True)
    if sc.path is None:
        plan.scenario_file.write_text(sc.text)
    env = child_env(domain)
    stop = stop_event or threading.Event()
    status_file = plan.status_file

    def say(text: str) -> None:
        console.write(f"[msv-launch] {text}\n")
        console.flush()

    say(f"scenario {sc.name}: mode {sc.mode.value}, final time {sc.final_time:g} s, ROS_DOMAIN_ID={domain}, "
        f"logs in {logs}")
    if sc.unchecked:
        say(f"parameters of {', '.join(sc.unchecked)} not checked before the start (node class unknown to "
            f"msv_tools.node_parameters): the node checks them itself")
    t_start = time.monotonic()
    recorder: _Proc | None = None
    procs: list[_Proc] = []
    reason = StopReason.INTERRUPTED
    died: dict[str, int] = {}
    try:
        if plan.recorder is not None:
            ready = plan.ready_file
            ready.unlink(missing_ok=True)
            status_file.unlink(missing_ok=True)
            recorder = _Proc(RECORDER, (*plan.recorder.cmd, "--metadata", f"domain_id={domain}"), env, logs,
                             quiet, console)
            deadline = time.monotonic() + w.ready
            while not ready.exists():
                if recorder.poll() is not None:
                    raise RuntimeError(f"recorder exited with code {recorder.poll()} (see {recorder.log_path})")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"recorder not ready after {w.ready} s (see {recorder.log_path})")
                time.sleep(0.02)
            say(f"recording to {bag}")
        for spec in plan.processes:
            procs.append(_Proc(spec.name, spec.cmd, env, logs, quiet, console, members=spec.members))
            if spec.name == CONTAINER:
                say(f"nodes composed in one process ({CONTAINER}): {', '.join(spec.members)}")
            elif spec.name == "msv_foxglove":
                say(f"Foxglove: ws://127.0.0.1:{plan.foxglove_port} (msv_foxglove; docs/FOXGLOVE.md)")
        sim_proc = plan.sim_process
        final_seen: float | None = None
        # ---- settle: every node up and heard by the recorder, then release the sim (wait_for_start)
        deadline = time.monotonic() + w.settle
        settled_since: float | None = None
        waiting = "nodes starting"
        while not stop.is_set() and all(p.poll() is None for p in procs):
            watch.spin(0.05)
            status = _read_status(status_file) if bag is not None else None
            waiting = watch.graph_settled([s.name for s in sc.nodes], status)
            now = time.monotonic()
            if waiting:
                settled_since = None
            elif settled_since is None:
                settled_since = now
            elif now - settled_since >= w.settle_hold:
                break
            if now > deadline:
                say(f"graph not settled after {w.settle:g} s ({waiting}); starting anyway")
                break
        watch.release_start()
        next_clock_check = time.monotonic() + 1.0
        # ---- run
        while True:
            watch.spin(0.05)
            now = time.monotonic()
            if stop.is_set():
                reason = StopReason.INTERRUPTED
                break
            exited: dict[str, int] = {p.name: c for p in procs if (c := p.poll()) is not None}
            if exited:
                if sim_proc in exited and exited[sim_proc] == 0 and len(exited) == 1:
                    reason = StopReason.SIM_EXITED
                else:
                    died = {n: int(c) for n, c in exited.items() if c != 0 or n != sim_proc}
                    reason = StopReason.NODE_DIED
                break
            if recorder is not None and recorder.poll() is not None:
                code = recorder.poll()
                died = {RECORDER: 0 if code is None else int(code)}
                reason = StopReason.NODE_DIED
                break
            if watch.sim_time is not None and watch.sim_time >= sc.final_time - 1e-9:
                # the sim answers its last step (and sends that step's evaluation topics) and exits by itself:
                # give it final_grace s to do so before stopping it
                final_seen = now if final_seen is None else final_seen
                if now - final_seen >= w.final_grace:
                    reason = StopReason.FINAL_TIME
                    break
            if watch.sim_time is not None and now - watch.last_advance > w.stall:
                reason = StopReason.STALLED
                break
            if watch.sim_time is None and now - t_start > max(w.stall, 60.0):
                reason = StopReason.STALLED
                break
            if w.timeout is not None and now - t_start > w.timeout:
                reason = StopReason.TIMEOUT
                break
            if now >= next_clock_check:  # simulated time is ours only while our sim node is its one source
                next_clock_check = now + 1.0
                sources = watch.clock_publishers()
                if len(sources) > 1:
                    say(f"/clock has {len(sources)} publishers ({', '.join(sources)}): another graph on "
                        f"ROS_DOMAIN_ID={domain}; its time is not ours, stopping")
                    reason = StopReason.FOREIGN_CLOCK
                    break
    except KeyboardInterrupt:
        reason = StopReason.INTERRUPTED
    finally:
        members = {p.name: p.members for p in procs}
        for name_, code in died.items():
            what = f"node {name_}" if len(members.get(name_, ())) <= 1 else \
                f"{name_} (nodes {', '.join(members[name_])})"
            say(f"{what} died with exit code {code} (log: {logs / (name_ + '.log')}); its last lines:")
            console.write(_tail(logs / f"{name_}.log", 12))
        if reason is not StopReason.NODE_DIED:
            say(f"stopping: {reason.value} (sim time {_fmt(watch.sim_time)} s)")
        killed = stop_processes(list(reversed(procs)), hurry=hurry_event)
        if recorder is not None:
            time.sleep(0.3)  # let the last messages in flight reach the recorder
            killed += stop_processes([recorder], sigint_wait=15.0, sigterm_wait=5.0, hurry=hurry_event)
        for p in [*procs, *([recorder] if recorder else [])]:
            p.join_output()
        if killed:
            say(f"had to SIGKILL: {', '.join(killed)}")
        rtf = watch.real_time_factor
        sim_time = watch.sim_time
        watch.close()
    wall = time.monotonic() - t_start
    exit_codes: dict[str, int | None] = {p.name: p.poll() for p in procs}
    if recorder is not None:
        exit_codes[RECORDER] = recorder.poll()
    returncode = _RETURN_CODES[reason]
    result = LaunchResult(scenario=sc.name, returncode=returncode, reason=reason, bag_path=bag, log_dir=logs,
                          wall_time=wall, sim_time=sim_time, domain_id=domain, exit_codes=exit_codes, died=died,
                          real_time_factor=rtf)
    if bag is not None:
        say(f"bag: {bag}")
        if plan.summarize and bag.exists():
            try:
                result.summary = _summary_function(sc.summary)(bag, {**sc.raw, "name": sc.name})
                console.write(result.summary + "\n")
            except Exception as e:  # noqa: BLE001 - a broken summary must not hide the run's outcome
                say(f"summary failed: {type(e).__name__}: {e}")
    say(f"{reason.value}; sim time {_fmt(sim_time)} s in {wall:.1f} s wall"
        + (f" (real-time factor {rtf:.2f})" if rtf else "") + f"; exit code {returncode}")
    console.flush()
    return result


def container_command(sc: Scenario, ros_args: Sequence[str], busy_poll: bool = False) -> list[str]:
    """The ``msv-container`` command running every node of ``sc`` (in the scenario's order)."""
    cmd = [sys.executable, "-m", "msv_ros.container", *(["--busy-poll"] if busy_poll else [])]
    for spec in sc.nodes:
        if not spec.component:
            raise ScenarioError(f"node {spec.name!r}: no component known for --compose (give `component:`)")
        cmd += ["--node", f"{spec.name}={spec.component}" + (":sim_time" if spec.use_sim_time else "")]
    return [*cmd, *ros_args]


def _read_status(path: Path) -> dict[str, int]:
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return {}


def _tail(path: Path, n: int) -> str:
    time.sleep(0.1)  # the output pump may still be writing
    try:
        lines = path.read_text(errors="replace").splitlines()[-n:]
    except OSError:
        return ""
    return "".join(f"    | {line}\n" for line in lines)


def _fmt(t: float | None) -> str:
    return "-" if t is None else f"{t:.2f}"


# ---------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="msv-launch", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario name (config/scenarios/<name>.yaml, MSV_SCENARIO_PATH, the packaged "
                                    "scenarios) or YAML path")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--realtime", dest="mode", action="store_const", const=Mode.REALTIME)
    g.add_argument("--lockstep", dest="mode", action="store_const", const=Mode.LOCKSTEP)
    p.add_argument("--seed", type=int, help="random seed of the simulator (parameter `seed`)")
    p.add_argument("--duration", type=float, help="final simulated time [s] (overrides final_time)")
    p.add_argument("--domain-id", type=int,
                   help="ROS_DOMAIN_ID (default: the lowest id of 1..39 that no other launcher or campaign run on "
                        "this host holds, leased for the run)")
    p.add_argument("--bag-dir", default=str(REPO / "bags"))
    p.add_argument("-o", "--output", help="bag directory (rosbag2 layout; default <bag-dir>/<scenario>-<UTC>), or a "
                                          "path ending in .mcap for a single MCAP file")
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="override a node parameter (YAML value), repeatable; shared.NAME=VALUE sets a shared "
                        "value (u0, pose_period) for every node that takes it. Unknown names and invalid values "
                        "are refused before anything starts")
    p.add_argument("--log-dir", help="node logs (default build/logs/<run>)")
    p.add_argument("-q", "--quiet", action="store_true", help="node output only to the log files")
    p.add_argument("--timeout", type=float, help="wall-time limit [s]")
    p.add_argument("--stall-timeout", type=float, default=30.0, help="s without /clock progress -> stop")
    c = p.add_mutually_exclusive_group()
    c.add_argument("--compose", dest="compose", action="store_const", const=True,
                   help="run the nodes as components of one process (msv-container) instead of one process each")
    c.add_argument("--processes", dest="compose", action="store_const", const=False,
                   help="one process per node (the default unless the scenario sets `compose: true`)")
    p.add_argument("--network", action="store_true",
                   help="open the graph to the network (MSV_DDS_NETWORK=1: no loopback-only DDS profile, discovery "
                        "range SUBNET) for a multi-host run; by default DDS listens on loopback and shared memory only")
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                   help="also run the Foxglove bridge (msv-foxglove): a live view on ws://127.0.0.1:PORT "
                        "(default 8765), goals and paths from Foxglove's publish panel")
    p.add_argument("--busy-poll", action="store_true",
                   help="with --compose: the container polls instead of sleeping (lower latency, one core busy)")
    p.add_argument("--dry-run", action="store_true",
                   help="check the scenario and its parameters and print the plan (domain, paths, every "
                        "process's command line) without starting anything")
    return p


def main(args: list[str] | None = None) -> int:
    opts = build_parser().parse_args(sys.argv[1:] if args is None else args)
    if opts.network:
        os.environ[dds.NETWORK_ENV] = "1"
    stop, hurry = threading.Event(), threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        if stop.is_set():
            sys.stderr.write("\n[msv-launch] again: stopping without waiting\n")
            hurry.set()
            return
        sys.stderr.write(f"\n[msv-launch] {signal.Signals(signum).name}: stopping the nodes "
                         "(again to hurry) ...\n")
        stop.set()

    try:
        plan = plan_launch(
            opts.scenario, parse_set(opts.set), duration=opts.duration, mode=opts.mode, seed=opts.seed,
            domain_id=opts.domain_id, bag_dir=opts.bag_dir, bag_path=opts.output,
            record=False if opts.no_record else None, log_dir=opts.log_dir, compose=opts.compose,
            busy_poll=opts.busy_poll, foxglove=opts.foxglove,
            waits=Waits(timeout=opts.timeout, stall=opts.stall_timeout))
        if opts.dry_run:
            print(plan.describe())
            return 0
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        result = execute(plan, quiet=opts.quiet, stop_event=stop, hurry_event=hurry)
    except ScenarioError as e:
        for line in str(e).splitlines():
            print(f"msv-launch: {line}", file=sys.stderr)
        return 2
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
