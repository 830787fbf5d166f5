"""Offline tools: the closed-loop simulator, its run folder, figures, and separation measured
from telemetry logs."""
