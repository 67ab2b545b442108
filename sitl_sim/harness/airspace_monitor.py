"""Safety scored from the TRUE positions: separation, keep-in, no-fly zones, altitude band.

Theory of operation. The planner's constraints hold on its predictions; what counts is
where the aircraft really flew. The monitor takes the true UAV positions at the
telemetry rate (`observe`, every sample, not only every control period) and keeps, per
pair of UAVs, the smallest horizontal distance seen while the two were within
``vertical_m`` of each other (the only case in which horizontal separation is owed,
`protocol.airspace.Separation`), and the number of samples and the time in a loss of
separation; per UAV, the samples and time outside the keep-in polygon, inside a no-fly
zone, or outside the altitude band. `summary` is what `summary.json` holds under
``"airspace"``; ``closest`` (where and when the closest approach was) feeds the map.

Time per sample is the gap to the next sample (the last one gets the median gap), so
"time outside" does not depend on the sampling rate.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from protocol.airspace import Airspace, inside_point

__all__ = ["AirspaceMonitor", "ClosestApproach"]


@dataclass
class ClosestApproach:
    """The smallest same-layer horizontal distance of one pair, where and when."""

    pair: tuple[int, int]
    distance_m: float = math.inf
    t_s: float | None = None
    pos_a_m: tuple[float, float, float] | None = None
    pos_b_m: tuple[float, float, float] | None = None


@dataclass
class _Area:
    samples: int = 0
    time_s: float = 0.0


@dataclass
class AirspaceMonitor:
    """Scores one mission's true positions against ``airspace`` (module docstring)."""

    airspace: Airspace
    uav_ids: tuple[int, ...]
    samples: int = 0
    _last: tuple[float, tuple[int, ...], np.ndarray] | None = None
    _gaps: list[float] = field(default_factory=list)
    closest: dict[tuple[int, int], ClosestApproach] = field(default_factory=dict)
    _loss: dict[tuple[int, int], _Area] = field(default_factory=dict)
    _outside: dict[int, _Area] = field(default_factory=dict)
    _no_fly: dict[int, _Area] = field(default_factory=dict)
    _band: dict[int, _Area] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pairs = list(itertools.combinations(self.uav_ids, 2))
        self.closest = {p: ClosestApproach(p) for p in pairs}
        self._loss = {p: _Area() for p in pairs}
        self._outside = {u: _Area() for u in self.uav_ids}
        self._no_fly = {u: _Area() for u in self.uav_ids}
        self._band = {u: _Area() for u in self.uav_ids}

    def observe(self, t_s: float, uav_pos_m: np.ndarray,
                uav_ids: tuple[int, ...] | None = None) -> None:
        """True positions (n, 3) of the UAVs ``uav_ids`` (default: all, in order) at
        mission time ``t_s``; a UAV lost from the mission is simply left out."""
        ids = self.uav_ids if uav_ids is None else tuple(uav_ids)
        pos = np.asarray(uav_pos_m, dtype=np.float64).reshape(len(ids), 3)
        if self._last is not None:
            gap = t_s - self._last[0]
            if gap > 0:
                self._gaps.append(gap)
                self._score(*self._last, gap)
        self._last = (float(t_s), ids, pos.copy())

    def finish(self) -> None:
        """Score the last sample (with the median gap); call once, at the end."""
        if self._last is not None:
            gap = float(np.median(self._gaps)) if self._gaps else 0.0
            self._score(*self._last, gap)
            self._last = None

    def _score(self, t_s: float, ids: tuple[int, ...], pos: np.ndarray, dt_s: float) -> None:
        a = self.airspace
        self.samples += 1
        sep = a.separation
        for i, j in itertools.combinations(range(len(ids)), 2):
            pair = (ids[i], ids[j])
            if abs(pos[i, 2] - pos[j, 2]) >= sep.vertical_m:
                continue
            d = math.hypot(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1])
            c = self.closest[pair]
            if d < c.distance_m:
                c.distance_m, c.t_s = d, t_s
                c.pos_a_m, c.pos_b_m = tuple(pos[i]), tuple(pos[j])
            if d < sep.horizontal_m:
                self._loss[pair].samples += 1
                self._loss[pair].time_s += dt_s
        band_m = a.altitude_band_m
        for k, uid in enumerate(ids):
            # A handful of UAVs: the scalar test (`inside_point`, `inside`'s arithmetic)
            # costs less than numpy's per-call overhead.
            x, y, z = float(pos[k, 0]), float(pos[k, 1]), float(pos[k, 2])
            out = a.keep_in_m is not None and not inside_point(a.keep_in_m, x, y)
            nofly = any(inside_point(ring, x, y) for ring in a.no_fly_m)
            band = band_m is not None and (z < band_m[0] or z > band_m[1])
            for flag, table in ((out, self._outside), (nofly, self._no_fly),
                                (band, self._band)):
                if flag:
                    table[uid].samples += 1
                    table[uid].time_s += dt_s

    @property
    def separation_losses(self) -> int:
        return sum(v.samples for v in self._loss.values())

    @property
    def area_violations(self) -> int:
        return sum(v.samples for t in (self._outside, self._no_fly, self._band)
                   for v in t.values())

    def min_separation_m(self) -> float:
        return min((c.distance_m for c in self.closest.values()), default=math.inf)

    def summary(self) -> dict:
        """The ``"airspace"`` object of summary.json (None where nothing was measured)."""
        def finite(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        sep = self.airspace.separation
        return {
            "samples": self.samples,
            "separation_m": {"horizontal_m": sep.horizontal_m, "vertical_m": sep.vertical_m},
            "min_separation_m": finite(self.min_separation_m()),
            "separation_losses": self.separation_losses,
            "pairs": [{"uavs": list(p), "min_horizontal_m": finite(c.distance_m),
                       "at_s": c.t_s, "loss_samples": self._loss[p].samples,
                       "loss_time_s": self._loss[p].time_s}
                      for p, c in self.closest.items()],
            "outside_keep_in_samples": sum(v.samples for v in self._outside.values()),
            "outside_keep_in_s": sum(v.time_s for v in self._outside.values()),
            "inside_no_fly_samples": sum(v.samples for v in self._no_fly.values()),
            "inside_no_fly_s": sum(v.time_s for v in self._no_fly.values()),
            "outside_band_samples": sum(v.samples for v in self._band.values()),
            "outside_band_s": sum(v.time_s for v in self._band.values()),
            "per_uav": {str(u): {"outside_keep_in_s": self._outside[u].time_s,
                                 "inside_no_fly_s": self._no_fly[u].time_s,
                                 "outside_band_s": self._band[u].time_s}
                        for u in self.uav_ids},
        }
