"""One strategy class per autopilot flavour, chosen from HEARTBEAT.autopilot (see `base`)."""

from groundstation.vehicles.autopilots.ardupilot import ArduPilot
from groundstation.vehicles.autopilots.base import Autopilot, LaunchStep, autopilot_for
from groundstation.vehicles.autopilots.px4 import PX4

__all__ = ["PX4", "ArduPilot", "Autopilot", "LaunchStep", "autopilot_for"]
