"""Small shared things of the nodes: ``main()`` pattern, diagnostics, finite checks, parameters.

Typical node::

    @dataclass
    class EstimatorConfig:
        dt: float = 0.01
        model: ObserverModel = ObserverModel.LUMPED     # enums are declared as their name (string)
        r0: list[float] = field(default_factory=lambda: [0.1, 0.1, 0.01])

    class EstimatorNode(Node):
        def __init__(self):
            super().__init__("estimator")
            self.params = declare_dataclass_parameters(self, EstimatorConfig(), validate=check_config)
            self.diag = Diagnostics(self, period=1.0)
            ...
        def on_pose(self, msg):
            try:
                t, eta, R = convert.from_pose_measurement(msg)
            except MessageError as e:
                self.diag.problem("rejected_pose", str(e))
                return
            cfg = self.params.config          # always the latest accepted values
            ...
            self.diag.set("nis", nis)
            self.diag.update(t)               # publishes <node>/diagnostics when due (sim time)

    def main(args=None):
        run_node(EstimatorNode, args)
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from msv_ros import qos
from msv_ros.convert import Level, MessageError, diagnostics_msg
from msv_ros.params import ParameterBinding, config_from_parameters, declare_dataclass_parameters
from msv_ros.trace import Trace

T = TypeVar("T")
RCLError = _rclpy.RCLError
SWEEP_ENV = "MSV_SWEEP"  #: "0": a spinner of several nodes does not sweep (LeanSpinner)


# ------------------------------------------------------------------------------------------ run_node


def spin_lean(nodes: Node | Sequence[Node], other_period: float = 0.2, busy_poll: bool = False) -> None:
    """Spin one node, or several nodes of one process, with less overhead per callback than rclpy's
    SingleThreadedExecutor.

    Subscriptions and timers of all ``nodes`` are served from one wait set, rebuilt only when their entities
    change, and every ready subscription is drained (all queued messages) per wake-up; rclpy's executor instead
    builds a new wait set and an asyncio-style task for every callback (~80 us each in Python here). Everything
    else (parameter services, other waitables; not the subscriptions and timers, which only this loop serves)
    is served by a SingleThreadedExecutor every ``other_period`` s
    (a parameter set waits at most that long; one such round over the five nodes of the DP container took
    0.26 ms median, 0.65 ms mean: 1.3 % of a lockstep run's wall time at the former 50 ms, 0.3 % at 200 ms).
    Callbacks run in this thread, in order (nodes in the given order); exceptions propagate, with a note naming
    the node and the topic. Returns when the context shuts down.

    Several nodes (a container) are also served in *sweeps*: after the ready subscriptions, every subscription is
    taken from again, sweep after sweep, until one finds nothing, so that a chain of messages among the nodes
    (lockstep: sim -> estimator -> controller -> allocation -> sim) runs to its end in one wake-up instead of one
    wait-set round per hop (Fast DDS delivers within a participant during ``publish``). A failed take costs
    about 1.4 us, a wait-set round several tens, so the gain is small: the lockstep ``dp_lumped`` container ran
    4.00-4.32x real time with sweeps against 3.60-3.88x without in three interleaved pairs of runs, and
    2.90 / 3.68x against 3.30 / 3.11x in ``scripts/bench_dp.py`` on a slower host:
    within that host's noise. ``MSV_SWEEP=0`` in the environment turns the sweeps off.

    With ``busy_poll=True`` the wait never blocks: the thread polls its wait set and keeps one core busy all the
    time. On a shared virtual machine a thread that sleeps between steps comes back slowly (in real time the same
    chain took ~1.6x as long per step as in lockstep, where it never sleeps); polling cuts most of that at the
    price of a core, the classic trade of low-latency control loops. Use it for one process (a container), not
    for every node.

    With ``MSV_TRACE=<dir>`` every callback and
    publish is timed (:mod:`msv_ros.trace`); the trace file is named after the node, or ``container`` for
    several.
    """
    spinner = LeanSpinner(nodes, other_period=other_period, busy_poll=busy_poll)
    try:
        while spinner.context.ok():
            if not spinner.spin_once():
                break
    finally:
        spinner.close()


class _OthersExecutor(SingleThreadedExecutor):
    """The LeanSpinner's executor for everything but subscriptions and timers (parameter services, clients,
    guard conditions, waitables): those are the spinner's own. Without the filter a message that arrived just
    before this executor's turn could be taken by it, outside the spinner's order and its error notes."""

    def can_execute(self, entity: Any) -> bool:
        if isinstance(entity, (Subscription, Timer)):
            return False
        return super().can_execute(entity)


_DEFER_ATTR = "_msv_deferred"  # a node spun by a LeanSpinner: that spinner's queue of deferred calls


def defer(node: Node, callback: Callable[..., Any], *args: Any) -> None:
    """Run ``callback(*args)`` once the work that is ready now is done: for what a callback does after its
    output is published (diagnostics, topics only the recorder reads), so that in a container it no longer
    holds up the next node of the chain (the whole chain runs in one thread there).

    Under a :class:`LeanSpinner` the call is queued and runs at the end of the spinner's wake-up, after every
    message the wake-up's callbacks published to the process's own subscriptions has been served (in real time:
    once the chain has reached the simulator). Under any other executor, and for a node no LeanSpinner spins
    (tests that call callbacks directly), it runs at once. Pass the values the call needs as ``args``: by the
    time it runs, the node may have handled further messages.
    """
    queue = getattr(node, _DEFER_ATTR, None)
    if queue is None:
        callback(*args)
    else:
        queue.append((node, callback, args))


class LeanSpinner:
    """The loop of :func:`spin_lean`, one wake-up at a time (for a caller with a loop of its own, such as the
    launcher's ``/clock`` watch): ``spin_once(timeout)`` waits at most ``timeout`` s (default: until the
    fallback executor is due), serves the ready timers, drains the ready subscriptions, sweeps (``sweep``:
    default for several nodes; at most ``max_sweeps``, and not past the fallback executor's time), runs the
    fallback executor when due, and then the calls :func:`defer` queued. ``close()`` runs what is still queued,
    releases the handles and writes the trace (``MSV_TRACE``)."""

    def __init__(self, nodes: Node | Sequence[Node], other_period: float = 0.2, busy_poll: bool = False,
                 sweep: bool | None = None, max_sweeps: int = 32) -> None:
        self.group: list[Node] = [nodes] if isinstance(nodes, Node) else list(nodes)
        if not self.group:
            raise ValueError("spin_lean: no node to spin")
        self.other_period = float(other_period)
        self.busy_poll = bool(busy_poll)
        # several nodes: messages among them; MSV_SWEEP=0 switches the default off (scripts/bench_dp.py compares)
        self.sweep = (len(self.group) > 1 and os.environ.get(SWEEP_ENV, "1") != "0") if sweep is None else bool(sweep)
        self.max_sweeps = int(max_sweeps)
        self.trace = Trace.from_env()
        if self.trace is not None:
            self.trace.trace_publishes()
        self.context = self.group[0].context
        self._fallback = _OthersExecutor(context=self.context)
        for node in self.group:
            self._fallback.add_node(node)
        self._stack = contextlib.ExitStack()
        self._key: tuple[tuple[int, ...], tuple[int, ...]] | None = None
        # (handle, its pointer, callback, message type, raw, with_info, node, topic) per subscription; a handle
        # stays valid while entered in the stack (rclpy defers its destruction): stable pointers between rebuilds
        self._subs: list[tuple[Any, int, Callable[..., Any], Any, bool, bool, Node, str]] = []
        self._timers: list[tuple[Any, int, Callable[..., Any], Node]] = []
        self._wait_set: Any = None
        self._next_other = time.monotonic()
        self._deferred: list[tuple[Node, Callable[..., Any], tuple[Any, ...]]] = []  # defer()
        for node in self.group:
            setattr(node, _DEFER_ATTR, self._deferred)

    def _refresh(self) -> None:
        """Rebuild the entity table and the wait set if the nodes' subscriptions or timers changed."""
        group = self.group
        cur = (tuple(id(s) for n in group for s in n.subscriptions), tuple(id(t) for n in group for t in n.timers))
        if cur == self._key:
            return
        self._stack.close()
        self._stack = contextlib.ExitStack()
        self._subs, self._timers = [], []
        for n in group:
            for sub in n.subscriptions:
                self._stack.enter_context(sub.handle)
                self._subs.append((sub.handle, sub.handle.pointer, sub.callback, sub.msg_type, sub.raw,
                                   sub._callback_type is not sub.CallbackType.MessageOnly, n, sub.topic_name))
            for tm in n.timers:
                self._stack.enter_context(tm.handle)
                self._timers.append((tm.handle, tm.handle.pointer, tm.callback, n))
        self._stack.enter_context(self.context.handle)  # type: ignore[arg-type]
        self._wait_set = (_rclpy.WaitSet(len(self._subs), 0, len(self._timers), 0, 0, 0, self.context.handle)
                          if self._subs or self._timers else None)
        self._key = cur

    def spin_once(self, timeout: float | None = None) -> bool:
        """One wake-up (see the class docstring); False if the context was shut down meanwhile."""
        ctx, trace = self.context, self.trace
        if self._key is None or time.monotonic() >= self._next_other:  # entities change rarely
            self._refresh()
        due = max(0.0, self._next_other - time.monotonic())
        wait = due if timeout is None else min(due, max(0.0, timeout))
        wait_set = self._wait_set
        if wait_set is not None:
            wait_set.clear_entities()
            for sub_entry in self._subs:
                wait_set.add_subscription(sub_entry[0])
            for timer_entry in self._timers:
                wait_set.add_timer(timer_entry[0])
            wait_set.wait(0 if self.busy_poll else int(wait * 1e9))
            if not ctx.ok():
                return False
            woke = time.perf_counter()
            ready_timers = set(wait_set.get_ready_entities("timer"))
            if ready_timers:
                for handle, pointer, callback, node in self._timers:
                    if pointer in ready_timers:
                        handle.call_timer()
                        a = time.perf_counter()
                        _run(node, "a timer", callback)
                        if trace is not None:
                            trace.add(woke, a, time.perf_counter(), "timer")
            ready_subs = set(wait_set.get_ready_entities("subscription"))
            self._serve([e for e in self._subs if e[1] in ready_subs], woke)
            if self.sweep:
                # what this wake-up's callbacks published to this process's own subscriptions (a container's
                # chain sim -> estimator -> controller -> allocation -> sim) is taken now, sweep after sweep,
                # instead of one wait-set round per hop; bounded so that the fallback executor is still served
                sweeps = 0
                while ctx.ok() and sweeps < self.max_sweeps and time.monotonic() < self._next_other:
                    sweeps += 1
                    if not self._serve(self._subs, woke):
                        break
        else:
            time.sleep(wait)
        if time.monotonic() >= self._next_other:
            if not ctx.ok():
                return False
            try:
                self._fallback.spin_once(timeout_sec=0.0)
            except ExternalShutdownException:  # the context went down between the check and the wait
                return False
            self._next_other = time.monotonic() + self.other_period
        if self._deferred and ctx.ok():
            self._run_deferred()
        return ctx.ok()

    def _serve(self, entries: Sequence[tuple[Any, int, Callable[..., Any], Any, bool, bool, Node, str]],
               woke: float) -> bool:
        """Take every queued message of ``entries`` and run its callback; whether any was taken."""
        ctx, trace, served = self.context, self.trace, False
        for handle, _pointer, callback, msg_type, raw, with_info, node, topic in entries:
            while (taken := _take(handle, msg_type, raw, ctx)) is not None:
                served = True
                a = time.perf_counter()
                if with_info:
                    _run(node, topic, callback, taken[0], taken[1])
                else:
                    _run(node, topic, callback, taken[0])
                if trace is not None:
                    trace.add(woke, a, time.perf_counter(), topic)
        return served

    def _run_deferred(self) -> None:
        """The calls :func:`defer` queued (and those they queue), in order."""
        trace, queue = self.trace, self._deferred
        i = 0
        while i < len(queue):
            node, callback, args = queue[i]
            i += 1
            a = time.perf_counter()
            try:
                _run(node, "a deferred call", callback, *args)
            except BaseException:
                del queue[:i]  # the failed call and those before it are done; the rest run at the next wake-up
                raise
            if trace is not None:
                trace.add(a, a, time.perf_counter(), "deferred")
        queue.clear()

    def close(self) -> None:
        try:
            if self._deferred and self.context.ok():
                self._run_deferred()
        finally:
            for node in self.group:
                if getattr(node, _DEFER_ATTR, None) is self._deferred:
                    delattr(node, _DEFER_ATTR)
            self._deferred.clear()
        if self.trace is not None:
            self.trace.dump(self.group[0].get_name() if len(self.group) == 1 else "container")
            self.trace = None
        self._stack.close()
        for node in self.group:
            self._fallback.remove_node(node)
        self._fallback.shutdown()


def _run(node: Node, what: str, callback: Callable[..., Any], *args: Any) -> None:
    """``callback(*args)``; an exception leaves with a note naming the node and the callback (in a container
    of several nodes the traceback alone does not say whose callback it was)."""
    try:
        callback(*args)
    except (KeyboardInterrupt, ExternalShutdownException, RCLError):
        raise
    except Exception as e:
        e.add_note(f"in node {node.get_fully_qualified_name()}, callback of {what}")
        raise


def _take(handle: Any, msg_type: Any, raw: bool, ctx: Any) -> Any:
    """``take_message`` of a subscription handle; None once the context is shut down (rclpy's conversion raises
    a RuntimeError when the subscription is torn down under a take at shutdown)."""
    try:
        return handle.take_message(msg_type, raw)
    except (RuntimeError, RCLError):
        if ctx.ok():
            raise
        return None


# ------------------------------------------------------------------------------ start gate: matching

#: latched topic (relative to the node's namespace) on which every node reports how many publishers each of
#: its subscriptions has matched; the launcher releases simulated time only when every subscription has
#: matched every publisher of its topic that the launcher sees (see :class:`MatchReporter`)
MATCH_TOPIC = "launcher/matched"


class Subscribed:
    """``wanted()``: whether any of ``publishers`` has a subscriber, asked of the middleware at most every
    ``period`` s of wall time. For topics only the recorder or a viewer reads (a node builds and publishes them
    only then): ``get_subscription_count`` costs a few µs per publisher and call, on every step of the loop.
    A subscriber that appears is served from the next query on, within ``period`` (the launcher starts the
    simulated time only once the recorder matches every topic, so a recorded run misses nothing)."""

    def __init__(self, *publishers: Any, period: float = 0.2) -> None:
        self.publishers = publishers
        self.period = float(period)
        self._next = -math.inf
        self._wanted = False

    def wanted(self) -> bool:
        now = time.monotonic()
        if now >= self._next:
            self._wanted = any(p.get_subscription_count() > 0 for p in self.publishers)
            self._next = now + self.period
        return self._wanted


class MatchReporter:
    """Reports, latched on :data:`MATCH_TOPIC`, how many publishers each subscription of ``node`` has matched.

    DDS matching between two nodes is invisible to a third participant (the launcher): it sees both
    endpoints, not whether they found each other. A volatile message sent before the match is lost, which in
    lockstep changes the run (a lost first estimate made the MPC answer t = 0 without one). So every node
    publishes ``DiagnosticStatus(name=<node>, values=[(topic, matched count)])`` whenever the counts change
    (checked every ``period`` s of wall time for ``duration`` s after start-up), and the launcher waits for
    matched >= the publishers it sees on every topic. Several subscriptions on one topic (the TimeSource's
    ``/clock`` and the node's own) report the lowest count.

    Every node gets one (``run_node``, ``msv-container``, the simulator's own ``main``), so it also starts the
    node's :class:`PublisherGuard` (``self.guard``): the check that nobody else publishes on its topics.
    """

    def __init__(self, node: Node, period: float = 0.1, duration: float = 120.0):
        self._node = node
        self.guard = PublisherGuard(node)
        self._pub = node.create_publisher(DiagnosticStatus, MATCH_TOPIC, qos.LATCHED)
        self._last: dict[str, int] | None = None
        self._until = time.monotonic() + duration
        self._timer = node.create_timer(period, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.check()

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for sub in self._node.subscriptions:
            n = sub.get_publisher_count()
            out[sub.topic_name] = min(n, out.get(sub.topic_name, n))
        return out

    def check(self) -> None:
        if time.monotonic() > self._until:
            self._timer.cancel()
            return
        counts = self.counts()
        if counts != self._last:
            self._last = counts
            values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counts.items())]
            self._pub.publish(DiagnosticStatus(name=self._node.get_name(), values=values))


#: topics every node may share with others (all other topics a node publishes are its own)
SHARED_TOPICS = ("/rosout", "/parameter_events")


class PublisherGuard:
    """Refuses a second publisher on the topics only this node may own: every topic it publishes (``/clock`` of
    the simulator, its outputs, its diagnostics) but :data:`SHARED_TOPICS` and :data:`MATCH_TOPIC`.

    Every ``period`` s of wall time it asks the middleware who publishes on each of them; a publisher of another
    node (a second graph on the domain, a replay, a stray tool) is reported once per new set of publishers:
    logged as an error naming the topic and the other nodes, and raised as ERROR ``foreign_publisher`` in the
    node's :class:`Diagnostics` (its ``diag`` attribute) when it has one. ``conflicts`` holds the current
    ``{topic: [other publishers' node names]}``. The launcher refuses to start a graph on a domain in use;
    this is what a node sees when one appears later anyway.
    """

    def __init__(self, node: Node, period: float = 2.0, shared: Sequence[str] = ()) -> None:
        self._node = node
        ns = node.get_namespace().rstrip("/")
        self._shared = {*SHARED_TOPICS, f"{ns}/{MATCH_TOPIC}", *shared}
        self.conflicts: dict[str, list[str]] = {}
        self._reported: dict[str, tuple[str, ...]] = {}
        self._timer = node.create_timer(period, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def foreign_publishers(self) -> dict[str, list[str]]:
        """``{topic: [node names]}`` of the other nodes publishing on this node's own topics."""
        me = (self._node.get_name(), self._node.get_namespace())
        out: dict[str, list[str]] = {}
        for topic in sorted({p.topic_name for p in self._node.publishers} - self._shared):
            others = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                             for i in self._node.get_publishers_info_by_topic(topic)
                             if (i.node_name, i.node_namespace) != me})
            if others:
                out[topic] = others
        return out

    def check(self) -> None:
        try:
            found = self.foreign_publishers()
        except (RCLError, RuntimeError):  # the node is being torn down
            return
        self.conflicts = found
        for topic, others in found.items():
            if tuple(others) == self._reported.get(topic):
                continue
            self._reported[topic] = tuple(others)
            text = (f"{topic} is this node's own topic but {', '.join(others)} also publish(es) on it: another "
                    f"graph on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}? Their messages mix with "
                    f"ours; stop them or use another domain id")
            diag = getattr(self._node, "diag", None)
            if isinstance(diag, Diagnostics):
                diag.error("foreign_publisher", text)
            else:
                self._node.get_logger().error(f"foreign_publisher: {text}")
        for topic in set(self._reported) - set(found):
            del self._reported[topic]


def run_node(factory: Callable[[], Node], args: list[str] | None = None, lean: bool = False) -> None:
    """Run one node until shutdown: the STYLE.md ``main()`` pattern.

    rclpy 7.1 (Jazzy) has no context-manager form of ``rclpy.init``; this is its equivalent:
    init, build the node, spin a SingleThreadedExecutor, and treat Ctrl-C (``KeyboardInterrupt``) and
    SIGINT/SIGTERM (rclpy's signal handlers shut the context down -> ``ExternalShutdownException``) as a
    normal exit. Any other exception propagates, so a crashing node exits non-zero with its traceback.
    With ``lean=True`` the node is spun by :func:`spin_lean` instead.
    """
    rclpy.init(args=args)
    node = None
    lean = lean or os.environ.get("MSV_SPIN", "") == "lean"
    try:
        node = factory()
        MatchReporter(node)  # for the launcher's start gate (a 10 Hz check for the first 120 s)
        if lean:
            try:
                spin_lean(node)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            except RCLError:
                if node.context.ok():
                    raise
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            spin_until_shutdown(executor)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def spin_until_shutdown(executor: Executor) -> None:
    """``executor.spin()``, returning normally on Ctrl-C or SIGINT/SIGTERM.

    rclpy's signal handler shuts the context down; depending on where the executor is at that moment,
    spin raises ``ExternalShutdownException``, ``KeyboardInterrupt`` or an ``RCLError`` ("context is not
    valid"). The last is only swallowed when the context really is shut down.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if executor.context.ok():
            raise


def now_s(node: Node) -> float:
    """The node's clock (simulated time with ``use_sim_time``) in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


# -------------------------------------------------------------------------------------------- finite


def require_finite(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float array, raising :class:`MessageError` if non-finite or of the wrong shape."""
    a = np.asarray(value, dtype=float)
    if shape is not None and a.shape != shape:
        raise MessageError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: non-finite value")
    return a


def is_finite(value: Any) -> bool:
    """True if every element of ``value`` is finite."""
    return bool(np.all(np.isfinite(np.asarray(value, dtype=float))))


# --------------------------------------------------------------------------------------- diagnostics


class Diagnostics:
    """Counters and last values of a node, published on ``<node name>/diagnostics`` at most every ``period``.

    The period is in the node's clock (simulated time). Nodes call :meth:`update` with the current sample
    time from their main callback; with ``use_timer=True`` a timer on the node clock also publishes (use it
    for nodes whose main callback can stop, e.g. on missing input). A jump of time backwards (replay,
    restart) re-arms the publication.

    The published level is the worst level raised since the last publication (:meth:`problem` raises WARN,
    :meth:`error` ERROR), with the last problem message.
    """

    def __init__(self, node: Node, period: float = 1.0, use_timer: bool = False, throttle_s: float = 1.0):
        self._node = node
        self._name = node.get_name()
        self._period = float(period)
        self._throttle = float(throttle_s)
        self._pub = node.create_publisher(DiagnosticArray, f"{self._name}/diagnostics", qos.COMMAND)
        self.values: dict[str, object] = {}
        self.counters: dict[str, int] = {}
        self._level = Level.OK
        self._message = ""
        self._last_pub: float | None = None
        self._last_log: dict[str, float] = {}
        self._timer = node.create_timer(self._period, self._on_timer) if use_timer else None

    def set(self, key: str, value: object) -> None:
        """Record the latest value of ``key`` (numbers, strings, arrays)."""
        self.values[key] = value

    def count(self, key: str, n: int = 1) -> int:
        """Add ``n`` to counter ``key``; returns its new value."""
        c = self.counters.get(key, 0) + n
        self.counters[key] = c
        return c

    def problem(self, key: str, message: str, level: Level = Level.WARN) -> int:
        """Count a handled problem (rejected message, timeout, fallback), log it (throttled), raise the level."""
        c = self.count(key)
        if level > self._level:
            self._level = level
        self._message = f"{key}: {message}"
        wall = time.monotonic()
        if wall - self._last_log.get(key, -math.inf) >= self._throttle:
            self._last_log[key] = wall
            log = self._node.get_logger()
            text = f"{key} (#{c}): {message}"
            if level >= Level.ERROR:
                log.error(text)
            else:
                log.warning(text)
        return c

    def error(self, key: str, message: str) -> int:
        """:meth:`problem` with level ERROR."""
        return self.problem(key, message, Level.ERROR)

    def due(self, t: float) -> bool:
        """True if :meth:`update` at time ``t`` would publish (to compute costly values only then)."""
        return self._last_pub is None or t - self._last_pub >= self._period or t < self._last_pub

    def update(self, t: float) -> bool:
        """Publish if ``period`` has passed since the last publication (in the node's time ``t``)."""
        if self.due(t):
            self.publish(t)
            return True
        return False

    def publish(self, t: float) -> None:
        """Publish now, stamped ``t``, and reset the level to OK."""
        values: dict[str, object] = {**self.counters, **self.values}
        self._pub.publish(diagnostics_msg(t, self._name, values, self._level, self._message))
        self._last_pub = t
        self._level = Level.OK
        self._message = ""

    def _on_timer(self) -> None:
        self.update(now_s(self._node))


# ---------------------------------------------------------------------------------------- parameters
# (the dataclass binding lives in msv_ros.params; imported here for the nodes)

__all__ = [
    "Diagnostics",
    "config_from_parameters",
    "ParameterBinding",
    "declare_dataclass_parameters",
    "is_finite",
    "now_s",
    "MATCH_TOPIC",
    "MatchReporter",
    "PublisherGuard",
    "SHARED_TOPICS",
    "require_finite",
    "run_node",
    "LeanSpinner",
    "spin_lean",
    "spin_until_shutdown",
]
