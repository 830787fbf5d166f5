"""Thin asyncio transports for MAVLink: they move bytes and feed :mod:`protocols.mavlink.codec`.

- :class:`UdpEndpoint` is one UDP socket that serves many peers. Every peer address gets its own
  :class:`~protocols.mavlink.codec.FrameParser`, in a bounded
  :class:`~protocols.mavlink.codec.PeerTable`.
- :class:`StreamServer` accepts TCP connections; :func:`connect_stream` opens one. Each connection
  (:class:`StreamConnection`) has its own parser.

Every transport calls ``on_messages(peer, messages, now)`` with the decoded messages of one read,
where ``peer`` has ``send(data) -> bool`` to reply to that peer, and ``now`` comes from the clock
given to the transport (the event loop's by default). Transports never interpret messages: routing,
commands and link statistics belong to the layers above.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

from protocols.mavlink.codec import FrameParser, LinkCounters, MAVLinkMessage, PeerTable
from protocols.mavlink.signing import Channel

log = logging.getLogger(__name__)

Clock = Callable[[], float]
Address = tuple[str, int]


class Peer(Protocol):
    """Something messages came from and replies can be sent to."""

    parser: FrameParser

    @property
    def key(self) -> Any: ...

    def send(self, data: bytes) -> bool: ...


OnMessages = Callable[[Peer, list[MAVLinkMessage], float], None]
OnPeer = Callable[[Peer], None]


@dataclass(slots=True)
class TxCounters:
    """Outgoing traffic of one transport."""

    frames: int = 0
    bytes: int = 0
    #: Frames not sent: a closed connection, a full write buffer, or a socket error.
    dropped: int = 0


def _loop_clock() -> Clock:
    return asyncio.get_running_loop().time


class UdpPeer:
    """One remote address of a :class:`UdpEndpoint`."""

    __slots__ = ("address", "endpoint", "parser")

    def __init__(self, endpoint: UdpEndpoint, address: Address, parser: FrameParser) -> None:
        self.endpoint = endpoint
        self.address = address
        self.parser = parser

    @property
    def key(self) -> Address:
        return self.address

    def send(self, data: bytes) -> bool:
        return self.endpoint.sendto(data, self.address)


class UdpEndpoint(asyncio.DatagramProtocol):
    """A UDP socket serving many peers, one parser per peer address.

    Peers are kept in a bounded table (``max_peers``, least recently heard evicted first) and
    expire after ``peer_idle_s`` without traffic, so spoofed source addresses cannot grow memory.
    Sending to an address does not create a peer; only receiving from it does.
    ``receive_buffer`` (bytes) enlarges the socket's receive buffer. ``signing``: the signing
    channel every peer's parser checks frames with.
    """

    def __init__(
        self,
        on_messages: OnMessages,
        *,
        clock: Clock | None = None,
        max_peers: int = 64,
        peer_idle_s: float = 30.0,
        receive_buffer: int | None = None,
        signing: Channel | None = None,
    ) -> None:
        self._on_messages = on_messages
        self._clock = clock
        self.signing = signing
        self._receive_buffer = receive_buffer
        self.peers: PeerTable[Address, UdpPeer] = PeerTable(
            self._new_peer, max_peers=max_peers, idle_timeout_s=peer_idle_s, on_evict=self._retire
        )
        #: Counters of peers that have been evicted (live peers keep their own).
        self.retired = LinkCounters()
        self.tx = TxCounters()
        self.socket_errors = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._next_expiry = 0.0

    @classmethod
    async def open(
        cls,
        on_messages: OnMessages,
        local_addr: Address = ("127.0.0.1", 0),
        **kwargs: Any,
    ) -> UdpEndpoint:
        """Bind a UDP socket at ``local_addr`` (port 0 picks a free port)."""
        loop = asyncio.get_running_loop()
        _, endpoint = await loop.create_datagram_endpoint(
            lambda: cls(on_messages, **kwargs), local_addr=local_addr
        )
        return endpoint

    @property
    def local_address(self) -> Address:
        assert self._transport is not None, "endpoint is not open"
        host, port = self._transport.get_extra_info("sockname")[:2]
        return host, port

    def counters(self) -> LinkCounters:
        """Receive counters summed over live and evicted peers."""
        total = LinkCounters()
        total.add(self.retired)
        for _, peer in self.peers.items():
            total.add(peer.parser.counters)
        return total

    def peer(self, address: Address) -> UdpPeer:
        """A peer handle for ``address`` (the table's if known, else a detached one for sending)."""
        known = self.peers.get(address)
        return known if known is not None else self._new_peer(address)

    def sendto(self, data: bytes, address: Address) -> bool:
        if self._transport is None or self._transport.is_closing():
            self.tx.dropped += 1
            return False
        self._transport.sendto(data, address)
        self.tx.frames += 1
        self.tx.bytes += len(data)
        return True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    # asyncio.DatagramProtocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # Selector loops hand over a plain Transport subclass that implements the datagram API.
        self._transport = cast(asyncio.DatagramTransport, transport)
        if self._receive_buffer is not None:
            # Many peers at a high rate can outrun the default socket buffer between loop turns.
            sock = transport.get_extra_info("socket")
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._receive_buffer)
            granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2  # Linux doubles
            if granted < self._receive_buffer:
                log.warning(
                    "UDP receive buffer is %d KiB of the %d KiB asked (net.core.rmem_max): "
                    "telemetry bursts may be lost",
                    granted >> 10,
                    self._receive_buffer >> 10,
                )
        if self._clock is None:
            self._clock = _loop_clock()

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        assert self._clock is not None
        now = self._clock()
        address = (addr[0], addr[1])
        peer = self.peers.touch(address, now)
        messages = peer.parser.feed(data, now)
        if messages:
            self._on_messages(peer, messages, now)
        if now >= self._next_expiry:
            self.peers.expire(now)
            self._next_expiry = now + 1.0

    def error_received(self, _exc: Exception) -> None:
        # ICMP port unreachable and the like: the peer may come back, so only count it.
        self.socket_errors += 1

    def _new_peer(self, address: Address) -> UdpPeer:
        return UdpPeer(self, address, FrameParser(datagram=True, signing=self.signing))

    def _retire(self, _address: Address, peer: UdpPeer) -> None:
        self.retired.add(peer.parser.counters)


class StreamConnection(asyncio.Protocol):
    """One TCP connection with its own parser and a bounded write buffer.

    :meth:`send` drops (and counts) frames while the kernel and asyncio buffers hold more than
    ``max_write_buffer`` bytes: a peer that does not read loses telemetry instead of growing our
    memory, as it would over a radio.
    """

    def __init__(
        self,
        on_messages: OnMessages,
        *,
        on_connect: OnPeer | None = None,
        on_disconnect: OnPeer | None = None,
        clock: Clock | None = None,
        max_write_buffer: int = 256 * 1024,
        stale_after_s: float = 1.0,
        signing: Channel | None = None,
    ) -> None:
        self._on_messages = on_messages
        self._on_connect = on_connect
        self._on_disconnect = on_disconnect
        self._clock = clock
        self.max_write_buffer = max_write_buffer
        self.parser = FrameParser(datagram=False, stale_after_s=stale_after_s, signing=signing)
        self.tx = TxCounters()
        self.peername: Address | None = None
        self._transport: asyncio.Transport | None = None
        self.closed = asyncio.get_running_loop().create_future()

    @property
    def key(self) -> Address | None:
        return self.peername

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def send(self, data: bytes) -> bool:
        transport = self._transport
        if (
            transport is None
            or transport.is_closing()
            or transport.get_write_buffer_size() > self.max_write_buffer
        ):
            self.tx.dropped += 1
            return False
        transport.write(data)
        self.tx.frames += 1
        self.tx.bytes += len(data)
        return True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.Transport, transport)
        peer = transport.get_extra_info("peername")
        self.peername = (peer[0], peer[1]) if peer else None
        if self._clock is None:
            self._clock = _loop_clock()
        if self._on_connect is not None:
            self._on_connect(self)

    def data_received(self, data: bytes) -> None:
        assert self._clock is not None
        now = self._clock()
        messages = self.parser.flush_stale(now)
        messages += self.parser.feed(data, now)
        if messages:
            self._on_messages(self, messages, now)

    def connection_lost(self, _exc: Exception | None) -> None:
        self._transport = None
        if not self.closed.done():
            self.closed.set_result(None)
        if self._on_disconnect is not None:
            self._on_disconnect(self)


class StreamServer:
    """A TCP server; every accepted connection is a :class:`StreamConnection`."""

    def __init__(self, on_connect: OnPeer | None, on_disconnect: OnPeer | None) -> None:
        self._on_connect = on_connect
        self._on_disconnect = on_disconnect
        self._server: asyncio.Server | None = None
        self.connections: set[StreamConnection] = set()
        #: Receive counters of connections that have closed (open ones keep their own).
        self.retired = LinkCounters()

    @classmethod
    async def start(
        cls,
        on_messages: OnMessages,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        on_connect: OnPeer | None = None,
        on_disconnect: OnPeer | None = None,
        **kwargs: Any,
    ) -> StreamServer:
        """Listen on ``host:port`` (port 0 picks a free port)."""
        self = cls(on_connect, on_disconnect)
        loop = asyncio.get_running_loop()
        self._server = await loop.create_server(
            lambda: StreamConnection(
                on_messages, on_connect=self._connected, on_disconnect=self._disconnected, **kwargs
            ),
            host,
            port,
        )
        return self

    @property
    def address(self) -> Address:
        assert self._server is not None
        host, port = self._server.sockets[0].getsockname()[:2]
        return host, port

    def counters(self) -> LinkCounters:
        """Receive counters summed over open and closed connections."""
        total = LinkCounters()
        total.add(self.retired)
        for conn in self.connections:
            total.add(conn.parser.counters)
        return total

    async def close(self) -> None:
        assert self._server is not None
        self._server.close()
        for conn in list(self.connections):
            conn.close()
        await self._server.wait_closed()

    def _connected(self, peer: Peer) -> None:
        assert isinstance(peer, StreamConnection)
        self.connections.add(peer)
        if self._on_connect is not None:
            self._on_connect(peer)

    def _disconnected(self, peer: Peer) -> None:
        assert isinstance(peer, StreamConnection)
        self.connections.discard(peer)
        self.retired.add(peer.parser.counters)
        if self._on_disconnect is not None:
            self._on_disconnect(peer)


async def connect_stream(
    on_messages: OnMessages,
    host: str,
    port: int,
    **kwargs: Any,
) -> StreamConnection:
    """Open a TCP connection to ``host:port``."""
    loop = asyncio.get_running_loop()
    _, conn = await loop.create_connection(
        lambda: StreamConnection(on_messages, **kwargs), host, port
    )
    return conn
