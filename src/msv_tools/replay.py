"""``msv-replay BAG``: republish a bag on its original topics with their types (in place of ``ros2 bag play``).

BAG is a bag directory (``metadata.yaml`` + ``*_0.mcap``, as ``msv-record`` and ``ros2 bag record`` write it)
or an ``.mcap`` file. Messages go out in ``log_time`` order, paced like the recording: ``--rate N`` scales the
recorded *wall-clock* receive times (N times faster; ``--rate 0`` as fast as possible), not the simulated
time; a lockstep run recorded at 4x real time replays at 4x with ``--rate 1``. The CDR bytes are republished
unchanged (no deserialization).

Each topic's publisher offers the recorded publishers' QoS (:func:`replay_qos`): their reliability, durability
and history depth, so ``TRANSIENT_LOCAL`` topics (``guidance/reference``) stay latched for late subscribers.
``/clock`` is only replayed with ``--clock`` or when listed in ``--topics`` (so that a replay does not fight a
running simulator); nodes on ``use_sim_time`` then follow the bag's time.

A missing, empty or non-MCAP bag is refused with one line and exit code 2; a truncated one (recorder killed)
is replayed up to its last complete chunk, with a warning naming the simulated time it ends at.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msv_tools.bag import Bag, BagError, message_class, parse_qos_yaml, read_bag

EXIT_OK, EXIT_BAD_BAG = 0, 2
DEFAULT_DEPTH = 100  # KEEP_LAST depth where the bag does not say (discovery leaves history unknown)


def replay_qos(offered: str) -> QoSProfile:
    """Publisher QoS from a channel's ``offered_qos_profiles`` text (rosbag2's form).

    One recorded profile, or several that agree: its reliability and durability, and its KEEP_LAST depth (or
    KEEP_ALL) where the bag records the history; with history unknown (what discovery reports for foreign
    publishers) KEEP_LAST 1 for a TRANSIENT_LOCAL topic, else :data:`DEFAULT_DEPTH`. Publishers that differ:
    RELIABLE, TRANSIENT_LOCAL if any of them was (such an offer matches every subscriber any of them
    matched), the deepest recorded history. Deadline, lifespan and liveliness are not replayed. No profile
    (a bag without QoS metadata): RELIABLE, VOLATILE, KEEP_LAST :data:`DEFAULT_DEPTH`.
    """
    try:
        profiles = parse_qos_yaml(offered)
    except BagError:
        profiles = []
    latched = any(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    reliability = ReliabilityPolicy.RELIABLE
    if profiles and all(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in profiles):
        reliability = ReliabilityPolicy.BEST_EFFORT
    known = [p for p in profiles if p.history in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL)]
    if any(p.history == HistoryPolicy.KEEP_ALL for p in known):
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=max([p.depth for p in known] + [1]),
                          reliability=reliability,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    depth = max(p.depth for p in known) if known and max(p.depth for p in known) > 0 else (
        1 if latched else DEFAULT_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def select_topics(bag: Bag, topics: list[str] | None, clock: bool) -> list[str]:
    """The bag's topics to replay: ``topics`` (names or ``/msv``-relative names) as given, else all topics
    but ``/clock``, which ``clock`` adds."""
    if topics:
        names = [bag.resolve(t) for t in topics]
        if clock and "/clock" in bag.topics and "/clock" not in names:
            names.append("/clock")
    else:
        names = [n for n in bag.topics if clock or n != "/clock"]
    return [n for n in names if bag.topics[n].count > 0]


def replay(
    bag: Bag,
    node: Node,
    topics: list[str],
    rate: float = 1.0,
    wait: float = 2.0,
    start_offset: float = 0.0,
) -> dict[str, int]:
    """Publish the messages of ``topics`` on ``node``; returns the per-topic counts.

    Parameters
    ----------
    rate : float
        Speed-up over the recording (0 = no pacing).
    wait : float
        Seconds to wait, at most, for a subscriber to match one of the publishers before starting.
    start_offset : float
        Skip the first seconds of the recording.
    """
    pubs = {t: node.create_publisher(message_class(bag.topics[t].type), t, replay_qos(bag.topics[t].qos))
            for t in topics}
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline and not any(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.02)
    if any(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.2)  # let the other subscribers of the same nodes match too
    events = sorted(((r.log_time, t, r.data) for t in topics for r in bag.raw[t]), key=lambda e: e[0])
    counts = dict.fromkeys(topics, 0)
    if not events:
        return counts
    t_first = events[0][0] + int(start_offset * 1e9)
    wall0 = time.monotonic()
    ok = node.context.ok
    for log_time, topic, data in events:
        if log_time < t_first:
            continue
        if not ok():  # SIGINT/SIGTERM shut the context down
            break
        if rate > 0:
            delay = (log_time - t_first) * 1e-9 / rate - (time.monotonic() - wall0)
            if delay > 0:
                time.sleep(delay)
        pubs[topic].publish(data)
        counts[topic] += 1
    return counts


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="msv-replay", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0,
                   help="speed-up of the recorded wall-clock receive times (0 = as fast as possible)")
    p.add_argument("--topics", nargs="+", help="only these topics")
    p.add_argument("--clock", action="store_true", help="also republish the recorded /clock")
    p.add_argument("--wait", type=float, default=2.0, help="s to wait for subscribers before starting")
    p.add_argument("--start-offset", type=float, default=0.0, help="skip the first seconds")
    p.add_argument("--linger", type=float, default=0.5, help="s to keep publishers alive after the last message")
    return p


def open_bag(path: Path, prog: str) -> Bag | None:
    """The bag, or None after a one-line error on stderr (missing, empty, not MCAP); warns if truncated."""
    from msv_tools.recover import truncation_note

    try:
        bag = read_bag(path)
    except FileNotFoundError:
        print(f"{prog}: {path}: no such file or directory", file=sys.stderr)
        return None
    except (BagError, OSError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return None
    note = truncation_note(bag)
    if note:
        print(f"{prog}: {path}: {note}; using what it holds", file=sys.stderr)
    return bag


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    from rclpy.utilities import remove_ros_args

    opts = build_parser().parse_args(remove_ros_args(["msv-replay", *argv])[1:])
    if opts.rate < 0:
        print("msv-replay: --rate must be >= 0", file=sys.stderr)
        return EXIT_BAD_BAG
    bag = open_bag(opts.bag, "msv-replay")
    if bag is None:
        return EXIT_BAD_BAG
    try:
        topics = select_topics(bag, opts.topics, opts.clock)
    except KeyError as e:
        print(f"msv-replay: {e.args[0]}", file=sys.stderr)
        return EXIT_BAD_BAG
    if not topics:
        print(f"msv-replay: {opts.bag}: no messages to replay", file=sys.stderr)
        return EXIT_BAD_BAG
    rclpy.init(args=["msv-replay", *argv])
    node = Node("replay")
    try:
        counts = replay(bag, node, topics, rate=opts.rate, wait=opts.wait, start_offset=opts.start_offset)
        time.sleep(opts.linger)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"msv-replay: {sum(counts.values())} messages on {len(counts)} topics from {opts.bag}")
    for name, c in sorted(counts.items()):
        print(f"  {name:<45} {c:>8}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
