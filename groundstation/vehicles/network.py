"""The vehicles' network: routed, validated telemetry into the fleet, and messages out by sysid.

This is the receive half of a live adapter and its send path, without any asyncio: links call
:meth:`Network.on_messages`; the router drops duplicate system ids, the fleet validates and
stores, COMMAND_ACKs go to the command sender, and the network queues a `VehicleHeard` for each
new vehicle and a `PositionIn` for each accepted position (the control tick locks its phase to
those). :meth:`Network.drain_events` gives those, the router's and the fleet's events.
"""

from __future__ import annotations

from collections.abc import Hashable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.config.mission import MissionConfig
from groundstation.vehicles.events import EventQueue, PositionIn, VehicleHeard
from groundstation.vehicles.fleet import Fleet
from groundstation.vehicles.frames import MissionFrame
from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.commands import CommandSender
from protocols.mavlink.link import GCS_SYSID, Link
from protocols.mavlink.router import Router
from protocols.mavlink.signing import LinkSigner
from protocols.mavlink.stats import LinkReport, LinkStats

MAV = mavlink2
#: The position source (`fleet`): the control loop locks its phase to these.
POSITION = MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ACK = MAV.MAVLINK_MSG_ID_COMMAND_ACK


class Network:
    """Router, fleet and per-vehicle link statistics of one ground station."""

    def __init__(
        self,
        fleet: Fleet,
        sender: CommandSender,
        *,
        rebind_after_s: float = 5.0,
        signer: LinkSigner | None = None,
    ) -> None:
        self.fleet = fleet
        self.sender = sender
        #: The links' signing (None: unsigned links); its monitor's events are drained here.
        self.signer = signer
        self.router: Router[Hashable] = Router(rebind_after_s=rebind_after_s)
        self.link_stats: dict[int, LinkStats] = {}
        self.link_of_source: dict[Hashable, Link] = {}
        #: `VehicleHeard` and `PositionIn`, drained right after each `on_messages`.
        self.events = EventQueue()

    @classmethod
    def for_mission(
        cls, frame: MissionFrame, mission: MissionConfig, signer: LinkSigner | None = None
    ) -> Network:
        """A new fleet in ``frame`` and a command sender as the GCS, routed for ``mission``."""
        return cls(
            Fleet(frame),
            CommandSender(own_sysid=GCS_SYSID),
            # An id moves to another source only after silence as long as it takes to be lost.
            rebind_after_s=max(5.0, mission.lost_after_s),
            signer=signer,
        )

    def on_messages(
        self, link: Link, source: Hashable, messages: list[MAVLinkMessage], now: float
    ) -> None:
        """What a link decoded from ``source`` at ``now`` (framing already checked)."""
        self.link_of_source[source] = link
        router, fleet = self.router, self.fleet
        for msg in messages:
            if not router.accept(source, msg, now):
                continue
            header = msg.get_header()
            known = header.srcSystem in fleet.vehicles
            vehicle = fleet.ingest(msg, now)
            if vehicle is None:
                continue
            stats = self.link_stats.get(vehicle.sysid)
            if stats is None:
                stats = self.link_stats[vehicle.sysid] = LinkStats()
            stats.received(now)
            msg_id = msg.get_msgId()
            if msg_id == POSITION:
                if vehicle.position_at == now:
                    self.events.push(PositionIn(vehicle.sysid))
            elif msg_id == ACK:
                self.sender.on_ack(msg, (header.srcSystem, header.srcComponent), now)
            if not known:
                self.events.push(VehicleHeard(vehicle, link))

    def drain_events(self) -> list:
        """Its own events, then the signing monitor's, the router's and the fleet's."""
        signing = self.signer.monitor.drain_events() if self.signer is not None else []
        return (
            self.events.drain() + signing + self.router.drain_events() + self.fleet.drain_events()
        )

    def signing_state(self, sysid: int) -> str:
        """'signed', 'unsigned', 'bad signature', 'replay'; '' when links are not signed."""
        return self.signer.monitor.state_of(sysid) if self.signer is not None else ""

    def report(self, sysid: int, now: float) -> LinkReport | None:
        """Rates in and out, loss % (sequence gaps) and age of the last message of ``sysid``."""
        stats = self.link_stats.get(sysid)
        source = self.router.source_of(sysid)
        if stats is None or source is None:
            return None
        link = self.link_of_source.get(source)
        seq = link.source_stats(source, sysid, 1) if link is not None else None
        if seq is None:
            return stats.report(now)
        return stats.report(now, frames=seq.frames, lost=seq.seq_lost)

    def send(self, sysid: int, msg: MAVLinkMessage, now: float) -> bool:
        """Send to the autopilot of ``sysid`` through the link it was heard on."""
        source = self.router.source_of(sysid)
        link = self.link_of_source.get(source) if source is not None else None
        if link is None:
            return False
        ok = link.send(source, msg)
        stats = self.link_stats.get(sysid)
        if ok and stats is not None:
            stats.sent(now)
        return ok
