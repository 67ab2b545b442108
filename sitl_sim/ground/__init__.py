"""Ground traffic, standing in for GPS-equipped vehicles in the city.

- `roads`: the road graph, centre-lines of the free space between building footprints;
- `traffic`: pure, seeded vehicle motion on it and the GPS fixes of that motion;
- `publisher`: what is published when (keys, payloads, sequence numbers, stamps);
- `cli`: ``relay-ground``, the Zenoh shell around them.

Like the autopilot stand-in, this package never imports `companion`.
"""
