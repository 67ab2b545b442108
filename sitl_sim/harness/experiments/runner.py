"""How experiments run: their settings, the per-run seeds and the executor.

Theory of operation. `Settings` holds what the command line chose: the output folder,
the base seed S (run i of an experiment uses seed S + i), the number of runs R (None:
each experiment's default: the paper's sizes, but 30 scenarios for the missions of the
dynamic and beyond experiments, where the paper flies ten), the reduced CI size, the number
of worker processes, and the executor (`sitl_sim.harness.executors`: a
local process pool, or a Dask cluster, local or at a scheduler address). `Context`
carries the settings through one invocation and adds

- `Context.map(fn, items)`: ``fn`` over ``items``, one task per item, on the executor,
  results in input order, a tqdm progress bar on stderr as the tasks finish. ``fn``
  must be a module-level function and every item picklable; each result depends only
  on its item (every run is seeded from its item), so the results depend neither on
  the number of workers nor on the executor;
- a cache of finished runs shared by every experiment of the invocation
  (`Context.cached_map`): `all` runs the common setting (GA, 3 UAVs, 20 s horizon)
  once for the horizon, baselines, num-uavs, dynamics, with-without, beyond-search
  and beyond-robustness experiments.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_sim.harness.executors import EXECUTORS, completions

__all__ = ["Settings", "Context", "run_seeds"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Settings:
    """The command line of one `relay-sim experiment` invocation."""

    out_dir: Path
    seed: int = 0  # S: run i uses S + i
    runs: int | None = None  # R; None: each experiment's default
    reduced: bool = False  # the CI size: few runs, short missions, small swarms
    jobs: int = 2  # worker processes (local pool or LocalCluster)
    max_uavs: int | None = None  # static-mc / num-uavs: 1..N UAVs (None: their default)
    progress: bool = True  # tqdm bars on stderr
    executor: str = "local"  # one of executors.EXECUTORS
    scheduler: str | None = None  # a Dask scheduler's address (None: a LocalCluster)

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
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor: must be one of {list(EXECUTORS)}, got "
                             f"{self.executor!r}")
        if self.scheduler is not None and self.executor != "dask":
            raise ValueError("scheduler: needs the dask executor")

    @property
    def workers(self) -> str:
        """Where the runs executed, for RESULTS.md."""
        if self.executor == "local":
            return f"{self.jobs} worker process(es)"
        if self.scheduler is None:
            return f"a Dask LocalCluster of {self.jobs} worker(s)"
        return f"the Dask cluster at {self.scheduler}"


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
    # The local executor's workers, kept from the first map to `close`
    # (sitl_sim.harness.executors.LocalPool).
    _pool: Any = field(default=None, init=False, repr=False)

    def close(self) -> None:
        """Stop the kept worker processes (a later map starts new ones)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> Context:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
        """``[fn(x) for x in items]`` on the executor (in this process when local with
        jobs = 1)."""
        from tqdm import tqdm

        items = list(items)
        if not items:
            return []
        from sitl_sim.harness.executors import LocalPool

        s = self.settings
        if s.executor == "local" and s.jobs > 1 and self._pool is None:
            self._pool = LocalPool(s.jobs)
        results: list[Any] = [None] * len(items)
        bar = tqdm(total=len(items), desc=desc, unit="run", file=sys.stderr,
                   disable=not s.progress, leave=False)
        try:
            for i, result in completions(fn, items, executor=s.executor, jobs=s.jobs,
                                         scheduler=s.scheduler, pool=self._pool):
                results[i] = result
                bar.update(1)
        finally:
            bar.close()
        return results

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

