"""The companion's side of the autopilot protocol (pure): the per-profile setup, the
geofence upload, parameter queries and the PX4 offboard energy loop."""
