"""The mission's ground truth, scored every control period, and the command statistics.

Theory of operation. Every control period T_s (0.5 s) the recorder takes the TRUE
positions of the ground vehicles and of the UAVs at that instant and evaluates two
networks with `companion.comms.network.evaluate_network`: all nodes (the relays' effect) and
the ground nodes alone (what the city gives without relays). For each it keeps

    J_GMC (Eq. 9), J_WCC (Eq. 11), beta (Eq. 14) and J_mGMC (Eq. 16)

with beta computed from that period's own network (the dynamic case of PAPER-NOTES:
recomputed at every step), and the number of weak links: tree edges heavier than W_d,
which is beta / 2 since beta counts both directed entries of each edge (Fig. 17's "number
of weak connections"). `MissionRecorder.record` is pure: positions in, a `PeriodRecord`
out; the real-time shell and the fast-time loop feed it the same way.

Commands. From the arrival times t_1 < ... < t_K of one UAV's turn commands,
`command_stats` gives the count K, the largest gap max(t_(k+1) - t_k) (after the first
command, so the start-up wait does not count) and the period jitter
|t_(k+1) - t_k - T_s|, summarised by its 99th percentile and maximum.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.comms.network import NetworkEval, Obstructing, evaluate_network
from protocol.params import RadioParams

__all__ = [
    "NetworkMetrics",
    "PeriodRecord",
    "MissionRecorder",
    "CommandStats",
    "command_stats",
    "weak_links",
    "series_means",
]

log = logging.getLogger(__name__)


def weak_links(net: NetworkEval) -> int:
    """Tree edges heavier than W_d: beta / 2 (Eq. 14 counts both directions)."""
    return int(np.count_nonzero(net.tree_weights > net.desired_weight))


@dataclass(frozen=True)
class NetworkMetrics:
    """Eqs. 9-16 of one network, beta from the network itself."""

    gmc: float
    wcc: float
    mgmc: float
    beta: int
    weak_links: int

    @classmethod
    def of(cls, net: NetworkEval) -> NetworkMetrics:
        return cls(net.gmc, net.wcc, net.mgmc, net.beta, weak_links(net))


@dataclass(frozen=True, eq=False)
class PeriodRecord:
    """The truth at one control period."""

    t_s: float  # mission time
    with_uavs: NetworkMetrics
    ground_only: NetworkMetrics
    uav_pos_m: np.ndarray  # (n_uav, 3), rows in the scenario's UAV order
    ground_pos_m: np.ndarray  # (n_ground, 3), rows in the scenario's ground order


def _positions(value: object, name: str, rows: int) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64)
    if p.shape != (rows, 3) or not np.isfinite(p).all():
        raise ValueError(f"{name}: expected ({rows}, 3) finite positions, got shape {p.shape}")
    return p


class MissionRecorder:
    """Scores the true network every period and keeps the series."""

    def __init__(self, n_uavs: int, n_ground: int, radio: RadioParams,
                 obstruction: Obstructing | None, desired_weight: float) -> None:
        if n_uavs < 0 or n_ground < 0:
            raise ValueError(f"n_uavs, n_ground: must be >= 0, got {n_uavs}, {n_ground}")
        if not (math.isfinite(desired_weight) and desired_weight >= 0):
            raise ValueError(f"desired_weight: must be finite and >= 0, got {desired_weight!r}")
        self.n_uavs = n_uavs
        self.n_ground = n_ground
        self.radio = radio
        self.obstruction = obstruction
        self.desired_weight = float(desired_weight)
        self._is_uav = np.arange(n_uavs + n_ground) < n_uavs
        self.records: list[PeriodRecord] = []
        self.last_network: NetworkEval | None = None  # all nodes, latest period

    def evaluate(self, uav_pos_m: np.ndarray, ground_pos_m: np.ndarray
                 ) -> tuple[NetworkEval, NetworkEval]:
        """(with UAVs, ground only) networks of one instant; nodes [UAVs..., ground...]."""
        uav = _positions(uav_pos_m, "uav_pos_m", self.n_uavs)
        ground = _positions(ground_pos_m, "ground_pos_m", self.n_ground)
        pos = np.concatenate([uav, ground])
        full = evaluate_network(pos, self._is_uav, self.radio, self.obstruction,
                                self.desired_weight)
        # The ground vehicles' links are the same segments in both networks.
        alone = evaluate_network(ground, self._is_uav[self.n_uavs:], self.radio,
                                 self.obstruction, self.desired_weight,
                                 inside_m=full.inside_m[self.n_uavs:, self.n_uavs:])
        return full, alone

    def record(self, t_s: float, uav_pos_m: np.ndarray, ground_pos_m: np.ndarray
               ) -> PeriodRecord:
        if not math.isfinite(t_s):
            raise ValueError(f"t_s: must be finite, got {t_s!r}")
        if self.records and t_s <= self.records[-1].t_s:
            raise ValueError(f"t_s: periods must be recorded in increasing time, got {t_s} "
                             f"after {self.records[-1].t_s}")
        full, alone = self.evaluate(uav_pos_m, ground_pos_m)
        rec = PeriodRecord(float(t_s), NetworkMetrics.of(full), NetworkMetrics.of(alone),
                           np.array(uav_pos_m, dtype=np.float64).reshape(self.n_uavs, 3),
                           np.array(ground_pos_m, dtype=np.float64).reshape(self.n_ground, 3))
        self.records.append(rec)
        self.last_network = full
        log.debug("t=%.2f s: mGMC %.4g with UAVs, %.4g ground only", t_s,
                  rec.with_uavs.mgmc, rec.ground_only.mgmc)
        return rec

    def means(self) -> dict[str, float]:
        """`series_means` of the periods so far."""
        return series_means(self.records)


def series_means(records: list[PeriodRecord]) -> dict[str, float]:
    """``mean_<metric>_with_uavs`` / ``mean_<metric>_ground_only`` (NaN when empty)."""
    out = {}
    for attr in ("mgmc", "weak_links", "gmc", "wcc", "beta"):
        for side in ("with_uavs", "ground_only"):
            vals = [getattr(getattr(r, side), attr) for r in records]
            out[f"mean_{attr}_{side}"] = float(np.mean(vals)) if vals else math.nan
    return out


@dataclass(frozen=True)
class CommandStats:
    """One UAV's turn commands as they arrived at its autopilot."""

    commands_sent: int
    first_s: float | None  # arrival time of the first command
    max_command_gap_s: float  # largest interval after the first command (0 if < 2)
    jitter_p99_s: float  # 99th percentile of |interval - T_s| (0 if < 2 commands)
    jitter_max_s: float
    mean_period_s: float  # mean interval (NaN if < 2 commands)

    def to_json(self) -> dict:
        return {
            "commands_sent": self.commands_sent,
            "first_command_s": self.first_s,
            "max_command_gap_s": self.max_command_gap_s,
            "jitter_p99_s": self.jitter_p99_s,
            "jitter_max_s": self.jitter_max_s,
            "mean_period_s": None if math.isnan(self.mean_period_s) else self.mean_period_s,
        }


def command_stats(arrivals_s, period_s: float) -> CommandStats:
    """Statistics of command arrival times (any order; sorted here) at period T_s."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s: must be a finite number > 0, got {period_s!r}")
    t = np.sort(np.asarray(arrivals_s, dtype=np.float64).ravel())
    if not np.isfinite(t).all():
        raise ValueError("arrivals_s: every arrival time must be finite")
    if len(t) < 2:
        return CommandStats(len(t), float(t[0]) if len(t) else None, 0.0, 0.0, 0.0, math.nan)
    gaps = np.diff(t)
    jitter = np.abs(gaps - period_s)
    return CommandStats(
        commands_sent=len(t),
        first_s=float(t[0]),
        max_command_gap_s=float(gaps.max()),
        jitter_p99_s=float(np.percentile(jitter, 99)),
        jitter_max_s=float(jitter.max()),
        mean_period_s=float(gaps.mean()),
    )
