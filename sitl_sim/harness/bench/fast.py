"""`relay-sim bench fast`: whole-process wall time of `relay-sim fast`, median over repeats.

Theory of operation. What a user waits for is the whole process: the interpreter, the
imports, loading the compiled kernels from numba's cache, building the world, the
mission, and writing summary.json, timeseries.csv and (unless --no-plots) the two
PNGs. Each repeat runs ``python -m sitl_sim.harness.cli fast --duration D --quiet`` as
a fresh process in a scratch folder and times it from start to exit; the figures are
the median and the spread over the repeats, and the median of the mission loop alone
(summary.json's ``wall_time_s``), and the median CPU time of the process (user + system:
on a shared machine the wall time also holds the waits for a core, the CPU time does
not). One run before the timed ones fills numba's cache,
so the figures are those of every run but the very first on a machine.

``--against DIR`` times another checkout of the package too (its folder holding
``companion/``, ``protocol/`` and ``sitl_sim/``, e.g. ``git worktree add DIR main``),
with the same interpreter and the same options, alternating the two run by run so
that both see the same load on a shared machine; the ratio is of the medians.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["bench_fast", "check_against", "package_root"]


def package_root() -> Path:
    """The folder that holds this checkout's packages."""
    return Path(__file__).resolve().parents[3]


def check_against(against: Path) -> Path:
    """The resolved checkout folder of --against (`ValueError` if it holds no package)."""
    other = Path(against).resolve()
    if not (other / "sitl_sim" / "harness" / "cli.py").is_file():
        raise ValueError(f"--against: {other} holds no sitl_sim/harness/cli.py")
    return other


def _children_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _one_run(root: Path, duration_s: float, plots: bool, scratch: Path
             ) -> tuple[float, float, float]:
    out = scratch / "out"
    cmd = [sys.executable, "-m", "sitl_sim.harness.cli", "fast", "--duration", f"{duration_s:g}",
           "--quiet", "--out", str(out)]
    if not plots:
        cmd.append("--no-plots")
    env = dict(os.environ, PYTHONPATH=str(root))
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    res = subprocess.run(cmd, cwd=scratch, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - cpu0
    if res.returncode != 0:
        raise RuntimeError(f"relay-sim fast from {root} exited {res.returncode}: "
                           f"{res.stderr.strip()[-500:]}")
    loop = json.loads((out / "summary.json").read_text(encoding="utf-8"))["wall_time_s"]
    return wall, float(loop), cpu


def _figures(runs: list[tuple[float, float, float]]) -> dict:
    walls = [w for w, _, _ in runs]
    return {"wall_s_median": statistics.median(walls), "wall_s_min": min(walls),
            "wall_s_max": max(walls),
            "loop_s_median": statistics.median(lp for _, lp, _ in runs),
            "cpu_s_median": statistics.median(c for _, _, c in runs), "wall_s_runs": walls}


def bench_fast(*, repeats: int = 3, duration_s: float = 120.0, plots: bool = True,
               against: Path | None = None, progress=None) -> dict:
    """Whole-process wall times of `relay-sim fast` (module docstring)."""
    roots = {"this": package_root()}
    if against is not None:
        roots["against"] = check_against(against)
    runs: dict[str, list[tuple[float, float, float]]] = {k: [] for k in roots}
    with tempfile.TemporaryDirectory(prefix="relay-bench-fast-") as tmp:
        for name, root in roots.items():  # warm-up: numba's cache, the file cache
            scratch = Path(tmp) / f"{name}-warm"
            scratch.mkdir()
            _one_run(root, duration_s, plots, scratch)
        for r in range(repeats):
            for name, root in roots.items():
                scratch = Path(tmp) / f"{name}-{r}"
                scratch.mkdir()
                runs[name].append(_one_run(root, duration_s, plots, scratch))
                if progress is not None:
                    progress()
    out = {"duration_s": duration_s, "plots": plots, "repeats": repeats,
           **{f"{k}_{key}": v for k, figs in ((k, _figures(r)) for k, r in runs.items())
              for key, v in figs.items()}}
    out["this_real_time_factor"] = duration_s / out["this_wall_s_median"]
    if against is not None:
        out["against_over_this"] = out["against_wall_s_median"] / out["this_wall_s_median"]
        out["against_over_this_cpu"] = out["against_cpu_s_median"] / out["this_cpu_s_median"]
    return out
