"""JSON Schema (draft 2020-12) files of the v1 wire payloads, shipped with the package.

    common.schema.json        shared definitions (version, seq, stamp, ids, ENU positions)
    ground_fix.schema.json    GroundFix    "gps"
    truth_sample.schema.json  TruthSample  "truth"
    plan.schema.json          Plan         "plan"
    uav_state.schema.json     UavState     "state"
    companion_report.schema.json  CompanionReport  "diag"
    payload.schema.json       any one of the five

They state the same contract as the strict decoder `protocol.messages.decode`, for
implementers in other languages; docs/PROTOCOL.md explains the fields and the few rules
that JSON Schema cannot express (the JSON text itself, integer literals, and the two
``x-`` keywords of the plan). The files reference each other by their ``$id``, which is
a name, not an address to fetch. This module only reads them: no validator is needed
to use the package.
"""

from __future__ import annotations

import json
from importlib import resources

__all__ = ["SCHEMA_FILES", "PAYLOAD_SCHEMA", "load", "load_all"]

SCHEMA_FILES: dict[str, str] = {
    "gps": "ground_fix.schema.json",
    "truth": "truth_sample.schema.json",
    "plan": "plan.schema.json",
    "state": "uav_state.schema.json",
    "diag": "companion_report.schema.json",
}
PAYLOAD_SCHEMA = "payload.schema.json"
_COMMON = "common.schema.json"


def load(name: str) -> dict:
    """The schema file ``name`` (e.g. ``"plan.schema.json"``) as a dict."""
    return json.loads(resources.files(__name__).joinpath(name).read_text(encoding="utf-8"))


def load_all() -> dict[str, dict]:
    """Every schema file, keyed by its ``$id``."""
    names = (_COMMON, *SCHEMA_FILES.values(), PAYLOAD_SCHEMA)
    schemas = (load(n) for n in names)
    return {s["$id"]: s for s in schemas}
