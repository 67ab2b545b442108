"""Ground vehicles: simulated traffic, and bridges from real ones.

- `roads`: the road graph, centre-lines of the free space between building footprints
  (`medial_axis` finds them, `road_graph` holds and routes on them, `road_params` its
  settings);
- `traffic`: pure, seeded vehicle motion on it and the GPS fixes of that motion;
- `publisher`: what is published when (keys, payloads, sequence numbers, stamps);
- `cli`: ``relay-ground``, the Zenoh shell around them;
- `gps_bridge`: receiver fixes -> GroundFix, for real vehicles; its sources `gpsd_client`
  (gpsd's JSON protocol), `nmea` and `nmea_port` (NMEA 0183 from devices, URLs, logs),
  `mavlink_bridge` (a MAVLink rover's position); `gps_bridge_cli` (``relay-gps-bridge``)
  and `mavlink_bridge_cli` (``relay-mavlink-bridge``).

Like the autopilot stand-in, this package never imports `companion`: it stands in for,
or speaks to, hardware that knows nothing of the planner.
"""
