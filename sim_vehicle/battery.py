"""A 3S LiPo pack: coulomb counting, a linear voltage curve and internal-resistance sag."""

from __future__ import annotations

from dataclasses import dataclass

FULL_V = 12.6
EMPTY_V = 10.0
INTERNAL_RESISTANCE_OHM = 0.02
#: Current drawn when powered but disarmed, armed on the ground, and hovering (amperes).
IDLE_A = 0.3
ARMED_GROUND_A = 2.0
HOVER_A = 14.0
#: Extra current per m/s of speed in flight.
PER_SPEED_A = 0.8


def fraction_at_voltage(voltage_v: float) -> float:
    """Remaining charge (0..1) at which the resting voltage equals ``voltage_v``."""
    return min(1.0, max(0.0, (voltage_v - EMPTY_V) / (FULL_V - EMPTY_V)))


def current_draw_a(*, armed: bool, flying: bool, speed_m_s: float) -> float:
    if not armed:
        return IDLE_A
    if not flying:
        return ARMED_GROUND_A
    return HOVER_A + PER_SPEED_A * speed_m_s


@dataclass
class Battery:
    capacity_mah: float
    consumed_mah: float = 0.0
    current_a: float = IDLE_A

    def update(self, dt_s: float, current_a: float) -> None:
        self.current_a = current_a
        self.consumed_mah += current_a * dt_s / 3.6

    @property
    def remaining(self) -> float:
        """Remaining charge, 0..1."""
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return (
            EMPTY_V + (FULL_V - EMPTY_V) * self.remaining - INTERNAL_RESISTANCE_OHM * self.current_a
        )

    def drain_to(self, remaining: float) -> None:
        """Jump to ``remaining`` (fault injection)."""
        self.consumed_mah = max(self.consumed_mah, (1.0 - remaining) * self.capacity_mah)
