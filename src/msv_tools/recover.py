"""``msv-bag``: check and repair bags (``recover``/``reindex``, as ``ros2 bag reindex``; ``info``).

A recorder killed with SIGKILL (or a power cut) leaves an MCAP file without its summary section and a bag
directory without ``metadata.yaml``: seeking readers (rosbags, ``ros2 bag info|play``, Foxglove's indexed
mode) refuse it, stream readers (:func:`msv_tools.bag.read_bag`) read it up to its last complete chunk.
``msv-bag recover BAG`` rewrites it: every message of every complete chunk, the schemas, channels (with their
QoS and type hash) and metadata records as recorded, then the summary, the ``rosbag2`` record and
``metadata.yaml``; a record ``msv_recovered`` says that the run ends early. The original file is kept beside
it as ``<file>.truncated``. The recorder closes a chunk every second of wall time, so what a kill loses is
at most the last second of the recording.

A truncated or recovered bag is marked wherever it is read: :func:`truncation_note` gives the line
("truncated at t = 12.34 s ...") that ``msv-report``, ``msv-replay`` and the launch summaries print.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msv_tools.bag import Bag, BagError, BagWriter, bag_file, parse_qos_yaml, read_bag, yaml_text

RECOVERED_RECORD = "msv_recovered"
EXIT_OK, EXIT_BAD_BAG = 0, 2


def last_sim_time(bag: Bag) -> float | None:
    """The simulated time the bag's data ends at [s]: the last ``/clock``, else the latest header stamp of the
    stamped topics (publish_time differs from the receive time); None without either."""
    clock = bag.raw.get("/clock") or []
    if clock:
        return max(r.publish_time for r in clock) * 1e-9
    stamps = [r.publish_time for raws in bag.raw.values() for r in raws if r.publish_time != r.log_time]
    return max(stamps) * 1e-9 if stamps else None


def truncation_note(bag: Bag) -> str:
    """'' for a complete bag; else one line: ``truncated at t = ... s`` (simulated time; for a bag without any,
    seconds of recording) for a recording that ended early (recorder killed, file cut, or recovered from such
    a file), with what is known of the cause."""
    recovered = bag.metadata.get(RECOVERED_RECORD)
    if not bag.truncated and recovered is None:
        return ""
    t = last_sim_time(bag)
    times = [r.log_time for raws in bag.raw.values() for r in raws]
    if t is not None:
        at = f"truncated at t = {t:.2f} s"
    elif times:
        at = f"truncated at t = {(max(times) - min(times)) * 1e-9:.2f} s of recording (wall time; no sim time)"
    else:
        at = "truncated before its first message"
    if recovered is not None:
        return f"{at} (recovered from a recording that ended without its summary)"
    return f"{at} (no valid end: {bag.error or 'no summary'}; read up to its last complete chunk)"


def _profiles(text: str) -> list[Any]:
    """The recorded profiles; none for text that is not rosbag2's form (bags of older recorders)."""
    try:
        return parse_qos_yaml(text)
    except BagError:
        return []


@dataclass
class Recovered:
    """What :func:`recover` wrote."""

    path: Path  # the rewritten MCAP file
    backup: Path | None  # the original, kept
    messages: int
    topics: int
    note: str


def recover(path: str | Path, force: bool = False) -> Recovered:
    """Rewrite a bag (directory or .mcap) with its summary and, in a directory, ``metadata.yaml``.

    Raises :class:`BagError` for a file that is not MCAP, or if the bag is complete (unless ``force``: then
    only ``metadata.yaml`` and the summary are rewritten from the data, the file kept as ``.truncated`` all
    the same).
    """
    path = Path(path)
    src = bag_file(path)
    bag = read_bag(path)
    if not bag.truncated and not force:
        raise BagError(f"{src}: complete (has its summary); nothing to recover (--force to rewrite anyway)")
    tmp = src.with_name(f".recovering-{src.name}")
    writer = BagWriter(tmp)
    writer.file_name = src.name
    try:
        for name, md in bag.metadata.items():
            if name not in ("rosbag2", RECOVERED_RECORD):
                writer.add_metadata(name, md)
        for name, info in bag.topics.items():
            writer.add_topic(name, info.type, _profiles(info.qos), info.type_hash,
                             definition=bag.schemas.get(info.type))
        events = sorted(((r.log_time, r.publish_time, name, r.data) for name, raws in bag.raw.items()
                         for r in raws), key=lambda e: e[0])
        for log_time, publish_time, name, data in events:
            writer.write_raw(name, data, log_time, publish_time)
        if bag.truncated:
            writer.add_metadata(RECOVERED_RECORD, {
                "source_bytes": str(src.stat().st_size), "messages": str(len(events)),
                "reason": bag.error or "no summary"})
        elif RECOVERED_RECORD in bag.metadata:
            writer.add_metadata(RECOVERED_RECORD, bag.metadata[RECOVERED_RECORD])
        meta = writer.rosbag2_metadata()
    except BaseException:
        writer.finish()
        tmp.unlink(missing_ok=True)
        raise
    writer.finish()
    backup = src.with_name(src.name + ".truncated")
    k = 1
    while backup.exists():
        backup = src.with_name(f"{src.name}.truncated-{k}")
        k += 1
    os.replace(src, backup)
    os.replace(tmp, src)
    if path.is_dir():
        (path / "metadata.yaml").write_text(yaml_text({"rosbag2_bagfile_information": meta}))
    done = read_bag(path)
    return Recovered(src, backup, sum(i.count for i in done.topics.values()), len(done.topics),
                     truncation_note(done))


def info(path: str | Path) -> str:
    """A few lines about a bag: its file, topics with counts, QoS and type hash, truncation, run parameters."""
    bag = read_bag(path)
    lines = [f"{path}: {bag.file} ({sum(i.count for i in bag.topics.values())} messages on {len(bag.topics)} "
             f"topics)"]
    note = truncation_note(bag)
    if note:
        lines.append(f"  {note}")
    for name, t in sorted(bag.topics.items()):
        profiles = _profiles(t.qos)
        qos = "; ".join(f"{p.reliability.name.lower()} {p.durability.name.lower()} {p.history.name.lower()} "
                        f"{p.depth}" for p in profiles) or "no QoS recorded"
        lines.append(f"  {name:<42} {t.count:>7}  {t.type}  [{qos}]")
    params = bag.run_parameters()
    lines.append(f"  run parameters of {len(params)} nodes" + (f": {', '.join(sorted(params))}" if params else
                                                                 " (not recorded)"))
    if bag.version:
        lines.append(f"  recorded by msv-gnc {bag.version.get('version', '')} {bag.version.get('git_revision', '')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="msv-bag", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name, text in (("recover", "rewrite a bag whose recorder was killed, with its summary and metadata.yaml"),
                       ("reindex", "the same as recover (the name of ros2 bag's command)")):
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("bag", type=Path, help="bag directory or .mcap file")
        p.add_argument("--force", action="store_true", help="rewrite a complete bag too")
    p = sub.add_parser("info", help="topics, counts, QoS, truncation and run parameters of a bag")
    p.add_argument("bag", type=Path)
    opts = ap.parse_args(argv)
    if not opts.bag.exists():
        print(f"msv-bag: {opts.bag}: no such file or directory", file=sys.stderr)
        return EXIT_BAD_BAG
    try:
        if opts.command == "info":
            print(info(opts.bag))
            return EXIT_OK
        res = recover(opts.bag, force=opts.force)
    except (BagError, OSError) as e:
        print(f"msv-bag: {e}", file=sys.stderr)
        return EXIT_BAD_BAG
    print(f"msv-bag: {res.path}: {res.messages} messages on {res.topics} topics written with summary"
          f"{'; ' + res.note if res.note else ''}; original kept as {res.backup.name if res.backup else '-'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
