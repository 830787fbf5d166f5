"""Key expressions of the distributed bus; one mission's traffic lives under `swarm/<mission>/`.

    swarm/<mission>/cell/<cx>/<cy>/vehicle/<sysid>/state   one vehicle's state (binary
                                            `VehicleState`), 10 Hz, under the cell it is in
    swarm/<mission>/vehicle/<sysid>/status  an agent's status (JSON), 1 Hz
    swarm/<mission>/fleet/metrics           the central service's metrics (JSON), per tick
    swarm/<mission>/command/<verb>          queryable: start | pause | resume | land | rtl |
                                            status (payload: optional JSON, e.g. {"sysid": 3})

Cells (Remark 1 at scale): the mission's ENU plane is cut into squares of `cell_m` metres,
cell (cx, cy) = (⌊x/cell_m⌋, ⌊y/cell_m⌋). A vehicle publishes under the cell it is in; an agent
whose neighbours are all closer than `cell_m` subscribes to the 3 × 3 cells around its own and so
never receives the states of far vehicles. A whole-swarm reader (dashboard, logger, the test
harness) subscribes to `all_states`, or to everything with `swarm/<mission>/**`.

Agents and the central service use the same key space, so a dashboard or logger on another
machine joins by subscribing to `swarm/<mission>/**` whichever of them flies the mission.
"""

from __future__ import annotations

import math
import re

PREFIX = "swarm"
COMMANDS = ("start", "pause", "resume", "land", "rtl", "status", "density")
_MISSION_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
Cell = tuple[int, int]


def check_mission(mission: str) -> str:
    """A mission name is one key chunk: letters, digits, '_' and '-' (no '/', '*', '$', '?')."""
    if not _MISSION_RE.match(mission):
        raise ValueError(f"mission name {mission!r} must match {_MISSION_RE.pattern}")
    return mission


def mission_name_of(text: str) -> str:
    """A valid mission name from free text (e.g. a file stem): other characters become '_'."""
    name = re.sub(r"[^A-Za-z0-9_\-]", "_", text)
    return name or "mission"


def cell_of(x_m: float, y_m: float, cell_m: float) -> Cell:
    """The cell of an ENU point (metres)."""
    return math.floor(x_m / cell_m), math.floor(y_m / cell_m)


def cells_around(cell: Cell, reach: int = 1) -> list[Cell]:
    """The (2·reach + 1)² cells centred on ``cell``."""
    cx, cy = cell
    span = range(-reach, reach + 1)
    return [(cx + dx, cy + dy) for dx in span for dy in span]


def state_key(mission: str, sysid: int, cell: Cell) -> str:
    cx, cy = cell
    return f"{PREFIX}/{check_mission(mission)}/cell/{int(cx)}/{int(cy)}/vehicle/{int(sysid)}/state"


def cell_states(mission: str, cell: Cell) -> str:
    """Every state published under one cell."""
    cx, cy = cell
    return f"{PREFIX}/{check_mission(mission)}/cell/{int(cx)}/{int(cy)}/vehicle/*/state"


def all_states(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/cell/*/*/vehicle/*/state"


def status_key(mission: str, sysid: int) -> str:
    return f"{PREFIX}/{check_mission(mission)}/vehicle/{int(sysid)}/status"


def all_statuses(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/vehicle/*/status"


def metrics_key(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/fleet/metrics"


def command_key(mission: str, verb: str) -> str:
    if verb not in COMMANDS:
        raise ValueError(f"unknown command {verb!r}; one of {', '.join(COMMANDS)}")
    return f"{PREFIX}/{check_mission(mission)}/command/{verb}"


def all_commands(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/command/*"


def _int(text: str) -> int | None:
    return int(text) if re.fullmatch(r"-?\d+", text) else None


def parse_state_key(key: str) -> tuple[Cell, int] | None:
    """(cell, sysid) of a state key, or None when the key is not one."""
    parts = key.split("/")
    if len(parts) != 8 or parts[0] != PREFIX or parts[2] != "cell" or parts[5] != "vehicle":
        return None
    if parts[7] != "state" or not parts[6].isdigit():
        return None
    cx, cy = _int(parts[3]), _int(parts[4])
    if cx is None or cy is None:
        return None
    return (cx, cy), int(parts[6])


def sysid_of_state_key(key: str) -> int | None:
    """The system id in a state key, or None when the key is not one."""
    parsed = parse_state_key(key)
    return None if parsed is None else parsed[1]


def verb_of_command_key(key: str) -> str | None:
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] == "command" and parts[3] in COMMANDS:
        return parts[3]
    return None
