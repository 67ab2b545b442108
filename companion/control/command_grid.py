"""The discrete turn-rate command grid and its limits, Eqs. 19-20, 28-29, 33 and 42.

Theory of operation. A command is an integer *level* i; its turn rate is
u = i * du, with du = turn_rate_step_rad_s (Table 2: 0.1 rad/s). Eq. 19 / Eq. 28
bound |u| <= omega_max, so the levels run over -L..L with L = floor(omega_max / du)
(Table 2: L = 2, u in {-0.2, -0.1, 0, 0.1, 0.2} rad/s). When omega_max is not a
multiple of du the grid stops at the last multiple inside the bound.

Eq. 20 / Eq. 29 print |u_k - u_{k-1}| = du as an equality, while Eqs. 33 and 42 draw
the change a * du with a in {-1, 0, +1}; PAPER-NOTES takes the latter: each step
holds the command or moves it by one grid step. u_{-1} is the command executed in
the previous control step, so the first command of a sequence is bound to it too.

A sequence of levels is *feasible* when every level satisfies Eq. 28 and every step,
including the first one from u_{-1}, satisfies Eq. 29. The GA's crossover and
mutation (Eq. 42) can break either; `violations` tells which.

Levels are plain integers (int64 arrays). A level outside -L..L is representable,
so an infeasible chromosome stays what it is until the cost penalises it (Eq. 35).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from protocol.fields import check
from protocol.params import FleetParams

__all__ = ["CommandGrid", "MOVES"]

log = logging.getLogger(__name__)

# a of Eqs. 33 and 42: hold, or one grid step down or up.
MOVES = np.array([-1, 0, 1], dtype=np.int64)

# A measured command within this many rad/s of a grid value counts as on the grid.
_ON_GRID_TOL_RAD_S = 1e-9


@dataclass(frozen=True)
class CommandGrid:
    """The turn-rate grid {i * du : |i * du| <= omega_max} (Eqs. 19, 28) and its moves."""

    step_rad_s: float = 0.1  # Delta u_omega, Table 2
    max_rad_s: float = 0.2  # omega_max, Table 2 (omega_min = -omega_max)

    def __post_init__(self) -> None:
        check(math.isfinite(self.step_rad_s) and self.step_rad_s > 0, "step_rad_s",
              self.step_rad_s, "must be a finite number > 0")
        check(math.isfinite(self.max_rad_s) and self.max_rad_s > 0, "max_rad_s",
              self.max_rad_s, "must be a finite number > 0")
        check(self.step_rad_s <= self.max_rad_s + _ON_GRID_TOL_RAD_S, "step_rad_s",
              self.step_rad_s, "must not exceed max_rad_s")

    @classmethod
    def from_fleet(cls, fleet: FleetParams) -> CommandGrid:
        return cls(fleet.turn_rate_step_rad_s, fleet.max_turn_rate_rad_s)

    @property
    def max_level(self) -> int:
        """L: the levels run over -L..L."""
        return int(math.floor(self.max_rad_s / self.step_rad_s + 1e-9))

    @property
    def levels(self) -> np.ndarray:
        return np.arange(-self.max_level, self.max_level + 1, dtype=np.int64)

    @property
    def values_rad_s(self) -> np.ndarray:
        return self.levels * self.step_rad_s

    def to_rad_s(self, levels: np.ndarray | int) -> np.ndarray:
        """u = i * du."""
        return np.asarray(levels, dtype=np.int64) * self.step_rad_s

    def snap(self, command_rad_s: np.ndarray | float) -> np.ndarray | int:
        """The nearest grid level to an arbitrary (e.g. measured) turn rate, within -L..L."""
        u = np.asarray(command_rad_s, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"command_rad_s: must be finite, got {command_rad_s!r}")
        lv = np.clip(np.rint(u / self.step_rad_s), -self.max_level, self.max_level)
        lv = lv.astype(np.int64)
        return int(lv) if lv.ndim == 0 else lv

    def level_of(self, command_rad_s: float, name: str = "command_rad_s") -> int:
        """The level of a command that must already be on the grid; ValueError otherwise."""
        u = float(command_rad_s)
        if not math.isfinite(u):
            raise ValueError(f"{name}: must be finite, got {command_rad_s!r}")
        level = int(round(u / self.step_rad_s))
        if abs(level * self.step_rad_s - u) > _ON_GRID_TOL_RAD_S:
            raise ValueError(f"{name}: {u!r} rad/s is not on the command grid (multiples of "
                             f"{self.step_rad_s} rad/s); use CommandGrid.snap for a measured "
                             "rate")
        if abs(level) > self.max_level:
            raise ValueError(f"{name}: {u!r} rad/s exceeds omega_max = {self.max_rad_s} "
                             "rad/s (Eq. 19)")
        return level

    def successors(self, level: int) -> np.ndarray:
        """Levels reachable in one step from ``level`` (Eq. 29), ascending."""
        nxt = int(level) + MOVES
        return nxt[np.abs(nxt) <= self.max_level]

    def violations(
        self, sequences: np.ndarray, previous_level: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per sequence: (breaks Eq. 28, breaks Eq. 29). ``sequences`` is (K, N) levels."""
        seq = np.atleast_2d(np.asarray(sequences, dtype=np.int64))
        out_of_range = np.any(np.abs(seq) > self.max_level, axis=1)  # Eq. 28
        prev = np.full((len(seq), 1), int(previous_level), dtype=np.int64)
        jumps = np.diff(np.concatenate([prev, seq], axis=1), axis=1)
        too_fast = np.any(np.abs(jumps) > 1, axis=1)  # Eq. 29 with a in {-1, 0, +1}
        return out_of_range, too_fast

    def feasible(self, sequences: np.ndarray, previous_level: int) -> np.ndarray:
        """(K,) bool: every command within Eq. 28 and every step within Eq. 29."""
        out_of_range, too_fast = self.violations(sequences, previous_level)
        return ~(out_of_range | too_fast)

    def all_sequences(self, previous_level: int, n_steps: int) -> np.ndarray:
        """Every feasible sequence of ``n_steps`` levels from ``previous_level``, (S, N).

        Rows are in lexicographic order of their levels; S <= 3^N.
        """
        self._check_level(previous_level, "previous_level")
        if n_steps < 1:
            raise ValueError(f"n_steps: must be >= 1, got {n_steps!r}")
        seqs = np.full((1, 0), 0, dtype=np.int64)
        last = np.array([int(previous_level)], dtype=np.int64)
        for _ in range(n_steps):
            nxt = last[:, None] + MOVES[None, :]
            keep = np.abs(nxt) <= self.max_level
            rows = np.repeat(np.arange(len(seqs)), 3).reshape(-1, 3)[keep]
            seqs = np.concatenate([seqs[rows], nxt[keep][:, None]], axis=1)
            last = seqs[:, -1]
        return seqs

    def random_walk(
        self, previous_level: int, n_steps: int, rng: np.random.Generator, size: int = 1
    ) -> np.ndarray:
        """``size`` random feasible sequences, (size, N): Eq. 33 from u_{-1}.

        Each step draws a uniformly from {-1, 0, +1} (Eq. 33) and clips the result to
        -L..L (Eq. 28), so a walk at a limit holds there with probability 2/3.
        """
        self._check_level(previous_level, "previous_level")
        a = rng.integers(-1, 2, size=(size, n_steps))
        seq = np.empty((size, n_steps), dtype=np.int64)
        cur = np.full(size, int(previous_level), dtype=np.int64)
        lo, hi = -self.max_level, self.max_level
        for k in range(n_steps):
            # np.clip's, at a third of its call overhead (it runs every plan).
            cur = np.minimum(np.maximum(cur + a[:, k], lo), hi)
            seq[:, k] = cur
        return seq

    def _check_level(self, level: int, name: str) -> None:
        if isinstance(level, bool) or not isinstance(level, int | np.integer):
            raise ValueError(f"{name}: expected an integer grid level, got {level!r}")
        if abs(int(level)) > self.max_level:
            raise ValueError(f"{name}: level {level} is outside -{self.max_level}.."
                             f"{self.max_level} (Eq. 28)")
