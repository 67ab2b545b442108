"""Benchmarks of the obstruction lengths (Eq. 6's l_b), single-threaded.

Both figures time the production call `companion.comms.obstruction.Obstruction.lengths_m`
(what `companion.comms.network`, `companion.placement.static` and
`companion.control.nmpc_cost` call) on a
generated street-grid city of 3,000 box buildings, through its spatial index:

- `bench_segment_box_tests_per_s`: segment-building tests per second: the tests that
  the index hands the kernel for 20,000 links (counted by
  `Obstruction.candidate_counts`, the same kernel's own count), over the median time
  of `Obstruction.lengths_m` on those links. Each test is a slab test of the box and,
  where the segment enters it, an interval for the union; the time includes walking
  the grid cells.
- `bench_city3000_118k_segments_ms`: milliseconds of `Obstruction.lengths_m` on
  118,000 links of up to 600 m, target <= 100 ms.

Each returns the median over ``repeats`` timed runs; one untimed run first compiles and
warms the kernels. Numba runs on one thread (the kernels are not parallel, and the
thread count is set to 1 for good measure). ``lengths`` is the function timed, called
as ``lengths(obstruction, a_m, b_m)``; it defaults to the production one, and
`sitl_sim.harness.bench.cmd.comms_callables` lists it for the test that checks so.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from companion.comms.obstruction import Obstruction
from protocol.buildings import City

__all__ = [
    "street_grid_city",
    "city_links",
    "bench_segment_box_tests_per_s",
    "bench_city3000_118k_segments_ms",
]

logger = logging.getLogger(__name__)


def _one_thread() -> None:
    import numba

    numba.set_num_threads(1)


def street_grid_city(
    n_buildings: int = 3000,
    rng: np.random.Generator | None = None,
    *,
    block_m: float = 60.0,
    street_m: float = 15.0,
) -> City:
    """Boxes on a street grid: square blocks of ``block_m`` separated by ``street_m``
    streets, one to four buildings per block (split along x or y), footprints set back
    from the block edge by 0-4 m, heights uniform in 10-60 m; blocks are filled in row
    order until ``n_buildings`` boxes exist."""
    rng = np.random.default_rng(0) if rng is None else rng
    pitch = block_m + street_m
    side = int(np.ceil(np.sqrt(n_buildings / 2.0)))  # about two buildings per block
    boxes: list[list[float]] = []
    j = 0
    while len(boxes) < n_buildings:
        for i in range(side):
            if len(boxes) >= n_buildings:
                break
            x0, y0 = i * pitch, j * pitch
            nx, ny = rng.integers(1, 3, size=2)
            for a in range(nx):
                for b in range(ny):
                    if len(boxes) >= n_buildings:
                        break
                    w, d = block_m / nx, block_m / ny
                    set_back = rng.uniform(0.0, 4.0, 4)
                    boxes.append([
                        x0 + a * w + set_back[0], y0 + b * d + set_back[1], 0.0,
                        x0 + (a + 1) * w - set_back[2], y0 + (b + 1) * d - set_back[3],
                        float(rng.uniform(10.0, 60.0)),
                    ])
        j += 1
    return City(boxes_m=np.array(boxes))


def city_links(
    city: City, n_links: int, rng: np.random.Generator, max_len_m: float = 600.0
) -> tuple[np.ndarray, np.ndarray]:
    """Links with a random start over the city's area and a random length up to
    ``max_len_m``: half in a random 3-D direction from a random height, half
    horizontal-ish from a ground vehicle (z = 1.5 m) to a UAV (z = 100 m)."""
    lo, hi = city.bounds_m[:2], city.bounds_m[3:5]
    a = np.column_stack([rng.uniform(lo, hi, (n_links, 2)), rng.uniform(0.0, 80.0, n_links)])
    length = rng.uniform(0.0, max_len_m, n_links)
    d = rng.normal(size=(n_links, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = a + length[:, None] * d
    half = n_links // 2
    a[half:, 2] = 1.5
    heading = rng.uniform(0.0, 2.0 * np.pi, n_links - half)
    horiz = np.sqrt(np.maximum(length[half:] ** 2 - 98.5**2, 0.0))
    b[half:] = a[half:] + np.column_stack(
        [horiz * np.cos(heading), horiz * np.sin(heading), np.full(n_links - half, 98.5)]
    )
    return a, b


def _median_s(fn, repeats: int) -> float:
    fn()  # JIT compilation and caches, not timed
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_segment_box_tests_per_s(repeats: int = 5, n_segments: int = 20_000,
                                  n_boxes: int = 3000, *,
                                  lengths=Obstruction.lengths_m) -> float:
    """Segment-building tests per second of `Obstruction.lengths_m` (20,000 links, 3,000
    boxes): the index's tests for those links over the median time of the call."""
    _one_thread()
    rng = np.random.default_rng(1)
    city = street_grid_city(n_boxes, rng)
    obs = Obstruction(city)
    a, b = city_links(city, n_segments, rng)
    tests = int(obs.candidate_counts(a, b).sum())
    seconds = _median_s(lambda: lengths(obs, a, b), repeats)
    rate = tests / seconds
    logger.info("segment-building tests: %d in %.2f ms, %.3g per second", tests,
                1e3 * seconds, rate)
    return rate


def bench_city3000_118k_segments_ms(repeats: int = 5, cell_size_m: float | None = None, *,
                                    lengths=Obstruction.lengths_m) -> float:
    """Median milliseconds of `Obstruction.lengths_m` for 118,000 links in a 3,000-box
    street-grid city."""
    _one_thread()
    rng = np.random.default_rng(2)
    city = street_grid_city(3000, rng)
    obs = Obstruction(city, cell_size_m=cell_size_m)
    a, b = city_links(city, 118_000, rng)
    ms = 1e3 * _median_s(lambda: lengths(obs, a, b), repeats)
    logger.info("118k links, 3,000 boxes: %.1f ms (cell %.1f m)", ms, obs.cell_size_m)
    return ms
