"""The links: the one part of `protocol` that does I/O.

Everything else in `protocol` is pure (values in, values out, no sockets, threads or
clocks). This package holds the thin I/O that both sides of the wire share, so that the
companion daemon and the stand-ins open their links the same way without importing each
other (`companion -> protocol <- sitl_sim`):

    bus           the publish / subscribe `Bus`: `ZenohBus` over a Zenoh session,
                  `InMemoryBus` for fast tests (the companion, relay-ground's sink, the
                  bridges and the harness's truth follower all ride on it)
    zenoh_config  the one Zenoh configuration builder (file, mode, endpoints, scouting,
                  lease) and the JSON5 text the harness gives its children
    mavlink       MAVLink link URLs (parsed and checked before anything is opened),
                  pymavlink's mavutil set to MAVLink 2, the budgeted receive loop
    signing       the signed sender: key file, timestamp clock and its persistence
    logs          log lines no input can flood (`LogLimiter`, `DropWarner`)
    cli           the console scripts' shell: the one-line parser (no abbreviations,
                  exit 2), the shared options (scenario and UAV id, fleet, Zenoh, signing
                  key, verbosity), the log format, the exit-2 error line, the stop signals

It imports only `protocol` and third-party libraries. Zenoh and pymavlink's mavutil are
imported where they are used, so importing a module here opens nothing.
"""
