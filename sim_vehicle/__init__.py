"""Multi-vehicle MAVLink emulator (ArduCopter-like and PX4-like) that real clients accept.

The Python API in one import::

    from sim_vehicle import Swarm, SwarmConfig
"""

from protocols.link_faults import LinkFaults
from sim_vehicle.config import SwarmConfig
from sim_vehicle.faults import FaultEvent, FaultKind, GpsFault
from sim_vehicle.server import Swarm, VehicleEndpoints
from sim_vehicle.vehicle import VehicleTruth

__all__ = [
    "FaultEvent",
    "FaultKind",
    "GpsFault",
    "LinkFaults",
    "Swarm",
    "SwarmConfig",
    "VehicleEndpoints",
    "VehicleTruth",
]
