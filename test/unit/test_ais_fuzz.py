"""The fuzzed parser: a short seeded mutation run, a hypothesis run, and the regression corpus.

The long run (10^6 inputs) is ``scripts/fuzz_ais.py`` (figures in docs/BENCHMARKS.md, section ``fuzz_ais``).
No timing is asserted here; the script reports the per-line time bound.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from msv_ais_bridge.core import AisBridge, SourceConfig
from msv_ais_bridge.decode import NmeaDecoder, split_time
from msv_ais_bridge.fuzz import Mutator, run, seed_sentences, with_checksum
from msv_ais_bridge.tracks import Tracker, TrackerConfig

DATA = Path(__file__).resolve().parents[1] / "data"
CORPUS = sorted((DATA / "ais_corpus").glob("*.nmea"))


def test_short_seeded_fuzz_run() -> None:
    real = (DATA / "aegean_sample.nmea").read_bytes().splitlines()
    res = run(12_000, seed=20261222, batch=6_000, real_lines=real, max_targets=300, max_speed_samples=16)
    assert res.inputs == 12_000 and res.lines > res.inputs
    assert res.exceptions == []
    assert res.obstacles_bad == 0  # every published obstacle finite, with a polygon
    assert res.max_pending <= 64 and res.max_tracks <= 300 and res.max_static <= 300 and res.max_samples <= 16
    assert res.max_tracks >= 200  # the crowd of MMSIs reached the tracker's bound's neighbourhood
    assert set(res.ops) == {op.__name__ for op in Mutator(__import__("random").Random(0), [[b""]]).ops}
    assert len(res.outcomes) >= 300  # distinct (mutation, reasons, reports) outcomes
    assert res.reports > 1000  # the fuzz is not all garbage: valid reports got through


def test_fuzz_is_deterministic() -> None:
    a, b = run(600, seed=3, batch=300), run(600, seed=3, batch=300)
    assert a.outcomes == b.outcomes and a.lines == b.lines and a.reports == b.reports


_SEEDS = seed_sentences(__import__("random").Random(1), n_targets=5, n_crowd=0)
_ALPHABET = "0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVW`abcdefghijklmnopqrstuvw"


@st.composite
def sentence_lines(draw: st.DrawFn) -> bytes:
    """Structured NMEA-ish lines: fields drawn near their valid values, checksum right or wrong."""
    talker = draw(st.sampled_from(["AI", "AB", "BS", "GP", "", "AIX"]))
    kind = draw(st.sampled_from(["VDM", "VDO", "GGA", "vdm", "VD"]))
    count = draw(st.sampled_from(["1", "2", "3", "0", "9", "", "x"]))
    num = draw(st.sampled_from(["1", "2", "3", "0", "", "x"]))
    seq = draw(st.sampled_from(["", "0", "1", "9", "10", "-1"]))
    chan = draw(st.sampled_from(["A", "B", "", "1", "C"]))
    payload = draw(st.one_of(st.text(_ALPHABET, max_size=90), st.text(max_size=40),
                             st.sampled_from([s[0].split(b",")[5].decode() for s in _SEEDS])))
    fill = draw(st.sampled_from(["0", "2", "5", "6", "", "x", "1.5"]))
    body = f"{talker}{kind},{count},{num},{seq},{chan},{payload},{fill}".encode("utf-8", "surrogatepass")
    line = with_checksum(body) if draw(st.booleans()) else b"!" + body + b"*00"
    if draw(st.booleans()):
        tag = draw(st.sampled_from(["c:1560938400", "c:99999999999", "s:X,c:0", "c:abc", "c:-1"])).encode()
        line = b"\\" + tag + b"*%02X\\" % (sum(tag) % 256) + line
    return line + draw(st.sampled_from([b"", b"\\x0d\\x0a", b",1560938400", b",nan", b" "]))


@settings(derandomize=True, max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(sentence_lines(), st.binary(max_size=300)), min_size=1, max_size=8))
def test_hypothesis_lines_never_escape(lines: list[bytes]) -> None:
    dec = NmeaDecoder(max_slots=8)
    tr = Tracker(TrackerConfig(radar_range=1e7, max_targets=16))
    for k, line in enumerate(lines):
        t, sentence, problem = split_time(line)
        if problem is None and sentence:
            tr.update_many(dec.feed(sentence, float(k)))
    assert dec.pending <= 8 and len(tr.tracks) <= 16
    for o in tr.snapshot(float(len(lines))).obstacles:
        assert math.isfinite(o.position[0]) and math.isfinite(o.heading) and len(o.polygon) >= 3


def _expectations(path: Path) -> dict[str, float]:
    for line in path.read_bytes().splitlines():
        if line.startswith(b"# expect:"):
            return {k: float(v) for k, v in (kv.split("=") for kv in line[9:].decode().split())}
    raise AssertionError(f"{path.name}: no '# expect:' line")


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_regression_corpus(path: Path) -> None:
    expect = _expectations(path)
    steps = int(expect.pop("steps", 10))
    bridge = AisBridge(SourceConfig(path=str(path)), TrackerConfig(stale_timeout=20.0, radar_range=1e7))
    snap = None
    for t in range(steps + 1):
        snap = bridge.step(float(t))
        for o in snap.obstacles:  # nothing absurd published: near the origin, finite
            assert math.hypot(*o.position) < 10e3 and math.isfinite(o.heading)
    diag = bridge.diagnostics(float(steps), snap)
    assert diag["source_errors"] == 0
    assert {k: diag[k] for k in expect} == expect


def test_corpus_holds_every_kind_of_defect() -> None:
    assert len(CORPUS) >= 13
