"""The relay planner that runs on each UAV.

Its core (geometry, link model, metrics, tracking, planning) is pure: values in,
values out. `companion.daemon` is the thin I/O shell around it.
"""

from pathlib import Path

from protocol.numba_cache import ensure_cache_dir

# Before any kernel is defined: a read-only install still finds a cache for them.
ensure_cache_dir(Path(__file__).resolve().parent)
