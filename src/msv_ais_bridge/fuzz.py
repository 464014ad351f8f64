"""Seeded mutation fuzzer of the bridge pipeline: source -> decoder -> tracker -> snapshot (pure; no ROS).

Used by ``scripts/fuzz_ais.py`` (the long run) and the test suite (a short run). Valid sentences (encoded
with pyais, plus any real log lines given) are mutated the way real feeds and hostile senders corrupt them:

- bit flips, with the checksum left as it was or recomputed; truncation anywhere;
- bad fill bits (``''``, ``x``, ``1.5``, ``6``, ``-1``); payload characters outside the 6-bit alphabet;
- random fragment counts / numbers / sequence ids / talkers / channels, fragments of several messages
  interleaved, duplicated, dropped;
- 10 kB lines, NUL and non-ASCII bytes, random bytes, spliced lines, comments, blank lines;
- tag blocks (good and bad checksums, absurd / negative / millisecond / non-numeric ``c:``) and leading or
  trailing time columns.

Each input (one to a few lines) goes through two paths: line by line (``split_time`` -> ``NmeaDecoder.feed``
-> ``Tracker.update`` with a snapshot every 64 inputs, each line timed), and in batches as an NMEA log file
replayed by :class:`~msv_ais_bridge.core.AisBridge` (``NmeaLogSource`` with its time guard, stepped in
simulated time, a snapshot per step). Any exception that escapes the bridge is recorded with its input.
"""

from __future__ import annotations

import math
import random
import resource
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pyais.encode import encode_dict
from pyais.util import checksum as xor_checksum

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import NmeaDecoder, PositionReport, split_time
from msv_ais_bridge.tracks import Tracker, TrackerConfig

ORIGIN = (54.36658, 10.13914)
EPOCH = 1560938400


def with_checksum(body: bytes, start: bytes = b"!") -> bytes:
    return start + body + b"*%02X" % xor_checksum(body)


def seed_sentences(rng: random.Random, n_targets: int = 40, n_crowd: int = 1500) -> list[list[bytes]]:
    """Valid messages (each a list of its sentences) of every type the bridge reads, and some it does not;
    the last ``n_crowd`` are position reports of random MMSIs all over the world (:class:`Mutator` draws
    them a quarter of the time)."""
    out: list[list[bytes]] = []
    for k in range(n_targets):
        mmsi = 211000000 + k
        lat, lon = ORIGIN[0] + rng.uniform(-0.02, 0.02), ORIGIN[1] + rng.uniform(-0.03, 0.03)
        kinds: list[dict] = [
            {"type": 1, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": rng.uniform(0, 20),
             "course": rng.uniform(0, 359), "heading": rng.choice([rng.randrange(360), 511])},
            {"type": 3, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": 0.0, "course": 0.0, "heading": 511,
             "status": 5},
            {"type": 5, "mmsi": mmsi, "shipname": f"SHIP {k}", "ship_type": rng.randrange(100),
             "to_bow": rng.randrange(200), "to_stern": rng.randrange(50), "to_port": rng.randrange(20),
             "to_starboard": rng.randrange(20)},
            {"type": 18, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": 3.0, "course": 90.0, "heading": 511},
            {"type": 19, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": 3.0, "course": 90.0, "heading": 91,
             "shipname": "B", "ship_type": 37, "to_bow": 5, "to_stern": 3, "to_port": 1, "to_starboard": 1},
            {"type": 24, "mmsi": mmsi, "partno": 0, "shipname": "YACHT"},
            {"type": 24, "mmsi": mmsi, "partno": 1, "ship_type": 36, "to_bow": 5, "to_stern": 3, "to_port": 1,
             "to_starboard": 1},
            {"type": 27, "mmsi": mmsi, "lat": lat, "lon": lon, "speed": 10, "course": 180, "status": 0},
            {"type": 4, "mmsi": mmsi, "lat": lat, "lon": lon, "year": 2019, "month": 6, "day": 19},
        ]
        for data in kinds:
            talker = rng.choice(["AI", "AI", "AB", "BS"])
            out.append([s.encode() for s in encode_dict(data, talker_id=talker, sentence_type="VDM",
                                                         radio_channel=rng.choice("AB"),
                                                         seq_id=rng.randrange(10))])
    for _ in range(n_crowd):  # a crowd of position reports, so that the fuzz meets the tracker's bounds
        data = {"type": 1, "mmsi": rng.randrange(200000000, 800000000), "lat": rng.uniform(-80, 80),
                "lon": rng.uniform(-179, 179), "speed": rng.uniform(0, 30), "course": rng.uniform(0, 359),
                "heading": rng.randrange(360)}
        out.append([s.encode() for s in encode_dict(data, talker_id="AI", sentence_type="VDM")])
    return out


_ARMOUR = b"0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVW`abcdefghijklmnopqrstuvw"
_TO_ALPHABET = bytes(_ARMOUR[b % 64] for b in range(256))  # random bytes -> payload characters
_TO_PRINTABLE = bytes(0x20 + b % 95 for b in range(256))
_FILLS = [b"", b"x", b"1.5", b"6", b"-1", b"00", b"9", b"5", b"0"]
_TIMES = [b"99999999999", b"0", b"-5", b"nan", b"inf", b"1e308", b"soon", b"", b"1560938400123",
          b"1560938400.5", b"1560938401", b"1560938460", b"1560942000", b"4000000000"]


class Mutator:
    """Turns a valid message (its sentences) into one fuzz input (a few raw log lines)."""

    def __init__(self, rng: random.Random, seeds: list[list[bytes]], crowd: list[list[bytes]] | None = None) -> None:
        self.rng = rng
        self.seeds = seeds
        self.crowd = crowd or seeds
        self.t = EPOCH
        self.ops: list[Callable[[list[bytes]], list[bytes]]] = [
            self.bit_flip, self.bit_flip_checksum, self.truncate, self.fill_bits, self.payload_char,
            self.fragment_fields, self.interleave, self.long_line, self.bad_bytes, self.random_bytes,
            self.splice, self.tag_block, self.time_column, self.comment, self.unchanged,
        ]

    def next_input(self) -> tuple[str, list[bytes]]:
        rng = self.rng
        msg = list(rng.choice(self.crowd if rng.random() < 0.25 else self.seeds))
        op = rng.choice(self.ops)
        lines = op(msg)
        if rng.random() < 0.3:  # stacked mutations
            op2 = rng.choice(self.ops)
            lines = op2(lines)
            return f"{op.__name__}+{op2.__name__}", lines
        return op.__name__, lines

    # -- helpers -----------------------------------------------------------------------------------------
    def _pick(self, lines: list[bytes]) -> int:
        return self.rng.randrange(len(lines)) if lines else 0

    @staticmethod
    def _recheck(line: bytes) -> bytes:
        """Recompute the checksum of ``!...*hh`` (as a sender that checksums corrupt data would)."""
        star = line.rfind(b"*")
        if line[:1] not in (b"!", b"$") or star < 1:
            return line
        return with_checksum(line[1:star], line[:1])

    # -- mutations ---------------------------------------------------------------------------------------
    def unchanged(self, lines: list[bytes]) -> list[bytes]:
        return lines

    def bit_flip(self, lines: list[bytes]) -> list[bytes]:
        i = self._pick(lines)
        if not lines or not lines[i]:
            return lines
        b = bytearray(lines[i])
        for _ in range(self.rng.randint(1, 3)):
            k = self.rng.randrange(len(b))
            b[k] ^= 1 << self.rng.randrange(8)
        lines[i] = bytes(b)
        return lines

    def bit_flip_checksum(self, lines: list[bytes]) -> list[bytes]:
        lines = self.bit_flip(lines)
        return [self._recheck(x) for x in lines]

    def truncate(self, lines: list[bytes]) -> list[bytes]:
        i = self._pick(lines)
        if not lines or not lines[i]:
            return lines
        lines[i] = lines[i][: self.rng.randrange(len(lines[i]))]
        if self.rng.random() < 0.5:
            lines[i] = self._recheck(lines[i])
        return lines

    def fill_bits(self, lines: list[bytes]) -> list[bytes]:
        i = self._pick(lines)
        if not lines or b"*" not in lines[i]:
            return lines
        line = lines[i]
        star = line.rfind(b"*")
        comma = line.rfind(b",", 0, star)
        line = line[: comma + 1] + self.rng.choice(_FILLS) + line[star:]
        lines[i] = self._recheck(line) if self.rng.random() < 0.8 else line
        return lines

    def payload_char(self, lines: list[bytes]) -> list[bytes]:
        i = self._pick(lines)
        if not lines:
            return lines
        f = lines[i].split(b",")
        if len(f) < 7 or not f[5]:
            return lines
        k = self.rng.randrange(len(f[5]))
        c = self.rng.choice([0, 0x20, 0x58, 0x5F, 0x7D, 0x7F, 0xFF, self.rng.randrange(256)])
        f[5] = f[5][:k] + bytes([c]) + f[5][k + 1:]
        lines[i] = self._recheck(b",".join(f))
        return lines

    def fragment_fields(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        out = []
        for line in lines:
            f = line.split(b",")
            if len(f) < 7:
                out.append(line)
                continue
            which = rng.randrange(5)
            if which == 0:
                f[1] = rng.choice([b"0", b"1", b"2", b"3", b"9", b"10", b"", b"x"])
            elif which == 1:
                f[2] = rng.choice([b"0", b"1", b"2", b"3", b"9", b"", b"x"])
            elif which == 2:
                f[3] = rng.choice([b"", b"0", b"9", b"10", b"x", b"-1"])
            elif which == 3:
                f[4] = rng.choice([b"", b"A", b"B", b"1", b"2", b"C", b"AB"])
            else:
                f[0] = rng.choice([b"!AIVDM", b"!ABVDM", b"!BSVDM", b"!AIVDO", b"!AIVDX", b"$GPVDM", b"!VDM"])
            out.append(self._recheck(b",".join(f)))
        return out

    def interleave(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        other = list(rng.choice(self.seeds))
        mixed = lines + other
        rng.shuffle(mixed)
        if mixed and rng.random() < 0.3:
            mixed.append(rng.choice(mixed))  # a repeat (two receivers)
        if len(mixed) > 1 and rng.random() < 0.3:
            mixed.pop(rng.randrange(len(mixed)))  # a lost fragment
        return mixed

    def long_line(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        body = lines[0] if lines else b"!"
        if rng.random() < 0.5:
            pay = rng.randbytes(10_000).translate(_TO_ALPHABET)
            line = with_checksum(b"AIVDM,1,1,,A," + pay + b",0")
        else:
            line = body * (10_000 // max(1, len(body)) + 1)
        return [line[: rng.randint(9_000, 11_000)]]

    def bad_bytes(self, lines: list[bytes]) -> list[bytes]:
        i = self._pick(lines)
        if not lines:
            return lines
        b = bytearray(lines[i])
        for _ in range(self.rng.randint(1, 4)):
            b.insert(self.rng.randrange(len(b) + 1), self.rng.choice([0, 0x0D, 0x1B, 0x80, 0xC3, 0xFF, 0x5C]))
        lines[i] = bytes(b)
        if self.rng.random() < 0.5:
            lines[i] = self._recheck(lines[i])
        return lines

    def random_bytes(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        n = rng.randint(1, 120)
        prefix = rng.choice([b"", b"!", b"$", b"\\", b"!AIVDM,", b"#"])
        return [prefix + rng.randbytes(n)]

    def splice(self, lines: list[bytes]) -> list[bytes]:
        other = self.rng.choice(self.seeds)[0]
        if not lines:
            return [other]
        a, b = lines[0], other
        return [a[: self.rng.randrange(len(a) + 1)] + b[self.rng.randrange(len(b) + 1):]] + lines[1:]

    def tag_block(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        out = []
        for j, line in enumerate(lines):
            if j > 0 and rng.random() < 0.7:  # later fragments usually carry no tag block
                out.append(line)
                continue
            self.t += rng.choice([0, 0, 1, 1, 2, 5])
            c = str(self.t).encode() if rng.random() < 0.8 else rng.choice(_TIMES)
            fields = rng.choice([b"s:FUZZ,c:" + c, b"c:" + c, b"g:1-2-7,c:" + c, b"s:X", b"c:" + c + b",n:" + c])
            cs = b"%02X" % xor_checksum(fields) if rng.random() < 0.85 else rng.choice([b"00", b"ZZ", b""])
            star = b"*" if rng.random() < 0.95 else b""
            close = b"\\" if rng.random() < 0.95 else b""
            out.append(b"\\" + fields + star + cs + close + line)
        return out

    def time_column(self, lines: list[bytes]) -> list[bytes]:
        rng = self.rng
        self.t += rng.choice([0, 1, 1, 2])
        t = str(self.t).encode() if rng.random() < 0.8 else rng.choice(_TIMES)
        style = rng.randrange(3)
        if style == 0:
            return [t + b" " + x for x in lines]
        if style == 1:
            return [t + b";" + x for x in lines]
        return [x + b"," + t for x in lines]

    def comment(self, lines: list[bytes]) -> list[bytes]:
        return [b"# " + self.rng.randbytes(self.rng.randint(0, 60)).translate(_TO_PRINTABLE), b""] + lines


@dataclass
class FuzzResult:
    """Figures of one fuzz run (see :func:`run`)."""

    inputs: int = 0
    lines: int = 0
    seconds: float = 0.0
    exceptions: list[tuple[str, list[bytes]]] = field(default_factory=list)
    outcomes: Counter[tuple] = field(default_factory=Counter)
    ops: Counter[str] = field(default_factory=Counter)
    max_line_s: float = 0.0  # CPU time of this thread (waiting for the shared CPU is not the bridge's time)
    max_line_wall_s: float = 0.0
    slow_lines: list[tuple[float, bytes]] = field(default_factory=list)
    max_step_s: float = 0.0
    max_step_lines: int = 0
    max_pending: int = 0
    max_tracks: int = 0
    max_static: int = 0
    max_samples: int = 0
    peak_rss_mb: float = 0.0
    rss_checkpoints: list[tuple[int, float]] = field(default_factory=list)  # (inputs, peak RSS MB so far)
    reports: int = 0
    obstacles_bad: int = 0  # published obstacles with a non-finite value or a non-convex polygon

    @property
    def inputs_per_s(self) -> float:
        return self.inputs / self.seconds if self.seconds > 0 else 0.0


def _obstacles_ok(snap_obstacles: Iterable) -> int:
    bad = 0
    for o in snap_obstacles:
        vals = (o.position[0], o.position[1], o.heading, o.sog, o.course)
        if not all(math.isfinite(v) for v in vals) or len(o.polygon) < 3 or not all(
                math.isfinite(float(v)) for v in o.polygon.ravel()):
            bad += 1
    return bad


def run(n_inputs: int, seed: int = 1, line_budget_s: float = 0.05, batch: int = 20_000,
        real_lines: list[bytes] | None = None, max_targets: int = 200, max_slots: int = 8,
        max_speed_samples: int = 32) -> FuzzResult:
    """Fuzz the bridge with ``n_inputs`` mutated inputs (deterministic for a given ``seed``).

    ``line_budget_s``: a line whose decode + track update takes longer (CPU time of the thread) counts as a
    hang (kept in ``slow_lines``). Small ``max_targets`` / ``max_slots`` / ``max_speed_samples`` bounds so
    that the fuzz reaches them.
    """
    rng = random.Random(seed)
    n_crowd = 1500
    everything = seed_sentences(rng, n_crowd=n_crowd)
    seeds, crowd = everything[:-n_crowd], everything[-n_crowd:]
    if real_lines:
        seeds += [[line] for line in real_lines if line.strip()]
    mut = Mutator(rng, seeds, crowd)
    res = FuzzResult()
    tcfg = TrackerConfig(origin_lat=ORIGIN[0], origin_lon=ORIGIN[1], radar_range=1e7, max_targets=max_targets,
                         max_speed_samples=max_speed_samples, stale_timeout=60.0, static_timeout=600.0)
    dec = NmeaDecoder(max_slots=max_slots)
    tracker = Tracker(tcfg)
    clock, cpu = time.perf_counter, time.thread_time
    t_sim = 0.0
    start = clock()
    pending_batch: list[list[bytes]] = []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "fuzz.nmea"
        for k in range(n_inputs):
            name, lines = mut.next_input()
            res.ops[name.split("+")[0]] += 1
            before = (Counter(dec.drops), sum(dec.decoded_by_type.values()), Counter(tracker.drops))
            kinds: list[str] = []
            try:
                for line in lines:
                    w0, t0 = clock(), cpu()
                    t_unix, sentence, problem = split_time(line)
                    if problem is None and sentence:
                        reports = dec.feed(sentence, t_sim)
                        tracker.update_many(reports)
                        kinds.extend("P" if type(r) is PositionReport else "S" for r in reports)
                    dt, dw = cpu() - t0, clock() - w0
                    res.lines += 1
                    if dt > res.max_line_s:
                        res.max_line_s = dt
                    if dw > res.max_line_wall_s:
                        res.max_line_wall_s = dw
                    if dt > line_budget_s:
                        res.slow_lines.append((dt, line))
                t_sim += 0.05
                if k % 64 == 63:
                    dec.expire(t_sim)
                    snap = tracker.snapshot(t_sim)
                    res.obstacles_bad += _obstacles_ok(snap.obstacles)
            except Exception as e:  # noqa: BLE001 - what the fuzz is looking for
                res.exceptions.append((f"line path: {e!r}", lines))
            res.reports += len(kinds)
            drops_delta = tuple(sorted((r.value for r, n in (dec.drops - before[0]).items() if n)))
            tdrops = tuple(sorted((r.value for r, n in (tracker.drops - before[2]).items() if n)))
            decoded = sum(dec.decoded_by_type.values()) - before[1]
            res.outcomes[(name.split("+")[0], drops_delta, tdrops, min(decoded, 2), "".join(sorted(kinds)))] += 1
            res.max_pending = max(res.max_pending, dec.pending)
            res.max_tracks = max(res.max_tracks, len(tracker.tracks))
            res.max_static = max(res.max_static, len(tracker.static))
            pending_batch.append(lines)
            if (k + 1) % max(1, n_inputs // 10) == 0:
                res.rss_checkpoints.append((k + 1, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0))
            if len(pending_batch) >= batch or k == n_inputs - 1:
                _replay_batch(log, pending_batch, tcfg, max_slots, res)
                pending_batch = []
        res.max_samples = max((len(tr.samples) for tr in tracker.tracks.values()), default=0)
    res.inputs = n_inputs
    res.seconds = clock() - start
    res.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return res


def _replay_batch(log: Path, inputs: list[list[bytes]], tcfg: TrackerConfig, max_slots: int,
                  res: FuzzResult) -> None:
    """The batch as one NMEA log, replayed by the bridge core in simulated time (source path)."""
    log.write_bytes(b"\n".join(line.replace(b"\n", b" ") for lines in inputs for line in lines) + b"\n")
    try:
        bridge = AisBridge(SourceConfig(path=str(log)), tcfg)
        bridge.decoder.max_slots = max_slots
        t = 0.0
        steps = 0
        while not bridge.source.exhausted and steps < 100_000:
            lines_before = bridge.source.lines  # type: ignore[attr-defined]
            t0 = time.perf_counter()
            snap = bridge.step(t)
            dt = time.perf_counter() - t0
            n = bridge.source.lines - lines_before  # type: ignore[attr-defined]
            if dt > res.max_step_s:
                res.max_step_s, res.max_step_lines = dt, n
            res.obstacles_bad += _obstacles_ok(snap.obstacles)
            res.max_pending = max(res.max_pending, bridge.decoder.pending)
            res.max_tracks = max(res.max_tracks, len(bridge.tracker.tracks))
            res.max_static = max(res.max_static, len(bridge.tracker.static))
            # next step: one simulated second on, or straight to the next due line after a real gap
            t = t + 1.0 if n or steps % 16 else t * 2.0 + 1.0
            steps += 1
        bridge.diagnostics(t)
        if bridge.source_errors:
            res.exceptions.append((f"source path: {bridge.source_error}", [b"<batch>"]))
        bridge.close()
    except Exception as e:  # noqa: BLE001
        res.exceptions.append((f"source path: {e!r}", [b"<batch>"]))
