"""The asyncio adapter: endpoints, a fixed-step physics tick, and the fault-injection API.

``Swarm`` wraps the sans-I/O :class:`~sim_vehicle.fleet.Fleet`. Each vehicle gets a *radio*: its
TCP server and/or its own UDP socket towards the ground station, with a
:class:`~sim_vehicle.faults.LinkShaper` in both directions. Transports only move bytes
(:mod:`protocols.mavlink.transport`); the tick loop runs the physics at ``physics_hz`` of
simulated time, catching up in whole steps, so results do not depend on the event loop's timing.

    async with Swarm(SwarmConfig(count=3, tcp_base=0)) as swarm:
        host, port = swarm.endpoints(0).tcp
        await swarm.wait_until(lambda: swarm.truth(0).armed, timeout_s=30)
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocols.clock import MissionClock
from protocols.link_faults import Direction, LinkFaults, LinkShaper
from protocols.mavlink.codec import LinkCounters, MAVLinkMessage, Packer
from protocols.mavlink.signing import timestamp_at
from protocols.mavlink.transport import Address, Peer, StreamServer, UdpEndpoint
from sim_vehicle.config import SwarmConfig
from sim_vehicle.faults import FaultEvent, FaultKind, GpsFault
from sim_vehicle.fleet import Fleet
from sim_vehicle.signing import RadioSigning, initial_store
from sim_vehicle.vehicle import Vehicle, VehicleTruth

log = logging.getLogger(__name__)

#: Physics steps run back to back before the loop yields to I/O.
_MAX_STEPS_PER_WAKE = 50


@dataclass(frozen=True)
class VehicleEndpoints:
    """Where to reach vehicle ``index`` (actual bound ports, also when port 0 was asked for)."""

    index: int
    sysid: int
    #: TCP address the vehicle serves, None without TCP.
    tcp: Address | None
    #: Local address of the vehicle's UDP socket, and the ground-station address it sends to.
    udp_local: Address | None
    udp_remote: Address | None


class _DelayLine:
    """Delivers delayed packets in order, with one timer for the head of the queue.

    The shaper hands out non-decreasing release times per direction, so first in is first due.
    """

    def __init__(self, clock: MissionClock) -> None:
        self._clock = clock
        self._queue: deque[tuple[float, Callable[..., None], tuple[object, ...]]] = deque()
        self._timer: asyncio.TimerHandle | None = None

    def push(self, release_s: float, fn: Callable[..., None], *args: object) -> None:
        self._queue.append((release_s, fn, args))
        if self._timer is None:
            self._arm()

    def _arm(self) -> None:
        delay = self._clock.delay_to(self._queue[0][0])
        self._timer = asyncio.get_running_loop().call_later(delay, self._fire)

    def _fire(self) -> None:
        self._timer = None
        now = self._clock.now()
        while self._queue and self._queue[0][0] <= now:
            _, fn, args = self._queue.popleft()
            fn(*args)
        if self._queue:
            self._arm()

    def cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._queue.clear()


class _Radio:
    """The links of one vehicle (and of any impostor sharing its system id).

    Each link is a signing channel of its own (`sim_vehicle.signing`), so every frame is packed
    once per link, with that link's sequence numbers and link id, as ArduPilot's channels do.
    """

    def __init__(self, swarm: Swarm, index: int, shaper: LinkShaper) -> None:
        self.swarm = swarm
        self.index = index
        self.shaper = shaper
        self._uplink = _DelayLine(swarm.clock)
        self._downlink = _DelayLine(swarm.clock)
        self.vehicles: list[Vehicle] = []
        self.tcp: StreamServer | None = None
        self.udp: UdpEndpoint | None = None
        port = swarm.config.tcp_port(index)
        self.udp_target: Address | None = swarm.config.udp_target(index)
        links = ("tcp",) * (port is not None) + ("udp",) * (self.udp_target is not None)
        self.signing = RadioSigning(links, swarm.config.trusted_link)

    async def open(self, config: SwarmConfig) -> None:
        clock = self.swarm.clock.now
        channels = self.signing.channels
        port = config.tcp_port(self.index)
        if port is not None:
            self.tcp = await StreamServer.start(
                self.on_messages, config.tcp_host, port, on_connect=self.on_connect, clock=clock,
                signing=channels["tcp"],
            )  # fmt: skip
        if self.udp_target is not None:
            self.udp = await UdpEndpoint.open(
                self.on_messages, (config.bind_host_for_udp(), 0), clock=clock,
                signing=channels["udp"],
            )  # fmt: skip
        self.signing.load(self.vehicles[0].signing, time.time())

    def packers(self, v: Vehicle) -> dict[str, Packer]:
        """One packer per link for vehicle ``v``, signing with that link's channel."""
        version = self.swarm.config.mavlink_version
        return {
            name: Packer(v.sysid, v.compid, version, signing=channel)
            for name, channel in self.signing.channels.items()
        }

    async def close(self) -> None:
        self._uplink.cancel()
        self._downlink.cancel()
        if self.tcp is not None:
            await self.tcp.close()
        if self.udp is not None:
            self.udp.close()

    def on_connect(self, _peer: Peer) -> None:
        for v in self.vehicles:
            if not v.booted:
                v.start_boot(self.swarm.fleet.time_s)
                self.swarm.fleet.reschedule(v)

    def on_messages(self, _peer: Peer, messages: list[MAVLinkMessage], now: float) -> None:
        for msg in messages:
            delay = self.shaper.admit(Direction.UPLINK, now)
            if delay is None:
                continue
            if delay == 0.0:
                self.deliver_up(msg, now)
            else:
                self._uplink.push(now + delay, self.deliver_up, msg)

    def deliver_up(self, msg: MAVLinkMessage, now: float | None = None) -> None:
        now = self.swarm.clock.now() if now is None else now
        for v in self.vehicles:
            replies = v.handle(msg, now)
            if replies:
                self.swarm.emit(v, replies)
            self.swarm.fleet.reschedule(v)
        stored = self.vehicles[0].signing
        if stored.version != self.signing.loaded:  # SETUP_SIGNING: active at once on every link
            self.signing.load(stored, time.time())

    def send_down(self, frames: dict[str, bytes]) -> None:
        now = self.swarm.clock.now()
        delay = self.shaper.admit(Direction.DOWNLINK, now)
        if delay is None:
            return
        if delay == 0.0:
            self.deliver_down(frames)
        else:
            self._downlink.push(now + delay, self.deliver_down, frames)

    def deliver_down(self, frames: dict[str, bytes]) -> None:
        if self.tcp is not None:
            data = frames["tcp"]
            for conn in self.tcp.connections:
                conn.send(data)
        if self.udp is not None:
            data = frames["udp"]
            if self.udp_target is not None:
                self.udp.sendto(data, self.udp_target)
            # Also answer anyone else who talks to this socket (e.g. a second ground station).
            for address, _ in self.udp.peers.items():
                if address != self.udp_target:
                    self.udp.sendto(data, address)

    def link_counters(self) -> LinkCounters:
        total = LinkCounters()
        if self.tcp is not None:
            total.add(self.tcp.counters())
        if self.udp is not None:
            total.add(self.udp.counters())
        return total


class Swarm:
    """N emulated vehicles in this event loop. Use ``async with Swarm(config) as swarm``."""

    def __init__(self, config: SwarmConfig) -> None:
        self.config = config
        self._radios: list[_Radio] = []
        self._radio_of: list[_Radio] = []
        self._packers: list[dict[str, Packer]] = []
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_seq = itertools.count()
        self._tick_waiters: list[asyncio.Future[None]] = []
        self._task: asyncio.Task[None] | None = None
        self.clock: MissionClock
        self.fleet: Fleet

    async def __aenter__(self) -> Swarm:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        cfg = self.config
        self.clock = MissionClock(cfg.speedup)
        # SITL waits for a client on its TCP port; a vehicle on a radio network (udp_out) boots.
        self.fleet = Fleet(cfg, wait_for_client=cfg.udp_out is None)
        fault_rngs = self.fleet.fault_seed.spawn(cfg.count)
        try:
            unix_s = time.time()
            for v in self.fleet.vehicles:
                v.signing = initial_store(cfg.signing_key, unix_s)
                radio = _Radio(
                    self,
                    v.index,
                    LinkShaper(cfg.faults, np.random.default_rng(fault_rngs[v.index])),
                )
                radio.vehicles.append(v)
                await radio.open(cfg)
                self._radios.append(radio)
                self._radio_of.append(radio)
                self._packers.append(radio.packers(v))
        except BaseException:
            await self.stop()
            raise
        for event in sorted(cfg.fault_events, key=lambda e: e.at_s):
            self._at(event.at_s, lambda e=event: self._apply_event(e))
        self._at(1.0, self._signing_tick)
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for radio in self._radios:
            await radio.close()
        self._radios.clear()

    # --------------------------------------------------------------------- inspection

    @property
    def count(self) -> int:
        """Vehicles including spawned duplicates."""
        return len(self.fleet.vehicles)

    def endpoints(self, index: int) -> VehicleEndpoints:
        radio = self._radio_of[index]
        v = self.fleet.vehicles[index]
        return VehicleEndpoints(
            index=index,
            sysid=v.sysid,
            tcp=radio.tcp.address if radio.tcp is not None else None,
            udp_local=radio.udp.local_address if radio.udp is not None else None,
            udp_remote=radio.udp_target,
        )

    def truth(self, index: int) -> VehicleTruth:
        return self.fleet.vehicles[index].truth()

    def counters(self, index: int) -> dict[str, object]:
        """Input counters: the vehicle's, its links' framing counters, and injected drops."""
        radio = self._radio_of[index]
        shaper = radio.shaper
        return {
            "vehicle": self.fleet.vehicles[index].counters.as_dict(),
            "link": radio.link_counters().as_dict(),
            "injected_drops": {
                "uplink": shaper.dropped[Direction.UPLINK] + shaper.cut_dropped[Direction.UPLINK],
                "downlink": shaper.dropped[Direction.DOWNLINK]
                + shaper.cut_dropped[Direction.DOWNLINK],
            },
        }

    def vehicle(self, index: int) -> Vehicle:
        """The sans-I/O vehicle object (read its state; change it only through this API)."""
        return self.fleet.vehicles[index]

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> None:
        """Return once ``predicate()`` holds after a physics tick; TimeoutError after ``timeout_s``
        of wall time."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not predicate():
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise TimeoutError("condition not met in time")
            fut = loop.create_future()
            self._tick_waiters.append(fut)
            try:
                await asyncio.wait_for(fut, remaining)
            except TimeoutError:
                if not predicate():
                    raise

    # -------------------------------------------------------------------- fault injection

    def kill(self, index: int) -> None:
        """Vehicle death: it stops talking and falls."""
        self.fleet.vehicles[index].kill()

    def cut_link(self, index: int, duration_s: float) -> None:
        """Silence vehicle ``index``'s links both ways for ``duration_s`` (simulated)."""
        self._radio_of[index].shaper.cut(self.clock.now(), duration_s)

    def set_link_faults(self, faults: LinkFaults, index: int | None = None) -> None:
        """Set loss/latency/jitter on one vehicle's links, or on all (``index=None``)."""
        faults.validate("faults")
        for radio in self._radios if index is None else [self._radio_of[index]]:
            radio.shaper.faults = faults

    def gps_loss(
        self, index: int, fault: GpsFault = GpsFault.NO_FIX, duration_s: float | None = None
    ) -> None:
        """Degrade or lose vehicle ``index``'s GPS, for ``duration_s`` or until restored."""
        self._set_gps(index, fault)
        if duration_s:
            self._at(self.fleet.time_s + duration_s, lambda: self._set_gps(index, GpsFault.OK))

    def gps_restore(self, index: int) -> None:
        self._set_gps(index, GpsFault.OK)

    def refuse_arm(
        self, index: int, reason: str | None = None, duration_s: float | None = None
    ) -> None:
        """Make vehicle ``index`` refuse to arm, for ``duration_s`` or until :meth:`allow_arm`.

        An arm-time check fails (ArduCopter: COMMAND_ACK FAILED and STATUSTEXT "Arm: Safety
        Switch"; PX4: TEMPORARILY_REJECTED and "Arming denied: calibrating"; ``reason``
        replaces the check's text) while the pre-arm checks, and SYS_STATUS's PREARM health bit,
        keep passing. A forced arm gets through on ArduCopter only, as on the real autopilots.
        """
        v = self.fleet.vehicles[index]
        until = self.fleet.time_s + duration_s if duration_s else math.inf
        v.refuse_arm(v.flavour.arm_check_reason if reason is None else reason, until)

    def allow_arm(self, index: int) -> None:
        self.fleet.vehicles[index].allow_arm()

    def battery_failsafe(self, index: int) -> None:
        """Drain vehicle ``index``'s battery below its low threshold: its failsafe reacts."""
        self.fleet.vehicles[index].inject_battery_failsafe()

    def set_signing_key(self, index: int, key: bytes | None) -> None:
        """Give vehicle ``index`` this signing key (None: all-zero, off) as a SETUP_SIGNING over
        its trusted link would, active on its links at once."""
        v = self.fleet.vehicles[index]
        v.signing.install(key or bytes(32), timestamp_at(time.time()) if key else 0)
        self._radio_of[index].signing.load(v.signing, time.time())

    def spawn_duplicate(self, index: int, offset_ne_m: tuple[float, float] = (3.0, 3.0)) -> int:
        """Start a second vehicle claiming vehicle ``index``'s system id, on the same links.

        It has its own state, position (home offset by ``offset_ne_m``) and sequence numbers.
        Returns its index.
        """
        v = self.fleet.add_duplicate(index, offset_ne_m)
        radio = self._radio_of[index]
        radio.vehicles.append(v)
        self._radio_of.append(radio)
        self._packers.append(radio.packers(v))
        return v.index

    # -------------------------------------------------------------------------- internals

    def emit(self, v: Vehicle, messages: list[MAVLinkMessage]) -> None:
        if not v.alive:
            return
        packers = self._packers[v.index]
        radio = self._radio_of[v.index]
        for msg in messages:
            frames = {name: packer.pack(msg) for name, packer in packers.items()}
            if None not in frames.values():
                radio.send_down(frames)  # type: ignore[arg-type]

    def _at(self, at_s: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._timers, (at_s, next(self._timer_seq), fn))

    def _signing_tick(self) -> None:
        """Once a simulated second: timestamps follow the wall clock, stored every 30 s."""
        unix_s = time.time()
        for radio in self._radios:
            radio.signing.tick(radio.vehicles[0].signing, self.fleet.time_s, unix_s)
        self._at(self.fleet.time_s + 1.0, self._signing_tick)

    def _set_gps(self, index: int, fault: GpsFault) -> None:
        self.fleet.set_gps(index, fault)
        v = self.fleet.vehicles[index]
        self.emit(v, v.take_outbox())

    def _apply_event(self, event: FaultEvent) -> None:
        indices = range(self.config.count) if event.index is None else [event.index]
        for i in indices:
            kind = event.kind
            if kind is FaultKind.LINK_CUT:
                self.cut_link(i, event.duration_s)
            elif kind is FaultKind.KILL:
                self.kill(i)
            elif kind is FaultKind.GPS_DEGRADED:
                self.gps_loss(i, GpsFault.DEGRADED, event.duration_s or None)
            elif kind is FaultKind.GPS_NO_FIX:
                self.gps_loss(i, GpsFault.NO_FIX, event.duration_s or None)
            elif kind is FaultKind.BATTERY_FAILSAFE:
                self.battery_failsafe(i)
            elif kind is FaultKind.ARM_REFUSED:
                self.refuse_arm(i, duration_s=event.duration_s or None)
            elif kind is FaultKind.DUPLICATE_SYSID:
                self.spawn_duplicate(i)
            log.info("fault %s applied to vehicle %d at t=%.2f s", kind.value, i, self.fleet.time_s)

    async def _run(self) -> None:
        fleet = self.fleet
        dt = fleet.dyn.dt_s
        while True:
            now = self.clock.now()
            steps = 0
            while fleet.time_s + dt <= now and steps < _MAX_STEPS_PER_WAKE:
                for v, messages in fleet.step():
                    self.emit(v, messages)
                while self._timers and self._timers[0][0] <= fleet.time_s:
                    heapq.heappop(self._timers)[2]()
                steps += 1
            waiters, self._tick_waiters = self._tick_waiters, []
            for fut in waiters:
                if not fut.done():
                    fut.set_result(None)
            await self.clock.sleep_until(fleet.time_s + dt)
