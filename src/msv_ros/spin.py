"""How the nodes are spun: :func:`run_node` (the ``main()`` of a node), :func:`spin_lean` / :class:`LeanSpinner`
(the lean loop the launched nodes and the container use) and :func:`defer`.

One switch chooses the loop of a node started by :func:`run_node`: ``MSV_SPIN=lean`` in its environment (the
launcher sets it for the nodes it starts; ``MSV_SPIN=executor`` in the launcher's environment opts out) spins it
with :func:`spin_lean`, anything else with rclpy's ``SingleThreadedExecutor``. The lean loop uses rclpy
internals (``_rclpy.WaitSet``, the entities' ``handle``, ``handle.pointer``, ``take_message``,
``call_timer``); ``test/unit/test_spin_internals.py`` fails loudly, naming what is missing, if a new rclpy
changes them.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from msv_ros.graph import MatchReporter
from msv_ros.trace import Trace

RCLError = _rclpy.RCLError
SPIN_ENV = "MSV_SPIN"  #: "lean": run_node spins with spin_lean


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
    lean = lean or os.environ.get(SPIN_ENV, "") == "lean"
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
    wait-set round per hop (Fast DDS delivers within a participant during ``publish``). Its speed gain is within
    the noise of ``scripts/bench_dp.py``; it is there for :func:`defer`: the calls deferred during a wake-up
    run once the whole chain has been served, so in a container they never hold up the next node of the chain.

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
    fallback executor is due), serves the ready timers, drains the ready subscriptions, sweeps (several nodes
    only; at most ``max_sweeps``, and not past the fallback executor's time), runs the fallback executor when
    due, and then the calls :func:`defer` queued. ``close()`` runs what is still queued, releases the handles
    and writes the trace (``MSV_TRACE``)."""

    def __init__(self, nodes: Node | Sequence[Node], other_period: float = 0.2, busy_poll: bool = False,
                 max_sweeps: int = 32) -> None:
        self.group: list[Node] = [nodes] if isinstance(nodes, Node) else list(nodes)
        if not self.group:
            raise ValueError("spin_lean: no node to spin")
        self.other_period = float(other_period)
        self.busy_poll = bool(busy_poll)
        self.sweep = len(self.group) > 1  # several nodes: messages among them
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
