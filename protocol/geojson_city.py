"""GeoJSON building footprints (WGS84 lon/lat, RFC 7946) as extruded prisms.

Theory of operation. Each Feature of a FeatureCollection with a Polygon or MultiPolygon
geometry is one building. Its rings are taken to the local ENU frame through the
scenario origin (`protocol.geodesy`, exact ellipsoidal transform, at the origin's
altitude) and extruded from the base height to the building height. Heights are metres
above the origin's altitude (z = 0): the height comes from the property named by the
spec (``height`` by default) or the spec's default, the base from ``min_height``
(the OpenStreetMap / Mapbox convention) or 0. A polygon with holes, or a multipolygon,
is one `Prism` with several rings, whose inside is the even-odd interior of the rings.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from protocol.buildings import Prism
from protocol.errors import ScenarioError, fmt_value
from protocol.geodesy import enu_from_geodetic
from protocol.scenario import Origin

__all__ = ["load_geojson", "read_geojson"]


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _polygons(geom: object, where: str) -> list[list[list]]:
    """The coordinate arrays of the polygons of a Polygon / MultiPolygon geometry."""
    if not isinstance(geom, dict):
        raise ScenarioError(where, f"expected a geometry object, got {fmt_value(geom)}")
    kind = geom.get("type")
    coords = geom.get("coordinates")
    if kind == "Polygon":
        polys = [coords]
    elif kind == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise ScenarioError(f"{where}.coordinates", "expected a non-empty list of polygons")
        polys = coords
    else:
        raise ScenarioError(
            f"{where}.type", f"expected Polygon or MultiPolygon, got {fmt_value(kind)}"
        )
    for k, poly in enumerate(polys):
        if not isinstance(poly, list) or not poly:
            raise ScenarioError(f"{where}.coordinates", f"polygon {k} has no rings")
    return polys


def _ring_lonlat(ring: object, where: str) -> np.ndarray:
    if not isinstance(ring, list) or len(ring) < 4:
        raise ScenarioError(where, "a linear ring needs at least 4 positions (first = last)")
    for j, pos in enumerate(ring):
        if (
            not isinstance(pos, list)
            or len(pos) not in (2, 3)
            or not all(_number(c) for c in pos)
        ):
            raise ScenarioError(f"{where}[{j}]", f"expected [lon, lat], got {fmt_value(pos)}")
    ll = np.array([pos[:2] for pos in ring], dtype=np.float64)
    if np.array_equal(ll[0], ll[-1]):
        ll = ll[:-1]  # RFC 7946 closes rings explicitly; Prism rings are implicitly closed
    if (np.abs(ll[:, 0]) > 180).any() or (np.abs(ll[:, 1]) > 90).any():
        raise ScenarioError(where, "longitude/latitude out of range (is the file in WGS84?)")
    return ll


def read_geojson(
    obj: object,
    origin: Origin,
    *,
    height_property: str = "height",
    default_height_m: float | None = None,
    base_property: str = "min_height",
    where: str = "geojson",
) -> list[tuple[str, Prism]]:
    """(label, Prism) for every feature of a decoded GeoJSON FeatureCollection."""
    from shapely.geometry import MultiPolygon, Polygon
    from shapely.validation import explain_validity

    if not isinstance(obj, dict) or obj.get("type") != "FeatureCollection":
        raise ScenarioError(where, "expected a GeoJSON FeatureCollection")
    features = obj.get("features")
    if not isinstance(features, list):
        raise ScenarioError(f"{where}.features", "expected a list of features")
    out: list[tuple[str, Prism]] = []
    for i, feat in enumerate(features):
        fw = f"{where}.features[{i}]"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise ScenarioError(fw, "expected a Feature object")
        props = feat.get("properties") or {}
        if not isinstance(props, dict):
            raise ScenarioError(f"{fw}.properties", "expected an object")
        height = props.get(height_property, default_height_m)
        if height is None:
            raise ScenarioError(
                f"{fw}.properties.{height_property}", "missing, and the spec gives no default"
            )
        base = props.get(base_property, 0.0)
        if base is None:
            base = 0.0
        for name, value in ((height_property, height), (base_property, base)):
            if not _number(value):
                raise ScenarioError(
                    f"{fw}.properties.{name}", f"expected a finite number, got {fmt_value(value)}"
                )
        if not float(height) > float(base):
            raise ScenarioError(
                f"{fw}.properties.{height_property}",
                f"height {height:g} m must exceed the base {base:g} m",
            )
        rings: list[np.ndarray] = []
        shapes: list = []
        for k, poly in enumerate(_polygons(feat.get("geometry"), f"{fw}.geometry")):
            enu_rings = []
            for r, ring in enumerate(poly):
                ll = _ring_lonlat(ring, f"{fw}.geometry.coordinates[{k}][{r}]")
                e, n, _ = enu_from_geodetic(ll[:, 1], ll[:, 0], origin.alt_m, origin)
                enu_rings.append(np.column_stack([e, n]))
            shape = Polygon(enu_rings[0], enu_rings[1:])
            if not shape.is_valid or shape.area <= 0:
                raise ScenarioError(
                    f"{fw}.geometry", f"polygon {k} is not valid: {explain_validity(shape)}"
                )
            rings.extend(enu_rings)
            shapes.append(shape)
        if len(shapes) > 1 and not MultiPolygon(shapes).is_valid:
            reason = explain_validity(MultiPolygon(shapes))
            raise ScenarioError(
                f"{fw}.geometry", f"the polygons of the MultiPolygon overlap: {reason}"
            )
        fid = feat.get("id")
        label = str(fid) if isinstance(fid, str | int) and not isinstance(fid, bool) else fw
        out.append((label, Prism(tuple(rings), float(base), float(height))))
    return out


def load_geojson(
    path: Path | str,
    origin: Origin,
    *,
    height_property: str = "height",
    default_height_m: float | None = None,
    where: str = "geojson",
) -> list[tuple[str, Prism]]:
    """Read a GeoJSON file; see `read_geojson`."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(where, f"cannot read {p}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(where, f"{p} is not valid JSON: {exc}") from None
    return read_geojson(
        obj, origin, height_property=height_property, default_height_m=default_height_m,
        where=where,
    )
