"""The lockstep input synchronizer: a trigger stamped t waits, bounded in wall time, for the inputs of its stamp.

In a lockstep run every node of the chain is triggered by one message (a ``/clock`` tick, an odometry, a tau*)
and answers it with the values of the same stamp; DDS does not order messages across topics, so an input stamped
t may arrive after the trigger stamped t. :class:`ExactTimeSync` holds the trigger until every input it waits for
has reached the stamp, so that a run does not depend on the delivery order (a second run gives the same numbers).

This is the role of the ExactTime policy of ``message_filters`` (not on PyPI; its synchronizer passes on a set of
messages only when all have the same stamp, and an incomplete set is dropped when its queue overflows), with what
a control loop needs instead of a queue:

- **one trigger, answered exactly once.** A trigger never waits forever: after ``sync_timeout`` seconds of *wall*
  time (simulated time stands still while the lockstep simulator waits) it is released with the latest values
  (reported ``sync_timeout_<input>``), and a newer trigger releases a waiting older one first (overtaken). Nothing
  is dropped unless the node says so.
- **give-up.** After ``sync_give_up`` consecutive misses of one input, triggers stop waiting for it (reported
  ``sync_given_up_<input>``), e.g. an input published at a lower rate; the node may resume it (:meth:`hit`).
- **the node's rule of what is due.** Which inputs a trigger stamped t lacks is the node's ``lacking(t)``: an
  input seen before whose newest stamp is behind t (controller, allocation, MPC), a measurement due by its learned
  schedule (:class:`PeriodicSchedule`, estimator), the command of the filter time (estimator).

Parameters, the same two names in every node that waits (its config dataclass has the fields,
:func:`validate_sync` checks them): ``sync_timeout`` [s wall; 0: never wait, the trigger is answered at once with
the latest values] and ``sync_give_up`` [consecutive misses; 0: never give up]. :data:`RENAMED` maps the names the
nodes used before to these (the launcher names the new one when an old one is given).

:class:`ExactTimeSync` is pure (a ``clock`` argument, no rclpy); :class:`LockstepSync` adds the node's steady
timer that polls while a trigger waits.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any, Generic, Protocol, TypeVar

P = TypeVar("P")

#: parameter names the nodes used before the one synchronizer -> the name (and meaning) now
RENAMED = {
    "pair_timeout": "sync_timeout",
    "odometry_timeout": "sync_timeout",
    "sync_measurements": "sync_timeout (0: a tick never waits)",
}


class SyncSettings(Protocol):
    """What the synchronizer reads from a node's config (read again at every use: live parameter changes)."""

    @property
    def sync_timeout(self) -> float: ...

    @property
    def sync_give_up(self) -> int: ...


def validate_sync(cfg: SyncSettings, *, allow_no_wait: bool = True) -> None:
    """Reject unusable ``sync_timeout`` / ``sync_give_up`` (ValueError with the reason)."""
    t = cfg.sync_timeout
    if not (isinstance(t, (int, float)) and math.isfinite(t) and (t >= 0 if allow_no_wait else t > 0)):
        raise ValueError(f"sync_timeout must be {'>= 0' if allow_no_wait else '> 0'} s (wall), got {t}")
    if cfg.sync_give_up < 0:
        raise ValueError(f"sync_give_up must be >= 0 (0: never give up), got {cfg.sync_give_up}")


def poll_period(timeout: float) -> float:
    """Wall-clock period at which a waiting trigger is checked: a tenth of the timeout, within [1 ms, 10 ms]."""
    return min(0.01, max(0.001, 0.1 * timeout))


class Release(Enum):
    """Why a trigger was released."""

    READY = "ready"  # every input it waited for has come, or it did not wait (sync_timeout 0)
    TIMEOUT = "timeout"  # sync_timeout of wall time passed
    OVERTAKEN = "overtaken"  # a newer trigger came


@dataclass(frozen=True)
class Held(Generic[P]):
    """The waiting trigger: its stamp, what the node needs to answer it, and the wall time its wait began."""

    t: float
    payload: P
    since: float


class ExactTimeSync(Generic[P]):
    """At most one trigger waits for the inputs its stamp lacks (module docstring).

    Parameters
    ----------
    lacking : ``lacking(t, payload)`` -> names of the inputs of the trigger stamped ``t`` that are due but have not
        come (the node's rule). Inputs given up are left out here.
    release : ``release(t, payload, why)``: answer the trigger (called exactly once per trigger, from
        :meth:`trigger`, :meth:`update`, :meth:`poll` or :meth:`reset`).
    settings : returns the node's current config with ``sync_timeout`` and ``sync_give_up``.
    report : ``report(key, text)`` for the problems (a :class:`msv_ros.diagnostics.Diagnostics`'s ``problem``).
    what, fallback : words of the reports: the trigger ("odometry", "tick") and what its answer uses instead.
    count_overtaken : an overtaken trigger counts (and reports) a miss of each input it lacked.
    give_up_after : per input, the misses after which it is given up instead of ``sync_give_up``.
    clock : wall clock [s] (``time.monotonic``).
    """

    def __init__(
        self,
        lacking: Callable[[float, P], Iterable[str]],
        release: Callable[[float, P, Release], None],
        settings: Callable[[], SyncSettings],
        report: Callable[[str, str], Any],
        *,
        what: str = "trigger",
        fallback: str = "using the latest values",
        count_overtaken: bool = False,
        give_up_after: dict[str, int] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._lacking = lacking
        self._release = release
        self._settings = settings
        self._report = report
        self._what = what
        self._fallback = fallback
        self._count_overtaken = count_overtaken
        self._give_up_after = dict(give_up_after or {})
        self._clock = clock
        self.held: Held[P] | None = None
        self.misses: dict[str, int] = {}
        self.given_up: set[str] = set()

    # ------------------------------------------------------------------ queries
    def waiting_for(self, t: float, payload: P) -> list[str]:
        """The inputs a trigger stamped ``t`` would wait for now (``lacking`` without those given up)."""
        return [n for n in self._lacking(t, payload) if n not in self.given_up]

    # ------------------------------------------------------------------ events
    def trigger(self, t: float, payload: P) -> bool:
        """A trigger stamped ``t``: a waiting older one is released first (overtaken); this one is released at
        once if it lacks nothing (or ``sync_timeout`` is 0), else it waits. True if it was released."""
        self.overtake()
        if self._settings().sync_timeout > 0 and self.waiting_for(t, payload):
            self.held = Held(t, payload, self._clock())
            self._on_hold()
            return False
        self._release(t, payload, Release.READY)
        return True

    def overtake(self) -> None:
        """A newer trigger came (or one the node rejected): release the waiting one now (overtaken)."""
        if self.held is not None:
            self._let_go(Release.OVERTAKEN, count=self._count_overtaken)

    def update(self) -> bool:
        """An input came (or the node's state changed): release the waiting trigger if it lacks nothing now."""
        if self.held is not None and not self.waiting_for(self.held.t, self.held.payload):
            self._let_go(Release.READY, count=False)
            return True
        return False

    def poll(self) -> None:
        """The wall timer: release the waiting trigger when it lacks nothing or its ``sync_timeout`` has passed."""
        if self.held is None:
            self._on_release()
            return
        if not self.update() and self._clock() - self.held.since >= self._settings().sync_timeout:
            self._let_go(Release.TIMEOUT, count=True)

    def restart(self) -> None:
        """The waiting trigger's timeout starts again now (e.g. it could not wait for its inputs until now)."""
        if self.held is not None:
            self.held = Held(self.held.t, self.held.payload, self._clock())

    def drop(self) -> Held[P] | None:
        """Take the waiting trigger away without releasing it (the node answers it otherwise, or not at all)."""
        held, self.held = self.held, None
        self._on_release()
        return held

    def hit(self, name: str, resume: bool = False) -> None:
        """Input ``name`` came on time: its misses start again from 0; ``resume`` waits again for an input given
        up (a given-up input stays given up without it)."""
        if name in self.given_up:
            if not resume:
                return
            self.given_up.discard(name)
        self.misses[name] = 0

    def reset(self) -> None:
        """Forget misses and give-ups (a restarted run); a waiting trigger is released first."""
        if self.held is not None:
            self._let_go(Release.OVERTAKEN, count=False)
        self.misses.clear()
        self.given_up.clear()

    # ------------------------------------------------------------------ internals
    def _let_go(self, why: Release, count: bool) -> None:
        held = self.held
        assert held is not None
        missed = self.waiting_for(held.t, held.payload) if count else []
        self.held = None
        self._on_release()
        cfg = self._settings()
        for name in missed:
            self.misses[name] = n = self.misses.get(name, 0) + 1
            if why is Release.TIMEOUT:
                self._report(f"sync_timeout_{name}", f"{self._what} stamped {held.t:.6f} s: its {name} did not "
                             f"come within {cfg.sync_timeout} s (wall); {self._fallback}")
            else:
                self._report(f"sync_{why.value}_{name}", f"{self._what} stamped {held.t:.6f} s: overtaken by a "
                             f"newer one before its {name} came; {self._fallback}")
            limit = self._give_up_after.get(name, cfg.sync_give_up)
            if limit > 0 and n >= limit:
                self.given_up.add(name)
                self._report(f"sync_given_up_{name}", f"{n} consecutive misses: no longer waiting for {name}")
        self._release(held.t, held.payload, why)

    def _on_hold(self) -> None:
        """Hook: a trigger started waiting."""

    def _on_release(self) -> None:
        """Hook: no trigger waits any more."""


class PeriodicSchedule:
    """Arrival schedule of one periodic input, learned from its stamps (period = last interval).

    Before the first message, one is expected at every multiple of ``initial_period`` (e.g. the sensor period: a
    simulator samples at t = 0, dt_y, 2 dt_y, ...), so that already the first triggers are deterministic.
    """

    def __init__(self, initial_period: float) -> None:
        self.initial_period = initial_period
        self.last: float | None = None
        self.period: float | None = None

    def note(self, t: float) -> bool:
        """A message stamped ``t`` came; True if it is on the schedule learned so far (interval = period)."""
        on_schedule = False
        if self.last is not None and t > self.last:
            interval = t - self.last
            on_schedule = self.period is not None and abs(interval - self.period) < 1e-6
            self.period = interval
        self.last = t
        return on_schedule

    def due(self, t: float) -> bool:
        """True if the next message is stamped ``t`` (and so has not come yet)."""
        if self.last is None:
            k = round(t / self.initial_period)
            return abs(t - k * self.initial_period) < 1e-6
        return self.period is not None and abs(t - (self.last + self.period)) < 1e-6


class LockstepSync(ExactTimeSync[P]):
    """:class:`ExactTimeSync` with a steady (wall-clock) timer on ``node`` that polls while a trigger waits
    (period :func:`poll_period` of the timeout at construction); the other arguments are those of
    :class:`ExactTimeSync`."""

    def __init__(self, node: Any, *args: Any, **kwargs: Any) -> None:
        from rclpy.clock import Clock, ClockType

        super().__init__(*args, **kwargs)
        self._timer = node.create_timer(poll_period(self._settings().sync_timeout), self.poll,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()  # runs only while a trigger waits

    def _on_hold(self) -> None:
        self._timer.reset()

    def _on_release(self) -> None:
        self._timer.cancel()
