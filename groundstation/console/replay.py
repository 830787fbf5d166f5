"""The console's replay source: a recorded run folder, the same page with a playhead per client.

Reads `scenario.toml` (with its [mission]), `states.csv`, `metrics.csv` and `events.log`; a
folder that lacks one, or whose columns are not this version's, is refused with a ConfigError
naming the file. A frame at time t shows each vehicle's last `states.csv` row at or before t,
and the scene at t the density flown then (each `density FILE`'s copy in the folder).
"""

from __future__ import annotations

import bisect
import csv
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from groundstation.config.density_file import flown_density
from groundstation.config.scenario import Scenario, load_scenario
from groundstation.console.live import closest_pair, json_number
from groundstation.console.scene import scene
from groundstation.vehicles.control import Health
from groundstation.vehicles.recorder import METRICS_COLUMNS, STATES_COLUMNS
from protocols.tables import ConfigError

SERIES_POINTS = 2000  # chart samples of a whole run
_EVENT = re.compile(r"t=(-?\d+(?:\.\d*)?) (.*)")


def _rows(path: Path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    if not path.is_file():
        raise ConfigError(str(path), "missing: not a run folder of `groundstation run`")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in columns if c not in (reader.fieldnames or ())]
            if missing:
                raise ConfigError(
                    str(path), f"has no column {missing[0]!r} (a run of another version?)"
                )
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ConfigError(str(path), f"cannot be read ({err})") from None
    if not rows:
        raise ConfigError(str(path), "has no rows (the run recorded nothing)")
    return rows


def _float(row: dict[str, str], key: str, path: Path) -> float:
    try:
        return float(row[key])
    except (TypeError, ValueError):
        raise ConfigError(str(path), f"{key} = {row[key]!r} is not a number") from None


def _events(path: Path) -> list[tuple[float, str]]:
    if not path.is_file():
        raise ConfigError(str(path), "missing: not a run folder of `groundstation run`")
    out = []
    for k, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines()):
        m = _EVENT.fullmatch(line)
        if m is None:
            raise ConfigError(str(path), f"line {k + 1} is not 't=SECONDS text'")
        out.append((float(m.group(1)), m.group(2)))
    return out


class ReplaySource:
    kind = "replay"

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.scenario = self._scenario(run_dir / "scenario.toml")
        mission = self.scenario.mission
        assert mission is not None
        self.scale_m = mission.scale
        states_path, metrics_path = run_dir / "states.csv", run_dir / "metrics.csv"
        states = _rows(states_path, STATES_COLUMNS)
        metrics = _rows(metrics_path, METRICS_COLUMNS)
        self.events = _events(run_dir / "events.log")
        self._by_vehicle: dict[int, tuple[list[float], list[dict[str, str]]]] = {}
        for row in states:
            t = _float(row, "t", states_path)
            try:
                sysid = int(row["sysid"])
            except ValueError:
                raise ConfigError(str(states_path), f"sysid = {row['sysid']!r}") from None
            times, rows = self._by_vehicle.setdefault(sysid, ([], []))
            times.append(t)
            rows.append(row)
        self._m_t = [_float(r, "t", metrics_path) for r in metrics]
        self._metrics = metrics
        firsts = [times[0] for times, _ in self._by_vehicle.values()]
        lasts = [times[-1] for times, _ in self._by_vehicle.values()]
        self.span = (min(self._m_t[0], *firsts), max(self._m_t[-1], *lasts))
        self._scenes = self._density_scenes(metrics)
        self._scene_starts = [start for start, _ in self._scenes]
        self._series = self._chart_series()

    @staticmethod
    def _scenario(path: Path) -> Scenario:
        if not path.is_file():
            raise ConfigError(str(path), "missing: not a run folder of `groundstation run`")
        scenario = load_scenario(path)
        if scenario.mission is None:
            raise ConfigError(str(path), "has no [mission] (not a live run's scenario)")
        return scenario

    def _density_scenes(self, metrics: list[dict[str, str]]) -> list[tuple[float, dict]]:
        """(from when, scene) of each density flown: the scenario's, then each `density FILE`
        the run folder kept a copy of (`density-N.*`), from its first row in metrics.csv."""
        safety = self.scenario.safety
        scenes = [(-math.inf, scene(self.scenario, self.scale_m, safety, self.kind))]
        shown = 0
        for t, row in zip(self._m_t, metrics, strict=True):
            version = int(row.get("density") or 0)
            if version == shown:
                continue
            shown = version
            density = flown_density(self.run_dir, self.scenario, version)
            if density is None:
                continue
            flown = replace(self.scenario, problem=replace(self.scenario.problem, density=density))
            scenes.append((t, scene(flown, self.scale_m, safety, self.kind, version)))
        return scenes

    def scene(self, t: float | None = None) -> dict:
        """The scene at time t (None: the first): the density flown then."""
        if t is None:
            return self._scenes[0][1]
        k = bisect.bisect_right(self._scene_starts, t) - 1
        return self._scenes[max(k, 0)][1]

    def history(self) -> dict:
        return {"type": "history", "series": self._series, "events": self.events,
                "span": list(self.span)}  # fmt: skip

    def command(self, text: str) -> str:
        return f"error: a replay takes no commands ({text!r})"

    def frame(self, t: float | None = None) -> dict:
        t = self.span[0] if t is None else t
        problem = self.scenario.problem
        vehicles = []
        for sysid, (times, rows) in sorted(self._by_vehicle.items()):
            k = bisect.bisect_right(times, t) - 1
            if k < 0:
                continue
            row = rows[k]
            x, y, z = (float(row[c]) for c in ("x", "y", "z"))
            health = int(row["health"])
            placed = math.isfinite(z) and z > 0
            camera = problem.camera(int(row["robot"]))
            vehicles.append({
                "id": sysid,
                "robot": int(row["robot"]) if int(row["robot"]) >= 0 else None,
                "x": json_number(x), "y": json_number(y), "z": json_number(z),
                "P": json_number(float(camera.model.prob(z))) if placed else None,
                "r": json_number(z * camera.tan_theta) if placed else None,
                "margin": None,
                "health": Health(health).name.lower() if health >= 0 else "fresh",
                "role": "controlled" if health >= 0 else "idle",
                "state": row["phase"], "mode": row["mode"], "armed": row["armed"] == "1",
                "alt_m": json_number(float(row["rel_alt_m"]), 2),
                "battery": int(row["battery_pct"]) if row["battery_pct"] else None,
                "rx_hz": None, "loss_pct": None,
                "age_s": json_number(float(row["link_age_s"]), 2),
                "signing": row.get("signing") or "",
            })  # fmt: skip
        k = max(bisect.bisect_right(self._m_t, t) - 1, 0)
        m = self._metrics[k]
        pair = self._closest(vehicles)
        return {
            "type": "frame",
            "t": round(t, 2),
            "phase": m["phase"],
            "paused": False,
            "H": json_number(float(m["H"]), 6),
            "active": int(m["active"]),
            "closest_m": json_number(pair[0], 3) if pair else None,
            "pair": pair[1] if pair else None,
            "vehicles": vehicles,
        }

    def _closest(self, vehicles: list[dict]) -> tuple[float, list[int]] | None:
        up = [v for v in vehicles if v["z"] is not None and v["armed"] and v["alt_m"] > 0.5]
        if len(up) < 2:
            return None
        pos = np.array([[v["x"], v["y"], v["z"]] for v in up]) * self.scale_m
        return closest_pair(np.array([v["id"] for v in up]), pos)

    def _chart_series(self) -> list[list]:
        step = max(1, len(self._metrics) // SERIES_POINTS)
        out = []
        for k in range(0, len(self._metrics), step):
            t = self._m_t[k]
            frame = self.frame(t)
            out.append(
                [round(t, 2), frame["H"], frame["closest_m"], frame["pair"], frame["active"]]
            )
        return out
