"""Setting or reading one autopilot parameter, when the autopilot may not have it. Pure.

ArduPilot and PX4 answer a PARAM_SET or PARAM_REQUEST_READ of a name they do not know
with nothing at all (ArduPilot's GCS_Param.cpp returns when AP_Param::find fails). So a
request re-sent ``tries`` times, ``retry_s`` apart, without a PARAM_VALUE of that name
means the parameter is absent: a release of ArduPlane without GUIDED_TIMEOUT, say. The
caller then uses the value that release hard-codes.
"""

from __future__ import annotations

import math
from enum import StrEnum

from protocol.mavlink_commands import mavlink2

__all__ = ["QueryState", "ParamQuery"]

M = mavlink2


class QueryState(StrEnum):
    IDLE = "idle"
    PENDING = "pending"
    ANSWERED = "answered"
    ABSENT = "absent"


class ParamQuery:
    """One PARAM_SET (``value`` given) or PARAM_REQUEST_READ (``value`` None)."""

    def __init__(self, name: str, value: float | None = None, *, target_system: int,
                 target_component: int = 1, retry_s: float = 1.0, tries: int = 3) -> None:
        if not (isinstance(name, str) and 0 < len(name) <= 16):
            raise ValueError(f"name: 1..16 characters, got {name!r}")
        self.name, self.set_value = name, value
        self.target = (int(target_system), int(target_component))
        self.retry_s, self.tries = float(retry_s), int(tries)
        self.state = QueryState.IDLE
        self.value: float | None = None
        self._sent_s = -math.inf
        self._sends = 0

    def _request(self):
        if self.set_value is None:
            return M.MAVLink_param_request_read_message(*self.target, self.name.encode(), -1)
        return M.MAVLink_param_set_message(*self.target, self.name.encode(),
                                           float(self.set_value), M.MAV_PARAM_TYPE_REAL32)

    def start(self, now_s: float) -> list:
        self.state, self.value, self._sends = QueryState.PENDING, None, 1
        self._sent_s = now_s
        return [self._request()]

    def on_message(self, msg) -> bool:
        """Take a PARAM_VALUE; True if it answered this query."""
        if self.state is not QueryState.PENDING or msg.get_type() != "PARAM_VALUE" or \
                (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return False
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        if name.rstrip("\x00") != self.name:
            return False
        self.state, self.value = QueryState.ANSWERED, float(msg.param_value)
        return True

    def poll(self, now_s: float) -> list:
        if self.state is not QueryState.PENDING or now_s - self._sent_s < self.retry_s:
            return []
        if self._sends >= self.tries:
            self.state = QueryState.ABSENT
            return []
        self._sends += 1
        self._sent_s = now_s
        return [self._request()]
