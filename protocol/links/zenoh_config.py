"""The one Zenoh configuration builder: a JSON5 file, then the settings given on top.

`zenoh_config` gives the ``zenoh.Config`` every process of the project opens its session
with (the companion, relay-ground and the bridges, the harness's routers and its own
client, `relay-sim router`):

1. a JSON5 file if one is named (``zenoh.Config.from_file``; a missing or malformed file
   is an error naming the flag), else Zenoh's defaults;
2. then, each only when given: the ``mode`` (router, peer, client), the ``connect`` and
   ``listen`` endpoints, and the transport ``lease_s`` (how long a router waits, without
   hearing from a client whose connection is still open, before it declares it dead and
   withdraws its liveliness tokens; with ``_KEEP_ALIVE`` keep-alive messages per lease,
   Zenoh's own ratio);
3. multicast scouting: ``scouting="auto"`` turns it off when explicit endpoints are
   given (do not also join whatever answers on multicast) and otherwise leaves the
   file's (or Zenoh's) choice; ``"off"`` always turns it off; ``"file"`` never touches it.

`config_json5` writes the same settings (without a file) as JSON5 text, for the
``--zenoh-config`` of a child process. Errors are `BusError` naming the flag Zenoh
rejected: ``flag_prefix`` + ``config`` / ``mode`` / ``connect`` / ``listen``
(``--zenoh-`` by default; ``relay-sim router`` names its flags ``--config``, ...).

`check_endpoint` checks the shape of a Zenoh locator ``proto/host:port`` before Zenoh sees it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from protocol.links.bus import BusError

__all__ = ["MODES", "SCOUTING", "zenoh_config", "config_json5", "check_endpoint"]

MODES = ("router", "peer", "client")
SCOUTING = ("auto", "off", "file")
_KEEP_ALIVE = 4  # keep-alive messages per lease (Zenoh's default ratio)
_PROTOCOLS = ("tcp", "udp", "tls", "quic")


def check_endpoint(endpoint: str, what: str = "--zenoh-router") -> str:
    """A Zenoh locator ``proto/host:port`` (tcp, udp, tls, quic), or `BusError` naming ``what``."""
    proto, sep, rest = str(endpoint).partition("/")
    host, sep2, port = rest.rpartition(":")
    if (not sep or not sep2 or not host or proto not in _PROTOCOLS
            or not port.isdigit() or not 0 < int(port) < 65536):
        raise BusError(what, f"expected a Zenoh locator such as tcp/127.0.0.1:7447, "
                             f"got {endpoint!r}")
    return endpoint


def _settings(mode: str | None, connect: Sequence[str], listen: Sequence[str],
              lease_s: float | None, scouting: str, prefix: str
              ) -> list[tuple[str, str, object]]:
    """(flag, configuration key, value) of every setting given, in the order applied."""
    if scouting not in SCOUTING:
        raise BusError("scouting", f"must be one of {', '.join(SCOUTING)}, got {scouting!r}")
    out: list[tuple[str, str, object]] = []
    if mode is not None:
        if mode not in MODES:
            raise BusError(f"{prefix}mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
        out.append((f"{prefix}mode", "mode", mode))
    if connect:
        out.append((f"{prefix}connect", "connect/endpoints", [str(ep) for ep in connect]))
    if listen:
        out.append((f"{prefix}listen", "listen/endpoints", [str(ep) for ep in listen]))
    if lease_s is not None:
        if isinstance(lease_s, bool) or not (math.isfinite(lease_s) and lease_s > 0):
            raise BusError("lease_s", f"must be a finite number > 0, got {lease_s!r}")
        out.append(("lease_s", "transport/link/tx/lease", int(round(lease_s * 1000))))
        out.append(("lease_s", "transport/link/tx/keep_alive", _KEEP_ALIVE))
    if scouting == "off" or (scouting == "auto" and (connect or listen)):
        out.append((f"{prefix}config", "scouting/multicast/enabled", False))
    return out


def zenoh_config(
    config_file: Path | str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    *,
    mode: str | None = None,
    lease_s: float | None = None,
    scouting: str = "auto",
    flag_prefix: str = "--zenoh-",
):
    """A ``zenoh.Config``: the JSON5 file (if any), then the settings given (module
    docstring). Raises `BusError` naming the flag that was wrong."""
    import zenoh

    settings = _settings(mode, connect, listen, lease_s, scouting, flag_prefix)
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise BusError(f"{flag_prefix}config", f"file not found: {path}")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for a malformed file
            raise BusError(f"{flag_prefix}config", f"cannot load {path}: {exc}") from None
    else:
        conf = zenoh.Config()
    for flag, key, value in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise BusError(flag, f"rejected by Zenoh: {exc}") from None
    return conf


def config_json5(
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    *,
    mode: str | None = None,
    lease_s: float | None = None,
    scouting: str = "auto",
) -> str:
    """The settings of `zenoh_config` (no file) as JSON5 text, for ``--zenoh-config``."""
    tree: dict = {}
    for _, key, value in _settings(mode, connect, listen, lease_s, scouting, "--zenoh-"):
        *parents, leaf = key.split("/")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return json.dumps(tree, indent=2) + "\n"
