"""The asyncio transports over real loopback sockets (ports picked by the OS)."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import Packer
from protocols.mavlink.link import UDP_RECEIVE_BUFFER, Endpoint, UdpServerLink
from protocols.mavlink.transport import StreamServer, UdpEndpoint, connect_stream

MAV = mavlink2
pytestmark = pytest.mark.timeout(30)


def hb(packer: Packer) -> bytes:
    data = packer.pack(MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert data is not None
    return data


class Inbox:
    """Collects (peer, message) pairs and lets a test wait for a count."""

    def __init__(self) -> None:
        self.items: list[tuple[object, mavlink2.MAVLink_message]] = []
        self._changed = asyncio.Event()

    def __call__(self, peer, messages, _now) -> None:
        self.items += [(peer, m) for m in messages]
        self._changed.set()

    async def wait_for(self, n: int, timeout: float = 5.0) -> None:
        async with asyncio.timeout(timeout):
            while len(self.items) < n:
                self._changed.clear()
                await self._changed.wait()


def test_udp_endpoint_serves_several_peers_and_replies_to_each() -> None:
    async def main() -> None:
        inbox = Inbox()
        server = await UdpEndpoint.open(inbox, ("127.0.0.1", 0))
        replies_a, replies_b = Inbox(), Inbox()
        a = await UdpEndpoint.open(replies_a, ("127.0.0.1", 0))
        b = await UdpEndpoint.open(replies_b, ("127.0.0.1", 0))
        pa, pb = Packer(1, 1), Packer(2, 1)
        for _ in range(3):
            a.sendto(hb(pa), server.local_address)
            b.sendto(hb(pb), server.local_address)
        await inbox.wait_for(6)
        assert len(server.peers) == 2
        assert server.counters().frames_ok == 6
        by_sender = {m.get_srcSystem(): peer for peer, m in inbox.items}
        reply = Packer(255, 190)
        by_sender[1].send(hb(reply))
        by_sender[2].send(hb(reply))
        await replies_a.wait_for(1)
        await replies_b.wait_for(1)
        assert replies_a.items[0][1].get_srcSystem() == 255
        for endpoint in (server, a, b):
            endpoint.close()

    asyncio.run(main())


def test_the_udpin_link_holds_a_burst_that_arrives_while_the_loop_is_busy() -> None:
    """A swarm's telemetry queues in the kernel while the loop is in a long turn."""

    async def main() -> None:
        got: list[int] = []
        link = UdpServerLink(
            Endpoint("udpin", "127.0.0.1", 0), lambda _l, _s, ms, _n: got.extend(map(id, ms))
        )
        await link.start()
        assert link.udp is not None
        sock = link.udp._transport.get_extra_info("socket")
        with open("/proc/sys/net/core/rmem_max") as f:
            rmem_max = int(f.read())
        buffer = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert buffer == 2 * min(UDP_RECEIVE_BUFFER, rmem_max)  # Linux doubles what is asked
        burst = buffer // 2048  # a loopback datagram costs about 1 KiB of buffer
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        frame = hb(Packer(1, 1))
        for _ in range(burst):  # no await: the loop cannot read until the burst is sent
            sender.sendto(frame, link.local_address)
        async with asyncio.timeout(5):
            while len(got) < burst:
                await asyncio.sleep(0.01)
        assert link.counters().frames_ok == burst
        sender.close()
        await link.close()

    asyncio.run(main())


def test_udp_peer_table_is_bounded_and_keeps_counting_after_eviction() -> None:
    async def main() -> None:
        inbox = Inbox()
        server = await UdpEndpoint.open(inbox, ("127.0.0.1", 0), max_peers=3)
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(8)]
        try:
            for k, sock in enumerate(socks):
                sock.sendto(hb(Packer(k + 1, 1)), server.local_address)
                await inbox.wait_for(k + 1)
            assert len(server.peers) == 3
            assert server.peers.evicted == 5
            assert server.counters().frames_ok == 8
        finally:
            for sock in socks:
                sock.close()
            server.close()

    asyncio.run(main())


def test_tcp_server_and_client_exchange_frames_split_anywhere() -> None:
    async def main() -> None:
        server_inbox, client_inbox = Inbox(), Inbox()
        disconnected = asyncio.Event()
        server = await StreamServer.start(
            server_inbox, "127.0.0.1", 0, on_disconnect=lambda _p: disconnected.set()
        )
        conn = await connect_stream(client_inbox, *server.address)
        data = b"".join(hb(Packer(9, 1)) for _ in range(5))
        for k in range(0, len(data), 7):
            assert conn.send(data[k : k + 7])
            await asyncio.sleep(0)  # let every slice travel on its own
        await server_inbox.wait_for(5)
        peer, _ = server_inbox.items[0]
        peer.send(hb(Packer(255, 190)))
        await client_inbox.wait_for(1)
        conn.close()
        await asyncio.wait_for(disconnected.wait(), 5)
        assert not server.connections
        assert server.counters().frames_ok == 5  # kept after the connection closed
        await server.close()

    asyncio.run(main())


def test_a_peer_that_does_not_read_loses_frames_instead_of_growing_memory() -> None:
    async def main() -> None:
        accepted: list = []
        connected = asyncio.Event()

        def on_connect(peer) -> None:
            accepted.append(peer)
            connected.set()

        server = await StreamServer.start(
            lambda *_: None, "127.0.0.1", 0, on_connect=on_connect, max_write_buffer=64 * 1024
        )
        reader, writer = await asyncio.open_connection(*server.address)
        writer.transport.pause_reading()
        await asyncio.wait_for(connected.wait(), 5)
        chunk = b"\0" * 65536
        sent = sum(accepted[0].send(chunk) for _ in range(400))  # 26 MB offered
        assert sent < 400
        assert accepted[0].tx.dropped == 400 - sent
        writer.close()
        await server.close()
        del reader

    asyncio.run(main())
