"""Figures in the paper's form, drawn off-screen (Agg) and kept small for the repository.

Theory of operation. Three shapes cover Sec. 5: a metric against a setting with error
bars (Figs. 10 and 12: one line per series, the bars the 95 % CI of the mean over the
runs), a metric over mission time (Figs. 13-17: the mean over the scenarios, shaded by
its 95 % CI when there are several), and map panels of a static placement (Fig. 9,
drawn in `sitl_sim.harness.experiments.static`). Figures are saved at a modest DPI as
palette PNGs so that a full set stays within a few hundred kilobytes.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sitl_sim.harness.experiments.stats import Summary

__all__ = ["DPI", "PALETTE_COLOURS", "pyplot", "save", "errorbar_panel", "time_series_panel",
           "mean_band"]

log = logging.getLogger(__name__)

DPI = 70
PALETTE_COLOURS = 128


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path | str) -> Path:
    """Save ``fig`` as a PNG at `DPI` with a 128-colour palette, and close it.

    Line plots use a few colours, so the palette (octree, no dithering) keeps them
    exact while cutting the file to about a third of a true-colour PNG.
    """
    import io

    from PIL import Image

    plt = pyplot()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    try:
        fig.tight_layout()
        fig.savefig(buf, dpi=DPI, format="png")
    finally:
        plt.close(fig)
    buf.seek(0)
    with Image.open(buf) as im:
        im.convert("RGB").quantize(colors=PALETTE_COLOURS, method=Image.Quantize.FASTOCTREE,
                                   dither=Image.Dither.NONE).save(out, "PNG", optimize=True)
    log.debug("figure %s: %d bytes", out, out.stat().st_size)
    return out


def errorbar_panel(ax, x: Sequence[float], series: Mapping[str, Sequence[Summary]], *,
                   xlabel: str, ylabel: str, title: str = "", lines: bool = True) -> None:
    """One line per series: the means at ``x`` with 95 % CI bars (markers only without
    ``lines``, for categories)."""
    for k, (label, summaries) in enumerate(series.items()):
        mean = np.array([s.mean for s in summaries])
        half = np.array([s.half_width if np.isfinite(s.half_width) else 0.0
                         for s in summaries])
        offset = (k - 0.5 * (len(series) - 1)) * 0.03 * (max(x) - min(x) if len(x) > 1 else 1)
        ax.errorbar(np.asarray(x, float) + offset, mean, yerr=half, marker="o", ms=4,
                    capsize=3, lw=1.3 if lines else 0.0, elinewidth=1.3, label=label)
    ax.set_xticks(list(x))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)


def mean_band(series: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs (axis 0) and its 95 % t interval at every time step."""
    from scipy import stats

    s = np.asarray(series, dtype=np.float64)
    mean = s.mean(axis=0)
    if s.shape[0] < 2:
        return mean, mean, mean
    half = stats.t.ppf(0.975, s.shape[0] - 1) * s.std(axis=0, ddof=1) / np.sqrt(s.shape[0])
    return mean, mean - half, mean + half


def time_series_panel(ax, t_s: np.ndarray, curves: Mapping[str, np.ndarray], *,
                      ylabel: str, title: str = "", band: bool = True,
                      step: bool = False) -> None:
    """Each curve (runs x time) as its mean over runs, shaded by the 95 % CI."""
    for label, runs in curves.items():
        mean, lo, hi = mean_band(runs)
        if step:
            line = ax.step(t_s, mean, where="post", lw=1.3, label=label)[0]
        else:
            line = ax.plot(t_s, mean, lw=1.3, label=label)[0]
        if band and np.asarray(runs).shape[0] > 1:
            ax.fill_between(t_s, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
