"""Opt-in timing trace of a node graph: where a lockstep step's wall time goes.

With ``MSV_TRACE=<dir>`` in its environment, every node spun by :func:`msv_ros.spin.spin_lean` records,
for each callback it runs and each message it publishes, ``(woke, start, end, what)`` in
``time.perf_counter()`` seconds (CLOCK_MONOTONIC, comparable between the processes of one machine): ``woke`` is
when the wait returned, ``start``/``end`` bracket the callback (or the ``publish`` call), ``what`` is the topic
(``"pub <topic>"`` for publishes, ``"timer"`` for timers). At shutdown it writes ``<dir>/<node name>.json``.

``python -m msv_ros.trace DIR`` prints, per node and callback, the count, the median and mean duration and the
total, largest totals first. Tracing costs about 2 us per event; it is off unless the variable is set.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ENV = "MSV_TRACE"


class Trace:
    """Events of one process (one node): see the module docstring."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.events: list[tuple[float, float, float, str]] = []
        self._patched: Any = None

    @classmethod
    def from_env(cls) -> Trace | None:
        d = os.environ.get(ENV, "")
        return cls(d) if d else None

    def add(self, woke: float, start: float, end: float, what: str) -> None:
        self.events.append((woke, start, end, what))

    def trace_publishes(self) -> None:
        """Wrap rclpy's ``Publisher.publish`` (this process only) so that every publish is an event."""
        from rclpy.publisher import Publisher

        original = Publisher.publish
        events = self.events

        def publish(pub: Any, msg: Any) -> None:
            a = time.perf_counter()
            original(pub, msg)
            b = time.perf_counter()
            events.append((a, a, b, "pub " + pub.topic_name))

        Publisher.publish = publish  # type: ignore[method-assign, assignment]
        self._patched = (Publisher, original)

    def dump(self, name: str) -> Path:
        if self._patched is not None:
            cls, original = self._patched
            cls.publish = original
            self._patched = None
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"{name}.json"
        path.write_text(json.dumps(self.events))
        return path


def load(directory: str | Path) -> dict[str, list[tuple[float, float, float, str]]]:
    """``{node name: events}`` of every ``*.json`` in ``directory``."""
    return {p.stem: [tuple(e) for e in json.loads(p.read_text())] for p in sorted(Path(directory).glob("*.json"))}


def summary(directory: str | Path) -> list[tuple[str, str, int, float, float, float]]:
    """Rows ``(node, what, count, median_ms, mean_ms, total_s)``, largest total first."""
    rows = []
    for node, events in load(directory).items():
        by: dict[str, list[float]] = defaultdict(list)
        for _woke, a, b, what in events:
            by[what].append(b - a)
        for what, d in by.items():
            d.sort()
            rows.append((node, what, len(d), 1e3 * d[len(d) // 2], 1e3 * sum(d) / len(d), sum(d)))
    rows.sort(key=lambda r: -r[5])
    return rows


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m msv_ros.trace DIR", file=sys.stderr)
        return 2
    print(f"{'node':18s} {'callback / publish':45s} {'count':>7s} {'median ms':>10s} {'mean ms':>8s} {'total s':>8s}")
    for node, what, n, med, mean, tot in summary(args[0]):
        print(f"{node:18s} {what:45s} {n:7d} {med:10.3f} {mean:8.3f} {tot:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
