"""`relay-sim scenario`: generate a seeded grid city and write it as a scenario file.

    relay-sim scenario --seed 1 --uavs 3 --ground 12 --buildings 30 -o city.json

The city is a street grid of box buildings (`sitl_sim.citygen`); ground vehicles start
on its road graph, UAVs at the edge or the centre. The radio, fleet, planner, traffic
and SITL parameters take the paper's defaults (Tables 1 and 2), except the planner's
floor on beta, `--min-beta` (ours, default 2; 0 is the paper): with 0 a network with no
link above W_d leaves the NMPC cost flat, and the UAVs drift off until weak links
return (`relay-sim experiment beyond-beta`). The same arguments give the same file,
byte for byte. A bad argument prints one error line and exits with 2.

The scenario gets an airspace (docs/SCENARIO.md), which every planner keeps as a hard
constraint: a keep-in square `--keep-in-margin-m` beyond the city (250 m: the planner's
turn-back margin of about 110 m still leaves a relay room to circle at the city's
edge), an altitude band 40 m around the UAV layers, `--no-fly-zones` square zones of
150 m in the city, and a separation of `--separation-m` horizontally or
`--vertical-separation-m` vertically. `--layers N` spreads the UAVs over N altitude
layers 20 m apart (horizontal separation holds even when they all share one layer).
`--no-airspace` writes the paper's unconstrained scene.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from protocol.errors import ProtocolError
from protocol.links.cli import add_subcommand

__all__ = ["add_parser", "run", "params_from_args"]

log = logging.getLogger(__name__)


_FLAGS = {"size_m": "--size-m", "n_buildings": "--buildings", "n_ground": "--ground",
          "n_uavs": "--uavs", "street_width_m": "--street-width-m",
          "height_range_m": "--height-min-m/--height-max-m",
          "uav_altitude_m": "--altitude-m", "desired_weight": "--desired-weight",
          "keep_in_margin_m": "--keep-in-margin-m", "n_no_fly": "--no-fly-zones",
          "n_layers": "--layers", "horizontal_m": "--separation-m",
          "vertical_m": "--vertical-separation-m", "layer_spacing_m": "--layers"}


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "scenario", "generate a seeded grid-city scenario file", __doc__)
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--uavs", type=int, default=3, help="number of UAVs (default 3)")
    p.add_argument("--ground", type=int, default=12, help="number of ground vehicles (12)")
    p.add_argument("--buildings", type=int, default=30, help="number of buildings (30)")
    p.add_argument("--size-m", type=float, default=1000.0,
                   help="side of the square city in metres (1000)")
    p.add_argument("--street-width-m", type=float, default=20.0,
                   help="width of the streets between blocks (20)")
    p.add_argument("--height-min-m", type=float, default=10.0, help="lowest building (10)")
    p.add_argument("--height-max-m", type=float, default=60.0, help="tallest building (60)")
    p.add_argument("--altitude-m", type=float, default=100.0, help="UAV start altitude (100)")
    p.add_argument("--uav-start", choices=("edge", "centre"), default="edge",
                   help="UAVs start on the city's edge heading in, or circling its centre")
    p.add_argument("--desired-weight", type=float, default=20.0,
                   help="W_d = -ln(P_d), Eq. 12 (default 20, Sec. 5.1.1)")
    p.add_argument("--min-beta", type=int, default=2,
                   help="floor on the planner's beta in J_mGMC (ours; default 2, "
                        "0 = the paper's Eq. 16 as printed)")
    p.add_argument("--keep-in-margin-m", type=float, default=250.0,
                   help="keep-in: the city square grown by this much (default 250)")
    p.add_argument("--no-fly-zones", type=int, default=1,
                   help="square 150 m no-fly zones in the city (default 1)")
    p.add_argument("--separation-m", type=float, default=50.0,
                   help="horizontal separation between relays (default 50)")
    p.add_argument("--vertical-separation-m", type=float, default=15.0,
                   help="vertical separation that also counts as separated (default 15)")
    p.add_argument("--layers", type=int, default=1,
                   help="altitude layers, 20 m apart, dealt to the UAVs in turn (default 1)")
    p.add_argument("--no-airspace", action="store_true",
                   help="no keep-in, no-fly zones or separation (the paper's setting)")
    p.add_argument("--origin-lat-deg", type=float, default=None,
                   help="WGS84 latitude of the ENU origin (default: Delft)")
    p.add_argument("--origin-lon-deg", type=float, default=None,
                   help="WGS84 longitude of the ENU origin (default: Delft)")
    p.add_argument("--name", default="", help="scenario name (default: derived)")
    p.add_argument("-o", "--output", required=True, help="output file, or - for stdout")
    return p


def params_from_args(args: argparse.Namespace):
    """The `CityParams` of parsed arguments; raises ProtocolError naming the bad flag."""
    from protocol.airspace import Separation
    from protocol.params import PlannerParams
    from protocol.scenario import Origin
    from sitl_sim.citygen import DEFAULT_ORIGIN, CityParams

    lat = DEFAULT_ORIGIN.lat_deg if args.origin_lat_deg is None else args.origin_lat_deg
    lon = DEFAULT_ORIGIN.lon_deg if args.origin_lon_deg is None else args.origin_lon_deg
    if not -90.0 <= lat <= 90.0:
        raise ProtocolError("--origin-lat-deg", f"must be in [-90, 90], got {lat:g}")
    if not -180.0 <= lon <= 180.0:
        raise ProtocolError("--origin-lon-deg", f"must be in [-180, 180], got {lon:g}")
    if isinstance(args.min_beta, bool) or args.min_beta < 0:
        raise ProtocolError("--min-beta", f"must be an integer >= 0, got {args.min_beta}")
    airspace = not args.no_airspace
    try:
        separation = Separation(args.separation_m, args.vertical_separation_m)
        return CityParams(
            size_m=args.size_m,
            n_buildings=args.buildings,
            n_ground=args.ground,
            n_uavs=args.uavs,
            street_width_m=args.street_width_m,
            height_range_m=(args.height_min_m, args.height_max_m),
            uav_altitude_m=args.altitude_m,
            uav_start=args.uav_start,
            desired_weight=args.desired_weight,
            origin=Origin(lat, lon, 0.0),
            name=args.name,
            planner=PlannerParams(min_beta=args.min_beta),
            n_layers=args.layers,
            keep_in_margin_m=args.keep_in_margin_m if airspace else None,
            n_no_fly=args.no_fly_zones if airspace else 0,
            separation=separation,
        )
    except ProtocolError as exc:
        raise ProtocolError(_FLAGS.get(exc.path, exc.path), exc.message) from None


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from protocol.scenario import parse_scenario
    from sitl_sim.citygen import generate_city, generated_city_json

    params = params_from_args(args)
    if args.seed < 0:
        raise ProtocolError("--seed", f"must be >= 0, got {args.seed}")
    try:
        city = generate_city(params, np.random.default_rng(args.seed), seed=args.seed)
    except ProtocolError as exc:
        raise ProtocolError(_FLAGS.get(exc.path, exc.path), exc.message) from None
    obj = generated_city_json(city)
    parse_scenario(obj)  # never write a file the loader would refuse
    text = json.dumps(obj, indent=2) + "\n"
    if args.output == "-":
        sys.stdout.write(text)
    else:
        out = Path(args.output)
        try:
            out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ProtocolError("--output", f"cannot write {out}: {exc.strerror}") from None
        log.info("wrote %s: %s", out, city.description)
    return 0
