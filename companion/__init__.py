"""The relay planner that runs on each UAV.

Its core (geometry, link model, metrics, tracking, planning) is pure: values in,
values out. `companion.daemon` is the thin I/O shell around it.
"""
