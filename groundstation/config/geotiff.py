"""GeoTIFF probability maps (`[density] kind = "raster"`, `file = "MAP.tif"`), read with tifffile.

Supported: one band, in geographic WGS 84 coordinates (EPSG:4326, the CRS search planners and
GIS exports use for latitude/longitude grids), georeferenced by a tie point and a pixel scale
(ModelTiepointTag, ModelPixelScaleTag). The pixel centres become the samples of a bounded
`Raster` (φ = 0 outside the grid), its south-west and north-east centres projected through the
mission's origin (`geo.east_north_m`), rows turned to run north. Anything else (a projected CRS,
a rotation matrix, several bands, negative or non-finite values) is refused with the reason.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.config.geo import GeoOrigin, east_north_m
from groundstation.coverage.density import Raster
from groundstation.coverage.domain import Rect
from protocols.tables import ConfigError

_PIXEL_SCALE, _TIEPOINT, _TRANSFORM, _GEOKEYS = 33550, 33922, 34264, 34735
_GEOGRAPHIC_TYPE, _PROJECTED_TYPE, _WGS84 = 2048, 3072, 4326


def geotiff_raster(path: Path, field: str, origin: GeoOrigin) -> Raster:
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages.first
            tags = {tag.code: tag.value for tag in page.tags.values()}
            values = page.asarray()
    except FileNotFoundError:
        raise ConfigError(field, f"file {str(path)!r} not found") from None
    except (OSError, ValueError, tifffile.TiffFileError) as err:
        raise ConfigError(field, f"{path.name}: not a readable TIFF ({err})") from None
    if _TRANSFORM in tags:
        raise ConfigError(field, f"{path.name}: a rotated grid (ModelTransformationTag) is not "
                          "supported; save it north-up")  # fmt: skip
    if _PIXEL_SCALE not in tags or _TIEPOINT not in tags:
        raise ConfigError(field, f"{path.name}: not georeferenced (no tie point and pixel scale)")
    keys = _geokeys(tags.get(_GEOKEYS, ()))
    if keys.get(_PROJECTED_TYPE) is not None or keys.get(_GEOGRAPHIC_TYPE, _WGS84) != _WGS84:
        crs = keys.get(_PROJECTED_TYPE) or keys.get(_GEOGRAPHIC_TYPE)
        raise ConfigError(field, f"{path.name}: CRS EPSG:{crs} is not supported; reproject it to "
                          "EPSG:4326 (latitude/longitude)")  # fmt: skip
    grid = np.asarray(values, dtype=float)
    if grid.ndim != 2 or min(grid.shape) < 2:
        raise ConfigError(field, f"{path.name}: must be one band of at least 2 × 2, not "
                          f"{grid.shape}")  # fmt: skip
    if not np.all(np.isfinite(grid)) or np.any(grid < 0) or not np.any(grid > 0):
        raise ConfigError(field, f"{path.name}: values must be finite, ≥ 0 and not all zero")
    i, j, _k, lon0, lat0, _z = (float(v) for v in tags[_TIEPOINT][:6])
    sx, sy = (float(v) for v in tags[_PIXEL_SCALE][:2])
    if not (sx > 0 and sy > 0):
        raise ConfigError(field, f"{path.name}: pixel scale must be positive, got {sx}, {sy}")
    rows, cols = grid.shape
    # Pixel (c, r) covers [c, c+1) × [r, r+1) from the tie point (pixel-is-area): centres at +½.
    west = lon0 + (0.5 - i) * sx
    east = west + (cols - 1) * sx
    north = lat0 - (0.5 - j) * sy
    south = north - (rows - 1) * sy
    corners = east_north_m([south, north], [west, east], origin) / origin.scale_m
    (x0, y0), (x1, y1) = corners
    return Raster(Rect(x0, x1, y0, y1), np.flipud(grid), bounded=True)


def _geokeys(directory) -> dict[int, int]:
    """The GeoKeyDirectory's short-valued keys (the CRS codes)."""
    d = [int(v) for v in directory]
    return {d[k]: d[k + 3] for k in range(4, 4 + 4 * (d[3] if len(d) > 3 else 0), 4)
            if k + 3 < len(d) and d[k + 1] == 0}  # fmt: skip
