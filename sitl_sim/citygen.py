"""Seeded generator of grid cities and whole scenarios (format v1).

Theory of operation. The paper's scenes (Sec. 5: 12 ground vehicles, 30 buildings,
two or three relay UAVs) are box buildings scattered over a city about a kilometre
across; the paper gives no layout rule, so this module builds a Manhattan grid:

- The square area ``[-S/2, S/2]^2`` is cut by ``nx + 1`` north-south and ``ny + 1``
  east-west street corridors of width ``w``, the outermost ones running along the edge,
  so a ring road encloses the city. The ``nx * ny`` blocks between them are split into
  ``kx * ky`` equal lots when one building per block would give blocks smaller than
  ``min_block_m`` (large cities).
- The requested number of buildings goes to lots drawn without replacement; the other
  lots stay empty (squares, parks). Each building is an axis-aligned box whose sides are
  a random fraction of its lot (kept ``lot_margin_m`` inside the lot, so neighbours never
  touch) and whose height is uniform in ``height_range_m``. Buildings never reach a
  street corridor, by construction.
- Ground vehicles start on the city's road graph (`sitl_sim.ground.roads`: the
  centre-lines of the free space, keeping the traffic model's wall clearance), drawn
  uniformly over its length, so they start where the traffic model drives them. The
  street corridors are wider than twice that clearance (checked), so the graph spans
  the whole grid.
- UAVs start at ``uav_altitude_m``, evenly spread on a circle with a random phase:
  at the edge (radius ``S/2``, heading to the centre) or at the centre (radius = the
  fleet's loiter radius v / omega_max, Eq. 18, heading along the circle). With
  ``n_layers`` > 1, UAV k flies at ``uav_altitude_m + (k mod n_layers) layer_spacing_m``.
- Airspace (issue 11; off unless ``keep_in_margin_m`` is set, as in the paper; the
  scenario command turns it on): the keep-in is the city square grown by
  ``keep_in_margin_m``; the altitude band reaches ``band_margin_m`` below the lowest
  layer and above the highest; ``n_no_fly`` square no-fly zones of side
  ``no_fly_side_m`` (a hospital, a stadium) lie in the city, each at least
  ``no_fly_clearance_m`` from every UAV start; the separation is ``separation``.
  Why 250 m of keep-in margin: the planner keeps a turn-back margin inside it
  (v / omega_max + v tau = 107 m in still air, `companion.control.safety`), which leaves a
  relay about 140 m beyond the city edge, room for one loiter circle centred at the
  edge, where it can still serve a vehicle on the ring road; in an 8 m/s wind the
  margin grows to 232 m and the usable area is still the whole city. A no-fly zone
  keeps 250 m from every UAV start, more than that margin, so that no UAV starts in it.

`generate_city` is pure: all randomness comes from the ``np.random.Generator`` passed
in, so one seed gives one scenario, bit for bit. The radio, fleet, planner, traffic and
SITL parameter sets take the paper's defaults (Tables 1 and 2) unless given.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from protocol.airspace import Airspace, Separation
from protocol.errors import ProtocolError
from protocol.fields import check
from protocol.params import FleetParams, PlannerParams, RadioParams, SitlParams, TrafficParams
from protocol.scenario import BoxSpec, GroundSpec, Origin, Scenario, UavSpec, scenario_to_json

__all__ = [
    "UAV_STARTS",
    "DEFAULT_ORIGIN",
    "CityParams",
    "GridLayout",
    "GeneratedCity",
    "plan_layout",
    "generate_city",
    "generated_city_json",
]

log = logging.getLogger(__name__)

UAV_STARTS = ("edge", "centre")
# Delft, the Netherlands: the same region as the shipped CityJSON model (ours).
DEFAULT_ORIGIN = Origin(lat_deg=52.0116, lon_deg=4.3571, alt_m=0.0)
_DECIMALS = 2  # centimetre resolution in the written file


@dataclass(frozen=True)
class CityParams:
    """What to generate. Counts default to the paper's dynamic setting (Sec. 5.2)."""

    size_m: float = 1000.0  # side S of the square city (ours: "about a kilometre")
    n_buildings: int = 30  # Sec. 5.2
    n_ground: int = 12  # Sec. 5.2
    n_uavs: int = 3  # Sec. 5.2
    street_width_m: float = 20.0  # corridor width w between blocks (ours)
    height_range_m: tuple[float, float] = (10.0, 60.0)  # uniform building heights (ours)
    footprint_fraction: tuple[float, float] = (0.6, 0.95)  # building side / lot side (ours)
    lot_margin_m: float = 1.0  # setback inside a lot, keeps neighbours apart (ours)
    min_block_m: float = 40.0  # smallest block side before blocks are split into lots
    min_lot_m: float = 6.0  # smallest lot side that still holds a building
    uav_altitude_m: float = 100.0  # ours; above every generated building
    uav_start: str = "edge"  # "edge" or "centre"
    ground_z_m: float = 1.5  # antenna height of a ground vehicle (ours)
    desired_weight: float = 20.0  # W_d, Sec. 5.1.1
    origin: Origin = DEFAULT_ORIGIN
    name: str = ""  # empty: a name is derived from the counts and the seed
    radio: RadioParams = field(default_factory=RadioParams)
    fleet: FleetParams = field(default_factory=FleetParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    traffic: TrafficParams = field(default_factory=TrafficParams)
    sitl: SitlParams = field(default_factory=SitlParams)
    # Altitude layers (ours): UAV k at uav_altitude_m + (k mod n_layers) layer_spacing_m.
    n_layers: int = 1
    layer_spacing_m: float = 20.0
    # Airspace (issue 11, ours); None: none, the paper's setting.
    keep_in_margin_m: float | None = None
    band_margin_m: float = 40.0
    n_no_fly: int = 0
    no_fly_side_m: float = 150.0
    no_fly_clearance_m: float = 250.0
    separation: Separation = field(default_factory=Separation)

    def __post_init__(self) -> None:
        check(math.isfinite(self.size_m) and self.size_m > 0, "size_m", self.size_m,
              "must be a finite number > 0")
        check(isinstance(self.n_layers, int) and not isinstance(self.n_layers, bool)
              and self.n_layers >= 1, "n_layers", self.n_layers, "must be an integer >= 1")
        check(isinstance(self.n_no_fly, int) and not isinstance(self.n_no_fly, bool)
              and self.n_no_fly >= 0, "n_no_fly", self.n_no_fly, "must be an integer >= 0")
        for name in ("layer_spacing_m", "band_margin_m", "no_fly_side_m",
                     "no_fly_clearance_m"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")
        if self.keep_in_margin_m is not None:
            check(math.isfinite(self.keep_in_margin_m) and self.keep_in_margin_m >= 0,
                  "keep_in_margin_m", self.keep_in_margin_m, "must be a finite number >= 0")
        check(self.n_layers == 1 or self.layer_spacing_m >= self.separation.vertical_m,
              "layer_spacing_m", self.layer_spacing_m,
              f"must be >= the vertical separation ({self.separation.vertical_m:g} m) so "
              "that layers are separated")
        for name in ("n_buildings", "n_ground", "n_uavs"):
            value = getattr(self, name)
            check(isinstance(value, int) and not isinstance(value, bool) and value >= 0,
                  name, value, "must be an integer >= 0")
        check(self.n_uavs <= 255, "n_uavs", self.n_uavs, "must be <= 255 (MAVLink system ids)")
        check(math.isfinite(self.street_width_m)
              and self.street_width_m > 2.0 * self.traffic.street_clearance_m,
              "street_width_m", self.street_width_m,
              f"must exceed twice the street clearance "
              f"({2.0 * self.traffic.street_clearance_m:g} m), so a vehicle fits between walls")
        hr, ff = self.height_range_m, self.footprint_fraction
        check(len(hr) == 2 and 0 < hr[0] <= hr[1] and math.isfinite(hr[1]), "height_range_m",
              hr, "must be [min_m, max_m] with 0 < min <= max")
        check(len(ff) == 2 and 0 < ff[0] <= ff[1] <= 1, "footprint_fraction", ff,
              "must be [min, max] with 0 < min <= max <= 1")
        check(math.isfinite(self.lot_margin_m) and self.lot_margin_m >= 0, "lot_margin_m",
              self.lot_margin_m, "must be a finite number >= 0")
        check(math.isfinite(self.min_block_m) and self.min_block_m > 0, "min_block_m",
              self.min_block_m, "must be a finite number > 0")
        check(math.isfinite(self.min_lot_m) and self.min_lot_m > 2 * self.lot_margin_m,
              "min_lot_m", self.min_lot_m, "must exceed twice lot_margin_m")
        check(math.isfinite(self.uav_altitude_m) and self.uav_altitude_m > 0, "uav_altitude_m",
              self.uav_altitude_m, "must be a finite number > 0")
        check(self.uav_start in UAV_STARTS, "uav_start", self.uav_start,
              f"must be one of {list(UAV_STARTS)}")
        check(math.isfinite(self.ground_z_m), "ground_z_m", self.ground_z_m,
              "must be a finite number")
        check(math.isfinite(self.desired_weight) and self.desired_weight >= 0, "desired_weight",
              self.desired_weight, "must be a finite number >= 0")
        plan_layout(self)  # the buildings must fit: fail here, naming the field


@dataclass(frozen=True)
class GridLayout:
    """Blocks and lots of the street grid. Coordinates are ENU metres."""

    size_m: float
    street_width_m: float
    blocks_x: int
    blocks_y: int
    lots_x: int  # lots per block along x
    lots_y: int

    @property
    def block_m(self) -> tuple[float, float]:
        """Block side lengths (x, y): S = (n + 1) w + n b."""
        s, w = self.size_m, self.street_width_m
        return ((s - (self.blocks_x + 1) * w) / self.blocks_x,
                (s - (self.blocks_y + 1) * w) / self.blocks_y)

    @property
    def lot_m(self) -> tuple[float, float]:
        bx, by = self.block_m
        return bx / self.lots_x, by / self.lots_y

    @property
    def n_lots(self) -> int:
        return self.blocks_x * self.blocks_y * self.lots_x * self.lots_y

    def street_offsets_m(self, axis: int) -> np.ndarray:
        """Lower edges of the street corridors across ``axis`` (0 = x, 1 = y)."""
        n = self.blocks_x if axis == 0 else self.blocks_y
        pitch = self.block_m[axis] + self.street_width_m
        return -0.5 * self.size_m + pitch * np.arange(n + 1)

    def streets_m(self) -> tuple[tuple[float, float, float, float], ...]:
        """Street corridors ``(xmin, ymin, xmax, ymax)``: north-south ones first."""
        h, w = 0.5 * self.size_m, self.street_width_m
        ns = tuple((x, -h, x + w, h) for x in self.street_offsets_m(0))
        ew = tuple((-h, y, h, y + w) for y in self.street_offsets_m(1))
        return ns + ew

    def lots(self) -> np.ndarray:
        """Every lot as a row ``[xmin, ymin, xmax, ymax]``, block by block."""
        bx, by = self.block_m
        lx, ly = self.lot_m
        w = self.street_width_m
        rows = []
        for x0 in self.street_offsets_m(0)[:-1] + w:
            for y0 in self.street_offsets_m(1)[:-1] + w:
                for i in range(self.lots_x):
                    for j in range(self.lots_y):
                        rows.append((x0 + i * lx, y0 + j * ly, x0 + (i + 1) * lx,
                                     y0 + (j + 1) * ly))
        return np.asarray(rows, dtype=float).reshape(-1, 4)


@dataclass(frozen=True)
class GeneratedCity:
    """A generated scenario with the layout it came from (for checks and plots)."""

    scenario: Scenario
    layout: GridLayout
    description: str
    seed: int | None = None


def plan_layout(p: CityParams) -> GridLayout:
    """The grid for ``p``: one lot per block when blocks stay >= min_block_m, else lots.

    Raises `ProtocolError` naming ``n_buildings`` when the buildings cannot fit.
    """
    s, w, n = p.size_m, p.street_width_m, max(p.n_buildings, 1)

    def block_side(blocks: int) -> float:
        return (s - (blocks + 1) * w) / blocks

    nx = math.ceil(math.sqrt(n))
    ny = math.ceil(n / nx)
    if block_side(max(nx, ny)) >= p.min_block_m:
        return GridLayout(s, w, nx, ny, 1, 1)
    # Too many buildings for one per block: the most blocks that keep min_block_m,
    # each split into the fewest near-square lots that hold all buildings.
    nb = math.floor((s - w) / (p.min_block_m + w))
    if nb < 1:
        check(False, "size_m", s, f"leaves no block of {p.min_block_m:g} m between streets "
              f"of {w:g} m")
    per_block = math.ceil(n / (nb * nb))
    kx = math.ceil(math.sqrt(per_block))
    ky = math.ceil(per_block / kx)
    layout = GridLayout(s, w, nb, nb, kx, ky)
    lot = min(layout.lot_m)
    check(lot >= p.min_lot_m, "n_buildings", p.n_buildings,
          f"do not fit in {s:g} m x {s:g} m with {w:g} m streets: lots would be "
          f"{lot:.1f} m < min_lot_m {p.min_lot_m:g} m")
    return layout


def _buildings(p: CityParams, layout: GridLayout, rng: np.random.Generator) -> list[BoxSpec]:
    lots = layout.lots()
    chosen = np.sort(rng.choice(len(lots), size=p.n_buildings, replace=False))
    out: list[BoxSpec] = []
    fmin, fmax = p.footprint_fraction
    hmin, hmax = p.height_range_m
    m = p.lot_margin_m
    for lot in lots[chosen]:
        lo = lot[:2] + m
        avail = lot[2:] - m - lo  # usable lot side per axis
        side = avail * rng.uniform(fmin, fmax, size=2)
        corner = lo + (avail - side) * rng.uniform(0.0, 1.0, size=2)
        height = rng.uniform(hmin, hmax)
        # Rounding outward to the file's resolution would let a box leave its lot, so
        # round the corner up and the far side down (a centimetre at most).
        scale = 10.0**_DECIMALS
        x0, y0 = np.ceil(corner * scale) / scale
        x1, y1 = np.floor((corner + side) * scale) / scale
        out.append(BoxSpec((float(x0), float(y0), 0.0, float(x1), float(y1),
                            round(float(height), _DECIMALS))))
    return out


def _ground(p: CityParams, layout: GridLayout, buildings: list[BoxSpec],
            rng: np.random.Generator) -> list[GroundSpec]:
    """Vehicles drawn uniformly over the length of the city's road graph."""
    import shapely

    from sitl_sim.ground.road_params import RoadParams
    from sitl_sim.ground.roads import build_road_graph

    if p.n_ground == 0:
        return []
    footprints = [shapely.box(b.box_m[0], b.box_m[1], b.box_m[3], b.box_m[4]) for b in buildings]
    h = 0.5 * layout.size_m
    try:
        graph = build_road_graph(footprints, (-h, -h, h, h), RoadParams.from_traffic(p.traffic))
    except ValueError as exc:
        raise ProtocolError("n_buildings", f"no road graph to place ground vehicles on: {exc}"
                            ) from None
    pts = graph.sample_points(p.n_ground, rng)
    return [GroundSpec(f"g{k + 1}", (round(float(x), _DECIMALS), round(float(y), _DECIMALS),
                                     p.ground_z_m))
            for k, (x, y) in enumerate(pts)]


def _wrap(angle_rad: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if a == -math.pi else a


def _uavs(p: CityParams, rng: np.random.Generator) -> list[UavSpec]:
    phase = rng.uniform(0.0, 2.0 * math.pi)
    if p.uav_start == "edge":
        radius = 0.5 * p.size_m
        turn = math.pi  # head for the centre
    else:
        radius = p.fleet.loiter_radius_m  # v / omega_max, Eq. 18
        turn = 0.5 * math.pi  # counter-clockwise along the circle
    out = []
    for k in range(p.n_uavs):
        phi = phase + 2.0 * math.pi * k / max(p.n_uavs, 1)
        pos = (round(radius * math.cos(phi), _DECIMALS), round(radius * math.sin(phi), _DECIMALS),
               p.uav_altitude_m + (k % p.n_layers) * p.layer_spacing_m)
        out.append(UavSpec(k + 1, pos, round(_wrap(phi + turn), 6)))
    return out


def _square(cx: float, cy: float, half: float) -> tuple[tuple[float, float], ...]:
    r = _DECIMALS
    return ((round(cx - half, r), round(cy - half, r)), (round(cx + half, r), round(cy - half, r)),
            (round(cx + half, r), round(cy + half, r)), (round(cx - half, r), round(cy + half, r)))


def _airspace(p: CityParams, uavs: list[UavSpec], rng: np.random.Generator) -> Airspace | None:
    if p.keep_in_margin_m is None:
        return None
    h = 0.5 * p.size_m
    keep = _square(0.0, 0.0, h + p.keep_in_margin_m)
    top = p.uav_altitude_m + (min(p.n_layers, max(p.n_uavs, 1)) - 1) * p.layer_spacing_m
    band = (max(0.0, p.uav_altitude_m - p.band_margin_m), top + p.band_margin_m)
    half = 0.5 * p.no_fly_side_m
    starts = np.array([u.position_m[:2] for u in uavs]).reshape(-1, 2)
    zones = []
    for i in range(p.n_no_fly):
        for _ in range(1000):
            c = rng.uniform(-(h - half), h - half, size=2)
            # Distance from each start to the square: beyond its half side on each axis.
            gap = np.maximum(np.abs(starts - c) - half, 0.0)
            if not len(starts) or np.hypot(gap[:, 0], gap[:, 1]).min() >= p.no_fly_clearance_m:
                zones.append(_square(float(c[0]), float(c[1]), half))
                break
        else:
            raise ProtocolError("n_no_fly", f"no room for no-fly zone {i + 1} of {p.n_no_fly} "
                                f"({p.no_fly_side_m:g} m square, {p.no_fly_clearance_m:g} m "
                                "from every UAV start): ask for fewer, or a larger city")
    return Airspace(keep, band, tuple(zones), p.separation)


def generate_city(p: CityParams, rng: np.random.Generator, *, seed: int | None = None
                  ) -> GeneratedCity:
    """A grid city and its scenario for ``p``, drawing only from ``rng``.

    ``seed`` is recorded in the name and description only (the caller made ``rng``).
    """
    layout = plan_layout(p)
    # Separate streams per concern, so adding a vehicle does not move the buildings.
    rng_b, rng_g, rng_u, rng_a = rng.spawn(4)
    buildings = _buildings(p, layout, rng_b)
    ground = _ground(p, layout, buildings, rng_g)
    uavs = _uavs(p, rng_u)
    airspace = _airspace(p, uavs, rng_a)
    tag = f"s{seed}" if seed is not None else "custom"
    name = p.name or f"grid-{p.n_uavs}u{p.n_ground}g{p.n_buildings}b-{tag}"
    bx, by = layout.block_m
    description = (
        f"Generated grid city, {p.size_m:g} m x {p.size_m:g} m, origin "
        f"{p.origin.lat_deg:g} N {p.origin.lon_deg:g} E: {layout.blocks_x} x "
        f"{layout.blocks_y} blocks of {bx:.1f} m x {by:.1f} m "
        f"({layout.lots_x} x {layout.lots_y} lots each) between {p.street_width_m:g} m "
        f"streets; {p.n_buildings} box buildings {p.height_range_m[0]:g}-"
        f"{p.height_range_m[1]:g} m tall; {p.n_ground} ground vehicles on the road "
        f"graph; {p.n_uavs} UAVs at {p.uav_altitude_m:g} m starting at the "
        f"{p.uav_start}; W_d = {p.desired_weight:g}; seed {seed}."
    )
    if airspace is not None:
        description += (
            f" Airspace: keep-in {p.keep_in_margin_m:g} m beyond the city, altitudes "
            f"{airspace.altitude_band_m[0]:g}-{airspace.altitude_band_m[1]:g} m, "
            f"{len(airspace.no_fly_m)} no-fly zone(s), separation "
            f"{p.separation.horizontal_m:g} m / {p.separation.vertical_m:g} m"
            f"{f', {p.n_layers} layers' if p.n_layers > 1 else ''}.")
    h = 0.5 * p.size_m
    scenario = Scenario(
        origin=p.origin,
        radio=p.radio,
        buildings=tuple(buildings),
        ground=tuple(ground),
        uavs=tuple(uavs),
        desired_weight=p.desired_weight,
        fleet=p.fleet,
        planner=p.planner,
        traffic=p.traffic,
        sitl=p.sitl,
        name=name,
        area_m=(-h, -h, h, h),
        airspace=airspace,
        source="<generated>",
    )
    log.info("generated %s: %d buildings in %d lots, %d ground, %d uavs", name,
             len(buildings), layout.n_lots, len(ground), len(uavs))
    return GeneratedCity(scenario, layout, description, seed)


def generated_city_json(city: GeneratedCity) -> dict:
    """The format-v1 JSON object of ``city``, with its description."""
    obj = scenario_to_json(city.scenario)
    return {"version": obj.pop("version"), "name": obj.pop("name"),
            "description": city.description} | obj
