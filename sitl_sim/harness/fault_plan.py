"""Faults a fast-time world applies to a mission: message loss and a UAV lost for good.

A `FaultPlan` is a value handed to `sitl_sim.harness.fast_time.FastWorld`; the world
applies it where the fault would happen in a real fleet, never by patching the
companions:

* ``loss_prob``: each ground fix and each peer's plan that reaches a companion's inbox
  is lost with this probability (a lossy radio link), drawn from a generator per UAV
  seeded by (``loss_seed``, UAV id), so a mission stays a pure function of its seed;
* ``uav_lost_at_s``: at this mission time the first UAV of the scenario stops for good
  (a crash or a dead radio): it no longer ticks, plans or flies in the scored network;
  its peers see its plans stop and drop it after their ``peer_timeout_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FaultPlan"]


@dataclass(frozen=True)
class FaultPlan:
    """What goes wrong in one mission (module docstring); the default: nothing."""

    loss_prob: float = 0.0
    loss_seed: int = 0
    uav_lost_at_s: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_prob < 1.0:
            raise ValueError(f"loss_prob: must be in [0, 1), got {self.loss_prob!r}")
        if self.uav_lost_at_s is not None and not (math.isfinite(self.uav_lost_at_s)
                                                   and self.uav_lost_at_s >= 0.0):
            raise ValueError(f"uav_lost_at_s: must be a finite time >= 0, got "
                             f"{self.uav_lost_at_s!r}")

    def loss_rng(self, uav_id: int) -> np.random.Generator | None:
        """The loss draws of one UAV's inbox (None without loss)."""
        if self.loss_prob <= 0.0:
            return None
        return np.random.default_rng(np.random.SeedSequence([self.loss_seed, uav_id, 0xA11]))

    def lost(self, rng: np.random.Generator | None) -> bool:
        """Whether the next message to the inbox of ``rng``'s UAV is lost."""
        return rng is not None and bool(rng.random() < self.loss_prob)
