"""NMEA 0183 AIVDM/AIVDO decoding into position and static reports (pure: pyais, no ROS).

The sentence layer (fields, checksum, payload armouring, bit fields) is pyais's; this module adds what a
bridge needs around it:

- splitting a raw log line into its time and its sentence: an NMEA 4.10 tag block ``\\c:<unix s>,...*hh\\``
  (seconds or milliseconds), a leading time column (``<unix s> !AIVDM...`` or ``<unix s>;!AIVDM...``) or a
  trailing one (``!AIVDM...*hh,<unix s>``), see :func:`split_time`;
- multi-part assembly per (talker, sentence type, channel, sequence id), strictly in fragment order, with
  abandoned and orphan fragments counted (:class:`NmeaDecoder`): two receivers (``!AIVDM`` and ``!ABVDM``)
  interleaved in one feed are never mixed;
- checksum failures, garbage, truncated sentences and payloads counted by :class:`DropReason` and dropped;
- message types 1/2/3 (class A position), 5 (class A static, two-part), 18/19 (class B position, 19 with
  static data), 24 (class B static, parts A/B) and 27 (long-range position, 1/10 min resolution) mapped
  to :class:`PositionReport` / :class:`StaticReport` (with the ITU ship type of 5, 19 and 24 B) in SI units
  and the thesis's NED angles (heading and course clockwise from north, rad), with the AIS "not available"
  codes (lat 91, lon 181, heading 511, SOG 102.3 kn, COG 360) turned into NaN or a drop.

The thesis (Sec. 10.2) takes obstacle data from AIS; it does not specify the decoding, which follows
ITU-R M.1371-5 as pyais implements it.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from typing import Any, NamedTuple

from pyais.exceptions import (
    InvalidNMEAMessageException,
    MissingPayloadException,
    UnknownMessageException,
    UnknownPartNoException,
)
from pyais.messages import AISSentence, NMEASentenceFactory
from pyais.util import checksum as _xor_checksum

KNOT = 1852.0 / 3600.0  # m/s per knot
DEG = math.pi / 180.0

# AIS "not available" codes (ITU-R M.1371-5, message 1 fields), as pyais decodes them.
LAT_NOT_AVAILABLE = 91.0
LON_NOT_AVAILABLE = 181.0
HEADING_NOT_AVAILABLE = 511
SOG_NOT_AVAILABLE_KN = 102.3
COG_NOT_AVAILABLE_DEG = 360.0

# Bytes a sentence may hold (printable ASCII) and the AIS 6-bit payload armour: '0'-'W' and '`'-'w'
# (ITU-R M.1371-5 Annex 8 as IEC 61162-1 armours it). Deleting them with bytes.translate leaves the bad ones.
_PRINTABLE = bytes(range(0x20, 0x7F))
PAYLOAD_ALPHABET = bytes(range(0x30, 0x58)) + bytes(range(0x60, 0x78))
_FILL_BITS = b"012345"
_VDM_VDO = (b"VDM", b"VDO")

POSITION_TYPES = frozenset({1, 2, 3, 18, 19, 27})
STATIC_TYPES = frozenset({5, 19, 24})
# type 27 (long-range broadcast, ITU-R M.1371-5 Annex 4): SOG in whole knots, 63 n/a; COG in whole degrees, 511 n/a
LONG_RANGE_SOG_NOT_AVAILABLE_KN = 63.0
NAN = float("nan")


class DropReason(enum.Enum):
    """Why an input line, sentence or report was not used (diagnostic counters)."""

    GARBAGE = "garbage"  # not an NMEA sentence (wrong start, bytes outside printable ASCII, unparsable fields,
    # payload characters outside the AIS 6-bit alphabet, NUL included: it does not change the checksum)
    NOT_AIS = "not_ais"  # a valid NMEA sentence of another kind ($GPGGA, ...): ignored
    OWN_VESSEL = "own_vessel"  # AIVDO: the own vessel's transponder, never an obstacle: ignored
    CHECKSUM = "checksum"  # NMEA checksum mismatch
    TAG_BLOCK = "tag_block"  # tag block with a bad or missing checksum, or without its closing backslash
    TRUNCATED = "truncated"  # sentence or payload cut short (missing fields, payload too short for its type)
    EMPTY_PAYLOAD = "empty_payload"  # sentence without payload (``!AIVDM,1,1,,B,,0*25``)
    FRAGMENT_MISSING = "fragment_missing"  # a multi-part message abandoned: a fragment never arrived
    FRAGMENT_OUT_OF_ORDER = "fragment_out_of_order"  # a fragment without its predecessor / wrong number
    UNSUPPORTED_TYPE = "unsupported_type"  # decodable AIS type the bridge does not use (4, 15, 20, ...)
    INVALID = "invalid"  # a field value the standard does not allow (fill bits not 0-5, type 24 part 2/3)
    POSITION_NOT_AVAILABLE = "position_not_available"  # lat 91 / lon 181 or out of range
    TIME_BACKWARDS = "time_backwards"  # report older than the track's last report (tracks.py)
    NO_TIME = "no_time"  # a time field that is not a unix time (c:soon, *hh,yesterday): the line cannot be placed
    TIME_JUMP = "time_jump"  # a time stamp that jumps against both its neighbours (sources.StampGuard)
    BAD_ROW = "bad_row"  # CSV row that cannot be parsed


class PositionReport(NamedTuple):
    """A position report (types 1/2/3/18/19/27) in SI units.

    Attributes
    ----------
    mmsi : int
    t : float
        Report time on the bridge's time base (simulated seconds), s.
    lat, lon : float
        WGS-84 latitude / longitude, deg (always available: reports without position are dropped).
    sog : float
        Speed over ground, m/s; NaN where not available (102.3 kn).
    cog : float
        Course over ground, rad, clockwise from north in [0, 2π); NaN where not available (360°).
    heading : float
        True heading ψ, rad, clockwise from north in [0, 2π); NaN where not available (511).
    """

    mmsi: int
    t: float
    lat: float
    lon: float
    sog: float
    cog: float
    heading: float


class StaticReport(NamedTuple):
    """Static data (types 5, 19, 24): name, the antenna position on the hull, the ship type.

    ``dims`` is (A, B, C, D) in m: distances from the position reference point to bow, stern, port and
    starboard; ``None`` where not given (all zero means "not available" in AIS). ``name`` is ``None`` where
    the message carries no name (type 24 part B) and ``""`` where the name field is empty. ``ship_type`` is
    the ITU-R M.1371-5 type of ship and cargo (1-99, e.g. 70 cargo, 80 tanker, 37 pleasure craft); ``None``
    where the message carries none (type 24 part A) or it is 0 (not available).
    """

    mmsi: int
    t: float
    name: str | None
    dims: tuple[float, float, float, float] | None
    ship_type: int | None = None


Report = PositionReport | StaticReport


def _parse_unix_time(text: bytes | str) -> float | None:
    """Unix time in s from seconds or milliseconds (values above 1e11 are taken as ms)."""
    try:
        v = float(text)
    except ValueError:
        return None
    if not math.isfinite(v) or v < 0.0:
        return None
    return v / 1000.0 if v > 1e11 else v


_TAG_CACHE: dict[bytes, tuple[float | None, DropReason | None]] = {}  # tag block -> (time, problem)
_TAG_CACHE_MAX = 4096  # cleared when full: lines of one second (one receiver) share their tag block
_TAG_CACHE_KEY_MAX = 96  # bytes (NMEA 4.10 caps a tag block at 80 characters)


def _tag_block(block: bytes) -> tuple[float | None, DropReason | None]:
    """(unix time or None, problem or None) of a tag block's text between the backslashes."""
    star = block.rfind(b"*")
    if star < 0:
        return None, DropReason.TAG_BLOCK
    try:
        expected = int(block[star + 1 :], 16)
    except ValueError:
        return None, DropReason.TAG_BLOCK
    body = block[:star]
    if _xor_checksum(body) != expected:
        return None, DropReason.TAG_BLOCK
    t = None
    for field in body.split(b","):
        if field[:2] == b"c:":
            t = _parse_unix_time(field[2:])
            if t is None:
                return None, DropReason.NO_TIME
    return t, None


def split_time(line: bytes) -> tuple[float | None, bytes, DropReason | None]:
    """Split one raw log line into (unix time or None, NMEA sentence, problem or None).

    Recognised layouts: an NMEA 4.10 tag block ``\\c:1560938400,s:x*hh\\!AIVDM,...`` (checksum verified),
    a leading time column ``1560938400.5 !AIVDM,...`` / ``1560938400.5;!AIVDM,...`` and a trailing one
    ``!AIVDM,...*hh,1560938400``. A line without any of them returns time ``None``. A tag block with a bad
    or missing checksum returns ``DropReason.TAG_BLOCK`` (its time is not trusted); a ``c:`` field or a
    trailing time column that is not a unix time returns ``DropReason.NO_TIME`` (with the sentence: a live
    source, which does not use recorded times, may still decode it). Other text after the two checksum
    digits (a logger's literal ``\\x0d\\x0a``, ``<EOL>``) is cut off: the checksum decides.
    """
    line = line.strip()
    if not line:
        return None, line, None
    first = line[0]
    if first == 0x5C:  # backslash: tag block
        end = line.find(b"\\", 1)
        if end < 0:
            return None, line, DropReason.TAG_BLOCK
        block = line[1:end]
        cached = _TAG_CACHE.get(block)
        if cached is None:
            cached = _tag_block(block)
            if len(block) <= _TAG_CACHE_KEY_MAX:  # a real tag block is short; a 10 kB "block" is not kept
                if len(_TAG_CACHE) >= _TAG_CACHE_MAX:
                    _TAG_CACHE.clear()
                _TAG_CACHE[block] = cached
        return cached[0], line[end + 1 :], cached[1]
    if first == 0x21 or first == 0x24:  # '!' or '$'
        star = line.find(b"*")
        if star < 0 or len(line) <= star + 3:
            return None, line, None
        end = star + 3  # '*' and two hex digits
        if line[end] == 0x2C:  # ',': trailing time column after the checksum
            t = _parse_unix_time(line[end + 1 :])
            return t, line[:end], (None if t is not None else DropReason.NO_TIME)
        return None, line[:end], None  # text a logger wrote after the checksum (e.g. a literal "\x0d\x0a")
    # leading time column
    for sep in (b" ", b";", b"\t", b","):
        k = line.find(sep)
        if k > 0:
            t = _parse_unix_time(line[:k])
            if t is not None:
                return t, line[k + 1 :].strip(), None
    return None, line, None


def _angle(deg: float | None, not_available: float) -> float:
    """Degrees clockwise from north -> rad in [0, 2π); NaN for None, the n/a code or out of range."""
    if deg is None or deg >= not_available or deg < 0.0:
        return NAN
    return deg * DEG


def _ship_type(v: Any) -> int | None:
    """ITU ship type 1-99, or None (0 = not available, or out of range)."""
    try:
        n = int(v)
    except (TypeError, ValueError):
        return None
    return n if 1 <= n <= 99 else None


def _dims(a: int | None, b: int | None, c: int | None, d: int | None) -> tuple[float, float, float, float] | None:
    """Reference-point dimensions A/B/C/D (m) or None where not available (missing, or zero length/beam)."""
    if a is None or b is None or c is None or d is None or a + b <= 0 or c + d <= 0:
        return None
    return float(a), float(b), float(c), float(d)


class _Slot:
    """A multi-part message being assembled (one per talker, sentence type, channel and sequence id)."""

    __slots__ = ("count", "parts", "t")

    def __init__(self, count: int, first: AISSentence, t: float | None) -> None:
        self.count = count
        self.parts = [first]
        self.t = t


class NmeaDecoder:
    """Turns NMEA sentences into :class:`PositionReport` / :class:`StaticReport` tuples, counting drops.

    Parameters
    ----------
    fragment_timeout : float
        A multi-part message whose next fragment has not come within this time (s, on the report time base)
        is abandoned and counted as ``FRAGMENT_MISSING``.
    max_slots : int
        Bound on the number of messages in assembly (garbage channels / sequence ids cannot grow memory).
    ignore_vdo : bool
        AIVDO sentences report the own vessel: decoded and counted (``OWN_VESSEL``) but not turned into
        reports, so that the own ship never becomes an obstacle.

    Notes
    -----
    Fragments must arrive in order on their (talker, sentence type, channel, sequence id) slot, as AIS
    receivers emit them.
    A first fragment arriving on a slot that still waits for fragments abandons the old message
    (``FRAGMENT_MISSING``); a later fragment with no message in assembly, or with a fragment number or count
    that does not fit, is dropped (``FRAGMENT_OUT_OF_ORDER``) and abandons its slot.
    """

    def __init__(self, fragment_timeout: float = 5.0, max_slots: int = 64, ignore_vdo: bool = True) -> None:
        self.fragment_timeout = float(fragment_timeout)
        self.ignore_vdo = bool(ignore_vdo)
        self.max_slots = int(max_slots)
        self.drops: Counter[DropReason] = Counter()
        self.decoded_by_type: Counter[int] = Counter()
        self.sentences = 0  # sentences fed (lines that reached the decoder)
        self._slots: dict[tuple[str, str, str, int], _Slot] = {}

    # -- sentence layer ------------------------------------------------------------------------------
    def feed(self, sentence: bytes, t: float) -> tuple[Report, ...]:
        """Decode one NMEA sentence (no tag block, no time column) received at time ``t`` (s).

        Returns the reports it completes: none for a fragment, a dropped or unused sentence; one or two
        (type 19 gives a position and a static report).
        """
        self.sentences += 1
        if sentence.translate(None, _PRINTABLE):  # control, NUL or non-ASCII bytes
            self.drops[DropReason.GARBAGE] += 1
            return ()
        star = sentence.find(b"*")
        bad_fill = star > 1 and (sentence[star - 2] != 0x2C or sentence[star - 1] not in _FILL_BITS)
        if bad_fill and sentence[:1] == b"!" and sentence[3:6] in _VDM_VDO:
            # fill bits must be one digit 0-5 ('', 'x', '1.5' would silently be 0 in pyais)
            try:
                ok = int(sentence[star + 1 : star + 3], 16) == _xor_checksum(sentence[1:star])
            except ValueError:
                ok = False
            self.drops[DropReason.INVALID if ok else DropReason.CHECKSUM] += 1
            return ()
        try:
            s = NMEASentenceFactory.produce(sentence)
        except UnknownMessageException:
            if sentence[:1] == b"$" or sentence[:1] == b"!":
                self.drops[DropReason.NOT_AIS] += 1
            else:
                self.drops[DropReason.GARBAGE] += 1
            return ()
        except (InvalidNMEAMessageException, ValueError, IndexError, TypeError):
            self.drops[DropReason.TRUNCATED if sentence[:1] == b"!" and b"*" not in sentence else
                       DropReason.GARBAGE] += 1
            return ()
        if s.TYPE != AISSentence.TYPE:
            self.drops[DropReason.NOT_AIS] += 1
            return ()
        if not s.is_valid:
            self.drops[DropReason.CHECKSUM] += 1
            return ()
        ais: AISSentence = s  # type: ignore[assignment]  # checked by s.TYPE above
        if ais.payload.translate(None, PAYLOAD_ALPHABET):  # pyais would decode them into wild bit patterns
            self.drops[DropReason.GARBAGE] += 1
            return ()
        if ais.frag_cnt == 1:
            return self._decode(ais, t)
        return self._fragment(ais, t)

    def _fragment(self, s: AISSentence, t: float) -> tuple[Report, ...]:
        key = (s.talker_id, s.type, s.channel, -1 if s.seq_id is None else s.seq_id)  # as pyais's streams
        slot = self._slots.get(key)
        if slot is not None and slot.t is not None and t - slot.t > self.fragment_timeout:
            del self._slots[key]
            self.drops[DropReason.FRAGMENT_MISSING] += 1
            slot = None
        if s.frag_num == 1:
            if slot is not None:
                self.drops[DropReason.FRAGMENT_MISSING] += 1
            if len(self._slots) >= self.max_slots and key not in self._slots:
                self.expire(math.inf)
            self._slots[key] = _Slot(s.frag_cnt, s, t)
            return ()
        if slot is None or slot.count != s.frag_cnt or len(slot.parts) + 1 != s.frag_num:
            self.drops[DropReason.FRAGMENT_OUT_OF_ORDER] += 1
            if slot is not None:
                del self._slots[key]
                self.drops[DropReason.FRAGMENT_MISSING] += 1
            return ()
        slot.parts.append(s)
        if s.frag_num < slot.count:
            return ()
        del self._slots[key]
        full = AISSentence.assemble_from_iterable(slot.parts)
        return self._decode(full, slot.t if slot.t is not None else t)

    def expire(self, t: float) -> None:
        """Abandon messages in assembly older than the fragment timeout at time ``t`` (all for ``inf``)."""
        for key in [k for k, v in self._slots.items() if v.t is None or t - v.t > self.fragment_timeout]:
            del self._slots[key]
            self.drops[DropReason.FRAGMENT_MISSING] += 1

    @property
    def pending(self) -> int:
        """Number of multi-part messages waiting for fragments."""
        return len(self._slots)

    # -- message layer -------------------------------------------------------------------------------
    def _decode(self, s: AISSentence, t: float) -> tuple[Report, ...]:
        try:
            m: Any = s.decode()
        except MissingPayloadException:
            self.drops[DropReason.EMPTY_PAYLOAD] += 1
            return ()
        except UnknownPartNoException:  # type 24 part number 2 or 3
            self.drops[DropReason.INVALID] += 1
            return ()
        except UnknownMessageException:
            self.drops[DropReason.UNSUPPORTED_TYPE] += 1
            return ()
        except Exception:  # noqa: BLE001 - pyais raises assorted errors on corrupt payloads
            self.drops[DropReason.TRUNCATED] += 1
            return ()
        mt = m.msg_type
        self.decoded_by_type[mt] += 1
        if self.ignore_vdo and s.type == "VDO":
            self.drops[DropReason.OWN_VESSEL] += 1
            return ()
        if mt in POSITION_TYPES:
            lat, lon = m.lat, m.lon
            if lat is None or lon is None or m.mmsi is None:
                self.drops[DropReason.TRUNCATED] += 1
                return ()
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):  # 91 / 181: not available
                self.drops[DropReason.POSITION_NOT_AVAILABLE] += 1
                return ()
            speed = m.speed
            if mt == 27:  # long range: 1/10 min position, whole knots and degrees, no heading
                sog = NAN if speed is None or speed >= LONG_RANGE_SOG_NOT_AVAILABLE_KN or speed < 0 else speed * KNOT
                return (PositionReport(m.mmsi, t, lat, lon, sog,
                                       _angle(m.course, COG_NOT_AVAILABLE_DEG), NAN),)  # 511 n/a
            sog = NAN if speed is None or speed >= SOG_NOT_AVAILABLE_KN or speed < 0.0 else speed * KNOT
            heading = m.heading
            hdg = NAN if heading is None or heading > 359 else heading * DEG
            pos = PositionReport(m.mmsi, t, lat, lon, sog, _angle(m.course, COG_NOT_AVAILABLE_DEG), hdg)
            if mt == 19:
                name = m.shipname
                static = StaticReport(m.mmsi, t, None if name is None else name.strip(),
                                      _dims(m.to_bow, m.to_stern, m.to_port, m.to_starboard), _ship_type(m.ship_type))
                return pos, static
            return (pos,)
        if mt == 5:
            if m.mmsi is None:
                self.drops[DropReason.TRUNCATED] += 1
                return ()
            name = m.shipname
            return (StaticReport(m.mmsi, t, None if name is None else name.strip(),
                                 _dims(m.to_bow, m.to_stern, m.to_port, m.to_starboard), _ship_type(m.ship_type)),)
        if mt == 24:
            if m.mmsi is None:
                self.drops[DropReason.TRUNCATED] += 1
                return ()
            if m.partno == 0:
                name = m.shipname
                return (StaticReport(m.mmsi, t, None if name is None else name.strip(), None),)
            dims = _dims(getattr(m, "to_bow", None), getattr(m, "to_stern", None),
                         getattr(m, "to_port", None), getattr(m, "to_starboard", None))
            ship_type = _ship_type(getattr(m, "ship_type", None))  # part B carries the type of ship
            return (StaticReport(m.mmsi, t, None, dims, ship_type),) if dims is not None or ship_type else ()
        self.drops[DropReason.UNSUPPORTED_TYPE] += 1
        return ()
