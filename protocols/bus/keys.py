"""Key expressions of the distributed bus; one mission's traffic lives under `swarm/<mission>/`.

    swarm/<mission>/vehicle/<sysid>/state   one vehicle's state (binary `VehicleState`), 10 Hz
    swarm/<mission>/fleet/metrics           the central service's metrics (JSON), per tick
    swarm/<mission>/command/<verb>          queryable: start | pause | resume | land | rtl
                                            (payload: optional JSON, e.g. {"sysid": 3})

Agents and the central service use the same key space, so a dashboard or logger on another
machine joins by subscribing to `swarm/<mission>/**`.
"""

from __future__ import annotations

import re

PREFIX = "swarm"
COMMANDS = ("start", "pause", "resume", "land", "rtl")
_MISSION_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_mission(mission: str) -> str:
    """A mission name is one key chunk: letters, digits, '_' and '-' (no '/', '*', '$', '?')."""
    if not _MISSION_RE.match(mission):
        raise ValueError(f"mission name {mission!r} must match {_MISSION_RE.pattern}")
    return mission


def state_key(mission: str, sysid: int) -> str:
    return f"{PREFIX}/{check_mission(mission)}/vehicle/{int(sysid)}/state"


def all_states(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/vehicle/*/state"


def metrics_key(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/fleet/metrics"


def command_key(mission: str, verb: str) -> str:
    if verb not in COMMANDS:
        raise ValueError(f"unknown command {verb!r}; one of {', '.join(COMMANDS)}")
    return f"{PREFIX}/{check_mission(mission)}/command/{verb}"


def all_commands(mission: str) -> str:
    return f"{PREFIX}/{check_mission(mission)}/command/*"


def sysid_of_state_key(key: str) -> int | None:
    """The system id in a state key, or None when the key is not one."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "vehicle" or parts[4] != "state":
        return None
    return int(parts[3]) if parts[3].isdigit() else None


def verb_of_command_key(key: str) -> str | None:
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] == "command" and parts[3] in COMMANDS:
        return parts[3]
    return None
