"""Decode parity with pyais on every AIS log under test/data (and the packaged pf_kiel log).

pyais reads each log with its own stream (``FileReaderStream``: its tag-block parsing and multi-part
assembly), time columns removed by a preprocessor (pyais's hook; the regular expressions are written here,
not the bridge's ``split_time``). The bridge decodes exactly as many messages per type as pyais, and every
message pyais refuses (checksum, empty payload, decode error) the bridge refuses with a reason; every line of
the log is accounted for (sentence, comment, or a line-level reason).
"""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path

import pytest
from pyais.exceptions import MissingPayloadException
from pyais.stream import FileReaderStream

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import POSITION_TYPES, STATIC_TYPES, DropReason
from msv_ais_bridge.tracks import TrackerConfig
from msv_ais_bridge.traffic import DATA_DIR

DATA = Path(__file__).resolve().parents[1] / "data"
CORPUS = DATA / "ais_corpus"  # fuzz inputs that once broke the bridge: not logs (test_ais_fuzz.py)
LOGS = sorted(p for p in DATA.rglob("*.nmea") if CORPUS not in p.parents) + [DATA_DIR / "pf_kiel_traffic.nmea"]
LINE_LEVEL = (DropReason.TAG_BLOCK, DropReason.NO_TIME, DropReason.TIME_JUMP)


class StripTimeColumns:
    """pyais preprocessor: ``<unix> !AIVDM..`` / ``<unix>;!AIVDM..`` / ``!AIVDM..*hh,<unix>`` -> the sentence."""

    leading = re.compile(rb"^\d+(\.\d+)?[ ;\t]")
    trailing = re.compile(rb"(\*[0-9A-Fa-f]{2}),\d+(\.\d+)?$")

    def process(self, line: bytes) -> bytes:
        return self.trailing.sub(rb"\1", self.leading.sub(b"", line.strip()))


def pyais_reading(path: Path) -> tuple[Counter[int], int, int, int]:
    """(messages per type, empty payloads, decode errors, checksum failures) as pyais reads the log."""
    by_type: Counter[int] = Counter()
    empty = failed = bad_checksum = 0
    for msg in FileReaderStream(str(path), preprocessor=StripTimeColumns()):
        if not msg.is_valid:  # pyais's own checksum verdict (its stream decodes regardless)
            bad_checksum += 1
            continue
        try:
            by_type[msg.decode().msg_type] += 1
        except MissingPayloadException:
            empty += 1
        except Exception:  # noqa: BLE001 - any refusal of pyais
            failed += 1
    return by_type, empty, failed, bad_checksum


def test_the_logs_are_there() -> None:
    names = {p.name for p in LOGS}
    assert {"aegean_sample.nmea", "harbour_tagged.nmea", "time_columns.nmea", "pf_kiel_traffic.nmea"} <= names


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name)
def test_decode_parity_with_pyais(path: Path) -> None:
    by_type, empty, failed, bad_checksum = pyais_reading(path)
    bridge = AisBridge(SourceConfig(path=str(path)), TrackerConfig(radar_range=1e7))
    bridge.step(1e9)  # every line due
    bridge.decoder.expire(math.inf)
    drops = bridge.drops()
    assert dict(bridge.decoder.decoded_by_type) == dict(by_type)
    assert drops[DropReason.EMPTY_PAYLOAD] == empty
    assert drops[DropReason.CHECKSUM] == bad_checksum
    decoded_unused = sum(n for mt, n in by_type.items() if mt not in POSITION_TYPES | STATIC_TYPES)
    undecodable = drops[DropReason.UNSUPPORTED_TYPE] - decoded_unused  # unknown type numbers
    assert drops[DropReason.INVALID] + drops[DropReason.TRUNCATED] + undecodable == failed
    # every line is a sentence, a comment or dropped with a line-level reason
    lines = sum(1 for line in path.read_bytes().splitlines() if line.strip())
    src = bridge.source
    assert src.lines == lines  # type: ignore[attr-defined]
    assert bridge.decoder.sentences + src.comments + sum(drops[r] for r in LINE_LEVEL) == lines  # type: ignore[attr-defined]
    assert src.exhausted


def test_harbour_log_targets() -> None:
    """What the harbour log is for: two talkers' type 5s assembled, moored targets without a made-up heading."""
    bridge = AisBridge(SourceConfig(path=str(DATA / "ais_logs" / "harbour_tagged.nmea")),
                       TrackerConfig(origin_lat=37.94, origin_lon=23.64, radar_range=1e7))
    snap = bridge.step(300.0)  # the log lasts 175 s: every line due, nothing stale yet
    assert bridge.source.exhausted
    tracks = bridge.tracker.tracks
    assert bridge.tracker.static[237200001].name == "TWO TALKERS A"
    assert bridge.tracker.static[237200002].name == "TWO TALKERS B"
    moored = [o for o in snap.obstacles if 237100000 <= o.mmsi < 237100012]
    assert len(moored) == 12 and not any(o.heading_known for o in moored)
    assert all(o.name.startswith("MOORED") and o.ship_type >= 60 for o in moored)
    assert {tracks[237500000 + k].t for k in range(4)}  # type 27 targets are tracked
    diag = bridge.diagnostics(300.0, snap)
    assert diag["comments"] == 6 and diag["dropped_garbage"] == 0
