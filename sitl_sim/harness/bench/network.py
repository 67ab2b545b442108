"""Benchmarks of the network kernels: batched spanning tree + metrics per graph.

Each figure is the median over ``repeats`` timed runs of about 50 ms each, after a
warm-up run (numba compilation excluded). The kernels are serial numba code, so they
use one core. The batch of each size holds about 2 MB of weights, so that it stays in
cache and the figure measures the kernel rather than main-memory bandwidth.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from companion.comms.metrics import tree_metrics

__all__ = ["random_symmetric_weights", "bench_tree_us_per_graph"]

log = logging.getLogger(__name__)

_BATCH_BYTES = 2_000_000
_REPEAT_S = 0.05


def random_symmetric_weights(
    rng: np.random.Generator, k_graphs: int, n: int, scale: float = 40.0
) -> np.ndarray:
    """K random symmetric (n, n) matrices, zero diagonal, weights uniform on [0, scale)."""
    a = rng.uniform(0.0, scale, size=(k_graphs, n, n))
    upper = np.triu(a, 1)
    return upper + np.swapaxes(upper, 1, 2)


def bench_tree_us_per_graph(
    sizes: tuple[int, ...] = (15, 50, 100), repeats: int = 5, seed: int = 0, *,
    kernel=tree_metrics,
) -> dict[str, float]:
    """Median microseconds per graph of `companion.comms.metrics.tree_metrics`, the production
    kernel of every tree and metric (``kernel``, that function by default).

    Keyed by the graph size as a string ("15", "50", "100").

    Each call builds the K trees and J_GMC, J_WCC, beta (at W_d = 20) and J_mGMC.
    """
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for n in sizes:
        if n < 1:
            raise ValueError(f"sizes: every size must be >= 1, got {n!r}")
        k_graphs = max(16, _BATCH_BYTES // (8 * n * n))
        w = random_symmetric_weights(rng, k_graphs, n)
        kernel(w[:2], 20.0)  # warm-up: JIT compile or cache load
        t0 = time.perf_counter()
        kernel(w, 20.0)
        # Each timed repeat lasts about _REPEAT_S, long enough to average out the
        # scheduler's noise on a shared machine.
        loops = max(1, math.ceil(_REPEAT_S / max(time.perf_counter() - t0, 1e-9)))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(loops):
                kernel(w, 20.0)
            times.append((time.perf_counter() - t0) / loops)
        out[str(n)] = float(np.median(times)) / k_graphs * 1e6
        log.info("tree + metrics, n=%s, K=%s: %s us/graph", n, k_graphs, out[str(n)])
    return out
