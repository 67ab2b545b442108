"""One vehicle driven along one route, compiled: the inner loop of `traffic.step_vehicle`.

Theory of operation (the motion model of `sitl_sim.ground.traffic`'s docstring). Each
substep of at most h = ``substep_s``:

    target  = min(cruise of the segment, min over vertices j ahead within braking reach
                  of sqrt(v_j^2 + 2 b max(s_j - s - v h, 0)))     (raised to the creep
              speed when a stop sets it)
    v'      = max(0, v + clip(target - v, -b h, a h))               bounded acceleration
    s'      = s + (v + v') h / 2                                     trapezoidal step

and a vehicle that would pass the next stop (or the route's end) in the substep arrives
there exactly, after the matching fraction of h; at a stop it waits its duration. The
loop runs until ``t_s`` is used up or the route's end is reached, where the caller draws
the next route (that takes the vehicle's random stream, which stays in Python).

Each substep is some twenty Python float operations, list look-ups and bisections, five
per GPS epoch and vehicle: compiled, a vehicle's epoch costs one call instead of about
30 us. The operations are Python's, one for one and in the same order (`_min` and `_max`
are Python's two-argument min and max: the first argument unless the second is strictly
smaller / larger; `_bisect_right` is bisect.bisect_right), on IEEE doubles without
fast-math, so the compiled loop and the interpreted one (``NUMBA_DISABLE_JIT=1``) give
the same bits; tests/sitl_sim/test_traffic.py checks that across many routes and stops.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numba import njit

from protocol.numba_cache import ensure_cache_dir

__all__ = ["EPS_M", "drive", "warm_up"]

EPS_M = 1e-6  # arc-length tolerance: "at" a vertex, a stop or the route's end


# Before any kernel is defined: a read-only install still finds a cache for them.
ensure_cache_dir(Path(__file__).resolve().parent)


def _compiled(fn):
    """``fn`` compiled, its machine code cached (`protocol.numba_cache`)."""
    return njit(cache=True, nogil=True)(fn)


@_compiled
def _min(a, b):
    return b if b < a else a


@_compiled
def _max(a, b):
    return b if b > a else a


@_compiled
def _bisect_right(a, x):
    """bisect.bisect_right(a, x) of a sorted array."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@_compiled
def _bisect_left(a, x):
    """bisect.bisect_left(a, x) of a sorted array."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@_compiled
def _speed_target(s_m, cruise_m_s, v_cap_sq, is_stop, s, v, substep_s, decel_m_s2, creep_m_s):
    """Target speed at arc length s when driving at v, and whether a stop limits it.

    The braking curves are evaluated one step ahead (at s + v h), so that the speed
    reached at the end of the step is already on them. ``v_cap_sq[j]`` is the squared
    speed vertex j must be reached at (0 at a stop, else its limit and the next
    segment's cruise speed).
    """
    n = len(s_m)
    i = _min(_max(_bisect_right(s_m, s) - 1, 0), n - 2)  # the segment s is on
    two_b = 2.0 * decel_m_s2
    lead = v * substep_s
    target = cruise_m_s[i]
    fastest = _max(target, v)
    horizon = s + fastest * fastest / two_b + 1.0
    j0 = _bisect_right(s_m, s + EPS_M)
    j1 = _bisect_right(s_m, horizon)
    by_stop = False
    for j in range(j0, _min(j1 + 1, n)):
        # v_j reached at vertex j: v^2 = v_j^2 + 2 b (s_j - s - lead)
        cap = math.sqrt(v_cap_sq[j] + two_b * _max(s_m[j] - s - lead, 0.0))
        if cap < target:
            target, by_stop = cap, is_stop[j]
    if by_stop:
        target = _max(target, creep_m_s)
    return target, by_stop


@_compiled
def _next_stop(s_m, stops, s):
    """Index of the first stop vertex strictly ahead of s, or -1."""
    k = _bisect_left(stops, _bisect_right(s_m, s + EPS_M))
    return stops[k] if k < len(stops) else -1


@_compiled
def drive(s_m, cruise_m_s, v_cap_sq, is_stop, stops, stop_s, s, v, stop_left_s, t_s,
          substep_s, accel_m_s2, decel_m_s2, creep_m_s):
    """(s, v, stop_left_s, t_s) after driving the route for up to ``t_s`` seconds; the
    t_s returned is what is left (> 1e-12 only at the route's end, with no stop left).

    The route: cumulative arc lengths ``s_m`` (M,), ``cruise_m_s`` (M - 1,) per segment,
    ``v_cap_sq`` and ``is_stop`` (M,) per vertex, ``stops`` (the stop vertices, sorted)
    and ``stop_s`` (M,) the stop durations.
    """
    length_m = s_m[-1]
    while t_s > 1e-12:
        if stop_left_s > 0.0:
            used = _min(stop_left_s, t_s)
            stop_left_s -= used
            t_s -= used
            v = 0.0
            continue
        if s >= length_m - EPS_M:
            break
        h = _min(t_s, substep_s)
        target, _ = _speed_target(s_m, cruise_m_s, v_cap_sq, is_stop, s, v, substep_s,
                                  decel_m_s2, creep_m_s)
        # Bounded acceleration towards the target: dv in [-b h, a h].
        v_new = _max(0.0, v + _min(_max(target - v, -decel_m_s2 * h), accel_m_s2 * h))
        ds = 0.5 * (v + v_new) * h  # trapezoidal position update
        j = _next_stop(s_m, stops, s)
        s_stop = s_m[j] if j >= 0 else math.inf
        s_end = _min(s_stop, length_m)
        if ds > 0 and s + ds >= s_end - EPS_M:
            # Arrive exactly at the stop (or the end) after the matching fraction of h.
            frac = _min(_max((s_end - s) / ds, 0.0), 1.0)
            t_s -= frac * h
            s = s_end
            if j >= 0 and s_stop <= length_m:
                v = 0.0
                stop_left_s = stop_s[j]
            else:
                v = v + frac * (v_new - v)
            continue
        s, v = s + ds, v_new
        t_s -= h
    return s, v, stop_left_s, t_s


def warm_up() -> None:
    """Compile or load `drive` now, for the argument types `traffic.Route.drive` passes:
    the first call of a process otherwise takes up to a second (numba's start-up), which
    would hold a real-time publisher's first epochs."""
    s_m = np.array([0.0, 10.0])
    drive(s_m, np.array([5.0]), np.zeros(2), np.zeros(2, dtype=bool),
          np.flatnonzero(np.zeros(2, dtype=bool)), np.full(2, np.nan), 0.0, 0.0, 0.0, 0.5,
          0.1, 2.0, 2.5, 0.3)
