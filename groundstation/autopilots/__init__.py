"""One strategy class per autopilot flavour, chosen from HEARTBEAT.autopilot (see `base`)."""

from .ardupilot import ArduPilot
from .base import Autopilot, LaunchStep, autopilot_for
from .px4 import PX4

__all__ = ["PX4", "ArduPilot", "Autopilot", "LaunchStep", "autopilot_for"]
