"""Zenoh key expressions, version 1, for a fleet name ``<fleet>`` (default ``default``).

    relay/v1/<fleet>/ground/<id>/gps        ground-vehicle GPS fixes     (GroundFix)
    relay/v1/<fleet>/truth/ground/<id>      ground truth, evaluation only (TruthSample)
    relay/v1/<fleet>/uav/<id>/plan          a UAV's planned trajectory   (Plan)
    relay/v1/<fleet>/uav/<id>/state         a UAV's flight state         (UavState)
    relay/v1/<fleet>/uav/<id>/diag          a companion's diagnostics    (CompanionReport)
    relay/v1/<fleet>/alive/uav/<id>         liveliness token of a UAV's companion

Scripts and external tools rely on these exact keys. The version segment changes only
with an incompatible payload change. Names (fleet, ids) are single chunks: non-empty,
without ``/`` or the key-expression wildcards and reserved characters ``* $ ? #``.
"""

from __future__ import annotations

from protocol.errors import MessageError

__all__ = [
    "PREFIX",
    "DEFAULT_FLEET",
    "check_name",
    "ground_gps",
    "ground_gps_all",
    "truth_ground",
    "truth_ground_all",
    "uav_plan",
    "uav_plan_all",
    "uav_state",
    "uav_state_all",
    "uav_diag",
    "uav_diag_all",
    "alive_uav",
    "alive_uav_all",
    "parse_key",
]

PREFIX = "relay/v1"
_ROOT, _VERSION = PREFIX.split("/")
DEFAULT_FLEET = "default"
_FORBIDDEN = set("/*$?# ")


def check_name(name: object, what: str = "name") -> str:
    """A valid single key chunk, or MessageError naming ``what``."""
    text = str(name)
    if not text or any(c in _FORBIDDEN for c in text) or len(text) > 64:
        raise MessageError(what, f"invalid key chunk {text!r}: non-empty, <= 64 chars, "
                                 "no '/', '*', '$', '?', '#' or spaces")
    return text


def _base(fleet: str) -> str:
    return f"{PREFIX}/{check_name(fleet, 'fleet')}"


def ground_gps(fleet: str, ground_id: str) -> str:
    return f"{_base(fleet)}/ground/{check_name(ground_id, 'ground id')}/gps"


def ground_gps_all(fleet: str) -> str:
    return f"{_base(fleet)}/ground/*/gps"


def truth_ground(fleet: str, ground_id: str) -> str:
    return f"{_base(fleet)}/truth/ground/{check_name(ground_id, 'ground id')}"


def truth_ground_all(fleet: str) -> str:
    return f"{_base(fleet)}/truth/ground/*"


def uav_plan(fleet: str, uav_id: int | str) -> str:
    return f"{_base(fleet)}/uav/{check_name(uav_id, 'uav id')}/plan"


def uav_plan_all(fleet: str) -> str:
    return f"{_base(fleet)}/uav/*/plan"


def uav_state(fleet: str, uav_id: int | str) -> str:
    return f"{_base(fleet)}/uav/{check_name(uav_id, 'uav id')}/state"


def uav_state_all(fleet: str) -> str:
    return f"{_base(fleet)}/uav/*/state"


def uav_diag(fleet: str, uav_id: int | str) -> str:
    return f"{_base(fleet)}/uav/{check_name(uav_id, 'uav id')}/diag"


def uav_diag_all(fleet: str) -> str:
    return f"{_base(fleet)}/uav/*/diag"


def alive_uav(fleet: str, uav_id: int | str) -> str:
    return f"{_base(fleet)}/alive/uav/{check_name(uav_id, 'uav id')}"


def alive_uav_all(fleet: str) -> str:
    return f"{_base(fleet)}/alive/uav/*"


def parse_key(key: str) -> tuple[str, str, str]:
    """``(fleet, kind, id)`` of a v1 key; kind is gps, truth, plan, state, diag or alive.

    Raises MessageError for anything that is not one of the keys above.
    """
    parts = str(key).split("/")
    if len(parts) < 5 or parts[0] != _ROOT or parts[1] != _VERSION:  # "relay/v1/..."
        raise MessageError("key", f"not a {PREFIX} key: {key!r}")
    if len(parts) == 6:  # relay/v1/<fleet>/a/b/c
        fleet, a, b, c = parts[2:]
        if a == "ground" and c == "gps":
            return fleet, "gps", b
        if a == "truth" and b == "ground":
            return fleet, "truth", c
        if a == "uav" and c in ("plan", "state", "diag"):
            return fleet, c, b
        if a == "alive" and b == "uav":
            return fleet, "alive", c
    raise MessageError("key", f"unknown {PREFIX} key: {key!r}")
