"""MAVLink 2 signing of an emulated vehicle, as ArduPilot's ``GCS_Signing.cpp`` does it.

- :class:`StoredKey` is what the firmware keeps in storage: the key and a timestamp. SETUP_SIGNING
  replaces both (the vehicle core refuses it while armed).
- :class:`RadioSigning` is one vehicle's signing channels, one per link: TCP is channel 0 (link
  id 0), UDP channel 1. Each channel signs what it sends and checks what it receives, with one
  table of stream timestamps for the vehicle. The *trusted* link (ArduPilot: channel 0, USB or
  SITL's SERIAL0) accepts unsigned and wrongly signed frames; every other link accepts only
  RADIO_STATUS and RADIO unsigned.
- On loading a key a channel's timestamp is the stored one plus a minute, the stored timestamp
  is refreshed every 30 s, and the timestamp follows the wall clock (ArduPilot: GPS time).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols.mavlink.signing import (
    ALWAYS_UNSIGNED,
    REPLAY_WINDOW_TICKS,
    Channel,
    timestamp_at,
)

LINK_IDS = {"tcp": 0, "udp": 1}
TRUSTED_LINKS = ("tcp", "udp", "none")
#: ArduPilot saves the timestamp every 30 s.
SAVE_PERIOD_S = 30.0


@dataclass
class StoredKey:
    """The firmware's stored key (None: never set up) and timestamp; ``version`` counts the
    installs, so the radio knows when to load it again."""

    key: bytes | None = None
    timestamp: int = 0
    version: int = 0

    def install(self, key: bytes, timestamp: int) -> None:
        self.key, self.timestamp = key, timestamp
        self.version += 1

    @property
    def active(self) -> bool:
        """A key is set and is not the all-zero 'off' key with timestamp 0."""
        return self.key is not None and (any(self.key) or self.timestamp != 0)


class RadioSigning:
    """The signing channels of one vehicle's links."""

    def __init__(self, links: tuple[str, ...], trusted: str) -> None:
        self.trusted = trusted
        self.streams: dict[tuple[int, int, int], int] = {}
        self.channels = {
            name: Channel.new(
                None,
                link_id=LINK_IDS[name],
                accept_unsigned=(lambda _id: True) if name == trusted else _untrusted,
                streams=self.streams,
            )
            for name in links
        }
        self.loaded = -1  # the StoredKey version the channels hold
        self._next_save = 0.0

    def load(self, stored: StoredKey, unix_s: float) -> None:
        """Load the stored key on every channel (ArduPilot's load_signing_key)."""
        self.loaded = stored.version
        key = stored.key if stored.active else None
        for channel in self.channels.values():
            channel.set_key(key, 0)
            # Set, not raised: a minute past the stored time, then on to the wall clock.
            channel.state.timestamp = stored.timestamp + REPLAY_WINDOW_TICKS
            if key is not None:
                channel.advance(unix_s)

    def tick(self, stored: StoredKey, sim_s: float, unix_s: float) -> None:
        """Follow a new install, the wall clock, and save the timestamp every 30 s."""
        if stored.version != self.loaded:
            self.load(stored, unix_s)
        if not stored.active:
            return
        for channel in self.channels.values():
            channel.advance(unix_s)
        if sim_s >= self._next_save:
            self._next_save = sim_s + SAVE_PERIOD_S
            stored.timestamp = max(c.timestamp for c in self.channels.values())


def _untrusted(msg_id: int) -> bool:
    return msg_id in ALWAYS_UNSIGNED


def initial_store(key: bytes | None, unix_s: float) -> StoredKey:
    """A vehicle that starts with ``key`` (``--signing-key``), its timestamp saved just now."""
    return StoredKey() if key is None else StoredKey(key, timestamp_at(unix_s))
