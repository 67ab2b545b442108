"""How the road graph is extracted from the buildings: `RoadParams` (ours; the paper has
no road model).

The settings of `sitl_sim.ground.roads.build_road_graph`: the clearance every road keeps
from the walls, the boundary sampling of the Voronoi medial axis
(`sitl_sim.ground.medial_axis`), the simplification and spur pruning of the graph, and
the ring roads and spokes laid where the free space is wide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.fields import check
from protocol.params import TrafficParams

__all__ = ["RoadParams"]


@dataclass(frozen=True)
class RoadParams:
    """How the road graph is extracted (ours; the paper has no road model)."""

    clearance_m: float = 3.0  # distance kept from every wall (TrafficParams.street_clearance_m)
    # Boundary sampling of the Voronoi medial axis: each obstacle is sampled every
    # gap * spacing_per_gap, clipped to [min, max], where gap is its distance to the
    # nearest other obstacle (narrow streets need dense samples, wide ones do not).
    min_sample_spacing_m: float = 1.0
    max_sample_spacing_m: float = 6.0
    spacing_per_gap: float = 0.5
    simplify_tolerance_m: float = 0.5  # Douglas-Peucker tolerance of the centre-lines
    min_spur_m: float = 15.0  # dead ends shorter than this are pruned as noise
    margin_m: float = 30.0  # free border around the buildings when no area is given
    # Ring roads: where the free space is wide (a square, open land), the centre-line
    # alone runs far from the buildings, so roads are also laid ring_distance_m from
    # the footprints and joined to the centre-lines by spokes every spoke_spacing_m.
    # ring_distance_m <= clearance_m turns them off.
    ring_distance_m: float = 15.0
    spoke_spacing_m: float = 150.0

    def __post_init__(self) -> None:
        check(math.isfinite(self.clearance_m) and self.clearance_m >= 0, "clearance_m",
              self.clearance_m, "must be a finite number >= 0")
        check(math.isfinite(self.min_sample_spacing_m) and self.min_sample_spacing_m > 0,
              "min_sample_spacing_m", self.min_sample_spacing_m, "must be a finite number > 0")
        check(math.isfinite(self.max_sample_spacing_m)
              and self.max_sample_spacing_m >= self.min_sample_spacing_m,
              "max_sample_spacing_m", self.max_sample_spacing_m,
              "must be a finite number >= min_sample_spacing_m")
        check(math.isfinite(self.spacing_per_gap) and self.spacing_per_gap > 0,
              "spacing_per_gap", self.spacing_per_gap, "must be a finite number > 0")
        check(math.isfinite(self.simplify_tolerance_m) and self.simplify_tolerance_m >= 0,
              "simplify_tolerance_m", self.simplify_tolerance_m, "must be a finite number >= 0")
        check(math.isfinite(self.min_spur_m) and self.min_spur_m >= 0, "min_spur_m",
              self.min_spur_m, "must be a finite number >= 0")
        check(math.isfinite(self.margin_m) and self.margin_m >= 0, "margin_m", self.margin_m,
              "must be a finite number >= 0")
        check(math.isfinite(self.ring_distance_m) and self.ring_distance_m >= 0,
              "ring_distance_m", self.ring_distance_m, "must be a finite number >= 0")
        check(math.isfinite(self.spoke_spacing_m) and self.spoke_spacing_m > 0,
              "spoke_spacing_m", self.spoke_spacing_m, "must be a finite number > 0")

    @property
    def has_rings(self) -> bool:
        return self.ring_distance_m > self.clearance_m

    @classmethod
    def from_traffic(cls, traffic: TrafficParams, **overrides: float) -> RoadParams:
        return cls(**({"clearance_m": traffic.street_clearance_m} | overrides))
