"""relay-companion: the per-UAV daemon around the pure planner.

    config          CompanionConfig (TOML + CLI)
    bus             the Bus (protocol.links.bus), importable from here
    autopilot_link  the MAVLink link to the autopilot: checked input, pinned peer, signing
    core            CompanionCore: the pure decisions (values in, values out)
    service         CompanionService: startup / main_loop / shutdown, the control clock
    cli             the relay-companion entry point
"""

from companion.daemon.config import CompanionConfig, ConfigError, build_config, load_toml
from companion.daemon.core import CompanionCore, Counters, LinkState
from protocol.links.bus import Bus, BusError, InMemoryBus, InMemoryNetwork, ZenohBus

__all__ = [
    "Bus",
    "BusError",
    "InMemoryBus",
    "InMemoryNetwork",
    "ZenohBus",
    "CompanionConfig",
    "ConfigError",
    "build_config",
    "load_toml",
    "CompanionCore",
    "Counters",
    "LinkState",
]
