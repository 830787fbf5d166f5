"""The console's bus source: the agents' swarm as their states arrive on Zenoh, no service needed.

It subscribes to every state of the mission's key space (`protocols.bus.keys.all_states`), in
whichever of the three bus configurations [mission.bus] (and the command line) describe, keeps
each vehicle's newest valid state (a payload that does not decode is dropped and counted), and
logs each vehicle's phase changes as events. Read-only: commands go through `bus-command`.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from groundstation.config.keyspace import mission_name
from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario
from groundstation.console.live import closest_pair, json_number
from groundstation.console.scene import scene
from groundstation.coverage.engine import evaluate
from groundstation.safety import SafetyConfig
from protocols.bus import keys
from protocols.bus.config import BusConfig
from protocols.bus.payload import PayloadError, Phase, VehicleState
from protocols.bus.session import open_session

_FLYING = {Phase.AIRBORNE, Phase.STAGING, Phase.STAGED, Phase.COVERING, Phase.HOLDING,
           Phase.LANDING}  # fmt: skip
_CONTROLLED = {Phase.STAGING, Phase.STAGED, Phase.COVERING, Phase.HOLDING}


class BusSource:
    kind = "bus"

    def __init__(
        self,
        scenario: Scenario,
        mission: MissionConfig,
        safety: SafetyConfig,
        bus: BusConfig,
        *,
        frame_interval_s: float = 0.1,
    ) -> None:
        self.scenario, self.mission, self.bus = scenario, mission, bus
        self.name = mission_name(scenario, bus)
        self.events: list[tuple[float, str]] = []
        self.dropped = 0
        self.frame_interval_s = frame_interval_s
        self._states: dict[int, tuple[VehicleState, float]] = {}
        self._series: list[list] = []
        self._scene = scene(scenario, mission.scale, safety, self.kind)
        self._t0 = time.monotonic()
        self._session = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self._session = await loop.run_in_executor(None, open_session, self.bus)

        def on_sample(sample) -> None:  # a Zenoh thread: hand over to the event loop
            data = sample.payload.to_bytes()
            loop.call_soon_threadsafe(self._on_state, data, time.monotonic())

        self._session.declare_subscriber(keys.all_states(self.name), on_sample)

    async def close(self) -> None:
        if self._session is not None:
            session, self._session = self._session, None
            await asyncio.get_running_loop().run_in_executor(None, session.close)

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _on_state(self, data: bytes, at: float) -> None:
        try:
            state = VehicleState.decode(data)
        except PayloadError:
            self.dropped += 1
            return
        old = self._states.get(state.sysid)
        if old is not None and (state.boot_id, state.seq) <= (old[0].boot_id, old[0].seq):
            return  # late or repeated
        if old is None or old[0].phase is not state.phase:
            self.events.append((round(at - self._t0, 3),
                                f"vehicle {state.sysid}: {state.phase.name.lower()}"))  # fmt: skip
        self._states[state.sysid] = (state, at)

    def scene(self, t: float | None = None) -> dict:  # t is for replays
        del t
        return self._scene

    def history(self) -> dict:
        return {"type": "history", "series": self._series, "events": list(self.events)}

    async def changed(self) -> None:
        await asyncio.sleep(self.frame_interval_s)

    def command(self, text: str) -> str:
        return f"error: the bus view is read-only; send {text!r} with groundstation bus-command"

    def frame(self, t: float | None = None) -> dict:
        """The newest state of every vehicle heard (``t`` is for replays)."""
        del t
        now, cfg, problem = time.monotonic(), self.mission, self.scenario.problem
        vehicles, ids, pos_up = [], [], []
        for sysid, (state, at) in sorted(self._states.items()):
            age = now - at
            x, y, z = (c / cfg.scale for c in state.pos_enu_m)
            placed = math.isfinite(z) and z > 0
            if age > cfg.lost_after_s:
                health = "lost"
            else:
                health = "stale" if age > cfg.stale_after_s else "fresh"
            flying = state.phase in _FLYING
            vehicles.append({
                "id": sysid, "robot": None,
                "x": json_number(x), "y": json_number(y), "z": json_number(z),
                "P": json_number(float(problem.sensing.prob(z))) if placed else None,
                "r": json_number(float(problem.radius(z))) if placed else None,
                "margin": None, "health": health,
                "role": "controlled" if state.phase in _CONTROLLED else "idle",
                "state": state.phase.name.lower(), "mode": "agent", "armed": flying,
                "alt_m": json_number(state.pos_enu_m[2], 2), "battery": None,
                "rx_hz": None, "loss_pct": None, "age_s": json_number(age, 2),
            })  # fmt: skip
            if flying and health != "lost":
                ids.append(sysid)
                pos_up.append(state.pos_enu_m)
        pair = closest_pair(np.array(ids), np.array(pos_up).reshape(-1, 3))
        covering = [v for v in vehicles if v["role"] == "controlled" and v["health"] != "lost"
                    and v["z"] is not None and v["z"] > 0]  # fmt: skip
        H = math.nan
        if covering:
            H = evaluate(problem, np.array([[v["x"], v["y"], v["z"]] for v in covering])).H
        point = [round(self._now(), 2), json_number(H, 6),
                 json_number(pair[0], 3) if pair else None, pair[1] if pair else None,
                 len(covering)]  # fmt: skip
        self._series.append(point)
        del self._series[:-20_000]
        phases = {v["state"] for v in vehicles} or {"waiting"}
        return {
            "type": "frame", "t": point[0],
            "phase": "/".join(sorted(phases)), "paused": False,
            "H": point[1], "active": len(covering),
            "closest_m": point[2], "pair": point[3], "vehicles": vehicles,
        }  # fmt: skip
