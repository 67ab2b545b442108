"""NMEA writing and reading (`sitl_sim.ground.nmea`): checksums, GGA / RMC / GSA, and one
reading per epoch, checked against the shipped log and pynmea2."""

from __future__ import annotations

import math

import pynmea2
import pytest

from sitl_sim.ground.gps_bridge import NoFix, ReceiverFix
from sitl_sim.ground.nmea import (
    LineSplitter,
    NmeaReader,
    checksum,
    gga,
    gsa,
    place_in_day,
    rmc,
    sentence,
)
from tests.data.ground_nmea import LOG_PATH, OUTAGE, logged_positions, nmea_log

T = 1_767_225_600.0  # 2026-01-01T00:00:00Z


def test_checksum_of_the_textbook_sentence():
    # The GGA example of the NMEA 0183 references, with its published checksum 47.
    assert checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == "47"
    assert sentence("GPGSA,A,3").endswith("*" + checksum("GPGSA,A,3") + "\r\n")


@pytest.mark.parametrize("lat, lon", [(52.0116, 4.3571), (-33.8688, 151.2093),
                                      (0.0, -0.0000001), (89.99999, -179.99999),
                                      (12.999999999, 7.999999999)])
def test_written_sentences_parse_back(lat, lon):
    g = pynmea2.parse(gga(T + 12.34, lat, lon, 10.0, hdop=0.9, geoid_sep_m=47.0).strip(),
                      check=True)
    assert g.latitude == pytest.approx(lat, abs=2e-7) and g.longitude == pytest.approx(
        lon, abs=2e-7)
    assert float(g.altitude) + float(g.geo_sep) == pytest.approx(10.0)
    assert g.timestamp.hour == 0 and g.timestamp.second == 12
    r = pynmea2.parse(rmc(T, lat, lon, speed_m_s=5.0, course_deg=-10.0).strip(), check=True)
    assert r.status == "A" and r.datestamp.year == 2026
    assert float(r.true_course) == pytest.approx(350.0)
    s = pynmea2.parse(gsa(mode=3, hdop=1.1, pdop=1.8, vdop=1.4, prns=(3, 5)).strip(),
                      check=True)
    assert s.mode_fix_type == "3" and float(s.hdop) == 1.1


def test_place_in_day_picks_the_nearest_date():
    assert place_in_day(10.0, T) == T + 10.0
    assert place_in_day(86_390.0, T + 5.0) == T - 10.0  # just before midnight, yesterday
    assert place_in_day(5.0, T - 3.0) == T + 5.0  # just after midnight, tomorrow


def read_all(text: str, reader: NmeaReader, host_s: float = T):
    out = []
    for line in text.splitlines(keepends=True):
        r = reader.feed(line.encode(), host_s)
        if r is not None:
            out.append(r)
    return out


def test_the_shipped_log_is_what_the_script_makes():
    assert LOG_PATH.read_bytes() == nmea_log().encode()


def test_reader_on_the_shipped_log():
    text = LOG_PATH.read_text()
    reader = NmeaReader(uere_m=4.0)
    readings = read_all(text, reader, host_s=0.0)  # the host's clock plays no part
    c = reader.counters
    assert (c.bad_checksum, c.malformed, c.epochs) == (2, 1, 39)  # one GGA is corrupt
    fixes = [r for r in readings if isinstance(r, ReceiverFix)]
    assert [r.reason for r in readings if isinstance(r, NoFix)] == \
        ["RMC status void"] * len(OUTAGE)
    logged = logged_positions(text)
    assert len(fixes) == len(logged)
    for f, (t, lat, lon, h, hdop) in zip(fixes, logged, strict=True):
        assert f.stamp_s == t  # across midnight, and with the epoch whose RMC is corrupt
        assert (f.lat_deg, f.lon_deg, f.alt_m) == (lat, lon, pytest.approx(h))
        assert f.accuracy_m == pytest.approx(hdop * 4.0 / math.sqrt(2.0))
    assert all(b.stamp_s == a.stamp_s + round(b.stamp_s - a.stamp_s) for a, b in
               zip(fixes, fixes[1:], strict=False))


def _epoch(t: float, **kw) -> str:
    return (rmc(t, 52.0, 4.0, speed_m_s=1.0, course_deg=0.0) +
            gga(t, 52.0, 4.0, 5.0, hdop=kw.pop("hdop", 1.0), **kw))


def test_no_fix_cases():
    for quality in (0, 6, 7, 8):
        assert isinstance(read_all(_epoch(T, quality=quality), NmeaReader())[0], NoFix)
    reader = NmeaReader()
    text = gsa(mode=2, hdop=1.0, pdop=1.0, vdop=1.0) + _epoch(T)
    assert read_all(text, reader) == [NoFix("GSA mode 2 (2-D fix)")]
    no_alt = sentence("GPGGA,000001.00,5200.00000,N,00400.00000,E,1,08,1.0,,M,,M,,")
    assert read_all(no_alt, NmeaReader()) == [NoFix("GGA without an altitude (2-D fix)")]
    no_pos = sentence("GPGGA,000001.00,,,,,1,08,1.0,5.0,M,0.0,M,,")
    assert read_all(no_pos, NmeaReader()) == [NoFix("GGA without a position")]


def test_hdop_from_gsa_when_gga_has_none():
    line = sentence("GPGGA,000001.00,5200.00000,N,00400.00000,E,1,08,,5.0,M,0.0,M,,")
    assert read_all(line, NmeaReader()) == [NoFix("no HDOP")]
    reader = NmeaReader(uere_m=2.0)
    (fix,) = read_all(gsa(mode=3, hdop=1.5, pdop=2.0, vdop=1.0) + line, reader)
    assert fix.accuracy_m == pytest.approx(1.5 * 2.0 / math.sqrt(2.0))


def test_bad_lines_are_counted_and_change_nothing():
    reader = NmeaReader()
    good = _epoch(T)
    bad = [good.replace("*", "*0", 1), "$GPGGA,1,2,3\r\n", "\xff\xfe garbage\r\n",
           good.split("*")[0] + "\r\n", "$GPGGA,00000x.00,5200.0,N,00400.0,E,1,08,1.0,5,M,0,M,,"]
    for line in bad:
        assert reader.feed(line.encode("latin-1"), T) is None
    assert reader.counters.bad_checksum >= 2 and reader.counters.malformed >= 2
    assert reader.counters.sentences == 0
    (fix,) = read_all(good, reader)
    assert fix.stamp_s == T


def test_line_splitter_bounds_what_it_keeps():
    split = LineSplitter()
    lines, dropped = split.feed(b"$A*00\r\n$B")
    assert lines == [b"$A*00\r"] and bytes(split.buffer) == b"$B" and dropped == 0
    lines, dropped = split.feed(b"x" * 300)
    assert lines == [] and dropped == 302 and not split.buffer
    lines, dropped = split.feed(b"y" * 300 + b"\n$C\n")
    assert lines == [b"$C"] and dropped == 300


@pytest.mark.parametrize("cut", [1, 50, 200, 299, 301])
def test_an_over_long_line_is_dropped_whole_however_it_is_chunked(cut):
    stream = b"$A\n" + b"[" * 300 + b"\n$B\n"
    split = LineSplitter(max_line=256)
    lines, dropped = [], 0
    for i in range(0, len(stream), cut):
        got, d = split.feed(stream[i:i + cut])
        lines += got
        dropped += d
    assert lines == [b"$A", b"$B"] and dropped == 300
