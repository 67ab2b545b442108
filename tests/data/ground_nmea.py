"""The NMEA log of one ground vehicle that the gpsd and NMEA tests replay.

    .venv/bin/python -m tests.data.ground_nmea            # rewrites tests/data/ground_g1.nmea

It is a `relay-ground` track: vehicle g1 of sitl_sim/scenarios/default.json, driven by
the traffic model (seed 18) and published by `GroundPublisher` at 1 Hz with 0.5 m of
GPS noise, each GroundFix written as an RMC, a GGA and a GSA (u-blox order) with valid
checksums. Heights above the ellipsoid become MSL altitudes with a geoid separation of
47.0 m (about Delft's). HDOP wanders between 0.8 and 1.2. The log starts 20 s before
midnight UTC, so readers must carry the date over, and it holds what a real log holds:

* epochs 20-23 (a tunnel, from midnight): GGA quality 0, RMC void, GSA mode 1, no position;
* epoch 8: the RMC's checksum is wrong; epoch 30: the GGA's checksum is wrong;
* a line of noise before the first sentence, as a port opened mid-sentence gives.

`nmea_log(start_unix_s)` makes the same log starting at another time (the tests replay
it starting now), `nmea_log(start_unix_s, rate_hz)` the same 40 epochs of a receiver
reporting at another rate (the track sampled as often, the features at the same epochs);
`epoch_lines` cuts it into epochs; `logged_positions` gives the (UNIX time, lat, lon,
height, HDOP) of every epoch with a valid GGA.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from protocol.scenario import load_scenario
from sitl_sim.ground import nmea
from sitl_sim.ground.publisher import GroundPublisher, MemorySink
from sitl_sim.ground.traffic import Traffic

__all__ = ["LOG_PATH", "START_UNIX_S", "EPOCHS", "OUTAGE", "BAD_RMC", "BAD_GGA", "GEOID_M",
           "SCENARIO", "VEHICLE", "nmea_log", "epoch_lines", "logged_positions", "main"]

ROOT = Path(__file__).resolve().parents[2]
LOG_PATH = Path(__file__).with_name("ground_g1.nmea")
SCENARIO = ROOT / "sitl_sim" / "scenarios" / "default.json"
VEHICLE = "g1"
START_UNIX_S = 1_767_225_580.0  # 2025-12-31T23:59:40Z
EPOCHS = 40
OUTAGE = range(20, 24)
BAD_RMC = 8
BAD_GGA = 30
GEOID_M = 47.0
_SEED = 18


def _track(rate_hz: float = 1.0) -> list[tuple[float, float, float]]:
    """(lat, lon, height) of g1's fixes at ``rate_hz``, relative time k / rate_hz."""
    scenario = load_scenario(SCENARIO)
    traffic_params = dataclasses.replace(scenario.traffic, gps_rate_hz=rate_hz, gps_noise_m=0.5,
                                         gps_dropout_prob=0.0, gps_outlier_prob=0.0)
    traffic = Traffic.from_scenario(scenario, np.random.default_rng(_SEED),
                                    traffic=traffic_params)
    sink = MemorySink()
    publisher = GroundPublisher(traffic, sink, scenario.origin)
    publisher.publish_until((EPOCHS - 1) / rate_hz)
    key = GroundPublisher.keys_for([VEHICLE])[0]
    fixes = [json.loads(p) for k, p in sink.items if k == key]
    return [(f["lat_deg"], f["lon_deg"], f["alt_m"]) for f in fixes[:EPOCHS]]


def _corrupt(line: str) -> str:
    body, star, digits = line.rstrip("\r\n").rpartition("*")
    wrong = f"{(int(digits, 16) + 1) % 256:02X}"
    return f"{body}{star}{wrong}\r\n"


def _speed_course(a, b) -> tuple[float, float]:
    north = math.radians(b[0] - a[0]) * 6_371_000.0
    east = math.radians(b[1] - a[1]) * 6_371_000.0 * math.cos(math.radians(a[0]))
    return math.hypot(east, north), math.degrees(math.atan2(east, north)) % 360.0


def nmea_log(start_unix_s: float = START_UNIX_S, rate_hz: float = 1.0) -> str:
    """The log's text: EPOCHS epochs at ``rate_hz`` from ``start_unix_s``."""
    track = _track(rate_hz)
    out = ["4.35,M,47.0,M,,*5E\r\n"]  # the tail of a sentence: the port opened mid-line
    for k, (lat, lon, height) in enumerate(track):
        t = start_unix_s + k / rate_hz
        hdop = 1.0 + 0.2 * math.sin(k / 7.0)
        sats = 9 + k % 3
        speed, course = _speed_course(track[max(k - 1, 0)], track[min(k + 1, len(track) - 1)])
        speed *= rate_hz / (2.0 if 0 < k < len(track) - 1 else 1.0)  # m per epoch to m/s
        if k in OUTAGE:
            hhmmss, ddmmyy = nmea.utc_fields(t)
            out.append(nmea.sentence(f"GPRMC,{hhmmss},V,,,,,,,{ddmmyy},,,N"))
            out.append(nmea.sentence(f"GPGGA,{hhmmss},,,,,0,00,99.9,,M,,M,,"))
            out.append(nmea.gsa(mode=1, hdop=99.9, pdop=99.9, vdop=99.9))
            continue
        rmc = nmea.rmc(t, lat, lon, speed_m_s=speed, course_deg=course)
        gga = nmea.gga(t, lat, lon, height, hdop=hdop, geoid_sep_m=GEOID_M, satellites=sats)
        out.append(_corrupt(rmc) if k == BAD_RMC else rmc)
        out.append(_corrupt(gga) if k == BAD_GGA else gga)
        out.append(nmea.gsa(mode=3, hdop=hdop, pdop=1.6 * hdop, vdop=1.3 * hdop,
                            prns=tuple(range(2, 2 + 2 * sats, 2))))
    return "".join(out)


def logged_positions(text: str) -> list[tuple[float, float, float, float, float]]:
    """(UNIX time, lat, lon, height, HDOP) of each epoch with a valid GGA, read back with
    pynmea2 alone, independently of `sitl_sim.ground.nmea.NmeaReader`."""
    import datetime as dt

    import pynmea2

    out = []
    date = None
    for line in text.splitlines():
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ParseError:
            continue
        if msg.sentence_type == "RMC":
            date = msg.datestamp
        elif msg.sentence_type == "GGA" and msg.gps_qual and date is not None:
            t = dt.datetime.combine(date, msg.timestamp.replace(tzinfo=None), dt.UTC)
            if out and t.timestamp() < out[-1][0]:  # the RMC of this epoch was corrupt
                t += dt.timedelta(days=1)
            out.append((t.timestamp(), msg.latitude, msg.longitude,
                        float(msg.altitude) + float(msg.geo_sep), float(msg.horizontal_dil)))
    return out


def epoch_lines(text: str) -> list[str]:
    """The log cut into its epochs (the leading noise stays with the first)."""
    lines = text.splitlines(keepends=True)
    epochs: list[str] = []
    for line in lines:
        if line.startswith("$GPRMC") and epochs and "$GPRMC" in epochs[-1]:
            epochs.append(line)
        elif epochs:
            epochs[-1] += line
        else:
            epochs.append(line)
    return epochs


def main() -> None:
    LOG_PATH.write_text(nmea_log(), newline="")
    print(f"wrote {LOG_PATH} ({EPOCHS} epochs)")


if __name__ == "__main__":
    main()
