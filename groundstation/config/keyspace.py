"""A mission's key space on the bus: its name, and the cell size that bounds who hears whom.

How far away another vehicle can matter to an agent, and the cell size that follows:

Another vehicle j matters to vehicle i if their disks overlap (coverage, Remark 1: planar
distance < r_i + r_j ≤ 2·z_max·tan θ) or if the safety filter may give it a row: closer than the
filter's safety reach d_safe' + 2·v·horizon_s (d_safe' includes the tracking margin and both
vehicles' largest clearances, 2·max_position_error_m) plus the largest ghost margin
v·ghost_travel_s. Both are bounded by the scenario, so one length, the
`reach`, bounds every neighbour's planar distance; with a margin for one control period of
motion of both vehicles (a state is at most that old when the subscriptions are updated), it is
the default cell side: then every neighbour is in the 3 × 3 cells around an agent's own.
"""

from __future__ import annotations

import numpy as np

from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario
from groundstation.safety import SafetyConfig
from groundstation.safety.barriers import safety_reach, speed_bound
from protocols.bus import keys
from protocols.bus.config import BusConfig


def neighbour_reach(scenario: Scenario, mission: MissionConfig, safety: SafetyConfig) -> float:
    """The largest planar distance (domain units) at which a vehicle can be a neighbour."""
    v = speed_bound(safety)
    problem = scenario.problem
    widest = max([problem.tan_theta, *(c.tan_theta for c in problem.cameras)])
    disks = 2.0 * safety.z_max * widest
    extra = (mission.tracking_margin_m + 2.0 * mission.max_position_error_m) / mission.scale
    filter_reach = safety_reach(safety) + extra + v * mission.agent.ghost_travel_s
    return float(max(disks, filter_reach))


def cell_size_m(scenario: Scenario, mission: MissionConfig, safety: SafetyConfig) -> float:
    """The default `cell_m`: the neighbour reach plus a period's motion of two vehicles, metres."""
    v = speed_bound(safety)
    reach = neighbour_reach(scenario, mission, safety) + 2.0 * v * mission.period_s
    return float(np.ceil(reach * mission.scale))


def mission_name(scenario: Scenario, bus: BusConfig) -> str:
    """The <mission> key chunk: [mission.bus] name, or the scenario file's stem."""
    return bus.name if bus.name is not None else keys.mission_name_of(scenario.path.stem)
