"""Geo-referenced shapes: search areas, keep-out zones and probability regions read from
GeoJSON, KML and QGroundControl `.plan` files, and projected into domain units.

The projection is the live service's (`vehicles.frames.MissionFrame`): east and north metres from
the origin on its ellipsoid height (pymap3d's geodetic → ENU), divided by the scale.

What each file gives (`read_areas`):
- GeoJSON (a FeatureCollection, a Feature or a bare geometry): every Polygon, and the first
  polygon of every MultiPolygon, with its interior rings as holes. A feature whose properties
  say `"keep_out": true` is a keep-out zone; one with a numeric `poa` (or the property named in
  the scenario) is a probability region; the first other one is the search area.
- KML: every Placemark's Polygon (outerBoundaryIs, innerBoundaryIs), the properties from its
  ExtendedData (`<Data name=…><value>` or `<SimpleData name=…>`); a Placemark whose name says
  "keep out", "keep-out" or "no fly" is a keep-out zone too.
- `.plan`: the first inclusion polygon of `geoFence` is the search area; exclusion polygons and
  exclusion circles are keep-out zones. A circle becomes the 32-gon around it (its edges
  touch the circle from outside, so the hole covers all of it).
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

from protocols.tables import ConfigError

GEO_SUFFIXES = (".geojson", ".json", ".kml", ".plan")
CIRCLE_SIDES = 32


@dataclass(frozen=True)
class GeoOrigin:
    """Where domain (0, 0) is, and the metres per domain unit."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    scale_m: float


def east_north_m(lat_deg, lon_deg, origin: GeoOrigin) -> np.ndarray:
    """(N, 2) east and north metres of points from the origin, on the origin's height."""
    lat = np.asarray(lat_deg, dtype=float)
    east, north, _up = pymap3d.geodetic2enu(
        lat, np.asarray(lon_deg, dtype=float), np.full(lat.shape, origin.alt_m),
        origin.lat_deg, origin.lon_deg, origin.alt_m,
    )  # fmt: skip
    return np.column_stack([east, north])


@dataclass(frozen=True)
class GeoShape:
    """A polygon in (lat, lon) degrees: outer ring (M, 2) and holes, with the file's properties."""

    outer: np.ndarray
    holes: tuple[np.ndarray, ...] = ()
    properties: dict = field(default_factory=dict)
    name: str = ""

    def to_domain(self, origin: GeoOrigin) -> tuple[np.ndarray, list[np.ndarray]]:
        def project(ring: np.ndarray) -> np.ndarray:
            return east_north_m(ring[:, 0], ring[:, 1], origin) / origin.scale_m

        return project(self.outer), [project(h) for h in self.holes]


@dataclass(frozen=True)
class GeoAreas:
    """What a file holds: the search area (if any), keep-out zones, and every shape with the
    property values (for probability regions)."""

    area: GeoShape | None
    keep_out: tuple[GeoShape, ...]
    shapes: tuple[GeoShape, ...]


def read_areas(path: Path, field_name: str) -> GeoAreas:
    """Read a GeoJSON, KML or .plan file; raises ConfigError naming `field_name` and the reason."""
    suffix = path.suffix.lower()
    if suffix not in GEO_SUFFIXES:
        raise ConfigError(field_name, f"{path.name}: unknown kind of file (expected one of "
                          f"{', '.join(GEO_SUFFIXES)})")  # fmt: skip
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(field_name, f"file {str(path)!r} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(field_name, f"file {str(path)!r} cannot be read ({err})") from None
    try:
        if suffix == ".kml":
            shapes = _kml(text)
        elif suffix == ".plan":
            return _plan(text)
        else:
            shapes = _geojson(text)
    except _BadFileError as err:
        raise ConfigError(field_name, f"{path.name}: {err}") from None
    if not shapes:
        raise ConfigError(field_name, f"{path.name}: holds no polygon")
    keep_out = tuple(s for s in shapes if _is_keep_out(s))
    others = [s for s in shapes if not _is_keep_out(s)]
    area = next((s for s in others if "poa" not in s.properties), None)
    return GeoAreas(area, keep_out, tuple(shapes))


class _BadFileError(ValueError):
    """A file that is not what it claims; the message says where."""


def _is_keep_out(shape: GeoShape) -> bool:
    flag = shape.properties.get("keep_out", False)
    if isinstance(flag, str):
        flag = flag.strip().lower() in ("1", "true", "yes")
    words = re.sub(r"[-_]", " ", shape.name.lower())
    return bool(flag) or "keep out" in words or "no fly" in words


def _ring(coords: object, where: str, *, lat_first: bool = False) -> np.ndarray:
    """(M, 2) [lat, lon] from a list of positions ([lon, lat, …] unless lat_first)."""
    try:
        arr = np.array([list(c)[:2] for c in coords], dtype=float)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise _BadFileError(f"{where}: not a list of [longitude, latitude] positions") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise _BadFileError(f"{where}: not a list of [longitude, latitude] positions")
    latlon = arr if lat_first else arr[:, ::-1]
    bad = (
        ~np.all(np.isfinite(latlon), axis=1)
        | (np.abs(latlon[:, 0]) > 90)
        | (np.abs(latlon[:, 1]) > 180)
    )
    if bad.any():
        k = int(np.argmax(bad))
        raise _BadFileError(
            f"{where}: position {k} is not a latitude and longitude ({arr[k].tolist()})"
        )
    return latlon


def _json(text: str) -> object:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise _BadFileError(f"not valid JSON ({err})") from None


def _geojson(text: str) -> list[GeoShape]:
    data = _json(text)
    if not isinstance(data, dict):
        raise _BadFileError("not a GeoJSON object")
    if data.get("type") == "FeatureCollection":
        features = data.get("features")
        if not isinstance(features, list):
            raise _BadFileError("FeatureCollection without a 'features' list")
    elif data.get("type") == "Feature":
        features = [data]
    else:
        features = [{"type": "Feature", "geometry": data, "properties": {}}]
    shapes = []
    for k, feature in enumerate(features):
        where = f"features[{k}]"
        if not isinstance(feature, dict):
            raise _BadFileError(f"{where}: not a Feature")
        geometry = feature.get("geometry") or {}
        props = feature.get("properties") or {}
        if not isinstance(props, dict) or not isinstance(geometry, dict):
            raise _BadFileError(f"{where}: properties and geometry must be objects")
        kind, coords = geometry.get("type"), geometry.get("coordinates")
        if kind == "MultiPolygon" and isinstance(coords, list) and coords:
            kind, coords = "Polygon", coords[0]
        if kind != "Polygon":
            continue  # points, lines: markers, not areas
        if not isinstance(coords, list) or not coords:
            raise _BadFileError(f"{where}: a Polygon without coordinates")
        rings = [_ring(ring, f"{where} ring {i}") for i, ring in enumerate(coords)]
        name = str(props.get("name", ""))
        shapes.append(GeoShape(rings[0], tuple(rings[1:]), props, name))
    return shapes


def _kml(text: str) -> list[GeoShape]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise _BadFileError(f"not valid KML ({err})") from None
    # Namespaces differ between KML 2.2 and Google's extensions: match on local names.
    for el in root.iter():
        el.tag = el.tag.rsplit("}", 1)[-1]
    shapes = []
    for k, mark in enumerate(root.iter("Placemark")):
        name = (mark.findtext("name") or "").strip()
        props: dict = {}
        for data in mark.iter("Data"):
            props[data.get("name", "")] = _number_or_text(data.findtext("value") or "")
        for data in mark.iter("SimpleData"):
            props[data.get("name", "")] = _number_or_text(data.text or "")
        for polygon in mark.iter("Polygon"):
            where = f"Placemark {k} ({name or 'unnamed'})"
            outer = polygon.find("outerBoundaryIs/LinearRing/coordinates")
            if outer is None or not (outer.text or "").strip():
                raise _BadFileError(f"{where}: a Polygon without outerBoundaryIs coordinates")
            holes = [
                _kml_ring(c.text or "", f"{where} inner ring {i}")
                for i, c in enumerate(polygon.findall("innerBoundaryIs/LinearRing/coordinates"))
            ]
            shapes.append(GeoShape(_kml_ring(outer.text, where), tuple(holes), props, name))
    return shapes


def _kml_ring(text: str, where: str) -> np.ndarray:
    try:
        coords = [[float(v) for v in tup.split(",")] for tup in text.split()]
    except ValueError:
        raise _BadFileError(
            f"{where}: coordinates must be 'longitude,latitude[,altitude]'"
        ) from None
    return _ring(coords, where)


def _number_or_text(value: str) -> float | str:
    try:
        return float(value)
    except ValueError:
        return value.strip()


def _plan(text: str) -> GeoAreas:
    data = _json(text)
    fence = data.get("geoFence") if isinstance(data, dict) else None
    if not isinstance(fence, dict):
        raise _BadFileError(
            "no geoFence (draw the area as a GeoFence inclusion polygon in QGroundControl)"
        )
    area, keep_out, shapes = None, [], []
    for k, item in enumerate(fence.get("polygons") or []):
        where = f"geoFence.polygons[{k}]"
        if not isinstance(item, dict):
            raise _BadFileError(f"{where}: not an object")
        shape = GeoShape(_ring(item.get("polygon") or [], where, lat_first=True), name=where)
        shapes.append(shape)
        if item.get("inclusion", True):
            area = area or shape
        else:
            keep_out.append(shape)
    for k, item in enumerate(fence.get("circles") or []):
        where = f"geoFence.circles[{k}]"
        circle = item.get("circle") if isinstance(item, dict) else None
        try:
            lat, lon = (float(v) for v in circle["center"])  # type: ignore[index]
            radius = float(circle["radius"])  # type: ignore[index]
        except (TypeError, KeyError, ValueError):
            raise _BadFileError(
                f"{where}: needs circle.center [lat, lon] and circle.radius"
            ) from None
        if not (radius > 0 and math.isfinite(radius)):
            raise _BadFileError(f"{where}: radius must be > 0 metres, got {radius:g}")
        if item.get("inclusion", False):
            raise _BadFileError(f"{where}: inclusion circles are not supported; draw a polygon")
        keep_out.append(GeoShape(_circle(lat, lon, radius), name=where))
    if area is None:
        raise _BadFileError("geoFence has no inclusion polygon (the search area)")
    return GeoAreas(area, tuple(keep_out), tuple(shapes))


def _circle(lat: float, lon: float, radius_m: float) -> np.ndarray:
    """The CIRCLE_SIDES-gon circumscribing the circle, as (lat, lon) vertices."""
    angles = np.linspace(0.0, 2.0 * np.pi, CIRCLE_SIDES, endpoint=False)
    reach = radius_m / math.cos(math.pi / CIRCLE_SIDES)
    lat2, lon2, _ = pymap3d.enu2geodetic(reach * np.cos(angles), reach * np.sin(angles),
                                         np.zeros(CIRCLE_SIDES), lat, lon, 0.0)  # fmt: skip
    return np.column_stack([lat2, lon2])
