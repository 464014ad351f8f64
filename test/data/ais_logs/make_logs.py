#!/usr/bin/env python3
"""Writes the receiver-style AIS logs of this directory (deterministic; re-run after changing it).

The logs hold what a real receiver's feed holds and the generated pf_kiel traffic does not: they start from the
real sentences of ``../aegean_sample.nmea`` (MIT, from pyais's tests, see ``../LICENSE-pyais-MIT``) and add

- ``harbour_tagged.nmea``: NMEA 4.10 tag blocks (``s:`` receiver, ``c:`` unix time) on every line, the
  receiver's own GPS sentences ($GPGGA/$GPRMC) and ``#`` comments interleaved, a second receiver (talker
  ``AB``, ``s:MAST2``) repeating some of the sentences, two receivers' type 5 fragments interleaved on one
  channel and sequence id, moored class A targets with heading 511 / SOG 0 / COG 0, class B (18, 19, 24 A/B),
  long-range type 27, type 24 with part number 3, empty payloads and single-part checksum errors;
- ``time_columns.nmea``: the same kind of content with a leading time column (``<unix> !AIVDM``,
  ``<unix>;!AIVDM``) or a trailing one (``!AIVDM...*hh,<unix>``), as loggers write them.

Usage: ``python test/data/ais_logs/make_logs.py`` (writes next to itself).
"""

from __future__ import annotations

import random
from pathlib import Path

from pyais.encode import encode_dict
from pyais.util import checksum as xor_checksum

HERE = Path(__file__).resolve().parent
AEGEAN = HERE.parent / "aegean_sample.nmea"
EPOCH = 1718000000  # 2024-06-10 06:13:20 UTC
ORIGIN = (37.94, 23.64)  # Piraeus


def nmea(body: str, start: str = "!") -> str:
    return f"{start}{body}*{xor_checksum(body.encode()):02X}"


def tag(sentence: str, fields: str) -> str:
    return f"\\{fields}*{xor_checksum(fields.encode()):02X}\\{sentence}"


def vdm(data: dict, talker: str = "AI", channel: str = "A", seq_id: int | None = None) -> list[str]:
    return encode_dict(data, talker_id=talker, sentence_type="VDM", radio_channel=channel, seq_id=seq_id)


def retalk(sentence: str, talker: str) -> str:
    """The same sentence from another talker (a second receiver), checksum recomputed."""
    body = sentence[1:sentence.index("*")]
    return nmea(talker + body[2:])


def gps(t: int, rng: random.Random) -> list[str]:
    hh, mm, ss = (t // 3600) % 24, (t // 60) % 60, t % 60
    lat = f"{3756.0 + rng.random():.4f}"
    lon = f"02338.{4000 + rng.randrange(1000)}"
    return [nmea(f"GPGGA,{hh:02d}{mm:02d}{ss:02d}.00,{lat},N,{lon},E,1,09,0.9,12.0,M,34.0,M,,", "$"),
            nmea(f"GPRMC,{hh:02d}{mm:02d}{ss:02d}.00,A,{lat},N,{lon},E,0.0,0.0,100624,,,A", "$")]


def synthetic(rng: random.Random) -> list[list[str]]:
    """Groups of sentences (one message each) of the kinds the Aegean sample lacks."""
    groups: list[list[str]] = []
    for k in range(12):  # moored class A: heading 511, SOG 0, COG 0 (what many harbour transponders send)
        mmsi = 237100000 + k
        groups.append(vdm({"type": 1, "mmsi": mmsi, "status": 5, "lat": ORIGIN[0] + 0.001 * k,
                           "lon": ORIGIN[1] + 0.0005 * k, "speed": 0.0, "course": 0.0, "heading": 511}))
        groups.append(vdm({"type": 5, "mmsi": mmsi, "shipname": f"MOORED {k}", "ship_type": 60 + k % 30,
                           "to_bow": 40 + k, "to_stern": 10, "to_port": 5, "to_starboard": 6},
                          seq_id=k % 10, channel="AB"[k % 2]))
    a = vdm({"type": 5, "mmsi": 237200001, "shipname": "TWO TALKERS A", "ship_type": 70, "to_bow": 90,
             "to_stern": 20, "to_port": 8, "to_starboard": 8}, talker="AI", seq_id=4)
    b = vdm({"type": 5, "mmsi": 237200002, "shipname": "TWO TALKERS B", "ship_type": 80, "to_bow": 150,
             "to_stern": 30, "to_port": 12, "to_starboard": 12}, talker="AB", seq_id=4)
    groups.append([a[0], b[0], a[1], b[1]])  # interleaved on one channel and sequence id
    for k in range(6):  # class B: 18 + 24 A/B, and 19
        mmsi = 237300000 + k
        groups.append(vdm({"type": 18, "mmsi": mmsi, "lat": ORIGIN[0] - 0.002 * k, "lon": ORIGIN[1] + 0.001,
                           "speed": 4.0 + k, "course": 45.0 * k, "heading": 511}, channel="B"))
        groups.append(vdm({"type": 24, "mmsi": mmsi, "partno": 0, "shipname": f"YACHT {k}"}, channel="B"))
        groups.append(vdm({"type": 24, "mmsi": mmsi, "partno": 1, "ship_type": 36 + k % 2, "to_bow": 8,
                           "to_stern": 4, "to_port": 2, "to_starboard": 2}, channel="B"))
    groups.append(vdm({"type": 19, "mmsi": 237400001, "lat": ORIGIN[0], "lon": ORIGIN[1] - 0.01, "speed": 6.5,
                       "course": 120.0, "heading": 121, "shipname": "CLASS B 19", "ship_type": 30,
                       "to_bow": 10, "to_stern": 5, "to_port": 2, "to_starboard": 3}))
    for k in range(4):  # long range
        groups.append(vdm({"type": 27, "mmsi": 237500000 + k, "lat": ORIGIN[0] + 0.1 * k, "lon": ORIGIN[1],
                           "speed": 10 + k, "course": 90 * k, "status": 0}))
    part_a = vdm({"type": 24, "mmsi": 237600001, "partno": 0, "shipname": "BAD PART"})[0]
    payload = part_a.split(",")[5]
    v = ord(payload[6]) - 48
    v = (v - 8 if v > 40 else v) | 12  # part number 3: invalid
    groups.append([nmea(f"AIVDM,1,1,,A,{payload[:6]}{chr(v + 48 if v < 40 else v + 56)}{payload[7:]},0")])
    groups.append([nmea("AIVDM,1,1,,B,,0")])  # empty payload
    rng.shuffle(groups)
    return groups


def corrupt(sentence: str, rng: random.Random) -> str:
    """One payload character changed, the checksum left as it was (a radio bit error)."""
    fields = sentence.split(",")
    p = fields[5]
    k = rng.randrange(len(p))
    fields[5] = p[:k] + ("0" if p[k] != "0" else "1") + p[k + 1:]
    return ",".join(fields)


def harbour(real: list[str], rng: random.Random) -> list[str]:
    out = ["# AIS receiver log, harbour mast, NMEA 4.10 tag blocks (s: receiver, c: unix time)",
           "# real sentences: pyais aegean_sample (MIT); synthetic targets added (make_logs.py)"]
    groups = [[s] for s in real[:600]] + synthetic(rng)
    rng.shuffle(groups)
    t = EPOCH
    for k, group in enumerate(groups):
        if k % 40 == 0:
            out.extend(tag(g, f"s:GPS,c:{t}") for g in gps(t - EPOCH, rng))
        if k % 150 == 75:
            out.append(f"# {k} sentences so far")
        if k % 4 == 0:
            t += 1
        single = len(group) == 1 and group[0].startswith("!AIVDM,1,1") and group[0].split(",")[5] != ""
        if single and k % 61 == 13:
            group = [corrupt(group[0], rng)]
        for j, s in enumerate(group):
            out.append(tag(s, f"s:MAST1,c:{t}") if j == 0 else s)
        if single and k % 7 == 3:  # the second receiver repeats it
            out.append(tag(retalk(group[0], "AB"), f"s:MAST2,c:{t}"))
    return out


def time_columns(real: list[str], rng: random.Random) -> list[str]:
    out = ["# AIS logger with time columns (leading '<unix> ' / '<unix>;', trailing ',<unix>')"]
    groups = [[s] for s in real[600:]] + synthetic(rng)[:20]
    t = float(EPOCH)
    for k, group in enumerate(groups):
        t += 0.25
        for s in group:
            style = k % 3
            out.append(f"{t:.2f} {s}" if style == 0 else f"{t:.2f};{s}" if style == 1 else f"{s},{int(t)}")
        if k % 50 == 10:
            out.append(f"{t:.2f} {gps(int(t) - EPOCH, rng)[0]}")
    return out


def main() -> None:
    real = [line.strip() for line in AEGEAN.read_text().splitlines() if line.strip()]
    (HERE / "harbour_tagged.nmea").write_text("\n".join(harbour(real, random.Random(19))) + "\n")
    (HERE / "time_columns.nmea").write_text("\n".join(time_columns(real, random.Random(20))) + "\n")


if __name__ == "__main__":
    main()
