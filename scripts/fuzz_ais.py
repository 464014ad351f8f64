#!/usr/bin/env python3
"""Fuzz the AIS bridge (source -> decoder -> tracker -> snapshot) and write section ``fuzz_ais`` of
docs/BENCHMARKS.md.

Engines:

- ``mutation`` (default, for the long run): the seeded mutation loop of ``msv_ais_bridge.fuzz`` (bit flips
  with and without recomputed checksums, truncation, bad fill bits, fragment numbering and interleaving,
  10 kB lines, NUL / non-ASCII bytes, tag blocks, time columns) on pyais-encoded messages of every type and
  the real Aegean sentences, each input through the line path and, in batches, through a replayed NMEA log;
- ``hypothesis``: hypothesis's generation of structured NMEA lines and raw bytes (as in the test suite), for
  comparison of its rate; its per-example overhead makes it the slower choice for 10^6 inputs.

Figures: inputs, lines, escaped exceptions, distinct outcomes (mutation x drop reasons x report kinds), the
slowest line (and how many exceeded ``--line-budget``), the slowest replay step, the bounds reached (messages
in assembly, tracks, static store, speed samples), peak RSS, inputs/s. Inputs that raise are saved to
``--corpus-dir`` (default test/data/ais_corpus) as ``found_<hash>.nmea``.

Usage: ``python scripts/fuzz_ais.py [--inputs 1000000] [--seed 1] [--engine mutation|hypothesis] [--no-write]``.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import resource
import time
from pathlib import Path

from msv_ais_bridge.fuzz import FuzzResult, run
from msv_tools.benchmarks import emit_section, machine_line

REPO = Path(__file__).resolve().parents[1]
AEGEAN = REPO / "test" / "data" / "aegean_sample.nmea"
BOUNDS = {"max_slots": 8, "max_targets": 200, "max_speed_samples": 32}  # low, so that the fuzz reaches them


def save_corpus(res: FuzzResult, corpus: Path, seed: int) -> list[Path]:
    out = []
    corpus.mkdir(parents=True, exist_ok=True)
    for what, lines in res.exceptions:
        if lines == [b"<batch>"]:
            continue
        data = b"\n".join(lines)
        path = corpus / f"found_{hashlib.sha1(data).hexdigest()[:12]}.nmea"
        head = f"# found by scripts/fuzz_ais.py --seed {seed}: {what}\n# expect: source_errors=0\n".encode()
        path.write_bytes(head + data + b"\n")
        out.append(path)
    return out


def hypothesis_run(n: int, seed: int) -> tuple[int, float, list[str]]:
    """The test suite's hypothesis strategy, ``n`` examples (seeded)."""
    import random as _random

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from msv_ais_bridge.decode import NmeaDecoder, split_time
    from msv_ais_bridge.fuzz import seed_sentences, with_checksum
    from msv_ais_bridge.tracks import Tracker, TrackerConfig

    seeds = seed_sentences(_random.Random(seed), n_targets=5, n_crowd=0)
    alphabet = "0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVW`abcdefghijklmnopqrstuvw"
    errors: list[str] = []
    count = [0]

    @st.composite
    def lines(draw: st.DrawFn) -> bytes:
        payload = draw(st.one_of(st.text(alphabet, max_size=90), st.text(max_size=40),
                                 st.sampled_from([s[0].split(b",")[5].decode() for s in seeds])))
        body = (f"{draw(st.sampled_from(['AI', 'AB', 'GP', '']))}{draw(st.sampled_from(['VDM', 'VDO', 'GGA']))},"
                f"{draw(st.sampled_from(['1', '2', '0', 'x']))},{draw(st.sampled_from(['1', '2', '3', '']))},"
                f"{draw(st.sampled_from(['', '0', '9']))},{draw(st.sampled_from(['A', 'B', '']))},{payload},"
                f"{draw(st.sampled_from(['0', '2', '6', '', 'x']))}").encode("utf-8", "surrogatepass")
        return with_checksum(body) if draw(st.booleans()) else b"!" + body + b"*00"

    @settings(max_examples=n, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(st.one_of(lines(), st.binary(max_size=300)), min_size=1, max_size=8))
    def one(batch: list[bytes]) -> None:
        count[0] += 1
        dec = NmeaDecoder(max_slots=8)
        tr = Tracker(TrackerConfig(radar_range=1e7, max_targets=16))
        try:
            for k, line in enumerate(batch):
                _, sentence, problem = split_time(line)
                if problem is None and sentence:
                    tr.update_many(dec.feed(sentence, float(k)))
            tr.snapshot(float(len(batch)))
        except Exception as e:  # noqa: BLE001
            errors.append(repr(e))

    t0 = time.perf_counter()
    one()
    return count[0], time.perf_counter() - t0, errors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--engine", choices=("mutation", "hypothesis"), default="mutation")
    ap.add_argument("--batch", type=int, default=20_000, help="inputs per replayed log file")
    ap.add_argument("--line-budget", type=float, default=0.05, help="s per line beyond which a line is a hang")
    ap.add_argument("--corpus-dir", type=Path, default=REPO / "test" / "data" / "ais_corpus")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    if args.engine == "hypothesis":
        n, dt, errors = hypothesis_run(args.inputs, args.seed)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print(f"hypothesis: {n} examples in {dt:.1f} s ({n / dt:,.0f}/s), {len(errors)} escaped exceptions, "
              f"peak RSS {rss:.0f} MB")
        for e in errors[:10]:
            print("  ", e)
        return 1 if errors else 0
    real = AEGEAN.read_bytes().splitlines()
    res = run(args.inputs, seed=args.seed, line_budget_s=args.line_budget, batch=args.batch, real_lines=real,
              **BOUNDS)
    saved = save_corpus(res, args.corpus_dir, args.seed)
    slow = len(res.slow_lines)
    md = [
        "## AIS parser fuzzing",
        "",
        f"`python scripts/fuzz_ais.py --inputs {args.inputs} --seed {args.seed}` · {machine_line()}",
        "",
        "Engine: the seeded mutation loop of `msv_ais_bridge.fuzz` (plain `random.Random`, for throughput; "
        "hypothesis runs the structured short version in the test suite). Inputs: pyais-encoded messages of "
        "types 1/3/4/5/18/19/24 A+B/27 from three talkers, 1500 position reports of random MMSIs and the 898 "
        "real Aegean sentences, mutated by bit flips (checksum kept or recomputed), truncation, bad fill "
        "bits, payload bytes outside the 6-bit alphabet, fragment counts / numbers / sequence ids / talkers / "
        "channels, interleaved, repeated and lost fragments, 10 kB lines, NUL and non-ASCII bytes, random "
        "bytes, spliced lines, comments, tag blocks (bad checksums, absurd `c:`) and time columns; 30 % of "
        "the inputs mutated twice. Each input goes line by line through `split_time` -> `NmeaDecoder` -> "
        f"`Tracker` (snapshot every 64 inputs) and, in batches of {args.batch}, as an NMEA log replayed by "
        "`AisBridge` (source with its time guard, a snapshot per simulated-time step). Bounds set low so that "
        f"the fuzz reaches them: {BOUNDS['max_slots']} messages in assembly, {BOUNDS['max_targets']} tracks and "
        f"static records, {BOUNDS['max_speed_samples']} speed samples per track. Line times are CPU time of "
        "the fuzzing thread (the host is shared: waiting for a core is not work).",
        "",
        "| figure | value |",
        "|---|---:|",
        f"| inputs | {res.inputs:,} |",
        f"| lines | {res.lines:,} |",
        f"| escaped exceptions | {len(res.exceptions)} |",
        f"| distinct outcomes (mutation × drop reasons × report kinds) | {len(res.outcomes):,} |",
        f"| reports that got through (position + static) | {res.reports:,} |",
        f"| published obstacles non-finite or without polygon | {res.obstacles_bad} |",
        f"| slowest line (decode + track update), CPU / wall | {res.max_line_s * 1e3:.2f} ms / "
        f"{res.max_line_wall_s * 1e3:.2f} ms |",
        f"| lines over {args.line_budget * 1e3:.0f} ms CPU (hangs) | {slow} |",
        f"| slowest replay step | {res.max_step_s * 1e3:.1f} ms ({res.max_step_lines:,} lines) |",
        f"| most messages in assembly / tracks / static records / speed samples per track | {res.max_pending} / "
        f"{res.max_tracks} / {res.max_static} / {res.max_samples} |",
        "| peak RSS of the process after 10 % / 50 % / 100 % of the inputs | "
        + " / ".join(f"{mb:.0f} MB" for k, mb in res.rss_checkpoints if k * 10 // res.inputs in (1, 5, 10))
        + " |",
        f"| inputs/s (both paths, wall time) | {res.inputs_per_s:,.0f} |",
        f"| run time | {res.seconds:.0f} s |",
    ]
    if saved:
        md += ["", "Inputs that raised, saved to the corpus: " + ", ".join(p.name for p in saved)]
    emit_section("fuzz_ais", md, write=not args.no_write)
    for what, lines in res.exceptions[:20]:
        print("EXCEPTION", what, lines[:3])
    for dt, line in res.slow_lines[:20]:
        print(f"SLOW {dt * 1e3:.1f} ms", line[:120])
    return 1 if res.exceptions or slow or res.obstacles_bad or not math.isfinite(res.seconds) else 0


if __name__ == "__main__":
    raise SystemExit(main())
