"""The live terminal table (rich): one row per vehicle, the swarm's phase and H in the title."""

from __future__ import annotations

import math
from collections.abc import Mapping

from rich.table import Table

from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.lifecycle import VehicleLifecycle
from protocols.mavlink.stats import LinkReport

COLUMNS = (("sys", "right"), ("robot", "right"), ("autopilot", "left"), ("state", "left"),
           ("mode", "left"), ("armed", "center"), ("alt m", "right"), ("age s", "right"),
           ("rx/s", "right"), ("tx/s", "right"), ("loss%", "right"),
           ("batt", "right"), ("signing", "left"))  # fmt: skip


def vehicle_table(
    now: float,
    phase: str,
    H: float,
    active: int,
    vehicles: Mapping[int, VehicleState],
    lifecycles: Mapping[int, VehicleLifecycle],
    robot_of: Mapping[int, int],
    links: Mapping[int, LinkReport | None],
    signing: Mapping[int, str],
) -> Table:
    """``signing``: each vehicle's signing state ('' or missing: links not signed)."""
    h = "–" if math.isnan(H) else f"{H:.5f}"
    table = Table(title=f"t = {now:7.1f} s   {phase}   H = {h}   active = {active}")
    for name, justify in COLUMNS:
        table.add_column(name, justify=justify)
    for sysid in sorted(vehicles):
        v = vehicles[sysid]
        life = lifecycles.get(sysid)
        mode = life.autopilot.mode_name(v.custom_mode) if life is not None else str(v.custom_mode)
        age = now - v.last_rx
        style = "red" if age > 3.0 else "yellow" if age > 1.0 else None
        table.add_row(
            str(sysid),
            str(robot_of.get(sysid, "–")),
            life.autopilot.name if life is not None else "?",
            life.describe() if life is not None else "ignored",
            mode,
            "yes" if v.armed else "no",
            f"{v.height_m:.1f}" if v.has_position else "–",
            f"{age:.1f}",
            *_link_cells(links.get(sysid)),
            f"{v.battery_pct}%" if v.battery_pct is not None else "–",
            signing.get(sysid) or "–",
            style=style,
        )
    return table


def _link_cells(report: LinkReport | None) -> tuple[str, str, str]:
    if report is None:
        return "–", "–", "–"
    return f"{report.rate_in_hz:.0f}", f"{report.rate_out_hz:.0f}", f"{report.loss_pct:.1f}"
