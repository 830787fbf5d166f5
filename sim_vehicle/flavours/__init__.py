"""Autopilot flavours, by name: one strategy class each (see :mod:`sim_vehicle.flavours.base`)."""

from __future__ import annotations

from sim_vehicle.flavours.ardupilot import ArduPilotFlavour
from sim_vehicle.flavours.base import Flavour
from sim_vehicle.flavours.px4 import PX4Flavour

FLAVOURS: dict[str, type[Flavour]] = {
    ArduPilotFlavour.name: ArduPilotFlavour,
    PX4Flavour.name: PX4Flavour,
}

__all__ = ["FLAVOURS", "ArduPilotFlavour", "Flavour", "PX4Flavour"]
