"""How experiments run: their settings, the per-run seeds and the process pool.

Theory of operation. `Settings` holds what the command line chose: the output folder,
the base seed S (run i of an experiment uses seed S + i), the number of runs R (None:
each experiment's default, which follows the paper), the reduced CI size, and the
number of worker processes. `Context` carries the settings through one invocation
and adds

- `Context.map(fn, items)`: ``fn`` over ``items`` in worker processes (spawned, so a
  worker never inherits a half-initialised numba or thread state), results in input
  order, a tqdm progress bar on stderr. ``fn`` must be a module-level function and
  every item picklable; each result depends only on its item (every run is seeded
  from its item), so the results do not depend on the number of workers;
- a cache of finished runs shared by every experiment of the invocation
  (`Context.cached_map`): `all` runs the common setting (GA, 3 UAVs, 20 s horizon)
  once for the horizon, baselines, num-uavs, dynamics, with-without, beyond-search
  and beyond-robustness experiments.
"""

from __future__ import annotations

import logging
import multiprocessing
import sys
from collections.abc import Callable, Hashable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Settings", "Context", "run_seeds"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Settings:
    """The command line of one `relay-sim experiment` invocation."""

    out_dir: Path
    seed: int = 0  # S: run i uses S + i
    runs: int | None = None  # R; None: each experiment's default (the paper's)
    reduced: bool = False  # the CI size: few runs, short missions, small swarms
    jobs: int = 2  # worker processes
    max_uavs: int | None = None  # static-mc / num-uavs: 1..N UAVs (None: their default)
    progress: bool = True  # tqdm bars on stderr

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {self.seed!r}")
        if self.runs is not None and (isinstance(self.runs, bool)
                                      or not isinstance(self.runs, int) or self.runs < 1):
            raise ValueError(f"runs: must be None or an integer >= 1, got {self.runs!r}")
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"jobs: must be an integer >= 1, got {self.jobs!r}")
        if self.max_uavs is not None and (isinstance(self.max_uavs, bool)
                                          or not isinstance(self.max_uavs, int)
                                          or not 1 <= self.max_uavs <= 8):
            raise ValueError(f"max_uavs: must be None or an integer in 1..8, got "
                             f"{self.max_uavs!r}")


def run_seeds(settings: Settings, full: int, reduced: int) -> list[int]:
    """The seeds S, S + 1, ... of R runs: ``--runs`` if given, else ``full`` or ``reduced``."""
    r = settings.runs if settings.runs is not None else (reduced if settings.reduced else full)
    return [settings.seed + i for i in range(r)]


@dataclass
class Context:
    """One invocation: settings, the shared run cache, the command line to cite."""

    settings: Settings
    argv_command: str = ""  # the command as typed, for RESULTS.md
    cache: dict[Hashable, Any] = field(default_factory=dict)

    def exp_dir(self, name: str) -> Path:
        d = Path(self.settings.out_dir) / name
        d.mkdir(parents=True, exist_ok=True)
        return d

    def command(self, name: str) -> str:
        """The command that makes experiment ``name`` alone with these settings."""
        s = self.settings
        parts = ["relay-sim", "experiment", name, "--out", str(s.out_dir), "--seed", str(s.seed)]
        if s.runs is not None:
            parts += ["--runs", str(s.runs)]
        if s.max_uavs is not None:
            parts += ["--max-uavs", str(s.max_uavs)]
        if s.reduced:
            parts.append("--reduced")
        parts += ["--jobs", str(s.jobs)]
        return " ".join(parts)

    def seeds(self, full: int, reduced: int) -> list[int]:
        return run_seeds(self.settings, full, reduced)

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], desc: str) -> list[Any]:
        """``[fn(x) for x in items]``, in worker processes when jobs > 1."""
        from tqdm import tqdm

        items = list(items)
        if not items:
            return []
        jobs = min(self.settings.jobs, len(items))
        bar = tqdm(total=len(items), desc=desc, unit="run", file=sys.stderr,
                   disable=not self.settings.progress, leave=False)
        try:
            if jobs == 1:
                out = []
                for x in items:
                    out.append(fn(x))
                    bar.update(1)
                return out
            results: list[Any] = [None] * len(items)
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
            return results
        finally:
            bar.close()

    def cached_map(self, fn: Callable[[Any], Any], items: Sequence[Hashable], desc: str
                   ) -> list[Any]:
        """`map` that runs each distinct item once per invocation (keyed by fn and item)."""
        items = list(items)
        key = fn.__module__ + "." + fn.__qualname__
        todo = list(dict.fromkeys(x for x in items if (key, x) not in self.cache))
        if len(todo) < len(items):
            log.info("%s: %d of %d runs from the cache", desc, len(items) - len(todo),
                     len(items))
        for x, result in zip(todo, self.map(fn, todo, desc), strict=True):
            self.cache[(key, x)] = result
        return [self.cache[(key, x)] for x in items]

    def cached_groups(self, fn: Callable[[Any], Any],
                      groups: Mapping[Hashable, Sequence[Hashable]], desc: str
                      ) -> dict[Hashable, list[Any]]:
        """`cached_map` over every group's items in one batch (one progress bar, one
        worker pool), the results regrouped: {group: [fn(item) for item in group]}."""
        flat = [x for items in groups.values() for x in items]
        results = iter(self.cached_map(fn, flat, desc))
        return {g: [next(results) for _ in items] for g, items in groups.items()}

