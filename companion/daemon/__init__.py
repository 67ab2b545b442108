"""relay-companion: the per-UAV daemon, the I/O shell around the pure core.

    config          DaemonConfig (TOML + CLI), holding the core's CorePolicy
    autopilot_link  the MAVLink link to the autopilot: checked input, pinned peer, signing
    inbox           bounded per-key input queues, shed before any decoding
    service         CompanionService: startup / main_loop / shutdown, the control clock,
                    the worker thread that runs the `companion.core.ControlCycle`'s plans
    fault           test-only fault injection (a hung planner)
    cli             the relay-companion entry point

The decisions live in `companion.core`; the Zenoh Bus in `protocol.links.bus`.
"""

from companion.daemon.config import ConfigError, DaemonConfig, build_config, load_toml

__all__ = ["DaemonConfig", "ConfigError", "build_config", "load_toml"]
