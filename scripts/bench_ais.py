#!/usr/bin/env python3
"""AIS bridge throughput (sentences/s) next to pyais's own decode rate on the same file.

The Aegean sample (``test/data/aegean_sample.nmea``, 898 sentences, MIT, from pyais's tests) is repeated until
pyais needs about a second, written to a temporary file, and then read

- by pyais alone: ``pyais.stream.FileReaderStream`` + ``decode()`` of every message (its own streaming decode),
- by the bridge's decoder alone (time split, checksum check, assembly, decode, report mapping),
- by the whole bridge core: ``NmeaLogSource`` -> decoder -> tracker, plus one snapshot (NED conversion,
  footprints, radar range) at the end, as the node does per publish period.

Each figure is the best of ``--repeat`` interleaved runs, timed in CPU time of this process
(``time.process_time``: the machine is shared, and waiting for the CPU is not work). Also: the time of one snapshot with
thousands of targets, and the load of 1000 valid targets: a tag-blocked log of 1000 class A ships within the
radar range reporting every 2 s (500 reports/s) plus their type 5, replayed by the bridge at 1 Hz as the node
does (core step = ingest + snapshot, then the ``ais/obstacles`` MarkerArray built and serialized by rclpy),
timed per step. Writes section ``ais_bridge`` of docs/BENCHMARKS.md.
Usage: ``python scripts/bench_ais.py [--repeat 5] [--copies N] [--load-targets 1000]``.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from pyais.encode import encode_dict
from pyais.stream import FileReaderStream
from pyais.util import checksum as xor_checksum

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import NmeaDecoder, PositionReport, split_time
from msv_ais_bridge.sources import TimeBase
from msv_ais_bridge.tracks import Tracker, TrackerConfig
from msv_model.frames import ned_to_geodetic
from msv_tools.benchmarks import emit_section, machine_line

AEGEAN = Path(__file__).resolve().parents[1] / "test" / "data" / "aegean_sample.nmea"  # MIT, from pyais's tests


def pyais_rate(path: Path) -> tuple[float, int]:
    n = 0
    t0 = time.process_time()
    for msg in FileReaderStream(str(path)):
        try:
            msg.decode()
        except Exception:  # noqa: BLE001 - empty payloads in the sample; pyais raises, we count
            pass
        n += 1
    return time.process_time() - t0, n


def decoder_rate(lines: list[bytes]) -> float:
    dec = NmeaDecoder()
    t0 = time.process_time()
    for line in lines:
        t, sentence, problem = split_time(line)
        if problem is None:
            dec.feed(sentence, 0.0)
    return time.process_time() - t0


def bridge_rate(path: Path, t_end: float) -> tuple[float, int, int]:
    t0 = time.process_time()
    bridge = AisBridge(SourceConfig(path=str(path), time_base=TimeBase(untimed_rate=1e6)),
                       TrackerConfig(origin_lat=37.9, origin_lon=23.6, radar_range=1e7))
    snap = bridge.step(t_end)  # every line due, none stale yet
    return time.process_time() - t0, bridge.decoder.sentences, len(snap.obstacles)


def tag_blocked(lines: list[bytes], epoch: int = 1560938400, per_second: int = 1000) -> list[bytes]:
    """The same sentences, each behind an NMEA 4.10 tag block with an increasing ``c:`` time."""
    out = []
    for k, line in enumerate(lines):
        fields = f"s:BENCH,c:{epoch + k // per_second}".encode()
        out.append(b"\\" + fields + f"*{xor_checksum(fields):02X}".encode() + b"\\" + line.strip() + b"\n")
    return out


def snapshot_time(n_targets: int, seed: int = 1) -> float:
    rng = np.random.default_rng(seed)
    tr = Tracker(TrackerConfig(radar_range=1e7, max_targets=n_targets))
    origin = (tr.config.origin_lat, tr.config.origin_lon)
    ne = rng.uniform(-20e3, 20e3, (n_targets, 2))
    lat, lon = ned_to_geodetic(ne[:, 0], ne[:, 1], origin)
    for k in range(n_targets):
        tr.update(PositionReport(300000000 + k, 0.0, float(lat[k]), float(lon[k]), 3.0, 1.0, 1.0))
    t0 = time.process_time()
    snap = tr.snapshot(1.0)
    dt = time.process_time() - t0
    assert len(snap.obstacles) == n_targets
    return dt


def load_log(path: Path, n_targets: int, duration: int, period: int = 2, seed: int = 18) -> int:
    """A tag-blocked log of ``n_targets`` class A ships within 1100 m of the origin, each reporting every
    ``period`` s for ``duration`` s (staggered), their type 5 at the start; returns the number of lines."""
    rng = np.random.default_rng(seed)
    origin = TrackerConfig().origin_lat, TrackerConfig().origin_lon
    r, a = 1100.0 * np.sqrt(rng.uniform(0, 1, n_targets)), rng.uniform(0, 2 * math.pi, n_targets)
    north, east = r * np.cos(a), r * np.sin(a)
    speed, course = rng.uniform(1.5, 5.0, n_targets), rng.uniform(0, 360, n_targets)  # m/s, deg
    lines: list[tuple[float, str]] = []
    for k in range(n_targets):
        mmsi = 300000000 + k
        for s in encode_dict({"type": 5, "mmsi": mmsi, "shipname": f"LOAD {k}", "ship_type": 70, "to_bow": 60,
                              "to_stern": 20, "to_port": 6, "to_starboard": 6}, talker_id="AI",
                             sentence_type="VDM", seq_id=k % 10):
            lines.append((k / n_targets, s))
        for t in np.arange(k % period + k / n_targets, duration, period):
            d = speed[k] * t
            lat, lon = ned_to_geodetic(north[k] + d * math.cos(math.radians(course[k])),
                                       east[k] + d * math.sin(math.radians(course[k])), origin)
            for s in encode_dict({"type": 1, "mmsi": mmsi, "lat": float(lat), "lon": float(lon),
                                  "speed": speed[k] / 0.514444, "course": float(course[k]),
                                  "heading": int(course[k]) % 360}, talker_id="AI", sentence_type="VDM"):
                lines.append((float(t), s))
    lines.sort(key=lambda x: x[0])
    out = []
    for t, s in lines:
        fields = f"s:LOAD,c:{1560938400 + int(t)}".encode()
        out.append(b"\\" + fields + f"*{xor_checksum(fields):02X}".encode() + b"\\" + s.encode())
    path.write_bytes(b"\n".join(out) + b"\n")
    return len(out)


def load_steps(path: Path, duration: int) -> tuple[list[float], list[float], int, int]:
    """Per 1 Hz step: core step (ingest + snapshot) and MarkerArray build + rclpy serialization, CPU s."""
    from rclpy.serialization import serialize_message

    from msv_ais_bridge.msg import marker_array

    bridge = AisBridge(SourceConfig(path=str(path)), TrackerConfig())
    core, msg_t = [], []
    published = size = 0
    for k in range(duration + 1):
        t0 = time.process_time()
        snap = bridge.step(float(k), np.zeros(2))
        t1 = time.process_time()
        data = serialize_message(marker_array(snap.obstacles, snap.deleted, float(k)))
        t2 = time.process_time()
        if k >= 2:  # from the first full cycle of reports on
            core.append(t1 - t0)
            msg_t.append(t2 - t1)
        published, size = len(snap.obstacles), len(data)
    assert bridge.tracker.drops.total() == 0 and bridge.decoder.drops.total() == 0
    return core, msg_t, published, size


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--copies", type=int, default=0, help="copies of the sample (0: about 1 s of pyais)")
    ap.add_argument("--load-targets", type=int, default=1000)
    ap.add_argument("--load-seconds", type=int, default=60)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    base = AEGEAN.read_bytes().splitlines(keepends=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "aegean_repeated.nmea"
        copies = args.copies
        if copies <= 0:
            path.write_bytes(b"".join(base * 10))
            dt, _ = pyais_rate(path)
            copies = max(10, int(round(10 * 1.0 / dt)))
        path.write_bytes(b"".join(base * copies))
        tagged = Path(tmp) / "aegean_tagged.nmea"
        tagged.write_bytes(b"".join(tag_blocked(base * copies)))
        lines = path.read_bytes().splitlines()
        tagged_lines = tagged.read_bytes().splitlines()
        n = len(lines)
        best: dict[str, float] = {}
        n_targets = 0

        def keep(key: str, dt: float) -> None:
            best[key] = min(best.get(key, math.inf), dt)

        for _ in range(args.repeat):  # interleaved, so that load from other processes hits all alike
            keep("pyais", pyais_rate(path)[0])
            keep("decoder", decoder_rate(lines))
            dt, _, n_targets = bridge_rate(path, n / 1e6 + 1.0)
            keep("bridge", dt)
            keep("pyais_tag", pyais_rate(tagged)[0])
            keep("decoder_tag", decoder_rate(tagged_lines))
            keep("bridge_tag", bridge_rate(tagged, n / 1000.0 + 1.0)[0])
        load = Path(tmp) / "load.nmea"
        n_load = load_log(load, args.load_targets, args.load_seconds)
        core_best: np.ndarray | None = None
        msg_best: np.ndarray | None = None
        for _ in range(max(1, args.repeat // 2)):  # per step, the lowest of the replays (the same work)
            core_s, msg_s, published, size = load_steps(load, args.load_seconds)
            core_best = np.array(core_s) if core_best is None else np.minimum(core_best, core_s)
            msg_best = np.array(msg_s) if msg_best is None else np.minimum(msg_best, msg_s)
    assert core_best is not None and msg_best is not None
    assert published == args.load_targets, f"{published} of {args.load_targets} targets published"
    total = core_best + msg_best
    snap = {k: min(snapshot_time(k) for _ in range(3)) for k in (100, 1000, 5000)}
    r = {k: n / v for k, v in best.items()}
    md = "\n".join([
        "## AIS bridge throughput",
        "",
        f"`python scripts/bench_ais.py` · {machine_line()}",
        "",
        f"Aegean sample × {copies} = {n} sentences (empty payloads and unpaired fragments included; "
        f"{n_targets} targets), untimed and with a tag block `\\s:..,c:<unix>*hh\\` on every line; best of "
        f"{args.repeat} interleaved runs, CPU time of the process.",
        "",
        "| reader | untimed: sentences/s | ratio to pyais | tag-blocked: sentences/s | ratio to pyais |",
        "|---|---:|---:|---:|---:|",
        f"| pyais `FileReaderStream` + `decode()` | {r['pyais']:,.0f} | 1.00 | {r['pyais_tag']:,.0f} | 1.00 |",
        f"| bridge decoder (time split, checksum, assembly, decode, reports) | {r['decoder']:,.0f} | "
        f"{r['decoder'] / r['pyais']:.2f} | {r['decoder_tag']:,.0f} | {r['decoder_tag'] / r['pyais_tag']:.2f} |",
        f"| bridge core (log source -> decoder -> tracker, + 1 snapshot) | {r['bridge']:,.0f} | "
        f"{r['bridge'] / r['pyais']:.2f} | {r['bridge_tag']:,.0f} | {r['bridge_tag'] / r['pyais_tag']:.2f} |",
        "",
        "Target: bridge at least half of pyais's raw decode rate. The bridge also verifies every NMEA and "
        "tag-block checksum and reads the `c:` time, which pyais's stream does not (it parses tag blocks "
        "lazily).",
        "",
        "Snapshot (stale check, vectorised geodetic -> NED, radar range, averaged speed, obstacles): "
        + ", ".join(f"{k} targets {v * 1e3:.2f} ms" for k, v in snap.items()) + ".",
        "",
        f"### Load: {args.load_targets} valid targets",
        "",
        f"A tag-blocked log of {args.load_targets} class A ships starting within 1100 m of the own vessel (at "
        f"most 5 m/s: all inside the 1500 m radar range throughout), each reporting every 2 s for "
        f"{args.load_seconds} s, plus their two-part "
        f"type 5 ({n_load:,} lines, {args.load_targets / 2:,.0f} position reports per s), replayed at 1 Hz as "
        f"the node does; {published} targets published per step, MarkerArray {3 * published} markers, "
        f"{size / 1e6:.2f} MB serialized. CPU time per step, steps 2-{args.load_seconds} (the lowest of "
        f"{max(1, args.repeat // 2)} replays per step), ms:",
        "",
        "| per 1 Hz step | median | p95 | max |",
        "|---|---:|---:|---:|",
        f"| core step (ingest ~{args.load_targets // 2} reports, snapshot of {published}) | "
        f"{np.median(core_best) * 1e3:.1f} | {np.percentile(core_best, 95) * 1e3:.1f} | {core_best.max() * 1e3:.1f} |",
        f"| `ais/obstacles` MarkerArray built + rclpy serialization | {np.median(msg_best) * 1e3:.1f} | "
        f"{np.percentile(msg_best, 95) * 1e3:.1f} | {msg_best.max() * 1e3:.1f} |",
        f"| total (of the 1000 ms period) | {np.median(total) * 1e3:.1f} | {np.percentile(total, 95) * 1e3:.1f} | "
        f"{total.max() * 1e3:.1f} |",
    ])
    emit_section("ais_bridge", md, write=not args.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
