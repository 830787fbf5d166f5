"""One strategy class per autopilot flavour, chosen from HEARTBEAT.autopilot (see `base`)."""

from .base import Autopilot, LaunchStep, autopilot_for

__all__ = ["Autopilot", "LaunchStep", "autopilot_for"]
