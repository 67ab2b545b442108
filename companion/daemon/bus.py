"""The companion's publish / subscribe transport: `protocol.links.bus`, shared with the
stand-ins (relay-ground, the bridges, the harness). Its names stay importable from here,
the configuration builder too (`protocol.links.zenoh_config`)."""

from protocol.links.bus import (
    LOG_INTERVAL_S,
    Bus,
    BusCounters,
    BusError,
    DataHandler,
    InMemoryBus,
    InMemoryNetwork,
    LivelinessHandler,
    Subscription,
    Token,
    ZenohBus,
)
from protocol.links.zenoh_config import zenoh_config
from protocol.messages import Oversized

__all__ = ["DataHandler", "LivelinessHandler", "Subscription", "Token", "Bus", "BusError",
           "BusCounters", "Oversized", "LOG_INTERVAL_S", "ZenohBus", "InMemoryNetwork",
           "InMemoryBus", "zenoh_config"]
