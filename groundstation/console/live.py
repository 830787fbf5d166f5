"""The console's live source: frames of the central service, built on the console's own task.

The service only sets `ticked` after a tick; `frame()` then reads the service's state between
ticks (the fleet, the last tick, the lifecycles, the link counters), so the tick itself does no
work for the console. Commands go through `MissionService.operator`, the path of the terminal
and of the control socket.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable
from typing import TypeVar

import numpy as np

from groundstation.config.mission import MissionConfig
from groundstation.config.web import WebConfig
from groundstation.console.scene import scene
from groundstation.console.start import start_console
from groundstation.live.service import MissionService
from groundstation.vehicles.control import Health

HISTORY_POINTS = 20_000  # chart samples kept for a client that connects late
T = TypeVar("T")


async def with_console(service: MissionService, web: WebConfig | None, flight: Awaitable[T]) -> T:
    """Await ``flight`` (the service's run) with a console while it lasts (None: no console)."""
    if web is None:
        return await flight
    console = await start_console(LiveSource(service), web)
    try:
        return await flight
    finally:
        await console.close()


def closest_pair(ids: np.ndarray, pos_m: np.ndarray) -> tuple[float, list[int]] | None:
    """The closest pair (3-D, metres) among the rows of pos_m, or None with fewer than two."""
    if len(ids) < 2:
        return None
    d = np.linalg.norm(pos_m[:, None, :] - pos_m[None, :, :], axis=2)
    i, j = np.triu_indices(len(ids), 1)
    k = int(np.argmin(d[i, j]))
    return float(d[i[k], j[k]]), [int(ids[i[k]]), int(ids[j[k]])]


def _by_age(age_s: float, mission: MissionConfig) -> str:
    """A vehicle out of the computation: its telemetry by age, as the loop would judge it."""
    if age_s > mission.lost_after_s:
        return Health.LOST.name
    return Health.STALE.name if age_s > mission.stale_after_s else Health.FRESH.name


def json_number(x: float, digits: int = 4) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


class LiveSource:
    kind = "live"

    def __init__(self, service: MissionService) -> None:
        self.service = service
        self.events = service.events
        self._series: list[list] = []
        self._scene = self._build_scene()

    def _build_scene(self) -> dict:
        svc = self.service
        return scene(svc.scenario, svc.config.scale, svc.safety, self.kind, svc.density_version)

    def scene(self, t: float | None = None) -> dict:
        """The scene of the density flown now (t is for replays): rebuilt after each
        `density FILE`."""
        del t
        if self._scene["density_version"] != self.service.density_version:
            self._scene = self._build_scene()
        return self._scene

    def history(self) -> dict:
        return {"type": "history", "series": self._series, "events": list(self.events)}

    async def changed(self) -> None:
        await self.service.ticked.wait()
        self.service.ticked.clear()

    def command(self, text: str) -> str:
        if self.service.last_tick is None:
            return "error: the mission has not started its control loop yet"
        return self.service.operator(text)

    def frame(self, t: float | None = None) -> dict:
        """The swarm now (``t`` is for replays)."""
        del t
        svc = self.service
        now = svc.clock.now()
        sup, cfg, problem = svc.supervisor, svc.config, svc.scenario.problem
        snap = svc.fleet.snapshot(now)
        tick = svc.last_tick
        health = {}
        if tick is not None:
            health = dict(zip(tick.sysids.tolist(), tick.health.tolist(), strict=True))
        flying = set(sup.flying())
        z = snap.pos_domain[:, 2]
        cameras = [problem.camera(sup.robot_of.get(int(s))) for s in snap.sysids]
        with np.errstate(invalid="ignore"):
            prob = np.array(
                [c.model.prob(zk) if zk > 0 else 0.0 for c, zk in zip(cameras, z, strict=True)]
            )
        radius = np.maximum(np.nan_to_num(z), 0.0) * np.array([c.tan_theta for c in cameras])
        margin = svc.safety.d_safe + 0.5 * svc.safety.obstacle_accel * snap.position_age_s**2
        vehicles = []
        for k, sysid in enumerate(snap.sysids.tolist()):
            v = svc.fleet.vehicles[sysid]
            life = sup.lifecycles.get(sysid)
            link = svc.network.report(sysid, now)
            age = float(snap.link_age_s[k])
            state = Health(health[sysid]).name if sysid in health else _by_age(age, cfg)
            role = "controlled" if sysid in flying else "obstacle" if snap.airborne[k] else "idle"
            x, y, zk = (float(c) for c in snap.pos_domain[k])
            vehicles.append({
                "id": sysid,
                "robot": sup.robot_of.get(sysid),
                "x": json_number(x), "y": json_number(y), "z": json_number(zk),
                "P": json_number(prob[k]), "r": json_number(radius[k]),
                "margin": json_number(margin[k]) if role == "obstacle" else None,
                "health": state.lower(),
                "role": role,
                "state": life.describe() if life is not None else "not ours",
                "mode": life.autopilot.mode_name(v.custom_mode) if life else str(v.custom_mode),
                "armed": v.armed,
                "alt_m": json_number(v.height_m, 2) if v.has_position else None,
                "battery": v.battery_pct,
                "rx_hz": json_number(link.rate_in_hz, 1) if link is not None else None,
                "loss_pct": json_number(link.loss_pct, 1) if link is not None else None,
                "age_s": json_number(age, 2),
                "signing": svc.network.signing_state(sysid),
            })  # fmt: skip
        up = np.isfinite(snap.pos_domain).all(axis=1) & snap.airborne
        pair = closest_pair(snap.sysids[up], snap.pos_domain[up] * cfg.scale)
        H = tick.H if tick is not None else math.nan
        active = tick.active if tick is not None else 0
        point = [round(now, 2), json_number(H, 6), json_number(pair[0], 3) if pair else None,
                 pair[1] if pair else None, active]  # fmt: skip
        if len(self._series) >= HISTORY_POINTS:
            del self._series[: HISTORY_POINTS // 10]
        self._series.append(point)
        return {
            "type": "frame",
            "t": round(now, 2),
            "phase": sup.phase.value,
            "paused": sup.paused,
            "H": point[1],
            "active": active,
            "closest_m": point[2],
            "pair": point[3],
            "vehicles": vehicles,
        }
