"""The scenario's [domain] (a rectangle, a polygon with holes, or a geo file) and the region
density (`[density] kind = "polygons"`).

    [domain]                          # one of:
    x = [-1.6, 1.6]                   #   a rectangle, domain units
    y = [-1.0, 1.0]
    polygon = [[0, 0], [4, 0], …]     #   a polygon, domain units, either way round,
    holes = [[[1, 1], [2, 1], …]]     #   with keep-out zones
    file = "area.geojson"             #   a search area in latitude/longitude (.geojson, .kml,
                                      #   .plan; see `geo`), its keep-out zones as holes,
    origin = [lat, lon, alt]          #   projected through this origin and scale; without
    scale = 10.0                      #   them, the [mission]'s

    [density]
    kind = "polygons"
    background = 0.0                  # weight outside every region
    file = "area.geojson"             # the regions: features with a numeric `poa` …
    property = "poa"
    [[density.regions]]               # … or inline, domain units
    polygon = [[…], …]
    holes = []
    weight = 0.4
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.config.geo import GeoOrigin, read_areas
from groundstation.coverage.density import Regions
from groundstation.coverage.domain import Domain, Polygon, Rect
from groundstation.coverage.polygons import ShapeError, polygon_domain
from protocols.tables import ConfigError, Table, check_number


def parse_domain(t: Table, base: Path, mission: Table | None) -> tuple[Domain, GeoOrigin | None]:
    """The domain, and the geo origin it was projected with (None for one in domain units)."""
    given = [k for k in ("x", "polygon", "file") if t.has(k)] + (["y"] if t.has("y") else [])
    kinds = {"x": "x/y", "y": "x/y", "polygon": "polygon", "file": "file"}
    if len({kinds[k] for k in given}) > 1:
        raise ConfigError(t.path, "give one of x/y, polygon or file, not several")
    if t.has("file"):
        areas = read_areas(base / t.string("file"), t.field("file"))
        origin = geo_origin(t, mission)
        if areas.area is None:
            raise ConfigError(t.field("file"), "holds no search area (a polygon that is neither "
                              "keep_out nor a probability region with a 'poa')")  # fmt: skip
        outer, holes = areas.area.to_domain(origin)
        holes += [zone.to_domain(origin)[0] for zone in areas.keep_out]
        t.finish()
        try:
            return polygon_domain(outer, holes), origin
        except ShapeError as err:
            raise ConfigError(t.field("file"), f"{err} (domain units after projection)") from None
    if t.has("polygon"):
        outer = t.raw("polygon")
        holes = t.raw("holes", [])
        if not isinstance(holes, list):
            raise ConfigError(t.field("holes"), "must be a list of rings [[[x, y], …], …]")
        t.finish()
        return _polygon(outer, holes, t.field("polygon"), t.field("holes")), None
    bounds = []
    for axis in ("x", "y"):
        lo, hi = t.array(axis, (2,))
        if not lo < hi:
            raise ConfigError(
                t.field(axis), f"must be [low, high] with low < high, got [{lo:g}, {hi:g}]"
            )
        bounds += [float(lo), float(hi)]
    t.finish()
    return Rect(*bounds), None


def _polygon(outer: object, holes: list, outer_field: str, holes_field: str) -> Polygon:
    try:
        return polygon_domain(outer, holes)  # type: ignore[arg-type]
    except (ShapeError, ValueError, TypeError) as err:
        text = str(err)
        if text.startswith("holes["):
            raise ConfigError(holes_field + text[len("holes") :].split(":")[0],
                              text.split(": ", 1)[-1]) from None  # fmt: skip
        raise ConfigError(outer_field, text.removeprefix("polygon: ")) from None


def geo_origin(t: Table, mission: Table | None) -> GeoOrigin:
    """`origin` and `scale` from this table, else from [mission]."""
    source = t if t.has("origin") else mission
    if source is None or not source.has("origin"):
        raise ConfigError(t.field("origin"), "a geo file needs origin = [lat, lon, alt] and "
                          "scale here, or a [mission] with them")  # fmt: skip
    origin = source.array("origin", (3,))
    check_number(origin[0], source.field("origin") + "[0]", ge=-90.0, le=90.0)
    check_number(origin[1], source.field("origin") + "[1]", ge=-180.0, le=180.0)
    scale = source.number("scale", gt=0.0)
    return GeoOrigin(float(origin[0]), float(origin[1]), float(origin[2]), scale)


def parse_regions(
    t: Table, domain: Domain, base: Path, origin: GeoOrigin | None, mission: Table | None
) -> Regions:
    """[density] kind = "polygons": regions from a geo file's `poa` features, or inline."""
    background = t.number("background", 0.0, ge=0.0)
    polygons, weights = [], []
    if t.has("file"):
        prop = t.string("property", "poa")
        path = base / t.string("file")
        areas = read_areas(path, t.field("file"))
        origin = origin or geo_origin(t, mission)
        for k, shape in enumerate(areas.shapes):
            value = shape.properties.get(prop)
            if value is None or isinstance(value, bool):
                continue
            where = f"{t.field('file')} ({path.name}, polygon {k} {shape.name!r})"
            if isinstance(value, str) or not value >= 0 or not np.isfinite(value):
                raise ConfigError(where, f"{prop} must be a number ≥ 0, got {value!r}")
            outer, holes = shape.to_domain(origin)
            try:
                polygons.append(polygon_domain(outer, holes))
            except ShapeError as err:
                raise ConfigError(where, str(err)) from None
            weights.append(float(value))
        if not polygons:
            raise ConfigError(t.field("file"), f"{path.name}: no polygon has a numeric {prop!r}")
    else:
        items = t.raw("regions")
        if not isinstance(items, list) or not items:
            raise ConfigError(t.field("regions"), "must be a non-empty array of tables "
                              "([[density.regions]]), or give file")  # fmt: skip
        for k, item in enumerate(items):
            r = Table(item, f"{t.field('regions')}[{k}]")
            weights.append(r.number("weight", ge=0.0))
            holes = r.raw("holes", [])
            polygons.append(_polygon(r.raw("polygon"), holes, r.field("polygon"),
                                     r.field("holes")))  # fmt: skip
            r.finish()
    t.finish()
    return Regions(domain, tuple(polygons), np.array(weights), background)
