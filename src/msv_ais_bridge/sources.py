"""AIS inputs: a recorded NMEA log replayed against a time base, a live UDP feed, a MarineCadastre CSV.

Every source has ``poll(t_now) -> list[Report]``: the reports that are due at time ``t_now`` (simulated
seconds). Pure (no ROS); the UDP source uses a non-blocking socket and never blocks.

Time base of recorded data (logs and CSV): a record stamped ``u`` (unix seconds) is due at
``t = u − epoch + offset``; ``epoch`` defaults to the first time stamp of the file, so the first record of a
log is due at ``offset`` (0: the start of simulated time). Lines of a log without a time of their own take
the time of the line before (fragments of a multi-part message carry the tag block on the first only);
a log with no time stamp in its first 1000 lines is replayed at ``untimed_rate`` lines per second.
"""

from __future__ import annotations

import csv
import enum
import math
import socket
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Protocol

from msv_ais_bridge.decode import (
    COG_NOT_AVAILABLE_DEG,
    DEG,
    HEADING_NOT_AVAILABLE,
    KNOT,
    NAN,
    SOG_NOT_AVAILABLE_KN,
    DropReason,
    NmeaDecoder,
    PositionReport,
    Report,
    StaticReport,
    split_time,
)

LOOP_PAUSE = 1.0  # s between the last line of a pass through a looped log and the first of the next


class SourceType(enum.Enum):
    """Kind of AIS input (node parameter ``source_type``)."""

    NMEA_LOG = "nmea_log"
    UDP = "udp"
    CSV = "csv"


@dataclass(frozen=True)
class TimeBase:
    """Mapping of recorded unix times to the bridge's (simulated) time: t = u − epoch + offset.

    Attributes
    ----------
    epoch : float or None
        Unix time (s) that maps to ``offset``; None: the first time stamp of the file.
    offset : float
        Simulated time (s) of ``epoch``.
    untimed_rate : float
        Lines per second for logs without any time stamp.
    max_jump : float
        Largest jump (s) of a time stamp against its predecessor that is taken without being confirmed by
        its successor (:class:`StampGuard`).
    """

    epoch: float | None = None
    offset: float = 0.0
    untimed_rate: float = 10.0
    max_jump: float = 60.0

    def __post_init__(self) -> None:
        if not self.untimed_rate > 0.0:
            raise ValueError(f"untimed_rate must be > 0 lines/s, got {self.untimed_rate}")
        if not self.max_jump > 0.0:
            raise ValueError(f"max_jump must be > 0 s, got {self.max_jump}")
        if not math.isfinite(self.offset) or (self.epoch is not None and not math.isfinite(self.epoch)):
            raise ValueError("time base epoch/offset must be finite")


LOOKAHEAD_LINES = 32  # lines a log source reads ahead to judge a suspicious time stamp


class StampGuard:
    """Plausibility of a sequence of recorded time stamps (unix s): one absurd stamp must not stall a replay
    (every later line "due in the future") or become the time base of a file.

    A stamp ``u`` after the last accepted stamp ``p`` is accepted when

    - ``|u − p| <= s``, with ``s = max(max_jump, 2 × the last accepted forward step)``: a normal step; or
    - the next stamp ``n`` confirms it, ``|n − u| <= s``: a real gap (the receiver was off for a while); or
    - it lies between ``p`` and ``n``: a sparse log (one moored ship every 3 min).

    The first stamp (no ``p``) is accepted when the next confirms it, ``|n − u| <= max(max_jump, 2 |n₂ − n|)``,
    or when fewer than two stamps follow. Anything else is dropped (``TIME_JUMP``). ``ahead(k)`` returns up to
    ``k`` of the stamps that follow; it is called only for a suspicious stamp.
    """

    def __init__(self, max_jump: float) -> None:
        self.max_jump = float(max_jump)
        self.prev: float | None = None
        self.step = 0.0

    def accept(self, u: float, ahead: Callable[[int], list[float]]) -> bool:
        p = self.prev
        if p is not None:
            s = max(self.max_jump, 2.0 * self.step)
            d = u - p
            if abs(d) <= s:
                if d > 0.0:
                    self.step = d
                self.prev = u
                return True
            nxt = ahead(1)
            if not nxt:
                return False
            if min(p, nxt[0]) <= u <= max(p, nxt[0]):  # a sparse log: a step
                if d > 0.0:
                    self.step = d
                self.prev = u
                return True
            if abs(nxt[0] - u) <= s:  # a gap (the receiver was off): taken, but not a step
                self.prev = u
                return True
            return False
        nxt = ahead(2)
        if len(nxt) < 2 or abs(nxt[0] - u) <= max(self.max_jump, 2.0 * abs(nxt[1] - nxt[0])):
            self.prev = u
            return True
        return False


def _list_ahead(stamps: list[float], i: int) -> Callable[[int], list[float]]:
    return lambda k: stamps[i + 1:i + 1 + k]


class Source(Protocol):
    """What the bridge needs of an input."""

    def poll(self, t_now: float) -> list[Report]: ...

    @property
    def exhausted(self) -> bool: ...

    def close(self) -> None: ...


class NmeaLogSource:
    """A recorded NMEA 0183 log replayed against ``t_now`` (streamed, not loaded whole).

    Parameters
    ----------
    path : str or Path
    decoder : NmeaDecoder
        Receives every due sentence (and counts its drops).
    time_base : TimeBase
    loop : bool
        Replay the log again and again: each pass starts ``LOOP_PAUSE`` (1 s) after the last line of the one
        before, so that times keep increasing. Otherwise the source is exhausted at the end of the file and
        stays so (a normal state: polls return nothing).
    """

    def __init__(self, path: str | Path, decoder: NmeaDecoder, time_base: TimeBase | None = None,
                 loop: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"AIS log {self.path} does not exist")
        self.decoder = decoder
        self.time_base = time_base or TimeBase()
        self.loop = bool(loop)
        first = self._first_time()
        self.timed = first is not None
        self.epoch = self.time_base.epoch if self.time_base.epoch is not None else (first or 0.0)
        self._start_t = (first - self.epoch + self.time_base.offset) if first is not None else self.time_base.offset
        self._shift = 0.0  # added to every time of the current pass (looped replay)
        self._file: IO[bytes] | None = None
        self._pending: tuple[float, bytes, DropReason | None] | None = None
        self._exhausted = False
        self.lines = 0
        self.comments = 0  # '#' comment lines (not sentences, not drops)
        self.passes = 0  # passes through the file started
        self._open_pass()

    def _open_pass(self) -> None:
        """Start a pass through the file (the first, or the next one of a looped replay)."""
        self._file = self.path.open("rb")
        self._ahead: deque[tuple[float | None, bytes, DropReason | None]] = deque()
        self._guard = StampGuard(self.time_base.max_jump)
        self._index = 0
        self._last_t = self._start_t + self._shift
        self._pass_first_t: float | None = None
        self._pass_lines = 0
        self.passes += 1

    def _first_time(self, max_lines: int = 1000) -> float | None:
        """First plausible time stamp (:class:`StampGuard`) among the first ``max_lines`` lines (None: the log
        is untimed)."""
        stamps: list[float] = []
        with self.path.open("rb") as f:
            for k, line in enumerate(f):
                if k >= max_lines:
                    break
                t, _, problem = split_time(line)
                if t is not None and problem is None:
                    stamps.append(t)
        guard = StampGuard(self.time_base.max_jump)
        for i, u in enumerate(stamps):
            if guard.accept(u, _list_ahead(stamps, i)):
                return u
        return None

    def _read_file(self) -> tuple[float | None, bytes, DropReason | None] | None:
        """The next non-blank line of the file, split; None at its end (the file is then closed)."""
        f = self._file
        if f is None:
            return None
        for line in f:
            item = split_time(line)
            if item[1] or item[2] is not None:
                return item
        self.close()
        return None

    def _stamps_ahead(self, k: int) -> list[float]:
        """Up to ``k`` time stamps of the lines that follow (at most ``LOOKAHEAD_LINES`` lines ahead)."""
        out: list[float] = []
        i = 0
        while len(out) < k and i < LOOKAHEAD_LINES:
            if i == len(self._ahead):
                item = self._read_file()
                if item is None:
                    break
                self._ahead.append(item)
            t, _, problem = self._ahead[i]
            if t is not None and problem is None:
                out.append(t)
            i += 1
        return out

    def _next(self) -> tuple[float, bytes, DropReason | None] | None:
        """The next line with its due time, or None at the end of the file (the file is then closed)."""
        item = self._ahead.popleft() if self._ahead else self._read_file()  # None once exhausted, every time
        if item is None:
            return None
        t_unix, sentence, problem = item
        if sentence[:1] == b"#":  # a comment: no time, no slot of an untimed log, counted when due
            return self._last_t, sentence, None
        if self.timed:
            if t_unix is not None and problem is None:
                g = self._guard
                p = g.prev
                if p is not None and 0.0 <= t_unix - p <= g.max_jump:  # the common case, inline
                    if t_unix > p:
                        g.step = t_unix - p
                    g.prev = t_unix
                    self._last_t = t_unix - self.epoch + self.time_base.offset + self._shift
                elif g.accept(t_unix, self._stamps_ahead):
                    self._last_t = t_unix - self.epoch + self.time_base.offset + self._shift
                else:
                    problem = DropReason.TIME_JUMP  # due with the line before, dropped
        else:
            self._last_t = self._index / self.time_base.untimed_rate + self.time_base.offset + self._shift
        self._index += 1
        self._pass_lines += 1
        if self._pass_first_t is None:
            self._pass_first_t = self._last_t
        return self._last_t, sentence, problem

    def _restart(self) -> None:
        """Looped replay: start the next pass ``LOOP_PAUSE`` after the last line of this one."""
        first = self._last_t if self._pass_first_t is None else self._pass_first_t
        self._shift = self._last_t + LOOP_PAUSE - (first - self._shift)
        self._open_pass()

    def poll(self, t_now: float) -> list[Report]:
        """Decode every line due at ``t_now`` (in file order; a line stamped earlier than its predecessor
        is due with it, and the tracker rejects it if it is older than its target's last report).

        At the end of the file the source is exhausted and returns nothing from then on; with ``loop`` the
        next pass starts (at most one new pass per call, never for ``t_now = inf``).
        """
        out: list[Report] = []
        dec = self.decoder
        restarted = False
        while True:
            item = self._pending if self._pending is not None else self._next()
            if item is None:
                if self.loop and self._pass_lines > 0:
                    if not restarted and math.isfinite(t_now):
                        self._restart()
                        restarted = True
                        continue
                    return out  # the next pass starts on the next call
                self._exhausted = True
                return out
            t, sentence, problem = item
            if t > t_now:
                self._pending = item
                return out
            self._pending = None
            self.lines += 1
            if problem is not None:
                dec.drops[problem] += 1
                continue
            if sentence[:1] == b"#":
                self.comments += 1
                continue
            out.extend(dec.feed(sentence, t))

    @property
    def exhausted(self) -> bool:
        """True once every line was delivered and no further pass follows (always False when looping a
        non-empty log)."""
        return self._exhausted and self._pending is None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class UdpSource:
    """A live NMEA feed on UDP (one or more sentences per datagram), stamped with the time of reception.

    Binds to ``127.0.0.1`` by default (nothing leaves this host). Non-blocking: ``poll`` reads what has
    arrived, at most ``max_datagrams`` datagrams per call.

    Parameters
    ----------
    clock : callable, optional
        The receiver's clock (s; the node's clock, simulated time with ``use_sim_time``). Read once per poll:
        every report read by that poll is stamped with it, whoever polls (the node's 50 ms drain or its
        publish tick), so reception times never go backwards. Without a clock, ``t_now`` of the poll.
    """

    def __init__(self, decoder: NmeaDecoder, host: str = "127.0.0.1", port: int = 10110,
                 max_datagrams: int = 10000, clock: Callable[[], float] | None = None) -> None:
        self.decoder = decoder
        self.max_datagrams = int(max_datagrams)
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind((host, int(port)))
        self.address = self.sock.getsockname()
        self.datagrams = 0
        self.lines = 0
        self.comments = 0

    def poll(self, t_now: float) -> list[Report]:
        out: list[Report] = []
        dec = self.decoder
        t_rx: float | None = None
        for _ in range(self.max_datagrams):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if t_rx is None:
                t_rx = self.clock() if self.clock is not None else t_now
            self.datagrams += 1
            for line in data.splitlines():
                _, sentence, problem = split_time(line)
                if not sentence and problem is None:
                    continue
                self.lines += 1
                if problem is not None and problem is not DropReason.NO_TIME:  # recorded times are not used
                    dec.drops[problem] += 1
                    continue
                if sentence[:1] == b"#":
                    self.comments += 1
                    continue
                out.extend(dec.feed(sentence, t_rx))
        return out

    @property
    def exhausted(self) -> bool:
        return False

    def close(self) -> None:
        self.sock.close()


CSV_COLUMNS = ("MMSI", "BaseDateTime", "LAT", "LON", "SOG", "COG", "Heading")


def _float(text: str | None) -> float:
    if text is None or not text.strip():
        return NAN
    return float(text)


def _parse_time(text: str) -> float:
    """Unix time of a MarineCadastre BaseDateTime (ISO 8601, UTC, 'T' or ' ' separated)."""
    dt = datetime.fromisoformat(text.strip().replace("Z", ""))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


class CsvSource:
    """AIS records in the MarineCadastre CSV layout, replayed against ``t_now``.

    Columns used: MMSI, BaseDateTime, LAT, LON, SOG (kn), COG (deg), Heading (deg, 511 n/a), and where
    present VesselName, Length, Width (m; the reference point is taken at the hull centre, A = B = L/2,
    C = D = W/2). Rows are sorted by time (the public files are sorted by vessel). Unparsable rows are
    counted as ``BAD_ROW``.
    """

    def __init__(self, path: str | Path, time_base: TimeBase | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"AIS CSV {self.path} does not exist")
        self.time_base = time_base or TimeBase()
        self.drops: Counter[DropReason] = Counter()
        rows: list[tuple[float, int, list[Report]]] = []
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ValueError(f"AIS CSV {self.path}: missing columns {missing} (MarineCadastre layout)")
            for k, row in enumerate(reader):
                try:
                    rows.append((_parse_time(row["BaseDateTime"]), k, self._reports(row)))
                except (ValueError, TypeError, KeyError):
                    self.drops[DropReason.BAD_ROW] += 1
        rows.sort(key=lambda r: (r[0], r[1]))
        guard, stamps = StampGuard(self.time_base.max_jump), [r[0] for r in rows]
        kept: list[tuple[float, int, list[Report]]] = []
        for i, timed_row in enumerate(rows):  # sorting puts an absurd time first or last: not the time base
            if guard.accept(timed_row[0], _list_ahead(stamps, i)):
                kept.append(timed_row)
            else:
                self.drops[DropReason.TIME_JUMP] += 1
        rows = kept
        epoch = self.time_base.epoch if self.time_base.epoch is not None else (rows[0][0] if rows else 0.0)
        self.epoch = epoch
        self._rows = [(u - epoch + self.time_base.offset, reps) for u, _, reps in rows]
        self._i = 0

    def _reports(self, row: dict[str, str]) -> list[Report]:
        """Reports of one row, with placeholder t (set when due)."""
        mmsi = int(row["MMSI"])
        lat, lon = float(row["LAT"]), float(row["LON"])
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError("position not available")
        sog_kn, cog_deg, hdg_deg = _float(row["SOG"]), _float(row["COG"]), _float(row["Heading"])
        sog = sog_kn * KNOT if 0.0 <= sog_kn < SOG_NOT_AVAILABLE_KN else NAN
        cog = cog_deg * DEG if 0.0 <= cog_deg < COG_NOT_AVAILABLE_DEG else NAN
        hdg = hdg_deg * DEG if 0.0 <= hdg_deg < 360.0 and hdg_deg != HEADING_NOT_AVAILABLE else NAN
        out: list[Report] = [PositionReport(mmsi, 0.0, lat, lon, sog, cog, hdg)]
        name = (row.get("VesselName") or "").strip()
        length, width = _float(row.get("Length")), _float(row.get("Width"))
        dims = (0.5 * length, 0.5 * length, 0.5 * width, 0.5 * width) if length > 0 and width > 0 else None
        if name or dims is not None:
            out.append(StaticReport(mmsi, 0.0, name if name else None, dims))
        return out

    def poll(self, t_now: float) -> list[Report]:
        out: list[Report] = []
        rows = self._rows
        while self._i < len(rows) and rows[self._i][0] <= t_now:
            t, reps = rows[self._i]
            out.extend(r._replace(t=t) for r in reps)
            self._i += 1
        return out

    @property
    def exhausted(self) -> bool:
        return self._i >= len(self._rows)

    def close(self) -> None:
        pass


def iter_log_lines(path: str | Path) -> Iterator[bytes]:
    """Lines of an NMEA log (helper for tools and benchmarks)."""
    with Path(path).open("rb") as f:
        yield from f
