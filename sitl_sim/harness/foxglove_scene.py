"""The mission as a Foxglove scene: mission state in, (topic, message) pairs out.

Theory of operation. `SceneBuilder` turns what the harness knows of a mission into the
well-known Foxglove messages (foxglove-sdk's `foxglove.messages`), one list of
``(topic, message)`` per call; `sitl_sim.harness.foxglove_sink` writes them to an MCAP
file and/or streams them over the Foxglove WebSocket server, so both outputs and both
modes (`relay-sim run`, `relay-sim fast`) share this one module. Every position is in
the scenario's local ENU frame, frame id ``enu`` (x east, y north, z up, metres); the
map panel gets WGS84 from `protocol.geodesy` through the scenario origin.

Once per mission (`SceneBuilder.static_messages`):

    /city/buildings   SceneUpdate: one entity per building, in the city's building
                      order: a box is a CubePrimitive, a prism (footprint rings, holes
                      included) or a mesh a TriangleListPrimitive (`scene_geometry`)
    /airspace         SceneUpdate: the keep-in as line loops at the bottom and the top
                      of the altitude band, each no-fly zone as a translucent prism
    /map/city         GeoJson: the footprints, the keep-in and the no-fly zones, WGS84

Once per control period (`SceneBuilder.frame_messages` of a `MissionFrame`):

    /uavs             SceneUpdate: each UAV (sphere, heading arrow, label) and its
                      trail over the last `TRAIL_PERIODS` periods
    /uavs/plans       SceneUpdate: each UAV's latest Plan on the bus, its predicted track
    /ground/truth     SceneUpdate: every ground vehicle where it truly is
    /ground/tracks    SceneUpdate: each companion's tracks (its Kalman filters at the
                      period's time; one ellipse of 2 sigma per track), when known (in
                      fast time; in a real-time run they stay in the companions)
    /ground/fixes     SceneUpdate: the latest GPS fix of every vehicle on the bus
    /network/tree     SceneUpdate: the true minimum spanning tree of all nodes; each link
                      coloured by its weight W (green at 0, yellow at W_d / 2, orange at
                      W_d) and the weak links (W > W_d) thicker, in red, with their weight
    /metrics          JSON: t_s and GMC, WCC, mGMC, beta, weak links with the UAVs and
                      for the ground nodes alone (`METRICS_SCHEMA`), for the plot panel
    /tf               FrameTransforms: enu -> uav<id> (position and heading)
    /map/uav/<id>, /map/ground/<gid>   LocationFix of every vehicle, for the map panel

Per-period updates first delete every entity of their topic, then add the current
ones, so a vehicle that leaves (a lost UAV, a removed track) leaves the scene too. The
builder keeps only the last positions (headings of the ground vehicles, UAV trails):
the same frames in the same order give the same messages.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from companion.comms.network import NetworkEval
    from protocol.buildings import City
    from protocol.messages import Plan
    from protocol.scenario import Scenario
    from sitl_sim.harness.recorder import NetworkMetrics

__all__ = ["FRAME", "TOPICS", "STATIC_TOPICS", "METRICS_SCHEMA", "TRAIL_PERIODS",
           "TrackView", "MissionFrame", "SceneBuilder", "weight_colour"]

FRAME = "enu"
STATIC_TOPICS = ("/city/buildings", "/airspace", "/map/city")
TOPICS = STATIC_TOPICS + ("/uavs", "/uavs/plans", "/ground/truth", "/ground/tracks",
                          "/ground/fixes", "/network/tree", "/metrics", "/tf")
TRAIL_PERIODS = 120  # 60 s at T_s = 0.5 s
_METRIC_NAMES = ("gmc", "wcc", "mgmc", "beta", "weak_links")
_SIDE = {"type": "object", "properties": {n: {"type": ["number", "null"]}
                                          for n in _METRIC_NAMES}}
METRICS_SCHEMA: dict[str, Any] = {
    "title": "relay.Metrics",
    "type": "object",
    "description": "The true network of one control period (Eqs. 9-16): with the UAVs and "
                   "for the ground nodes alone; weak links are tree edges above W_d",
    "properties": {"t_s": {"type": "number"}, "with_uavs": _SIDE, "ground_only": _SIDE},
}
_UAV_RGB = ((1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13),
            (0.09, 0.75, 0.81))  # matplotlib's tab10 after its blue (the map's colours)
_GROUND_RGB = (0.12, 0.47, 0.71)
_CAR_M = (4.5, 1.9, 1.6)
_UAV_SPHERE_M = 8.0
_WEAK_RGB = (0.9, 0.05, 0.05)


@dataclass(frozen=True)
class TrackView:
    """One companion's tracks at a period's time: ids, ENU positions, 1-sigma in x, y."""

    vehicle_ids: tuple[str, ...]
    pos_m: np.ndarray  # (V, 3)
    sigma_m: np.ndarray  # (V, 2)


@dataclass(frozen=True, eq=False)
class MissionFrame:
    """What the harness knows at one control period (the recorder's truth and the bus)."""

    t_s: float  # mission time
    stamp_s: float  # UNIX time of mission time t_s
    uav_ids: tuple[int, ...]
    uav_pos_m: np.ndarray  # (n, 3), rows in uav_ids order
    ground_ids: tuple[str, ...]
    ground_pos_m: np.ndarray  # (m, 3)
    with_uavs: NetworkMetrics
    ground_only: NetworkMetrics
    network: NetworkEval | None = None  # all nodes [UAVs..., ground...]
    uav_heading_rad: Mapping[int, float] = field(default_factory=dict)  # ENU, from east
    plans: Mapping[int, Plan] = field(default_factory=dict)  # latest Plan per UAV
    tracks: Mapping[int, TrackView] | None = None  # per companion; None: not known
    fixes_m: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)


def weight_colour(w: float, desired_weight: float) -> tuple[float, float, float]:
    """RGB of a link of weight W: green (0) -> yellow (W_d / 2) -> orange (W_d); red above."""
    if not w <= desired_weight:
        return _WEAK_RGB
    r = 0.0 if desired_weight <= 0 else max(0.0, w / desired_weight)
    if r <= 0.5:
        return (2.0 * r, 0.8 + 0.1 * r, 0.2 * (1.0 - 2.0 * r))
    return (1.0, 0.85 - 0.7 * (r - 0.5), 0.0)


def _finite(x: float) -> float | int | None:
    if isinstance(x, int | np.integer):
        return int(x)
    return float(x) if x is not None and math.isfinite(x) else None


def _m():
    from foxglove import messages

    return messages


def _colour(rgb, a: float = 1.0):
    return _m().Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def _yaw(yaw_rad: float):
    return _m().Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def _pose(xyz, yaw_rad: float = 0.0):
    m = _m()
    return m.Pose(position=m.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                  orientation=_yaw(yaw_rad))


def _points(xyz: np.ndarray) -> list:
    p3 = _m().Point3
    return [p3(x=x, y=y, z=z) for x, y, z in np.asarray(xyz, dtype=float).tolist()]


def _text(xyz, text: str, rgb=(1.0, 1.0, 1.0), size_px: float = 12.0):
    return _m().TextPrimitive(pose=_pose(xyz), billboard=True, font_size=size_px,
                              scale_invariant=True, color=_colour(rgb), text=text)


def _kv(items: Mapping[str, object]) -> list:
    kv = _m().KeyValuePair
    return [kv(key=str(k), value=str(v)) for k, v in items.items()]


class SceneBuilder:
    """Foxglove messages of one mission's scenario, city and periods (module docstring)."""

    def __init__(self, scenario: Scenario, city: City) -> None:
        self.scenario = scenario
        self.city = city
        self.origin = scenario.origin
        self.desired_weight = float(scenario.desired_weight)
        self._uav_colour = {u.id: _UAV_RGB[k % len(_UAV_RGB)]
                            for k, u in enumerate(scenario.uavs)}
        self._ground_last: dict[str, np.ndarray] = {}
        self._ground_yaw: dict[str, float] = {}
        self._uav_last: dict[int, np.ndarray] = {}
        self._yaw_frame: MissionFrame | None = None
        self._yaw: dict[int, float] = {}
        self._trails: dict[int, deque] = {}

    def channels(self, *, tracks: bool) -> list[tuple[str, str]]:
        """(topic, message type) of every channel a mission writes ("json": `/metrics`);
        ``tracks``: whether the companions' tracks are known (fast time)."""
        out = [(t, "SceneUpdate") for t in TOPICS if t not in ("/map/city", "/metrics", "/tf")]
        if not tracks:
            out.remove(("/ground/tracks", "SceneUpdate"))
        out += [("/map/city", "GeoJson"), ("/metrics", "json"), ("/tf", "FrameTransforms")]
        out += [(f"/map/uav/{u.id}", "LocationFix") for u in self.scenario.uavs]
        out += [(f"/map/ground/{g.id}", "LocationFix") for g in self.scenario.ground]
        return out

    def uav_colour(self, uav_id: int) -> tuple[float, float, float]:
        return self._uav_colour.get(uav_id, _UAV_RGB[uav_id % len(_UAV_RGB)])

    # -- once per mission --------------------------------------------------------------
    def static_messages(self, stamp_s: float) -> list[tuple[str, Any]]:
        return [("/city/buildings", self.buildings(stamp_s)),
                ("/airspace", self.airspace(stamp_s)),
                ("/map/city", self.map_geojson())]

    def buildings(self, stamp_s: float):
        """One entity per building, in building order (boxes, prisms, meshes)."""
        from sitl_sim.harness.scene_geometry import footprint_prism, mesh_triangles

        m = _m()
        ts = m.Timestamp.from_epoch_secs(stamp_s)
        city = self.city
        grey = _colour((0.72, 0.72, 0.75), 1.0)
        entities = []
        labels = iter(city.labels)
        for b in city.boxes_m:
            size = b[3:] - b[:3]
            cube = m.CubePrimitive(pose=_pose(0.5 * (b[:3] + b[3:])),
                                   size=m.Vector3(x=size[0], y=size[1], z=size[2]), color=grey)
            entities.append(self._building(ts, next(labels), b[5], cubes=[cube]))
        for p in city.prisms:
            pts, idx = footprint_prism(p.footprint(), p.zmin_m, p.zmax_m)
            tri = m.TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_points(pts),
                                          color=grey, indices=idx.tolist())
            entities.append(self._building(ts, next(labels), p.zmax_m, triangles=[tri]))
        for mesh in city.meshes:
            pts, idx = mesh_triangles(mesh.vertices_m, mesh.faces)
            tri = m.TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_points(pts),
                                          color=grey, indices=idx.tolist())
            entities.append(self._building(ts, next(labels), mesh.bounds_m[5],
                                           triangles=[tri]))
        return m.SceneUpdate(entities=entities)

    @staticmethod
    def _building(ts, label: str, top_m: float, **primitives):
        return _m().SceneEntity(timestamp=ts, frame_id=FRAME, id=f"building/{label}",
                                frame_locked=True,
                                metadata=_kv({"label": label, "top_m": f"{top_m:.1f}"}),
                                **primitives)

    def _band_m(self) -> tuple[float, float]:
        a = self.scenario.airspace
        if a is not None and a.altitude_band_m is not None:
            return float(a.altitude_band_m[0]), float(a.altitude_band_m[1])
        top = max([u.position_m[2] for u in self.scenario.uavs] + [100.0])
        return 0.0, float(top) + 40.0

    def airspace(self, stamp_s: float):
        """The keep-in (green line loops at the band's floor and ceiling, vertical edges)
        and every no-fly zone (a translucent red prism from the ground to the ceiling)."""
        from sitl_sim.harness.scene_geometry import polygon_prism

        m = _m()
        ts = m.Timestamp.from_epoch_secs(stamp_s)
        a = self.scenario.airspace
        lo, hi = self._band_m()
        entities = []
        if a is not None and a.keep_in_m is not None:
            ring = np.asarray(a.keep_in_m, dtype=float)
            green = _colour((0.1, 0.75, 0.2), 0.9)
            loops = [m.LinePrimitive(type=m.LinePrimitiveLineType.LineLoop, thickness=2.0,
                                     scale_invariant=True, color=green, pose=_pose((0, 0, 0)),
                                     points=_points(np.column_stack([ring, np.full(len(ring), z)])))
                     for z in (lo, hi)]
            posts = np.repeat(np.column_stack([ring, np.zeros(len(ring))]), 2, axis=0)
            posts[0::2, 2], posts[1::2, 2] = lo, hi
            loops.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineList, thickness=1.0,
                                         scale_invariant=True, color=green,
                                         pose=_pose((0, 0, 0)), points=_points(posts)))
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id="keep-in", frame_locked=True, lines=loops,
                metadata=_kv({"altitude_band_m": f"[{lo:g}, {hi:g}]"})))
        for k, zone in enumerate(a.no_fly_m if a is not None else ()):
            pts, idx = polygon_prism(zone, 0.0, hi)
            tri = m.TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_points(pts),
                                          color=_colour((0.9, 0.1, 0.1), 0.25),
                                          indices=idx.tolist())
            entities.append(m.SceneEntity(timestamp=ts, frame_id=FRAME, id=f"no-fly/{k}",
                                          frame_locked=True, triangles=[tri],
                                          metadata=_kv({"zone": f"airspace.no_fly_m[{k}]"})))
        return m.SceneUpdate(entities=entities)

    def map_geojson(self):
        """The city and the airspace as a GeoJSON FeatureCollection in WGS84."""
        from shapely.geometry import mapping

        features = []
        for label, geom in zip(self.city.labels, self.city.footprints(), strict=True):
            if not geom.is_empty:
                features.append(self._feature(mapping(geom), {"name": label,
                                                              "kind": "building"}))
        a = self.scenario.airspace
        if a is not None and a.keep_in_m is not None:
            features.append(self._feature({"type": "Polygon", "coordinates": [
                list(a.keep_in_m) + [a.keep_in_m[0]]]}, {"name": "keep-in",
                                                         "style": {"color": "#1fbf33"}}))
        for k, zone in enumerate(a.no_fly_m if a is not None else ()):
            features.append(self._feature({"type": "Polygon", "coordinates": [
                list(zone) + [zone[0]]]}, {"name": f"no-fly {k}", "style": {"color": "#e61919"}}))
        doc = {"type": "FeatureCollection", "features": features}
        return _m().GeoJson(geojson=json.dumps(doc))

    def _feature(self, geometry: dict, properties: dict) -> dict:
        return {"type": "Feature", "properties": properties,
                "geometry": {"type": geometry["type"],
                             "coordinates": self._lonlat(geometry["coordinates"])}}

    def _lonlat(self, coords):
        """GeoJSON coordinates (nested lists of ENU (x, y)) as [lon, lat]."""
        from protocol.geodesy import geodetic_from_enu

        if len(coords) and isinstance(coords[0], int | float):
            lat, lon, _ = geodetic_from_enu(float(coords[0]), float(coords[1]), 0.0,
                                            self.origin)
            return [round(float(lon), 8), round(float(lat), 8)]
        return [self._lonlat(c) for c in coords]

    # -- once per period -----------------------------------------------------------------
    def frame_messages(self, frame: MissionFrame) -> list[tuple[str, Any]]:
        out = [("/uavs", self.uavs(frame)), ("/uavs/plans", self.plans(frame)),
               ("/ground/truth", self.ground(frame))]
        if frame.tracks is not None:
            out.append(("/ground/tracks", self.tracks(frame)))
        out += [("/ground/fixes", self.fixes(frame)), ("/network/tree", self.tree(frame)),
                ("/metrics", self.metrics(frame)),
                ("/tf", self.transforms(frame))]
        out += self.location_fixes(frame)
        return out

    def _update(self, stamp_s: float, entities: list):
        m = _m()
        clear = m.SceneEntityDeletion(timestamp=m.Timestamp.from_epoch_secs(stamp_s),
                                      type=m.SceneEntityDeletionType.All)
        return m.SceneUpdate(deletions=[clear], entities=entities)

    def _headings(self, frame: MissionFrame) -> dict[int, float]:
        """Every UAV's heading this period (the arrow of /uavs and the rotation of /tf)."""
        if self._yaw_frame is not frame:
            self._yaw_frame = frame
            self._yaw = {uid: self._uav_yaw(frame, k, uid)
                         for k, uid in enumerate(frame.uav_ids)}
        return self._yaw

    def _uav_yaw(self, frame: MissionFrame, k: int, uid: int) -> float:
        """The UAV's heading: given, else along its plan, else along its last motion."""
        if uid in frame.uav_heading_rad and math.isfinite(frame.uav_heading_rad[uid]):
            return float(frame.uav_heading_rad[uid])
        plan = frame.plans.get(uid)
        if plan is not None and len(plan.positions_m) >= 2:
            d = np.subtract(plan.positions_m[1], plan.positions_m[0])
            if np.hypot(d[0], d[1]) > 1e-6:
                return math.atan2(d[1], d[0])
        last = self._uav_last.get(uid)
        if last is not None:
            d = frame.uav_pos_m[k] - last
            if np.hypot(d[0], d[1]) > 1e-6:
                return math.atan2(d[1], d[0])
        return 0.0

    def uavs(self, frame: MissionFrame):
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        entities = []
        headings = self._headings(frame)
        for k, uid in enumerate(frame.uav_ids):
            pos = frame.uav_pos_m[k]
            yaw = headings[uid]
            rgb = self.uav_colour(uid)
            trail = self._trails.setdefault(uid, deque(maxlen=TRAIL_PERIODS))
            trail.append(np.array(pos, dtype=float))
            self._uav_last[uid] = np.array(pos, dtype=float)
            lines = []
            if len(trail) >= 2:
                lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip,
                                             thickness=1.5, scale_invariant=True,
                                             color=_colour(rgb, 0.6), pose=_pose((0, 0, 0)),
                                             points=_points(np.stack(trail))))
            sphere = m.SpherePrimitive(pose=_pose(pos, yaw), color=_colour(rgb),
                                       size=m.Vector3(x=_UAV_SPHERE_M, y=_UAV_SPHERE_M,
                                                      z=_UAV_SPHERE_M))
            arrow = m.ArrowPrimitive(pose=_pose(pos, yaw), shaft_length=18.0,
                                     shaft_diameter=2.0, head_length=8.0, head_diameter=5.0,
                                     color=_colour(rgb))
            label = _text(pos + np.array([0.0, 0.0, 12.0]), f"UAV {uid}", rgb, 14.0)
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"uav/{uid}", spheres=[sphere],
                arrows=[arrow], texts=[label], lines=lines,
                metadata=_kv({"uav": uid, "z_m": f"{pos[2]:.1f}"})))
        return self._update(frame.stamp_s, entities)

    def plans(self, frame: MissionFrame):
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        entities = []
        for uid in frame.uav_ids:
            plan = frame.plans.get(uid)
            if plan is None or not plan.positions_m:
                continue
            rgb = self.uav_colour(uid)
            pts = np.asarray(plan.positions_m, dtype=float)
            line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=3.0,
                                   scale_invariant=True, color=_colour(rgb, 0.9),
                                   pose=_pose((0, 0, 0)), points=_points(pts))
            dots = [m.SpherePrimitive(pose=_pose(p), color=_colour(rgb, 0.9),
                                      size=m.Vector3(x=3.0, y=3.0, z=3.0)) for p in pts]
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"plan/{uid}", lines=[line], spheres=dots,
                metadata=_kv({"uav": uid, "seq": plan.seq, "cost": f"{plan.cost:.6g}",
                              "metric": plan.metric, "beta": plan.beta,
                              "horizon_s": f"{plan.times_s[-1] - plan.times_s[0]:.1f}"})))
        return self._update(frame.stamp_s, entities)

    def ground(self, frame: MissionFrame):
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        entities = []
        for gid, pos in zip(frame.ground_ids, frame.ground_pos_m, strict=True):
            last = self._ground_last.get(gid)
            if last is not None and np.hypot(*(pos[:2] - last[:2])) > 0.05:
                self._ground_yaw[gid] = math.atan2(pos[1] - last[1], pos[0] - last[0])
            self._ground_last[gid] = np.array(pos, dtype=float)
            centre = np.array(pos, dtype=float) + np.array([0.0, 0.0, 0.5 * _CAR_M[2]])
            car = m.CubePrimitive(pose=_pose(centre, self._ground_yaw.get(gid, 0.0)),
                                  size=m.Vector3(x=_CAR_M[0], y=_CAR_M[1], z=_CAR_M[2]),
                                  color=_colour(_GROUND_RGB))
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"ground/{gid}", cubes=[car],
                texts=[_text(centre + np.array([0.0, 0.0, 6.0]), gid, (0.75, 0.85, 1.0))],
                metadata=_kv({"vehicle": gid})))
        return self._update(frame.stamp_s, entities)

    def tracks(self, frame: MissionFrame):
        """Each companion's estimate of every vehicle: a flat ellipse 2 sigma across."""
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        entities = []
        for uid, view in sorted(frame.tracks.items()):
            rgb = self.uav_colour(uid)
            spheres = [m.SpherePrimitive(
                pose=_pose(p), color=_colour(rgb, 0.45),
                size=m.Vector3(x=max(2.0, 4.0 * s[0]), y=max(2.0, 4.0 * s[1]), z=1.0))
                for p, s in zip(view.pos_m, view.sigma_m, strict=True)]
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"tracks/uav{uid}", spheres=spheres,
                metadata=_kv({"companion": uid, "tracks": len(view.vehicle_ids),
                              "vehicles": " ".join(view.vehicle_ids)})))
        return self._update(frame.stamp_s, entities)

    def fixes(self, frame: MissionFrame):
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        spheres = [m.SpherePrimitive(pose=_pose(p), color=_colour((1.0, 1.0, 1.0), 0.8),
                                     size=m.Vector3(x=1.5, y=1.5, z=1.5))
                   for _, p in sorted(frame.fixes_m.items())]
        return self._update(frame.stamp_s, [m.SceneEntity(
            timestamp=ts, frame_id=FRAME, id="fixes", spheres=spheres,
            metadata=_kv({"fixes": len(spheres)}))])

    def tree(self, frame: MissionFrame):
        """The spanning tree: links coloured by weight, weak ones thick and red."""
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        net = frame.network
        if net is None or len(net.tree_edges) == 0:
            return self._update(frame.stamp_s, [])
        pos = np.concatenate([frame.uav_pos_m, frame.ground_pos_m])
        wd = float(net.desired_weight)
        edges = np.asarray(net.tree_edges)
        weights = np.asarray(net.tree_weights, dtype=float)
        weak = ~(weights <= wd)
        lines, texts = [], []
        for mask, thick in ((~weak, 2.0), (weak, 5.0)):
            if not mask.any():
                continue
            ends = pos[edges[mask].ravel()]
            colours = [_colour(weight_colour(w, wd)) for w in weights[mask] for _ in (0, 1)]
            lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineList,
                                         thickness=thick, scale_invariant=True,
                                         pose=_pose((0, 0, 0)), points=_points(ends),
                                         colors=colours, color=_colour(_WEAK_RGB)))
        for (i, j), w, is_weak in zip(edges, weights, weak, strict=True):
            mid = 0.5 * (pos[i] + pos[j]) + np.array([0.0, 0.0, 3.0])
            texts.append(_text(mid, f"{w:.3g}", _WEAK_RGB if is_weak else (0.9, 0.9, 0.9),
                               12.0 if is_weak else 9.0))
        entity = m.SceneEntity(timestamp=ts, frame_id=FRAME, id="tree", lines=lines,
                               texts=texts,
                               metadata=_kv({"edges": len(edges), "weak_links": int(weak.sum()),
                                             "desired_weight": f"{wd:g}"}))
        return self._update(frame.stamp_s, [entity])

    @staticmethod
    def metrics(frame: MissionFrame) -> dict[str, Any]:
        """The ``/metrics`` JSON message (`METRICS_SCHEMA`; non-finite values are null)."""
        def side(x) -> dict:
            return {n: _finite(getattr(x, n)) for n in _METRIC_NAMES}
        return {"t_s": float(frame.t_s), "with_uavs": side(frame.with_uavs),
                "ground_only": side(frame.ground_only)}

    def transforms(self, frame: MissionFrame):
        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        tfs = [m.FrameTransform(timestamp=ts, parent_frame_id=FRAME, child_frame_id=f"uav{uid}",
                                translation=m.Vector3(x=float(p[0]), y=float(p[1]),
                                                      z=float(p[2])),
                                rotation=_yaw(self._headings(frame)[uid]))
               for uid, p in zip(frame.uav_ids, frame.uav_pos_m, strict=True)]
        return m.FrameTransforms(transforms=tfs)

    def location_fixes(self, frame: MissionFrame) -> list[tuple[str, Any]]:
        """A WGS84 LocationFix of every UAV and ground vehicle (the scenario origin)."""
        from protocol.geodesy import geodetic_from_enu

        m = _m()
        ts = m.Timestamp.from_epoch_secs(frame.stamp_s)
        pos = np.concatenate([frame.uav_pos_m, frame.ground_pos_m]).reshape(-1, 3)
        if len(pos) == 0:
            return []
        lat, lon, alt = (np.atleast_1d(v) for v in
                         geodetic_from_enu(pos[:, 0], pos[:, 1], pos[:, 2], self.origin))
        topics = [(f"/map/uav/{u}", self.uav_colour(u), f"uav{u}") for u in frame.uav_ids]
        topics += [(f"/map/ground/{g}", _GROUND_RGB, FRAME) for g in frame.ground_ids]
        return [(topic, m.LocationFix(timestamp=ts, frame_id=fid, latitude=float(la),
                                      longitude=float(lo), altitude=float(al),
                                      color=_colour(rgb)))
                for (topic, rgb, fid), la, lo, al in zip(topics, lat, lon, alt, strict=True)]
