"""Ground-station links over the transports of :mod:`protocols.mavlink.transport`.

Connection strings follow pymavlink's ``mavutil`` spelling:

- ``udpin:HOST:PORT``: one UDP port that serves many vehicles (they send to it; replies go back
  to each vehicle's address), as a radio network or ``sim-vehicle --udp-out``;
- ``tcp:HOST:PORT``: a TCP client to one vehicle (ArduPilot SITL's SERIAL0 at 5760 + 10·i),
  reconnected with a capped exponential back-off whenever it drops or cannot connect;
- ``udpout:HOST:PORT``: a UDP client to one vehicle that listens there (PX4 SITL's offboard port);
  it speaks first (PX4 stays silent until it hears a heartbeat).

Every link packs with its own :class:`~protocols.mavlink.codec.Packer` (the GCS's sysid/compid,
its own sequence numbers; with a signing channel, signed as :mod:`protocols.mavlink.signing`
arranges it) and reports decoded messages as ``on_messages(source, messages, now)`` where
``source`` is a hashable key naming the link and the peer, for the router. ``on_raw`` sees every
frame in and out (for the telemetry log).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Hashable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .codec import LinkCounters, MAVLinkMessage, Packer, SourceStats
from .signing import Channel
from .transport import Clock, StreamConnection, UdpEndpoint, UdpPeer, connect_stream

log = logging.getLogger(__name__)

GCS_SYSID = 255  # ArduPilot's SYSID_MYGCS default
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190
KINDS = ("udpin", "tcp", "udpout")
# A whole swarm shares one udpin socket; PX4 streams about 400 msg/s per vehicle until told to
# stop, which outruns the kernel's default buffer (about 200 datagrams) in one slow loop turn.
# The kernel caps this at net.core.rmem_max.
UDP_RECEIVE_BUFFER = 4 << 20

OnLinkMessages = Callable[["Link", Hashable, list[MAVLinkMessage], float], None]
OnRaw = Callable[[bool, bytes], None]  # (outgoing, frame bytes)


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> Endpoint:
        """'tcp:127.0.0.1:5760' -> Endpoint; ValueError with the reason if malformed."""
        parts = text.split(":")
        if len(parts) != 3 or parts[0] not in KINDS:
            raise ValueError(f"must look like {' | '.join(k + ':HOST:PORT' for k in KINDS)}")
        kind, host, port_text = parts
        if not host:
            raise ValueError("the host is empty")
        try:
            port = int(port_text)
        except ValueError:
            raise ValueError(f"port {port_text!r} is not a number") from None
        if not 0 <= port <= 65535 or (port == 0 and kind != "udpin"):
            raise ValueError(f"port {port} is out of range")
        return cls(kind, host, port)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def gcs_heartbeat() -> MAVLinkMessage:
    """The ground station's HEARTBEAT: type GCS, autopilot INVALID, active."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
    )


class Link(ABC):
    """One ground-station link; sends to a peer by the source key it reported."""

    def __init__(
        self,
        endpoint: Endpoint,
        on_messages: OnLinkMessages,
        *,
        on_raw: OnRaw | None = None,
        sysid: int = GCS_SYSID,
        compid: int = GCS_COMPID,
        clock: Clock | None = None,
        signing: Channel | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.clock = clock
        self.name = str(endpoint)
        self._on_messages = on_messages
        self._on_raw = on_raw
        self.signing = signing
        self.packer = Packer(sysid, compid, signing=signing)
        self.frames_out = 0
        self.send_failures = 0

    @abstractmethod
    async def start(self) -> None: ...

    @abstractmethod
    async def close(self) -> None: ...

    @abstractmethod
    def counters(self) -> LinkCounters:
        """Receive counters of the link (framing and sequence)."""

    @abstractmethod
    def _peers(self) -> list[Hashable]:
        """Source keys of the peers a heartbeat should reach."""

    @abstractmethod
    def _write(self, source: Hashable, data: bytes) -> bool: ...

    @abstractmethod
    def source_stats(self, source: Hashable, sysid: int, compid: int) -> SourceStats | None:
        """Frames and sequence gaps of (sysid, compid) as heard from ``source``."""

    def send(self, source: Hashable, msg: MAVLinkMessage) -> bool:
        data = self.packer.pack(msg)
        if data is None:
            return False
        ok = self._write(source, data)
        if ok:
            self.frames_out += 1
            if self._on_raw is not None:
                self._on_raw(True, data)
        else:
            self.send_failures += 1
        return ok

    def forward(self, data: bytes) -> int:
        """Write a frame as it was received (another system's, not re-packed) to every peer."""
        return sum(self._write(peer, data) for peer in self._peers())

    def broadcast(self, msg: MAVLinkMessage) -> int:
        """Send ``msg`` (e.g. the GCS heartbeat) to every peer; returns how many it reached."""
        return sum(self.send(peer, msg) for peer in self._peers())

    def _deliver(self, source: Hashable, messages: list[MAVLinkMessage], now: float) -> None:
        if self._on_raw is not None:
            for msg in messages:
                self._on_raw(False, bytes(msg.get_msgbuf()))
        self._on_messages(self, source, messages, now)


class UdpServerLink(Link):
    """``udpin``: one local UDP port, any number of vehicles, keyed by their addresses."""

    def __init__(self, endpoint: Endpoint, on_messages: OnLinkMessages, **kwargs) -> None:
        super().__init__(endpoint, on_messages, **kwargs)
        self.udp: UdpEndpoint | None = None

    async def start(self) -> None:
        self.udp = await UdpEndpoint.open(
            self._received,
            (self.endpoint.host, self.endpoint.port),
            clock=self.clock,
            max_peers=4096,
            peer_idle_s=30.0,
            receive_buffer=UDP_RECEIVE_BUFFER,
            signing=self.signing,
        )

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.udp is not None
        return self.udp.local_address

    def _received(self, peer: UdpPeer, messages: list[MAVLinkMessage], now: float) -> None:
        self._deliver((self.name, peer.address), messages, now)

    def _write(self, source: Hashable, data: bytes) -> bool:
        assert self.udp is not None
        assert isinstance(source, tuple)
        return self.udp.sendto(data, source[1])

    def _peers(self) -> list[Hashable]:
        if self.udp is None:
            return []
        return [(self.name, address) for address, _ in self.udp.peers.items()]

    def counters(self) -> LinkCounters:
        return self.udp.counters() if self.udp is not None else LinkCounters()

    def source_stats(self, source: Hashable, sysid: int, compid: int) -> SourceStats | None:
        assert isinstance(source, tuple)
        peer = self.udp.peers.get(source[1]) if self.udp is not None else None
        return None if peer is None else peer.parser.sources.get((sysid, compid))

    async def close(self) -> None:
        if self.udp is not None:
            self.udp.close()


class UdpClientLink(UdpServerLink):
    """``udpout``: a UDP socket on a free local port talking to one vehicle's fixed address."""

    async def start(self) -> None:
        self.udp = await UdpEndpoint.open(
            self._received, ("0.0.0.0", 0), clock=self.clock, max_peers=16, signing=self.signing
        )

    @property
    def remote(self) -> tuple[str, int]:
        return self.endpoint.host, self.endpoint.port

    def _peers(self) -> list[Hashable]:
        return [(self.name, self.remote)]


class TcpClientLink(Link):
    """``tcp``: one connection to one vehicle, reconnected with back-off while the link runs."""

    def __init__(
        self,
        endpoint: Endpoint,
        on_messages: OnLinkMessages,
        *,
        backoff_s: tuple[float, float] = (0.2, 2.0),
        **kwargs,
    ) -> None:
        super().__init__(endpoint, on_messages, **kwargs)
        self.backoff_s = backoff_s
        self.connection: StreamConnection | None = None
        self.connects = 0
        self.retired = LinkCounters()
        self._task: asyncio.Task | None = None
        self.connected = asyncio.Event()

    @property
    def source(self) -> Hashable:
        return (self.name, "tcp")

    async def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"link {self.name}")

    async def _run(self) -> None:
        delay = self.backoff_s[0]
        while True:
            try:
                conn = await connect_stream(
                    lambda _peer, messages, now: self._deliver(self.source, messages, now),
                    self.endpoint.host,
                    self.endpoint.port,
                    clock=self.clock,
                    signing=self.signing,
                )
            except OSError as err:
                log.debug("%s: connect failed (%s), retry in %.1f s", self.name, err, delay)
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, self.backoff_s[1])
                continue
            delay = self.backoff_s[0]
            self.connection = conn
            self.connects += 1
            self.connected.set()
            await conn.closed
            self.connected.clear()
            self.retired.add(conn.parser.counters)
            self.connection = None

    def _write(self, _source: Hashable, data: bytes) -> bool:
        conn = self.connection
        return conn is not None and conn.send(data)

    def _peers(self) -> list[Hashable]:
        return [self.source] if self.connection is not None else []

    def source_stats(self, _source: Hashable, sysid: int, compid: int) -> SourceStats | None:
        conn = self.connection
        return None if conn is None else conn.parser.sources.get((sysid, compid))

    def counters(self) -> LinkCounters:
        total = LinkCounters()
        total.add(self.retired)
        if self.connection is not None:
            total.add(self.connection.parser.counters)
        return total

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.connection is not None:
            self.connection.close()


LINK_CLASSES: dict[str, type[Link]] = {
    "udpin": UdpServerLink,
    "tcp": TcpClientLink,
    "udpout": UdpClientLink,
}


def open_link(endpoint: Endpoint, on_messages: OnLinkMessages, **kwargs) -> Link:
    """The link class for ``endpoint.kind`` (not started yet)."""
    return LINK_CLASSES[endpoint.kind](endpoint, on_messages, **kwargs)
