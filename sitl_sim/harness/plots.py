"""Mission plots, drawn off-screen (matplotlib's Agg backend): the map and the metrics.

``map.png``: the buildings' footprints (`protocol.buildings.City.footprints`), the true
ground tracks, the UAV tracks (a marker at each end) and the final minimum spanning tree
of all nodes, weak links (W > W_d) drawn dashed in red.

``metrics.png``: J_mGMC (Eq. 16) and the number of weak links (tree edges above W_d)
over mission time, with the UAVs and for the ground nodes alone (Fig. 17's comparison).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from protocol.buildings import City
    from sitl_sim.harness.mission import MissionResult

__all__ = ["figure_jobs", "footprint_rings", "plot_map", "plot_map_rings", "plot_metrics",
           "warm_up"]

log = logging.getLogger(__name__)


def _figure(**kwargs):
    """A figure with its own Agg canvas: no pyplot (its import and its global figure
    manager cost more than the drawing), nothing to close."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _polygons(geom):
    """Exterior rings of a shapely Polygon or MultiPolygon."""
    if geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [np.asarray(geom.exterior.coords)]
    if hasattr(geom, "geoms"):
        return [r for g in geom.geoms for r in _polygons(g)]
    return []


def _draw_airspace(ax, result: MissionResult) -> None:
    """The keep-in (dashed green), the no-fly zones (hatched red) and the closest
    approach between two UAVs (a magenta segment with its distance)."""
    a = result.scenario.airspace
    if a is not None:
        if a.keep_in_m is not None:
            ring = np.array(a.keep_in_m + a.keep_in_m[:1])
            ax.plot(ring[:, 0], ring[:, 1], color="tab:green", ls="--", lw=1.2, zorder=2,
                    label="keep-in")
        for k, zone in enumerate(a.no_fly_m):
            ring = np.array(zone + zone[:1])
            ax.fill(ring[:, 0], ring[:, 1], facecolor="none", edgecolor="tab:red",
                    hatch="//", lw=1.0, zorder=2, label="no-fly zone" if k == 0 else None)
    air = result.extras.get("airspace") or {}
    pairs = [p for p in air.get("pairs", []) if p.get("min_horizontal_m") is not None]
    if not pairs or not result.records:
        return
    best = min(pairs, key=lambda p: p["min_horizontal_m"])
    t = np.array([r.t_s for r in result.records])
    k = int(np.argmin(np.abs(t - best["at_s"])))
    i, j = (result.uav_ids.index(u) for u in best["uavs"])
    pos = result.records[k].uav_pos_m
    ax.plot(pos[[i, j], 0], pos[[i, j], 1], color="magenta", lw=2.0, zorder=6,
            marker="o", ms=4,
            label=f"closest approach {best['min_horizontal_m']:.0f} m (UAVs "
                  f"{best['uavs'][0]}-{best['uavs'][1]}, t = {best['at_s']:.1f} s)")


def footprint_rings(city: City) -> list[np.ndarray]:
    """The buildings' footprint rings, (n, 2) each: all `plot_map` needs of ``city``."""
    return [ring[:, :2] for geom in city.footprints() for ring in _polygons(geom)]


def plot_map(result: MissionResult, city: City, path: Path | str) -> Path:
    """Draw the map of ``result`` over ``city`` into ``path`` (PNG)."""
    return plot_map_rings(result, footprint_rings(city), path)


def plot_map_rings(result: MissionResult, rings: list[np.ndarray], path: Path | str) -> Path:
    """`plot_map` over the footprint rings of `footprint_rings`."""
    from matplotlib import colormaps
    from matplotlib.collections import PolyCollection

    fig = _figure(figsize=(8, 8), dpi=110)
    ax = fig.subplots()
    if rings:  # one collection: a patch per building is most of the drawing time
        ax.add_collection(PolyCollection(rings, facecolors="0.75", edgecolors="0.45",
                                         linewidths=0.6, zorder=1))
        ax.autoscale_view()
    recs = result.records
    if recs:
        ground = np.stack([r.ground_pos_m for r in recs])  # (T, m, 3)
        for k, gid in enumerate(result.ground_ids):
            ax.plot(ground[:, k, 0], ground[:, k, 1], color="tab:blue", lw=0.9,
                    alpha=0.7, zorder=2, label="ground tracks" if k == 0 else None)
            ax.plot(ground[-1, k, 0], ground[-1, k, 1], "o", color="tab:blue", ms=4,
                    zorder=4)
            ax.annotate(gid, ground[-1, k, :2], fontsize=6, xytext=(3, 3),
                        textcoords="offset points", zorder=5)
        uav = np.stack([r.uav_pos_m for r in recs])
        colours = colormaps["tab10"]
        for k, uid in enumerate(result.uav_ids):
            c = colours((k + 1) % 10)
            ax.plot(uav[:, k, 0], uav[:, k, 1], color=c, lw=1.3, zorder=3,
                    label=f"UAV {uid}")
            ax.plot(uav[0, k, 0], uav[0, k, 1], "s", color=c, ms=5, zorder=4)
            ax.plot(uav[-1, k, 0], uav[-1, k, 1], "^", color=c, ms=8, zorder=4)
        net = result.final_network
        if net is not None:
            pos = np.concatenate([recs[-1].uav_pos_m, recs[-1].ground_pos_m])
            for (i, j), w in zip(net.tree_edges, net.tree_weights, strict=True):
                weak = w > net.desired_weight
                ax.plot(pos[[i, j], 0], pos[[i, j], 1], color="tab:red" if weak else "k",
                        ls="--" if weak else "-", lw=1.6 if weak else 1.0, zorder=4)
            ax.plot([], [], color="k", lw=1.0, label="final tree")
            ax.plot([], [], color="tab:red", ls="--", lw=1.6, label="weak link (W > W_d)")
    _draw_airspace(ax, result)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{result.scenario_name}: {result.mode}, {result.duration_s:g} s, "
                 f"planner {result.planner}")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    ax.grid(True, lw=0.3, alpha=0.5)
    out = Path(path)
    fig.savefig(out)
    return out


def plot_metrics(result: MissionResult, path: Path | str) -> Path:
    """Draw J_mGMC and the weak-link count over time into ``path`` (PNG)."""
    fig = _figure(figsize=(9, 6.5), dpi=110)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    recs = result.records
    t = np.array([r.t_s for r in recs])
    for ax, attr, label in ((ax1, "mgmc", "J_mGMC (Eq. 16)"),
                            (ax2, "weak_links", "weak links (W > W_d)")):
        with_u = np.array([getattr(r.with_uavs, attr) for r in recs], dtype=float)
        alone = np.array([getattr(r.ground_only, attr) for r in recs], dtype=float)
        draw = ax.plot if attr == "mgmc" else ax.step
        kw = {} if attr == "mgmc" else {"where": "post"}
        draw(t, alone, color="tab:gray", lw=1.2, label="ground only", **kw)
        draw(t, with_u, color="tab:red", lw=1.4, label="with UAVs", **kw)
        if len(t):
            ax.axhline(alone.mean(), color="tab:gray", ls=":", lw=0.8)
            ax.axhline(with_u.mean(), color="tab:red", ls=":", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper right", fontsize=8)
    ax2.set_xlabel("mission time (s)")
    ax1.set_title(f"{result.scenario_name}: {result.mode}, planner {result.planner} "
                  "(dotted: means)")
    out = Path(path)
    fig.tight_layout()
    fig.savefig(out)
    return out


def figure_jobs(result: MissionResult, city: City, out_dir: Path | str) -> tuple:
    """The mission's figures as (function, args) pairs, map.png then metrics.png: drawn
    in order inline, or one per worker process (`sitl_sim.harness.plot_workers`)."""
    out = Path(out_dir)
    return ((plot_map_rings, (result, footprint_rings(city), out / "map.png")),
            (plot_metrics, (result, out / "metrics.png")))


def warm_up() -> None:
    """Import the drawing stack and render one labelled figure into memory, so that the
    fonts and the Agg renderer are loaded before the first real plot."""
    import io

    fig = _figure(figsize=(1, 1), dpi=20)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="x")
    ax.set_title("x")
    ax.legend()
    fig.savefig(io.BytesIO(), format="png")
