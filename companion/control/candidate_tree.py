"""The candidate tree of one UAV's command grid over the horizon, built in one compiled call.

Theory of operation. x_k depends only on u_0..u_{k-1}, and each command holds or moves
by one grid step (Eq. 29), so the reachable states form a tree (`companion.control.nmpc_cost`):
the root is the UAV now, holding u_{-1}; depth d + 1 holds, for every node of depth d in
order and every move a = -1, 0, +1 in order, the child of level u + a where
|u + a| <= max_level (Eq. 28). A child's state is its parent's advanced by Eq. 18,
holding the child's command for the step (`companion.control.fixed_wing`'s integration, the
compiled kernel `advance` and `advance_path` run).

With airspace constraints (`companion.control.safety`), every edge's ground positions after
each model sub-step are checked by the kernel `Constraints.check_edges` runs, and the
path from the root accumulates the smallest area margin, the integrated area violation
and the smallest separation slack.

`build_tree` does all N depths in one call of `_tree_kernel`, which calls those same
compiled kernels on the same inputs in the same order, so the states and the checks
are bit for bit those of a depth-by-depth build with `advance_path` and
`Constraints.check_edges` (tests/companion/test_candidate_tree.py builds it that way);
what it saves is the numpy calls around them, five rounds per plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.control.fixed_wing import _advance_kernel, substep_counts
from companion.control.safety import Constraints, _edge_kernel
from protocol.params import FleetParams

__all__ = ["CandidateTree", "build_tree", "tree_bound"]


@dataclass(frozen=True, eq=False)
class CandidateTree:
    """Per depth d = 0..N: ``level[d]`` (n_d,) the command that led to each node (the
    root: u_{-1}), ``parent[d]`` its parent's index at depth d - 1 (the root: -1),
    ``state[d]`` (n_d, 4). With constraints, along the path from the root:
    ``area_m[d]`` the smallest area margin, ``violation_m_s[d]`` the integrated area
    violation, ``slack_m[d]`` the smallest separation slack; without, the root's alone."""

    level: list[np.ndarray]
    parent: list[np.ndarray]
    state: list[np.ndarray]
    area_m: list[np.ndarray]
    violation_m_s: list[np.ndarray]
    slack_m: list[np.ndarray]


def tree_bound(max_level: int, n_steps: int) -> int:
    """The most nodes the tree can have: 3^d at depth d, fewer on a narrow grid."""
    widest = min(2 * max_level + 1, 3)
    return sum(widest**d for d in range(n_steps + 1))


@njit(cache=True, nogil=True)
def _np_minimum(a, b):
    """np.minimum of two floats (NaN wins, as numpy's)."""
    return a if (a < b or a != a) else b


@njit(cache=True, nogil=True)
def _tree_kernel(own_state, previous_level, max_level, step_rad_s, steps_s, n_sub, h_s,
                 speed_m_s, tau_s, wind_x, wind_y, check, has_keep, keep_x, keep_y, keep_lines,
                 zone_x, zone_y, zone_start, zone_box, margin_m, peer_xy, peer_active, sub_start,
                 required_m, first, level, parent, state, area, violation, slack):
    """Fill the node arrays (nodes sorted by depth; first[d] is depth d's first node)."""
    level[0] = previous_level
    parent[0] = -1
    for c in range(4):
        state[0, c] = own_state[c]
    area[0] = np.inf
    violation[0] = 0.0
    slack[0] = np.inf
    first[0] = 0
    first[1] = 1
    for d in range(steps_s.shape[0]):
        lo, hi = first[d], first[d + 1]
        k = hi
        for p in range(lo, hi):  # children: parents in order, moves -1, 0, +1 (Eq. 28)
            for a in range(-1, 2):
                nxt = level[p] + a
                if abs(nxt) <= max_level:
                    level[k] = nxt
                    parent[k] = p - lo
                    k += 1
        first[d + 2] = k
        n_child = k - hi
        start = np.empty((n_child, 4))
        u = np.empty(n_child)
        for i in range(n_child):
            for c in range(4):
                start[i, c] = state[lo + parent[hi + i], c]
            u[i] = level[hi + i] * step_rad_s
        out = np.empty((n_child, 4))
        path = np.empty((n_child if check else 0, n_sub[d] if check else 0, 2))
        _advance_kernel(start, u, steps_s[d], n_sub[d], speed_m_s, tau_s, wind_x, wind_y,
                        out, path)
        for i in range(n_child):
            for c in range(4):
                state[hi + i, c] = out[i, c]
        if not check:
            continue
        e_area = np.empty(n_child)
        e_viol = np.empty(n_child)
        e_slack = np.empty(n_child)
        floor = np.empty(n_child)
        for i in range(n_child):
            floor[i] = area[lo + parent[hi + i]]
        s0, s1 = sub_start[d], sub_start[d + 1]
        _edge_kernel(path, h_s[d], has_keep, keep_x, keep_y, keep_lines, zone_x, zone_y,
                     zone_start, zone_box, margin_m, peer_xy[s0:s1], peer_active[s0:s1], required_m,
                     floor, e_area, e_viol, e_slack)
        for i in range(n_child):
            q = lo + parent[hi + i]
            area[hi + i] = _np_minimum(area[q], e_area[i])
            violation[hi + i] = violation[q] + e_viol[i]
            slack[hi + i] = _np_minimum(slack[q], e_slack[i])


_NO_XY = np.zeros((0, 0, 2))
_NO_ACTIVE = np.zeros((0, 0), dtype=np.bool_)


def build_tree(own_state: np.ndarray, previous_level: int, *, max_level: int,
               step_rad_s: float, steps_s: np.ndarray, times_s: np.ndarray,
               fleet: FleetParams, wind_enu_m_s: tuple[float, float],
               constraints: Constraints | None) -> CandidateTree:
    """The tree from ``own_state`` (4,) holding level ``previous_level``, over the horizon
    steps ``steps_s`` (N,) starting at the horizon times ``times_s`` (N + 1,) (module
    docstring). The inputs are taken as validated (`PlanningProblem` checks them)."""
    steps = np.ascontiguousarray(steps_s, dtype=np.float64)
    n = len(steps)
    n_sub = substep_counts(steps, fleet.substep_s)
    h = np.array([float(steps[d]) / int(n_sub[d]) for d in range(n)])
    check = constraints is not None
    sub_start = np.concatenate([[0], np.cumsum(n_sub)]).astype(np.int64)
    if check:
        c = constraints
        # Every depth's sub-step times, start + h (1..n), as `Constraints.check_edges`
        # takes them; one interpolation of each peer's track for all of them.
        times = np.concatenate([float(times_s[d]) + h[d] * np.arange(1, int(n_sub[d]) + 1)
                                for d in range(n)])
        peer_xy, peer_active = c.peer_positions_m(times)
        keep = (*c.area_arrays(), peer_xy, peer_active)
        required = c.required_m
    else:
        empty = np.zeros(0)
        keep = (False, empty, empty, np.zeros((0, 3)), empty, empty,
                np.zeros(1, dtype=np.int64), np.zeros((0, 4)), 0.0, _NO_XY, _NO_ACTIVE)
        required = empty
    total = tree_bound(max_level, n)
    first = np.empty(n + 2, dtype=np.int64)
    level = np.empty(total, dtype=np.int64)
    parent = np.empty(total, dtype=np.int64)
    state = np.empty((total, 4))
    area, violation, slack = np.empty(total), np.empty(total), np.empty(total)
    _tree_kernel(np.ascontiguousarray(own_state, dtype=np.float64), int(previous_level),
                 int(max_level), float(step_rad_s), steps, n_sub, h, fleet.speed_m_s,
                 fleet.tau_s, float(wind_enu_m_s[0]), float(wind_enu_m_s[1]), check, *keep,
                 sub_start, required, first, level, parent, state, area, violation, slack)
    cuts = [(int(first[d]), int(first[d + 1])) for d in range(n + 1)]

    def split(arr):
        return [arr[a:b] for a, b in cuts]

    if check:
        extra = split(area), split(violation), split(slack)
    else:
        extra = [area[:1]], [violation[:1]], [slack[:1]]
    return CandidateTree(split(level), split(parent), split(state), *extra)


def reference_tree(own_state: np.ndarray, previous_level: int, *, max_level: int,
                   step_rad_s: float, steps_s: np.ndarray, times_s: np.ndarray,
                   fleet: FleetParams, wind_enu_m_s: tuple[float, float],
                   constraints: Constraints | None) -> CandidateTree:
    """`build_tree` depth by depth with the public `advance`, `advance_path` and
    `Constraints.check_edges`: its oracle."""
    from companion.control.command_grid import MOVES
    from companion.control.fixed_wing import advance, advance_path

    levels = [np.array([previous_level], dtype=np.int64)]
    parents = [np.array([-1], dtype=np.int64)]
    states = [np.asarray(own_state, dtype=np.float64)[None, :].copy()]
    area, viol, slack = [np.array([np.inf])], [np.zeros(1)], [np.array([np.inf])]
    for d in range(len(steps_s)):
        nxt = levels[d][:, None] + MOVES[None, :]
        keep = np.abs(nxt) <= max_level
        parent = np.nonzero(keep)[0]
        child = nxt[keep]
        parents.append(parent)
        levels.append(child)
        start, u, dt = states[d][parent], child * step_rad_s, float(steps_s[d])
        if constraints is None:
            states.append(advance(start, u, dt, fleet, wind_enu_m_s))
            continue
        end, path = advance_path(start, u, dt, fleet, wind_enu_m_s)
        states.append(end)
        chk = constraints.check_edges(path, float(times_s[d]), dt)
        area.append(np.minimum(area[d][parent], chk.area_min_m))
        viol.append(viol[d][parent] + chk.area_violation_m_s)
        slack.append(np.minimum(slack[d][parent], chk.separation_slack_m))
    return CandidateTree(levels, parents, states, area, viol, slack)
