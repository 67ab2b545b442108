"""A flood of large, well-formed but invalid payloads on a companion's input keys.

    python -m tests.hardening.flood --connect EP --key KEY [--key KEY ...] --rate R
                                    --size BYTES --duration S

One Zenoh client session (scouting off) publishes, round-robin over the keys, ``rate``
samples per second in all (absolute deadlines: a late sample is sent at once, so a
slow generator bursts instead of drifting) for ``duration`` seconds, then prints one
JSON line: ``{"sent": N, "seconds": T, "rate_per_s": N / T, "bytes_per_s": ...}``.

Each payload is the JSON object of a genuine-looking message of its key (a GroundFix
on a ``gps`` key, a Plan on a ``plan`` key, with the key's id) padded to ``size``
bytes with an unknown field holding an array of numbers: well-formed JSON that
every decoder must parse in full before it can refuse it (the unknown field comes
last), the costliest kind of invalid input per byte.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def payload_for(key: str, size: int, stamp_s: float) -> bytes:
    """A ``size``-byte JSON payload for ``key`` that decodes to nothing valid."""
    parts = key.split("/")
    kind, ident = parts[-1], parts[-2]
    if kind == "gps":
        obj = {"v": 1, "type": "gps", "id": ident, "lat_deg": 52.0, "lon_deg": 4.36,
               "alt_m": 0.0, "accuracy_m": 3.0, "seq": 1, "stamp_s": stamp_s}
    else:
        n = 41
        obj = {"v": 1, "type": "plan", "uav_id": int(ident) if ident.isdigit() else 9,
               "times_s": [stamp_s + 0.5 * i for i in range(n)],
               "positions_m": [[10.0 * i, 0.0, 100.0] for i in range(n)],
               "commands_rad_s": [0.0] * (n - 1), "cost": 1.0, "metric": "mgmc", "beta": 1,
               "seq": 1, "stamp_s": stamp_s}
    head = json.dumps(obj, separators=(",", ":"))[:-1] + ',"pad":['
    number = "0.123456789,"
    count = max(1, (size - len(head) - 2) // len(number))
    body = head + number * count
    body = body[:-1] + "]}"
    return body.encode()


def main(argv: list[str] | None = None) -> int:
    import zenoh

    p = argparse.ArgumentParser(prog="flood", allow_abbrev=False)
    p.add_argument("--connect", required=True)
    p.add_argument("--key", action="append", required=True)
    p.add_argument("--rate", type=float, required=True, help="samples per second, all keys")
    p.add_argument("--size", type=int, default=64_000)
    p.add_argument("--duration", type=float, required=True)
    args = p.parse_args(argv)
    from protocol.links.zenoh_config import zenoh_config

    with zenoh.open(zenoh_config(connect=[args.connect], mode="client")) as session:
        pubs = [session.declare_publisher(k) for k in args.key]
        payloads = [zenoh.ZBytes(payload_for(k, args.size, time.time())) for k in args.key]
        n_keys = len(pubs)
        period = 1.0 / args.rate
        sent = 0
        t0 = time.monotonic()
        end = t0 + args.duration
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = t0 + sent * period
            if due > now:
                time.sleep(min(due - now, 0.01))
                continue
            i = sent % n_keys
            pubs[i].put(payloads[i])
            sent += 1
        seconds = time.monotonic() - t0
        for pub in pubs:
            pub.undeclare()
    print(json.dumps({"sent": sent, "seconds": seconds, "rate_per_s": sent / seconds,
                      "bytes_per_s": sent * len(payloads[0].to_bytes()) / seconds}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
