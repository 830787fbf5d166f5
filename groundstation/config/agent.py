"""The [mission.agent] section: how an agent treats the states it hears (mission seconds).

    [mission.agent]
    ghost_travel_s = 1.0    # a silent vehicle stops within this after its last state
    forget_after_s = 30.0   # a silent vehicle is forgotten after this

A neighbour's state of age a (since its position was measured) is fresh up to `stale_after_s`
([mission]): it is used in the coverage and the filter where dead reckoning puts it. Older, the
neighbour leaves the coverage computation (the others re-cover its area) and stays in the safety
filter as an obstacle ("ghost") at its last position, inflated by m(a) = v·min(a, ghost_travel_s)
(v the speed bound of [safety]), until `forget_after_s`.

`ghost_travel_s` is a promise about the vehicles: a vehicle whose agent has died keeps its last
velocity setpoint until its autopilot's setpoint timeout stops it (ArduPilot GUID_TIMEOUT,
default 3 s; PX4 COM_OF_LOSS_T, default 1 s), so set that timeout ≤ ghost_travel_s. And
`forget_after_s` should exceed the time the vehicle's own GCS-loss failsafe needs to bring it down
(ArduPilot FS_GCS_ENABLE with FS_GCS_TIMEOUT, PX4 NAV_DLL_ACT): after that the agents fly
through where it was.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols.tables import ConfigError, Table


@dataclass(frozen=True)
class AgentConfig:
    ghost_travel_s: float = 1.0
    forget_after_s: float = 30.0


AGENT_DEFAULTS = AgentConfig()


def parse_agent(t: Table) -> AgentConfig:
    d = AGENT_DEFAULTS
    config = AgentConfig(
        ghost_travel_s=t.number("ghost_travel_s", d.ghost_travel_s, ge=0.0),
        forget_after_s=t.number("forget_after_s", d.forget_after_s, gt=0.0),
    )
    t.finish()
    if config.forget_after_s <= config.ghost_travel_s:
        raise ConfigError(
            t.field("forget_after_s"), f"must be > ghost_travel_s ({config.ghost_travel_s:g})"
        )
    return config
