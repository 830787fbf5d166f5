"""MAVLink 2 message signing on top of pymavlink's: keys, channels, verdicts, timestamps.

pymavlink computes and checks the signatures (``MAVLink.signing``); this module arranges its
state the way ArduPilot does (``GCS_Signing.cpp``) and reports what happened to each frame:

- A *channel* is one pymavlink ``MAVLinkSigning``: the key, the ``link_id`` this side signs
  with, its own timestamp and the policy for unsigned frames. Every parser and packer of one
  link shares its channel, and every channel of one process shares one table of stream
  timestamps, so a frame replayed through another link or from a spoofed address is still old.
- :class:`SignedMAVLink` is the parser: pymavlink's, with the verdict of each frame recorded
  (:class:`Verdict`) and one fix. pymavlink records a stream's timestamp *before* it checks the
  signature, so one forged frame with a far-future timestamp would make every genuine frame of
  that stream look old; the C library (``mavlink_signature_check``) checks the signature first.
  Here a frame that fails leaves the stream's timestamp as it was.
- :class:`SigningMonitor` tallies the verdicts per system id and queues an event when a
  system's state changes (signed, unsigned, bad signature, replay).

Timestamps count 10 µs since 2015-01-01 00:00 UTC. Nothing here reads a clock or a file except
the key and timestamp helpers at the bottom, which the adapters call.
"""

from __future__ import annotations

import enum
import hashlib
import math
import os
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAV = mavlink2
KEY_BYTES = 32
#: Unix time of the signing epoch, 2015-01-01 00:00:00 UTC.
EPOCH_UNIX_S = 1420070400
#: Timestamp units per second (10 µs).
TICKS_PER_S = 100_000
#: A stream first seen this far behind our clock is refused (pymavlink's and the C library's).
REPLAY_WINDOW_TICKS = 60 * TICKS_PER_S
#: What ArduPilot accepts unsigned on every link: a telemetry radio's own status.
ALWAYS_UNSIGNED = frozenset({MAV.MAVLINK_MSG_ID_RADIO_STATUS, MAV.MAVLINK_MSG_ID_RADIO})

AcceptUnsigned = Callable[[int], bool]  # msg id -> accept it unsigned (or wrongly signed)?


class Verdict(enum.Enum):
    """What the signature of one frame said."""

    SIGNED = "signed"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAY = "replay"


class SigningKeyError(ValueError):
    """A key file or passphrase that cannot be used, with the reason."""


def timestamp_at(unix_s: float) -> int:
    """The signing timestamp of a Unix time."""
    return max(0, int((unix_s - EPOCH_UNIX_S) * TICKS_PER_S))


def key_id(key: bytes) -> str:
    """A name for a key that does not reveal it: the first 8 hex digits of its SHA-256."""
    return hashlib.sha256(key).hexdigest()[:8]


def key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` installs: SHA-256 of the passphrase."""
    if not passphrase:
        raise SigningKeyError("the passphrase is empty")
    return hashlib.sha256(passphrase.encode()).digest()


@dataclass(eq=False)
class Channel:
    """One link's signing: pymavlink's state object, shared by the link's parsers and packer,
    and the monitor its verdicts go to."""

    state: mavlink2.MAVLinkSigning
    monitor: SigningMonitor | None = None

    @classmethod
    def new(
        cls,
        key: bytes | None,
        *,
        link_id: int,
        accept_unsigned: AcceptUnsigned,
        streams: dict[tuple[int, int, int], int],
        timestamp: int = 0,
        monitor: SigningMonitor | None = None,
    ) -> Channel:
        """A channel that signs with ``link_id``; ``streams`` is the process's shared table of
        stream timestamps. ``key=None``: no signing (yet)."""
        state = mavlink2.MAVLinkSigning()
        state.link_id = link_id
        state.stream_timestamps = streams
        state.allow_unsigned_callback = lambda _mav, msg_id: accept_unsigned(msg_id)
        channel = cls(state, monitor)
        channel.set_key(key, timestamp)
        return channel

    @property
    def active(self) -> bool:
        return self.state.secret_key is not None

    @property
    def timestamp(self) -> int:
        return self.state.timestamp

    def set_key(self, key: bytes | None, timestamp: int) -> None:
        """Install ``key`` (None: signing off) with our clock at least at ``timestamp``."""
        if key is not None and len(key) != KEY_BYTES:
            raise SigningKeyError(f"a key has {KEY_BYTES} bytes, not {len(key)}")
        self.state.secret_key = None if key is None else bytes(key)
        self.state.sign_outgoing = key is not None
        self.state.timestamp = max(self.state.timestamp, timestamp)

    def advance(self, unix_s: float) -> None:
        """Keep our timestamp at least at the wall clock: it only counts frames otherwise, and a
        peer refuses a new stream that is a minute behind its own clock."""
        self.state.timestamp = max(self.state.timestamp, timestamp_at(unix_s))


class SignedMAVLink(mavlink2.MAVLink):
    """pymavlink's parser; ``verdict`` says what the last frame's signature said."""

    def __init__(self, channel: mavlink2.MAVLinkSigning) -> None:
        super().__init__(None)
        self.signing = channel
        self.verdict = Verdict.UNSIGNED

    def decode(self, msgbuf: bytearray) -> mavlink2.MAVLink_message:
        signed = msgbuf[0] == mavlink2.PROTOCOL_MARKER_V2 and msgbuf[2] & MAV.MAVLINK_IFLAG_SIGNED
        self.verdict = Verdict.SIGNED if signed else Verdict.UNSIGNED
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        streams = signing.stream_timestamps
        key = (msgbuf[-13], srcSystem, srcComponent)
        before, clock = streams.get(key), signing.timestamp
        if super().check_signature(msgbuf, srcSystem, srcComponent):
            self.verdict = Verdict.SIGNED
            return True
        # Refused: by its timestamp or its signature? Ask pymavlink again with no history (a
        # second HMAC, on refused frames only); then put the history back as it was.
        streams.pop(key, None)
        signing.timestamp = 0
        genuine = super().check_signature(msgbuf, srcSystem, srcComponent)
        self.verdict = Verdict.REPLAY if genuine else Verdict.BAD_SIGNATURE
        signing.timestamp = clock
        if before is None:
            streams.pop(key, None)
        else:
            streams[key] = before
        return False


@dataclass(slots=True)
class SystemSigning:
    """The verdicts on one system id's frames."""

    state: Verdict
    since: float
    last_signed: float = -math.inf
    counts: dict[str, int] = field(default_factory=dict)
    #: Frames refused for their signature.
    dropped: int = 0


@dataclass(frozen=True)
class SigningEvent:
    sysid: int
    state: Verdict
    accepted: bool
    at: float
    #: A refused frame among good ones (an injector or a replay), not a change of state.
    intrusion: bool = False

    def describe(self) -> str:
        if self.intrusion:
            return (
                f"signing: system {self.sysid} signs, but a frame in its name was refused "
                f"({self.state.value}): an injector or a replay?"
            )
        what = {
            Verdict.SIGNED: "signs its frames: accepted",
            Verdict.UNSIGNED: "sends unsigned frames (no key set up?)",
            Verdict.BAD_SIGNATURE: "sends frames with a bad signature (another key?)",
            Verdict.REPLAY: "sends frames with old timestamps (a replay?)",
        }[self.state]
        if self.state is not Verdict.SIGNED:
            what += ": accepted, flagged" if self.accepted else ": dropped"
        return f"signing: system {self.sysid} {what}"


class SigningMonitor:
    """Per system id: its state, counts by verdict, and an event when the state changes.

    A system that sent a good signature in the last ``hold_s`` seconds stays *signed*: frames
    refused in its name meanwhile (an injector, a replay) are counted and reported once, and do
    not flip its state back and forth.
    """

    def __init__(self, *, hold_s: float = 3.0, max_systems: int = 1024) -> None:
        self.systems: dict[int, SystemSigning] = {}
        self.hold_s = hold_s
        self.max_systems = max_systems
        self.events: list[SigningEvent] = []

    def record(self, sysid: int, verdict: Verdict, accepted: bool, now: float) -> None:
        system = self.systems.get(sysid)
        if system is not None and verdict is system.state is Verdict.SIGNED:  # every frame
            system.counts["signed"] += 1
            system.last_signed = now
            return
        if system is None:
            if len(self.systems) >= self.max_systems:
                return  # spoofed ids cannot grow this: the link still counts the frames
            system = self.systems[sysid] = SystemSigning(verdict, now)
            self.events.append(SigningEvent(sysid, verdict, accepted, now))
        count = system.counts.get(verdict.value, 0) + 1
        system.counts[verdict.value] = count
        if not accepted:
            system.dropped += 1
        if verdict is Verdict.SIGNED:
            system.last_signed = now
        state = Verdict.SIGNED if now - system.last_signed <= self.hold_s else verdict
        if state is not system.state:
            system.state, system.since = state, now
            self.events.append(SigningEvent(sysid, state, accepted, now))
        elif state is Verdict.SIGNED and verdict is not Verdict.SIGNED and count == 1:
            self.events.append(SigningEvent(sysid, verdict, accepted, now, intrusion=True))

    def state_of(self, sysid: int) -> str:
        """'signed', 'unsigned', 'bad signature', 'replay', or '' if nothing was heard."""
        system = self.systems.get(sysid)
        return system.state.value if system is not None else ""

    def drain_events(self) -> list[SigningEvent]:
        events, self.events = self.events, []
        return events


class LinkSigner:
    """The signing of one process's links: a channel per link (``link_id`` = its index), one
    table of stream timestamps, one monitor, one key.

    ``require``: unsigned and wrongly signed frames are refused (but RADIO_STATUS and RADIO, as
    ArduPilot lets them through); otherwise they are accepted and flagged by the monitor.
    """

    def __init__(self, key: bytes, *, require: bool, timestamp: int) -> None:
        self.key = key
        self.require = require
        self.streams: dict[tuple[int, int, int], int] = {}
        self.monitor = SigningMonitor()
        self.channels: list[Channel] = []
        self._start = timestamp

    def _accept_unsigned(self, msg_id: int) -> bool:
        return not self.require or msg_id in ALWAYS_UNSIGNED

    def channel(self) -> Channel:
        """A new link's channel."""
        channel = Channel.new(
            self.key,
            link_id=len(self.channels) % 256,
            accept_unsigned=self._accept_unsigned,
            streams=self.streams,
            timestamp=max([self._start, *(c.timestamp for c in self.channels)]),
            monitor=self.monitor,
        )
        self.channels.append(channel)
        return channel

    def advance(self, unix_s: float) -> None:
        for channel in self.channels:
            channel.advance(unix_s)

    @property
    def timestamp(self) -> int:
        """The newest timestamp any channel has used or seen (what to persist)."""
        return max([self._start, *(c.timestamp for c in self.channels)])


# -- keys and timestamps on disk ---------------------------------------------------------------


def read_key(path: Path) -> bytes:
    """A key file: 32 raw bytes or 64 hex digits; refused unless only its owner can read it."""
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except OSError as err:
        raise SigningKeyError(f"cannot read {path}: {err.strerror}") from None
    if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(
            f"{path} has mode {stat.S_IMODE(mode):04o}: a key must be 0600 or stricter "
            f"(chmod 600 {path})"
        )
    key = data if len(data) == KEY_BYTES else _hex_key(data.strip())
    if key is None:
        raise SigningKeyError(
            f"{path} holds {len(data)} bytes: a key is 32 raw bytes or 64 hex digits"
        )
    if not any(key):
        raise SigningKeyError(f"{path} is the all-zero key, which turns signing off")
    return key


def _hex_key(text: bytes) -> bytes | None:
    if len(text) != 2 * KEY_BYTES:
        return None
    try:
        return bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        return None


def write_key(path: Path, key: bytes) -> None:
    """Write ``key`` as 64 hex digits, mode 0600; never over an existing file."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")


def timestamp_path(key_path: Path) -> Path:
    """Where our timestamp is kept for a key: beside it, as ArduPilot keeps it with the key."""
    return key_path.with_name(key_path.name + ".timestamp")


def load_timestamp(path: Path, unix_s: float) -> int:
    """Our starting timestamp: the stored one plus a minute (frames sent after it was saved
    must stay old), and never behind the wall clock."""
    try:
        stored = int(path.read_text().strip())
    except (OSError, ValueError):
        stored = 0
    return max(stored + REPLAY_WINDOW_TICKS if stored else 0, timestamp_at(unix_s))


def save_timestamp(path: Path, timestamp: int) -> None:
    """Replace the stored timestamp atomically (a crash leaves the old or the new one)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(f"{timestamp}\n")
    os.replace(tmp, path)
