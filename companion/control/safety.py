"""The NMPC's hard airspace constraints: keep-in, no-fly zones and separation (issue 11).

Theory of operation. Eq. 35's penalty A already removes the sequences that break the
command limits (Eqs. 28-29). The airspace adds three more hard constraints, checked at
EVERY model sub-step of the horizon (at most `FleetParams.substep_s` apart, the same
sub-steps the Eq. 18 integration takes, `companion.control.fixed_wing.advance_path`), on the
ground track, wind drift included:

1. keep-in: the position lies inside ``keep_in_m`` shrunk by the margin m;
2. no-fly: it lies outside every ``no_fly_m`` polygon grown by m;
3. separation: for every peer within ``vertical_m`` of our altitude, the horizontal
   distance to the peer's shared ground track, interpolated linearly at our sub-step's
   time, is at least its required separation.

With s(q) the signed distance to a polygon's boundary (positive inside,
`protocol.airspace.signed_distance_m`), a sub-step's area margin is

    a(q) = min( s_keep(q), min_z -s_z(q) ) - m,                  safe when a >= 0.

The margin m lets the aircraft always turn back from the edge of the shrunk area
without crossing the real boundary (`turn_back_margin_m`):

    m = v / omega_max                    the turn radius: a half turn reaches r outwards
      + v tau                            the roll-in lag (Eq. 18)
      + |w| pi / omega_max               the wind's drift during the half turn.

The command ramp (one grid step per period, Eq. 29) needs no term of its own: every
planned path already obeys it, and the margin only has to cover what lies beyond the
horizon's end, where the last command is held.

The required separation of a peer is the scenario's ``horizontal_m`` plus
``PlannerParams.separation_buffer_m`` (interpolation, model and telemetry errors, and
the peer's next plan being one period newer than the one we hold), plus
``PlannerParams.give_way_m`` when the peer has the right of way. Right of way: the UAV
with the LOWER id stands on; the higher id gives way. Both keep the hard constraint, but
the give-way UAV keeps a wider one, so that once it has moved aside the stand-on UAV
sees no conflict and holds its course: the two never dodge into each other's new plan,
and never dodge the same way forever.

Per tree edge the kernel returns the smallest area margin, the area violation
integrated over time (the sum of max(0, -a) h, in m s), and the smallest separation
slack (distance minus required separation, +inf without peers); `PlanningProblem`
accumulates them from the root to every leaf. A leaf is safe when its smallest margin
and its smallest slack are both >= 0. When no leaf is safe (a peer turns into us, or a
gust carried us over the margin), the least unsafe one is flown: the largest smallest
separation slack (capped at 0, so that any separated sequence ties), then the smallest
integrated area violation (so that a sequence that returns sooner wins), then J_d.

Plan consistency. A peer keeps its separation from the track we shared with our latest
plan, so that track must be the one we fly. A receding-horizon plan is free to change
completely from one period to the next: with the link cost nearly flat between two
turns, a UAV can alternate between a left and a right turn every period, so that the
track its peers plan around is 60 m off 5 s ahead and 200 m off 10 s ahead, and two
such UAVs can close on each other while each one's plan is separated from the other's
previous one. So, with peers, a leaf is *consistent* when its command stays within
``PlannerParams.replan_levels`` grid levels (one) of our latest shared plan's command
at every time both cover (`consistent_leaves`; beyond that plan's last point its last
command holds, as it does for the aircraft). It applies while some candidate comes
within ``PlannerParams.replan_range_m`` (300 m) of the separation it owes a peer;
farther, at a closing speed of 2 v, the two have 7 s or more of consistent plans
before they could meet, and the link cost is left free. Consistency ranks below safety and above
J_d: the planners choose among the safe consistent leaves; when none of those is
safe, among the safe ones; when none is safe at all, it decides only between leaves
that tie on separation slack and area violation. The latest plan's continuation
(its commands shifted by one period) is always consistent, and a plan can still turn
from one side to the other, one level per period.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from protocol.airspace import Airspace
from protocol.params import FleetParams, PlannerParams

__all__ = [
    "OwnPlan",
    "consistent_leaves",
    "PeerTrack",
    "EdgeChecks",
    "Constraints",
    "turn_back_margin_m",
    "required_separation_m",
]


def turn_back_margin_m(fleet: FleetParams,
                       wind_enu_m_s: Sequence[float] = (0.0, 0.0)) -> float:
    """The keep-in shrink and no-fly growth m (module docstring)."""
    v, omega = fleet.speed_m_s, fleet.max_turn_rate_rad_s
    wind = math.hypot(float(wind_enu_m_s[0]), float(wind_enu_m_s[1]))
    return v / omega + v * fleet.tau_s + wind * math.pi / omega


def required_separation_m(airspace: Airspace, planner: PlannerParams, own_id: int,
                          peer_id: int) -> float:
    """The horizontal separation this UAV keeps from ``peer_id`` (right of way by id)."""
    extra = planner.give_way_m if peer_id < own_id else 0.0
    return airspace.separation.horizontal_m + planner.separation_buffer_m + extra


@dataclass(frozen=True)
class PeerTrack:
    """A peer's ground track (strictly increasing UNIX ``times_s`` (T,), ENU
    ``positions_m`` (T, 3)) and the horizontal separation to keep from it."""

    times_s: np.ndarray
    positions_m: np.ndarray
    required_m: float


@dataclass(frozen=True)
class OwnPlan:
    """This UAV's latest shared plan: the horizon points ``times_s`` (N + 1,), UNIX, and
    the commands ``commands_rad_s`` (N,) held between them (the last one beyond)."""

    times_s: np.ndarray
    commands_rad_s: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64)
        u = np.asarray(self.commands_rad_s, dtype=np.float64)
        if t.ndim != 1 or u.ndim != 1 or len(t) != len(u) + 1 or len(u) < 1:
            raise ValueError(f"OwnPlan: expected (N + 1,) times and (N,) commands, got "
                             f"{t.shape} and {u.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u)) and np.all(np.diff(t) > 0)):
            raise ValueError("OwnPlan: times must be finite and increasing, commands finite")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "commands_rad_s", u)


def consistent_leaves(own: OwnPlan, times_s: np.ndarray, sequences: np.ndarray,
                      step_rad_s: float, levels: int) -> np.ndarray:
    """(L,) whether each leaf sequence (L, N) over the horizon points ``times_s`` (N + 1,)
    keeps within ``levels`` grid levels of ``own``'s command wherever both hold one
    (module docstring). Step k of a leaf, [t_k, t_{k+1}), meets every step of ``own``
    that overlaps it, the last one extended to infinity."""
    seq = np.asarray(sequences, dtype=np.int64)
    t = np.asarray(times_s, dtype=np.float64)
    old = np.rint(own.commands_rad_s / step_rad_s)
    starts = own.times_s[:-1]
    ends = np.append(own.times_s[1:-1], np.inf)
    ok = np.ones(len(seq), dtype=np.bool_)
    eps = 1e-6  # a shared boundary is no overlap
    for k in range(seq.shape[1]):
        meet = (starts < t[k + 1] - eps) & (ends > t[k] + eps)
        if not meet.any():
            continue
        ok &= (seq[:, k] >= old[meet].max() - levels) & (seq[:, k] <= old[meet].min() + levels)
    return ok


@dataclass(frozen=True)
class EdgeChecks:
    """Per edge (K,): smallest area margin (m), integrated violation (m s), smallest
    separation slack (m)."""

    area_min_m: np.ndarray
    area_violation_m_s: np.ndarray
    separation_slack_m: np.ndarray


@njit(cache=True, nogil=True)
def _signed_distance(px, py, xs, ys, lo, hi):
    """s(q) of the ring xs[lo:hi], ys[lo:hi]: + inside (even-odd), - outside."""
    best2 = np.inf
    inside = False
    n = hi - lo
    for i in range(n):
        ax, ay = xs[lo + i], ys[lo + i]
        j = lo + (i + 1) % n
        bx, by = xs[j], ys[j]
        if (ay > py) != (by > py):
            if px < ax + (py - ay) * (bx - ax) / (by - ay):
                inside = not inside
        ex, ey = bx - ax, by - ay
        den = ex * ex + ey * ey
        t = ((px - ax) * ex + (py - ay) * ey) / den if den > 0.0 else 0.0
        t = min(1.0, max(0.0, t))
        dx, dy = px - (ax + t * ex), py - (ay + t * ey)
        d2 = dx * dx + dy * dy
        if d2 < best2:
            best2 = d2
    best = math.sqrt(best2)
    return best if inside else -best


def convex_lines(ring: np.ndarray) -> np.ndarray | None:
    """(n, 3) rows (n_x, n_y, c) of a convex ring's edges, n the inward unit normal and
    c = n . a for the edge's first vertex a, so that n . q - c is q's distance to the
    edge's line, positive inwards; None when the ring is not convex (or is degenerate).

    Inside a convex polygon the nearest boundary point lies on the supporting line of
    its nearest edge, so the signed distance there is min_i (n_i . q - c_i): four
    multiply-adds for a rectangle, where `_signed_distance` divides twice per edge."""
    a = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    if len(a) >= 2 and np.array_equal(a[0], a[-1]):
        a = a[:-1]
    if len(a) < 3:
        return None
    e = np.roll(a, -1, axis=0) - a
    length = np.hypot(e[:, 0], e[:, 1])
    if np.any(length <= 0.0):
        return None
    turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    if not (np.all(turn >= 0.0) or np.all(turn <= 0.0)) or not np.any(turn != 0.0):
        return None
    # Counter-clockwise (left turns): the interior lies to the left of each edge.
    sign = 1.0 if turn.sum() > 0.0 else -1.0
    n = sign * np.column_stack([-e[:, 1], e[:, 0]]) / length[:, None]
    return np.ascontiguousarray(np.column_stack([n, (n * a).sum(axis=1)]))


@njit(cache=True, nogil=True)
def _keep_in_distance(px, py, keep_x, keep_y, keep_lines):
    """s(q) of the keep-in ring: the convex shortcut (`convex_lines`) where it applies
    (q inside a convex ring), `_signed_distance` everywhere else."""
    if keep_lines.shape[0] > 0:
        best = np.inf
        for i in range(keep_lines.shape[0]):
            v = keep_lines[i, 0] * px + keep_lines[i, 1] * py - keep_lines[i, 2]
            if v < best:
                best = v
        if best >= 0.0:
            return best
    return _signed_distance(px, py, keep_x, keep_y, 0, keep_x.shape[0])


# How far below a sub-step's Lipschitz bound its area margin may be computed: the
# rounding of `_signed_distance` at city coordinates is below 1e-9 m.
_SKIP_SLACK_M = 1e-6


@njit(cache=True, nogil=True)
def _edge_kernel(path, h_s, has_keep, keep_x, keep_y, keep_lines, zone_x, zone_y, zone_start,
                 zone_box, margin_m, peer_xy, peer_active, required_m, floor_m, area_min, violation,
                 slack):
    """Per edge k: the smallest area margin a(q) - m over its sub-steps, the integrated
    violation and the smallest separation slack (module docstring).

    ``floor_m[k]`` lets the smallest margin skip sub-steps that cannot matter: a(q) is
    1-Lipschitz (a minimum of signed distances), so a(q) >= a(q') - |q - q'| from the last
    sub-step q' where it was computed, and when that bound is above both floor_m[k] and 0
    the sub-step can neither add a violation nor bring the margin below floor_m[k]. The
    area margin returned is then min over the computed sub-steps, and
    min(floor_m[k], area_min[k]) is exactly what computing them all gives. +inf computes
    every sub-step (`Constraints.check_edges`); the candidate tree passes each parent's
    smallest margin along its path."""
    k_edges, n_sub = path.shape[0], path.shape[1]
    n_zones = zone_start.shape[0] - 1
    n_peers = required_m.shape[0]
    for k in range(k_edges):
        a_min = np.inf
        viol = 0.0
        s_min = np.inf
        skip_above = max(floor_m[k], 0.0) + _SKIP_SLACK_M
        a_last, qx, qy = -np.inf, 0.0, 0.0
        for j in range(n_sub):
            px, py = path[k, j, 0], path[k, j, 1]
            if a_last - math.sqrt((px - qx) ** 2 + (py - qy) ** 2) <= skip_above:
                a = np.inf
                if has_keep:
                    a = _keep_in_distance(px, py, keep_x, keep_y, keep_lines)
                for z in range(n_zones):
                    # The distance to a zone's bounding box bounds its distance from
                    # below: a zone farther than the smallest distance so far cannot be
                    # the minimum.
                    gx = max(zone_box[z, 0] - px, 0.0, px - zone_box[z, 2])
                    gy = max(zone_box[z, 1] - py, 0.0, py - zone_box[z, 3])
                    bd2 = gx * gx + gy * gy
                    if bd2 > 0.0 and (a <= 0.0 or bd2 >= a * a):
                        continue
                    d = -_signed_distance(px, py, zone_x, zone_y, zone_start[z],
                                          zone_start[z + 1])
                    if d < a:
                        a = d
                a -= margin_m
                if a < a_min:
                    a_min = a
                if a < 0.0:
                    viol -= a * h_s
                a_last, qx, qy = a, px, py
            for p in range(n_peers):
                if peer_active[j, p]:
                    dx = px - peer_xy[j, p, 0]
                    dy = py - peer_xy[j, p, 1]
                    s = math.sqrt(dx * dx + dy * dy) - required_m[p]
                    if s < s_min:
                        s_min = s
        area_min[k] = a_min
        violation[k] = viol
        slack[k] = s_min


def _build_airspace_arrays(airspace: Airspace) -> tuple:
    """The keep-in and no-fly arrays of `_edge_kernel` (`Constraints.area_arrays`, without
    the margin)."""
    keep = airspace.keep_in_m
    ring = np.asarray(keep if keep is not None else np.zeros((0, 2)), dtype=np.float64)
    keep_x = np.ascontiguousarray(ring[:, 0]) if len(ring) else np.zeros(0)
    keep_y = np.ascontiguousarray(ring[:, 1]) if len(ring) else np.zeros(0)
    lines = convex_lines(ring) if keep is not None else None
    zones = [np.asarray(z, dtype=np.float64) for z in airspace.no_fly_m]
    allz = np.concatenate(zones) if zones else np.zeros((0, 2))
    zone_start = np.concatenate([[0], np.cumsum([len(z) for z in zones])]).astype(np.int64)
    zone_box = np.array([[z[:, 0].min(), z[:, 1].min(), z[:, 0].max(), z[:, 1].max()]
                         for z in zones]).reshape(-1, 4)
    return (keep is not None, keep_x, keep_y, lines if lines is not None else np.zeros((0, 3)),
            np.ascontiguousarray(allz[:, 0]), np.ascontiguousarray(allz[:, 1]), zone_start,
            zone_box)


_cached_airspace_arrays = functools.lru_cache(maxsize=16)(_build_airspace_arrays)


def _airspace_arrays(airspace: Airspace) -> tuple:
    """`_build_airspace_arrays`, once per airspace: every plan of a mission builds its
    `Constraints` from the same one. The arrays are shared, and nothing writes them."""
    try:
        return _cached_airspace_arrays(airspace)
    except TypeError:  # an airspace built from lists is not hashable
        return _build_airspace_arrays(airspace)


class Constraints:
    """The airspace constraints of one planning problem (module docstring).

    ``altitude_m`` is this UAV's; a peer counts at a sub-step when it is within the
    scenario's ``vertical_m`` of it there.
    """

    def __init__(self, airspace: Airspace, *, margin_m: float, altitude_m: float,
                 peers: Sequence[PeerTrack] = (), own_plan: OwnPlan | None = None,
                 replan_levels: int = -1) -> None:
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise ValueError(f"margin_m: must be finite and >= 0, got {margin_m!r}")
        self.airspace = airspace
        self.margin_m = float(margin_m)
        self.altitude_m = float(altitude_m)
        self.peers = tuple(peers)
        # Consistency only matters to peers (module docstring).
        self.own_plan = own_plan if self.peers and replan_levels >= 0 else None
        self.replan_levels = int(replan_levels)
        (self._has_keep, self._keep_x, self._keep_y, self._keep_lines, self._zone_x,
         self._zone_y, self._zone_start, self._zone_box) = _airspace_arrays(airspace)
        self._required = np.array([p.required_m for p in self.peers], dtype=np.float64)

    @property
    def required_m(self) -> np.ndarray:
        """(P,) the horizontal separation each peer requires."""
        return self._required

    def area_arrays(self) -> tuple:
        """The keep-in and no-fly arguments of `_edge_kernel`, in its order: has_keep,
        keep_x, keep_y, keep_lines, zone_x, zone_y, zone_start, zone_box, margin_m."""
        return (self._has_keep, self._keep_x, self._keep_y, self._keep_lines, self._zone_x,
                self._zone_y, self._zone_start, self._zone_box, self.margin_m)

    def peer_positions_m(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, P, 2) peer positions at ``times_s`` (held beyond a track's ends) and (T, P)
        whether each is within ``vertical_m`` of this UAV's altitude there."""
        t = np.asarray(times_s, dtype=np.float64)
        xy = np.empty((len(t), len(self.peers), 2))
        active = np.empty((len(t), len(self.peers)), dtype=np.bool_)
        v = self.airspace.separation.vertical_m
        for p, tr in enumerate(self.peers):
            for a in range(2):
                xy[:, p, a] = np.interp(t, tr.times_s, tr.positions_m[:, a])
            z = np.interp(t, tr.times_s, tr.positions_m[:, 2])
            active[:, p] = np.abs(z - self.altitude_m) < v
        return xy, active

    def check_edges(self, path_m: np.ndarray, start_s: float, dt_s: float) -> EdgeChecks:
        """Checks of K edges from ``start_s`` lasting ``dt_s``: ``path_m`` (K, n, 2) holds
        the ground positions after each of the n sub-steps."""
        path = np.ascontiguousarray(path_m, dtype=np.float64)
        k, n = path.shape[0], path.shape[1]
        h = float(dt_s) / n
        xy, active = self.peer_positions_m(start_s + h * np.arange(1, n + 1))
        area, viol, slack = np.empty(k), np.empty(k), np.empty(k)
        _edge_kernel(path, h, *self.area_arrays(), xy, active, self._required,
                     np.full(k, np.inf), area, viol, slack)
        return EdgeChecks(area, viol, slack)
