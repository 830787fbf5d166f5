"""A replacement density for a mission in flight (the operator's `density FILE`).

FILE is one of:
- a TOML file with a [density] table, as in a scenario (any kind; its own relative files are
  found beside it, geo files projected through the mission's origin and scale);
- a GeoJSON or KML file: `kind = "polygons"`, its features with a numeric `poa`;
- a `.npy` grid: `kind = "raster"` over the domain's bounding box.
It must weigh something inside the mission's domain. Any failure is one ConfigError line.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from groundstation.config.geo import GeoOrigin
from groundstation.config.scenario import Scenario, density_from_table, read_toml
from groundstation.coverage.density import Density
from groundstation.coverage.engine import evaluate
from protocols.tables import ConfigError, Table


def load_density(path: Path, scenario: Scenario) -> Density:
    """The density FILE describes, over `scenario`'s domain; raises ConfigError."""
    mission = scenario.mission
    origin = None if mission is None else GeoOrigin(*mission.origin, mission.scale)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        try:
            data = read_toml(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(str(path), "file not found") from None
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(str(path), f"cannot be read ({err})") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(str(path), f"not valid TOML ({err})") from None
        root = Table(data, "")
        table = root.table("density", required=True)
        root.finish()
        base, prefix = path.parent, ""
    else:
        kind = {".npy": "raster", ".geojson": "polygons", ".json": "polygons", ".kml": "polygons"}
        if suffix not in kind:
            raise ConfigError(str(path), "expected a .toml with [density], a .geojson, .kml or "
                              ".npy file")  # fmt: skip
        table = Table({"kind": kind[suffix], "file": path.name}, "density")
        base, prefix = path.parent, f"{path.name}: "
    try:
        density = density_from_table(table, scenario.problem.domain, base, origin)
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err.field}", err.reason) from None
    trial = dataclasses.replace(scenario.problem, density=density)
    if not evaluate(trial, np.zeros((0, 3))).H_max > 0.0:
        raise ConfigError(str(path), "is zero everywhere in the mission's domain")
    return density


def flown_density(run_dir: Path, scenario: Scenario, version: int) -> Density | None:
    """The density of `version` (1, 2, …) in a run folder: its copy `density-N.*`, which the
    live service keeps of each file flown; None if there is none or it no longer loads (a
    .toml naming files beside its original)."""
    for copy in sorted(run_dir.glob(f"density-{version}.*")):
        try:
            return load_density(copy, scenario)
        except ConfigError:
            return None
    return None
