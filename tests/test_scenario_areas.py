"""Search areas from files (GeoJSON, KML, QGroundControl .plan) and inline polygons in scenario
files: what loads, what is refused and how it is named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.geo import CIRCLE_SIDES, GeoOrigin, east_north_m, read_areas
from groundstation.config.scenario import load_scenario
from groundstation.coverage.density import Regions
from groundstation.coverage.domain import Polygon
from groundstation.coverage.engine import evaluate
from protocols.tables import ConfigError

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
EXAMPLE = SCENARIOS / "hillside-search.toml"
ORIGIN = GeoOrigin(-35.363262, 149.165237, 584.0, 10.0)

HEAD = """
[sensing]
half_angle_deg = 35.0
[[robots]]
position = [{x}, {y}, 0.5]
"""


def scenario(tmp_path: Path, domain: str, density: str = 'kind = "uniform"', x=0.5, y=0.5):
    path = tmp_path / "s.toml"
    path.write_text(f"[domain]\n{domain}\n[density]\n{density}\n" + HEAD.format(x=x, y=y))
    return path


def refused(path: Path) -> str:
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    return str(err.value)


def test_the_example_flies_a_polygon_with_its_pond_and_three_segments() -> None:
    s = load_scenario(EXAMPLE)
    assert isinstance(s.problem.domain, Polygon)
    assert len(s.problem.domain.holes) == 1
    density = s.problem.density
    assert isinstance(density, Regions)
    assert sorted(density.weights.tolist()) == [0.15, 0.35, 0.45]
    assert s.data_files == ("hillside-search.geojson",)
    # About 1 300 m² less the pond's 50, at 100 m² per square domain unit.
    assert 12 < s.problem.domain.area < 13


def test_the_plan_twin_is_the_same_fence_as_the_geojson(tmp_path: Path) -> None:
    geojson = load_scenario(EXAMPLE).problem.domain
    text = EXAMPLE.read_text().replace('file = "hillside-search.geojson"\n\n[density]',
                                       'file = "hillside-search.plan"\n\n[density]')  # fmt: skip
    twin = SCENARIOS / "hillside-search.plan"
    (tmp_path / twin.name).write_bytes(twin.read_bytes())
    (tmp_path / "hillside-search.geojson").write_bytes((SCENARIOS / "hillside-search.geojson")
                                                       .read_bytes())  # fmt: skip
    (tmp_path / "s.toml").write_text(text)
    plan = load_scenario(tmp_path / "s.toml").problem.domain
    for a, b in zip(geojson.rings, plan.rings, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_kml_gives_what_the_geojson_gives(tmp_path: Path) -> None:
    features = json.loads((SCENARIOS / "hillside-search.geojson").read_text())["features"]
    marks = []
    for f in features:
        ring = " ".join(f"{lon},{lat},0" for lon, lat in f["geometry"]["coordinates"][0])
        props = f["properties"]
        name = props["name"] + (" (keep out)" if props.get("keep_out") else "")
        data = (f'<ExtendedData><Data name="poa"><value>{props["poa"]}</value></Data>'
                "</ExtendedData>") if "poa" in props else ""  # fmt: skip
        marks.append(f"<Placemark><name>{name}</name>{data}<Polygon><outerBoundaryIs>"
                     f"<LinearRing><coordinates>{ring}</coordinates></LinearRing>"
                     "</outerBoundaryIs></Polygon></Placemark>")  # fmt: skip
    kml = ('<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
           + "".join(marks) + "</Document></kml>")  # fmt: skip
    (tmp_path / "area.kml").write_text(kml)
    text = EXAMPLE.read_text().replace("hillside-search.geojson", "area.kml")
    (tmp_path / "s.toml").write_text(text)
    from_kml = load_scenario(tmp_path / "s.toml").problem
    from_json = load_scenario(EXAMPLE).problem
    for a, b in zip(from_json.domain.rings, from_kml.domain.rings, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_array_equal(from_json.density.weights, from_kml.density.weights)


def test_a_plan_exclusion_circle_is_a_hole_covering_the_whole_circle(tmp_path: Path) -> None:
    square = [[-35.3635, 149.1650], [-35.3635, 149.1655], [-35.3630, 149.1655],
              [-35.3630, 149.1650]]  # fmt: skip
    centre, radius_m = (-35.36325, 149.16525), 8.0
    plan = {
        "fileType": "Plan",
        "geoFence": {
            "polygons": [{"inclusion": True, "polygon": square}],
            "circles": [{"inclusion": False, "circle": {"center": centre, "radius": radius_m}}],
        },
    }
    (tmp_path / "f.plan").write_text(json.dumps(plan))
    areas = read_areas(tmp_path / "f.plan", "domain.file")
    assert len(areas.keep_out) == 1
    hole = Polygon(east_north_m(*areas.keep_out[0].outer.T, ORIGIN))
    assert len(hole.outer) == CIRCLE_SIDES
    c = east_north_m(*centre, ORIGIN)[0]
    theta = np.linspace(0, 2 * np.pi, 720)
    circle = c + radius_m * np.column_stack([np.cos(theta), np.sin(theta)])
    assert np.all(hole.contains(circle * 0.9999 + c * 0.0001))
    domain = 'file = "f.plan"\norigin = [-35.363262, 149.165237, 584.0]\nscale = 10.0'
    x, y = c / 10.0
    assert refused(scenario(tmp_path, domain, x=x, y=y)).endswith("is in a keep-out zone")


@pytest.mark.parametrize(
    ("domain", "message"),
    [
        ("polygon = [[0, 0], [1, 1], [1, 0], [0, 1]]",
         "domain.polygon: self-intersecting: edge 0–1 crosses edge 2–3 at (0.5, 0.5)"),
        ("polygon = [[0, 0], [2, 0]]",
         "domain.polygon: has 2 distinct vertices; a polygon needs at least 3"),
        ("polygon = [[0, 0], [2, 0], [2, 2], [0, 2]]\nholes = [[[3, 3], [4, 3], [4, 4]]]",
         "domain.holes[0]: vertex 0 (3, 3) is not inside the polygon"),
        ("x = [0, 2]\npolygon = [[0, 0], [2, 0], [2, 2]]",
         "domain: give one of x/y, polygon or file, not several"),
        ('file = "area.shp"', "domain.file: area.shp: unknown kind of file"),
        ('file = "none.geojson"\norigin = [0, 0, 0]\nscale = 1.0', "domain.file: file "),
        ('file = "a.geojson"', "domain.origin: a geo file needs origin"),
    ],
)  # fmt: skip
def test_a_broken_domain_is_refused_in_one_line_naming_the_field(tmp_path, domain, message):
    (tmp_path / "a.geojson").write_text('{"type": "Polygon", "coordinates": [[[0,0],[0,1],[1,1]]]}')
    text = refused(scenario(tmp_path, domain))
    assert text.startswith(message), text
    assert "\n" not in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"type": "FeatureCollection", "features": []}', "holds no polygon"),
        ('{"type": "Polygon", "coordinates": [[[0, 0], [0, 100], [1, 1]]]}',
         "features[0] ring 0: position 1 is not a latitude and longitude ([0.0, 100.0])"),
        ('{"type": "Polygon", "coordinates": [[[149.1650, -35.3630], [149.1655, -35.3635], '
         '[149.1650, -35.3635], [149.1655, -35.3630]]]}',
         "self-intersecting: edge 0–1 crosses edge 2–3"),
    ],
)  # fmt: skip
def test_a_broken_geojson_is_refused_with_the_reason(tmp_path, content, message):
    (tmp_path / "a.geojson").write_text(content)
    domain = 'file = "a.geojson"\norigin = [-35.363262, 149.165237, 584.0]\nscale = 10.0'
    text = refused(scenario(tmp_path, domain))
    assert text.startswith("domain.file: "), text
    assert message in text, text


def test_a_plan_without_an_inclusion_polygon_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f.plan").write_text('{"fileType": "Plan", "geoFence": {"polygons": []}}')
    domain = 'file = "f.plan"\norigin = [0, 0, 0]\nscale = 1.0'
    assert "geoFence has no inclusion polygon" in refused(scenario(tmp_path, domain))


def test_region_densities_refuse_what_cannot_weigh(tmp_path: Path) -> None:
    square = "polygon = [[0, 0], [4, 0], [4, 4], [0, 4]]"
    zero = ('kind = "polygons"\n[[density.regions]]\npolygon = [[0, 0], [1, 0], [1, 1]]\n'
            "weight = 0.0")  # fmt: skip
    assert refused(scenario(tmp_path, square, zero)).startswith(
        "density: is zero everywhere in the domain"
    )
    negative = zero.replace("weight = 0.0", "weight = -1.0")
    assert refused(scenario(tmp_path, square, negative)).startswith("density.regions[0].weight")
    bent = zero.replace("[[0, 0], [1, 0], [1, 1]]", "[[0, 0], [1, 1], [1, 0], [0, 1]]")
    assert refused(scenario(tmp_path, square, bent)).startswith(
        "density.regions[0].polygon: self-intersecting"
    )
    (tmp_path / "r.geojson").write_text('{"type": "Polygon", "coordinates": [[[0,0],[0,1],[1,1]]]}')
    from_file = 'kind = "polygons"\nfile = "r.geojson"\norigin = [0, 0, 0]\nscale = 1.0'
    assert "no polygon has a numeric 'poa'" in refused(scenario(tmp_path, square, from_file))


def test_a_robot_in_a_hole_or_outside_is_named(tmp_path: Path) -> None:
    domain = (
        "polygon = [[0, 0], [4, 0], [4, 4], [0, 4]]\nholes = [[[1, 1], [2, 1], [2, 2], [1, 2]]]"
    )
    assert refused(scenario(tmp_path, domain, x=1.5, y=1.5)) == (
        "robots[0].position: (1.5, 1.5) is in a keep-out zone"
    )
    assert refused(scenario(tmp_path, domain, x=5, y=1)) == (
        "robots[0].position: (5, 1) is outside the domain"
    )


def test_a_geo_raster_covers_its_own_extent_and_is_zero_outside(tmp_path: Path) -> None:
    """A 10 × 8 grid of ones, 1 m cells, its south-west sample 3 m east and 2 m north of the
    origin, over a 25 m × 20 m field: ∫_D φ is the 9 m × 7 m it covers; the gradient is H's."""
    np.save(tmp_path / "r.npy", np.ones((8, 10)))
    lat, lon = GeoOriginFix.corner(3.0, 2.0)
    density = (f'kind = "raster"\nfile = "r.npy"\ncorner = [{lat!r}, {lon!r}]\ncell_m = 1.0\n'
               'origin = [-35.363262, 149.165237, 584.0]\nscale = 1.0')  # fmt: skip
    s = load_scenario(scenario(tmp_path, "x = [-10, 15]\ny = [-10, 10]", density, x=4, y=3))
    problem = s.problem
    assert evaluate(problem, np.zeros((0, 3))).H_max == pytest.approx(9.0 * 7.0, abs=1e-6)
    x = np.array([[4.0, 3.0, 2.0], [11.5, 8.5, 3.0], [-1.0, -2.0, 4.0]])
    state = evaluate(problem, x)
    h = 1e-6
    for i in range(3):
        for k in range(3):
            e = np.zeros_like(x)
            e[i, k] = h
            fd = (evaluate(problem, x + e).H - evaluate(problem, x - e).H) / (2 * h)
            assert state.gradient[i, k] == pytest.approx(fd, abs=1e-5)
    missing = density.replace("cell_m = 1.0\n", "")
    assert refused(
        scenario(tmp_path, "x = [-10, 15]\ny = [-10, 10]", missing, x=4, y=3)
    ).startswith("density.cell_m: ")


class GeoOriginFix:
    @staticmethod
    def corner(east_m: float, north_m: float) -> tuple[float, float]:
        import pymap3d

        lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg,
                                           ORIGIN.alt_m)  # fmt: skip
        return float(lat), float(lon)


def _geotiff(path: Path, grid: np.ndarray, west: float, north: float, deg: float,
             crs: int = 4326) -> None:  # fmt: skip
    """A north-up GeoTIFF: tie point at the top-left corner, square pixels of `deg` degrees."""
    import tifffile

    key = 2048 if crs == 4326 else 3072  # GeographicTypeGeoKey or ProjectedCSTypeGeoKey
    geokeys = (1, 1, 0, 1, key, 0, 1, crs)
    tifffile.imwrite(path, grid.astype(np.float32), extratags=[
        (33550, "d", 3, (deg, deg, 0.0), False),
        (33922, "d", 6, (0.0, 0.0, 0.0, west, north, 0.0), False),
        (34735, "H", len(geokeys), geokeys, False),
    ])  # fmt: skip


def test_a_geotiff_probability_map_is_read_north_up_in_latitude_and_longitude(tmp_path):
    import pymap3d

    grid = np.ones((6, 9))
    grid[0] = 5.0  # the top row is the northern one
    deg = 2e-5  # about 2.2 m by 1.8 m at this latitude
    west, north = ORIGIN.lon_deg + 1e-4, ORIGIN.lat_deg + 3e-4
    _geotiff(tmp_path / "map.tif", grid, west, north, deg)
    density = ('kind = "raster"\nfile = "map.tif"\norigin = [-35.363262, 149.165237, 584.0]\n'
               "scale = 1.0")  # fmt: skip
    problem = load_scenario(scenario(tmp_path, "x = [-50, 50]\ny = [-50, 50]", density,
                                     x=12, y=28)).problem  # fmt: skip
    # Its samples are the pixel centres; the grid covers from the first centre to the last.
    e0, n0, _ = pymap3d.geodetic2enu(north - 5.5 * deg, west + 0.5 * deg, ORIGIN.alt_m,
                                     ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)  # fmt: skip
    e1, n1, _ = pymap3d.geodetic2enu(north - 0.5 * deg, west + 8.5 * deg, ORIGIN.alt_m,
                                     ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)  # fmt: skip
    ext = problem.density.domain
    np.testing.assert_allclose([ext.x_min, ext.x_max, ext.y_min, ext.y_max], [e0, e1, n0, n1],
                               atol=1e-6)  # fmt: skip
    phi = problem.density.value(np.array([e0 + 1.0, e0 + 1.0]), np.array([n1 - 1e-9, n0 + 1e-9]))
    np.testing.assert_allclose(phi, [5.0, 1.0], atol=1e-6)  # north up
    # A grid of ones: ∫_D φ is the area between the first and the last pixel centres, exactly
    # (bilinear φ is constant; a varying grid's row kinks are not breakpoints of the engine).
    _geotiff(tmp_path / "map.tif", np.ones((6, 9)), west, north, deg)
    ones = load_scenario(tmp_path / "s.toml").problem
    assert evaluate(ones, np.zeros((0, 3))).H_max == pytest.approx((e1 - e0) * (n1 - n0),
                                                                   rel=1e-9)  # fmt: skip


def test_a_geotiff_in_another_crs_or_without_georeference_is_refused(tmp_path: Path) -> None:
    import tifffile

    density = ('kind = "raster"\nfile = "map.tif"\norigin = [-35.363262, 149.165237, 584.0]\n'
               "scale = 1.0")  # fmt: skip
    _geotiff(tmp_path / "map.tif", np.ones((4, 4)), 149.1652, -35.3630, 1e-5, crs=32755)
    text = refused(scenario(tmp_path, "x = [-50, 50]\ny = [-50, 50]", density))
    assert text == ("density.file: map.tif: CRS EPSG:32755 is not supported; reproject it to "
                    "EPSG:4326 (latitude/longitude)")  # fmt: skip
    tifffile.imwrite(tmp_path / "map.tif", np.ones((4, 4), dtype=np.float32))
    assert refused(scenario(tmp_path, "x = [-50, 50]\ny = [-50, 50]", density)).endswith(
        "not georeferenced (no tie point and pixel scale)"
    )
