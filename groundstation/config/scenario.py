"""Scenario files (TOML) -> typed, validated configuration.

Sections: [domain], [density], [sensing], [controller], [[robots]]; capabilities add their own
(each parses its table with `protocols.tables.Table`). Any other section is an error.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rtoml

from groundstation.config.areas import geo_origin, parse_domain, parse_regions
from groundstation.config.geo import GeoOrigin, east_north_m
from groundstation.config.geotiff import geotiff_raster
from groundstation.config.mission import MissionConfig, parse_mission
from groundstation.coverage.density import Density, GaussianMixture, Raster, Uniform
from groundstation.coverage.domain import Domain, Polygon, Rect
from groundstation.coverage.engine import Camera, CoverageProblem, evaluate
from groundstation.coverage.sensing import MODELS_WITH_REFERENCE, SENSING_MODELS
from groundstation.safety.config import DEFAULTS as SAFETY_DEFAULTS
from groundstation.safety.config import SafetyConfig, parse_safety
from protocols.tables import ConfigError, Table, check_array, check_number

DENSITY_KINDS = ("uniform", "gaussian_mixture", "raster", "polygons")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the coverage problem and the robots' starting states."""

    path: Path
    problem: CoverageProblem
    half_angle_deg: float
    positions: np.ndarray  # (N, 3) domain units, file order = robot ids 0, 1, …
    mission: MissionConfig | None = None  # [mission]: how `groundstation run` flies it
    safety: SafetyConfig = SAFETY_DEFAULTS  # [safety]: the barrier filter's settings
    data_files: tuple[str, ...] = ()  # files it names ([domain] and [density] file), as written


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises ConfigError naming the field and the reason."""
    path = Path(path)
    try:
        data = read_toml(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except OSError as err:
        raise ConfigError(str(path), f"cannot be read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise ConfigError(str(path), "not valid TOML (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), f"not valid TOML ({err})") from None
    return parse_scenario(data, path)


def read_toml(text: str) -> dict:
    """TOML text as a dict: rtoml (a 1000-robot file in 1 ms, tomllib takes 12), and tomllib
    where rtoml refuses the text, so a syntax error reads as tomllib words it (line and column),
    and text only tomllib accepts still loads."""
    if text.startswith("\ufeff"):  # a byte-order mark: rtoml skips it, TOML (and tomllib) do not
        return tomllib.loads(text)
    try:
        return rtoml.loads(text)
    except rtoml.TomlParsingError:
        return tomllib.loads(text)


def parse_scenario(data: dict, path: Path) -> Scenario:
    root = Table(data, "")
    # A geo file's origin and scale may come from [mission]; read here on a table of its own,
    # so parse_mission still checks all of it.
    raw_mission = data.get("mission")
    mission_table = Table(raw_mission, "mission") if isinstance(raw_mission, dict) else None
    domain, origin = parse_domain(root.table("domain", required=True), path.parent, mission_table)
    density = density_from_table(
        root.table("density", required=True), domain, path.parent, origin, mission_table
    )
    sensing_table = root.table("sensing", required=True)
    default_camera = _camera(sensing_table, None)
    half_angle, model_name, z_ref = default_camera
    sensing_table.finish()
    controller = root.table("controller")
    gain = controller.number("gain", 1.0, gt=0.0)
    controller.finish()
    positions, camera_specs = _robots(root.raw("robots"), domain, default_camera)
    mission = (
        parse_mission(root.table("mission"), positions, path.parent)
        if root.has("mission")
        else None
    )
    lag_s = mission.velocity_lag_s if mission is not None else None
    safety = parse_safety(root.table("safety"), domain, velocity_lag_s=lag_s)
    try:
        root.finish()
    except ConfigError as err:
        # At the top level a table is a section; a misspelt section name is the likely cause.
        if isinstance(data.get(err.field), dict):
            raise ConfigError(err.field, "unknown section") from None
        raise
    problem = CoverageProblem(
        domain=domain,
        density=density,
        sensing=SENSING_MODELS[model_name](z_ref),
        tan_theta=float(np.tan(np.radians(half_angle))),
        gain=gain,
        cameras=_cameras(camera_specs, default_camera),
    )
    if not evaluate(problem, np.zeros((0, 3))).H_max > 0.0:
        raise ConfigError("density", "is zero everywhere in the domain: nothing to cover")
    named = (data["domain"].get("file"), data["density"].get("file"))
    return Scenario(
        path=path,
        problem=problem,
        half_angle_deg=half_angle,
        positions=positions,
        mission=mission,
        safety=safety,
        data_files=tuple(dict.fromkeys(f for f in named if isinstance(f, str))),
    )


def density_from_table(
    t: Table, domain: Domain, base: Path, origin: GeoOrigin | None, mission: Table | None = None
) -> Density:
    """A [density] table over `domain`; its files are found in `base`, geo ones projected
    through `origin` (None: the table's own origin and scale, or `mission`'s)."""
    kind = t.string("kind", choices=DENSITY_KINDS)
    if kind == "polygons":
        return parse_regions(t, domain, base, origin, mission)
    if kind == "uniform":
        value = t.number("value", 1.0, gt=0.0)
        t.finish()
        return Uniform(domain, value)
    if kind == "gaussian_mixture":
        means = t.array("means", (None, 2))
        k = len(means)
        covariances = t.array("covariances", (k, 2, 2))
        weights = t.array("weights", (k,))
        for c, cov in enumerate(covariances):
            field = f"{t.field('covariances')}[{c}]"
            if cov[0, 1] != cov[1, 0]:
                raise ConfigError(field, "must be symmetric")
            if np.linalg.eigvalsh(cov).min() <= 0.0:
                raise ConfigError(field, "must be positive definite")
        if np.any(weights < 0):
            raise ConfigError(t.field("weights"), "must not be negative")
        if not np.any(weights > 0):
            raise ConfigError(t.field("weights"), "must not be all zero")
        t.finish()
        return GaussianMixture(domain, means, covariances, weights)
    path = base / t.string("file")
    if path.suffix.lower() in (".tif", ".tiff"):
        geo = origin or geo_origin(t, mission)
        t.finish()
        return geotiff_raster(path, t.field("file"), geo)
    values = _raster(path, t.field("file"))
    if not (t.has("corner") or t.has("cell_m")):
        t.finish()
        return Raster(domain.bbox, values)
    # Geo-referenced: the south-west sample's latitude and longitude, square cells in metres,
    # rows running north and columns east (the mission frame's axes).
    corner = t.array("corner", (2,))
    check_number(corner[0], t.field("corner") + "[0]", ge=-90.0, le=90.0)
    check_number(corner[1], t.field("corner") + "[1]", ge=-180.0, le=180.0)
    cell_m = t.number("cell_m", gt=0.0)
    geo = origin or geo_origin(t, mission)
    t.finish()
    x0, y0 = east_north_m(corner[:1], corner[1:], geo)[0] / geo.scale_m
    rows, cols = values.shape
    extent = Rect(
        x0, x0 + (cols - 1) * cell_m / geo.scale_m, y0, y0 + (rows - 1) * cell_m / geo.scale_m
    )
    return Raster(extent, values, bounded=True)


def _raster(path: Path, field: str) -> np.ndarray:
    try:
        values = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ConfigError(field, f"file {str(path)!r} not found") from None
    except OSError as err:
        raise ConfigError(
            field, f"file {str(path)!r} cannot be read ({err.strerror or err})"
        ) from None
    except (ValueError, EOFError) as err:
        raise ConfigError(field, f"not a .npy array ({err})") from None
    if not isinstance(values, np.ndarray):  # an .npz archive holds several arrays
        values.close()
        raise ConfigError(field, "must be a single array saved with numpy.save (.npy), not .npz")
    if values.ndim != 2 or min(values.shape) < 2:
        raise ConfigError(field, f"must be a 2-D grid of at least 2×2 values, not {values.shape}")
    if not (np.issubdtype(values.dtype, np.integer) or np.issubdtype(values.dtype, np.floating)):
        raise ConfigError(field, f"must hold real numbers, got dtype {values.dtype}")
    values = values.astype(float)
    if not np.all(np.isfinite(values)):
        raise ConfigError(field, "must hold finite values")
    if np.any(values < 0):
        raise ConfigError(field, "must not hold negative values")
    if not np.any(values > 0):
        raise ConfigError(field, "must not be all zero")
    return values


CameraSpec = tuple[float, str, float]  # half-angle (deg), model name, reference altitude
CAMERA_KEYS = ("half_angle_deg", "model", "reference_altitude")


def _camera(t: Table, default: CameraSpec | None) -> CameraSpec:
    """[sensing]'s camera, or a robot's (`default`: [sensing]'s, for the keys it leaves out)."""
    if default is None:
        half_angle = t.number("half_angle_deg", gt=0.0, lt=90.0)
        model_name = t.string("model", "inverse_square", choices=tuple(SENSING_MODELS))
    else:
        half_angle = t.number("half_angle_deg", default[0], gt=0.0, lt=90.0)
        model_name = t.string("model", default[1], choices=tuple(SENSING_MODELS))
    if model_name in MODELS_WITH_REFERENCE:
        inherited = default is not None and default[1] in MODELS_WITH_REFERENCE
        z_ref = t.number("reference_altitude", default[2] if inherited else None, gt=0.0)
    elif t.has("reference_altitude"):
        raise ConfigError(t.field("reference_altitude"), f"not used by model {model_name!r}")
    else:
        z_ref = 1.0
    return float(half_angle), model_name, float(z_ref)


def _cameras(specs: list[CameraSpec | None], default: CameraSpec) -> tuple[Camera, ...]:
    """One camera per robot when any robot has its own; () when all have [sensing]'s."""
    if all(spec is None or spec == default for spec in specs):
        return ()
    models = {}
    cameras = []
    for spec in specs:
        half, name, z_ref = spec or default
        model = models.setdefault((name, z_ref), SENSING_MODELS[name](z_ref))
        cameras.append(Camera(float(np.tan(np.radians(half))), model))
    return tuple(cameras)


def _robots(
    data: object, domain: Domain, default: CameraSpec
) -> tuple[np.ndarray, list[CameraSpec | None]]:
    """Positions (N, 3), and each robot's camera where it sets one (None: [sensing]'s)."""
    if not isinstance(data, list) or not data:
        raise ConfigError("robots", "must be a non-empty array of tables ([[robots]])")
    # The common case, {position = [x, y, z]} with plain numbers, is checked as one array; every
    # other robot, and any whose values fail those checks, goes through `_robot` in file order,
    # which names the first error exactly as it would have alone.
    plain = [_plain(item) for item in data]
    positions = np.array(
        [item["position"] if ok else (0.0, 0.0, 1.0) for item, ok in zip(data, plain, strict=True)],
        dtype=float,
    )
    finite = np.all(np.isfinite(positions), axis=1)
    inside = domain.contains(np.where(finite[:, None], positions, 0.0)[:, :2])
    good = np.array(plain) & finite & (positions[:, 2] > 0) & inside
    cameras: list[CameraSpec | None] = [None] * len(data)
    for i in np.flatnonzero(~good).tolist():
        positions[i], cameras[i] = _robot(data[i], i, domain, default)
    return positions, cameras


def _plain(item: object) -> bool:
    """Whether a robot is a table with only a position of three ints or floats."""
    if type(item) is not dict or len(item) != 1:
        return False
    position = item.get("position")
    return (
        type(position) is list
        and len(position) == 3
        and all(type(v) is float or type(v) is int for v in position)
    )


def _robot(
    item: object, i: int, domain: Domain, default: CameraSpec
) -> tuple[np.ndarray, CameraSpec | None]:
    """One robot's position and camera, checked field by field; raises ConfigError naming the
    first error."""
    t = Table(item, f"robots[{i}]")
    position = check_array(t.raw("position"), t.field("position"), (3,))
    x, y, z = position.tolist()
    if z <= 0:
        raise ConfigError(t.field("position"), f"altitude must be > 0 (Assumption 1), not {z:g}")
    point = np.array([x, y])
    if not domain.contains(point):
        in_hole = isinstance(domain, Polygon) and Polygon(domain.outer).contains(point)
        where = "in a keep-out zone" if in_hole else "outside the domain"
        raise ConfigError(t.field("position"), f"({x:g}, {y:g}) is {where}")
    camera = _camera(t, default) if any(t.has(k) for k in CAMERA_KEYS) else None
    t.finish()
    return position, camera
