"""Installing or removing a vehicle's signing key over one link, and checking that it took.

For each connection: wait for the vehicle's heartbeat; refuse if it is armed (ArduPilot would
refuse: "Won't setup signing when armed"); send SETUP_SIGNING (the key and our timestamp, or
the all-zero key and 0 to turn signing off); then wait until the vehicle's frames are signed
with the key (or unsigned). The request itself goes out unsigned, unless disabling with a key.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.link import Endpoint, Link, gcs_heartbeat, open_link
from protocols.mavlink.signing import KEY_BYTES, Channel, key_id, timestamp_at

MAV = mavlink2
_RESEND_S = 1.0


@dataclass
class _Watch:
    """What one link has heard of its vehicle."""

    sysid: int | None = None
    source: Hashable = None
    armed: bool = False
    #: Whether the vehicle's latest frame carried a good signature / any signature.
    good: bool = False
    signed: bool = False
    texts: list[str] = field(default_factory=list)
    changed: asyncio.Event = field(default_factory=asyncio.Event)

    def on_messages(
        self, _link: Link, source: Hashable, messages: list[MAVLinkMessage], _now: float
    ) -> None:
        for msg in messages:
            if msg.get_srcComponent() != MAV.MAV_COMP_ID_AUTOPILOT1:
                continue
            if msg.get_msgId() == MAV.MAVLINK_MSG_ID_HEARTBEAT:
                if msg.type == MAV.MAV_TYPE_GCS or msg.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                    continue
                self.sysid, self.source = msg.get_srcSystem(), source
                self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            elif msg.get_msgId() == MAV.MAVLINK_MSG_ID_STATUSTEXT:
                self.texts.append(msg.text)
            if msg.get_srcSystem() == self.sysid:
                buf = msg.get_msgbuf()
                self.signed = buf[0] == MAV.PROTOCOL_MARKER_V2 and bool(buf[2] & 1)
                self.good = msg.get_signed()
            self.changed.set()

    async def until(self, predicate, deadline: float) -> bool:
        loop = asyncio.get_running_loop()
        while not predicate():
            if loop.time() >= deadline:
                return False
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), min(_RESEND_S, deadline - loop.time()))
        return True


async def provision(
    endpoints: Sequence[Endpoint], key: bytes | None, install: bool, timeout_s: float
) -> list[tuple[bool, str]]:
    """Install ``key`` (``install``) or turn signing off on the vehicle behind each endpoint;
    (confirmed, one line) per endpoint."""
    return [await _one(e, key, install, timeout_s) for e in endpoints]


async def _one(
    endpoint: Endpoint, key: bytes | None, install: bool, timeout_s: float
) -> tuple[bool, str]:
    watch = _Watch()
    now_ts = timestamp_at(time.time())
    # The channel checks the vehicle's signatures with the key; it signs only a keyed disable.
    channel = Channel.new(
        key, link_id=0, accept_unsigned=lambda _id: True, streams={}, timestamp=now_ts
    )
    channel.state.sign_outgoing = key is not None and not install
    link = open_link(endpoint, watch.on_messages, signing=channel)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    beat: asyncio.Task | None = None
    try:
        await link.start()
        beat = asyncio.create_task(_heartbeats(link))
        if not await watch.until(lambda: watch.sysid is not None, deadline):
            return False, f"{endpoint}: no vehicle heard in {timeout_s:g} s"
        assert watch.sysid is not None
        who = f"vehicle {watch.sysid} on {endpoint}"
        if watch.armed:
            return False, f"{who}: armed; a vehicle refuses signing setup when armed"
        secret = key if install and key is not None else bytes(KEY_BYTES)
        request = MAV.MAVLink_setup_signing_message(
            watch.sysid, MAV.MAV_COMP_ID_AUTOPILOT1, secret, now_ts if install else 0
        )
        link.send(watch.source, request)
        texts_before = len(watch.texts)

        def confirmed() -> bool:
            return watch.good if install else not watch.signed

        def refused() -> str | None:
            return next((t for t in watch.texts[texts_before:] if "signing" in t.lower()), None)

        while not confirmed():
            if (text := refused()) is not None:
                return False, f"{who}: refused: {text}"
            if not await watch.until(lambda: confirmed() or refused() is not None,
                                     min(deadline, loop.time() + _RESEND_S)):  # fmt: skip
                if loop.time() >= deadline:
                    return False, _not_confirmed(who, install, watch)
                link.send(watch.source, request)  # lost, or not yet acted on: ask again
        if install:
            assert key is not None
            return True, f"{who}: signing set up with key {key_id(key)}; it signs its frames"
        return True, f"{who}: signing off; it sends unsigned frames"
    finally:
        if beat is not None:
            beat.cancel()
        await link.close()


def _not_confirmed(who: str, install: bool, watch: _Watch) -> str:
    if not install:
        return f"{who}: still signs after the request (reach it over a link it trusts, or --key)"
    if watch.signed:
        return f"{who}: signs with another key (set it up over a link it trusts, e.g. SERIAL0)"
    return f"{who}: still unsigned after SETUP_SIGNING (its autopilot may not support signing)"


async def _heartbeats(link: Link) -> None:
    """udpout links speak first (PX4 waits for a heartbeat); ArduPilot counts a GCS by them."""
    beat = gcs_heartbeat()
    while True:
        link.broadcast(beat)
        await asyncio.sleep(_RESEND_S)
