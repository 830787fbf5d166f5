"""Sans-I/O MAVLink framing on top of pymavlink, for both the vehicle and the ground-station side.

pymavlink owns the wire format: frames are parsed by a pymavlink ``MAVLink`` object and packed by
the dialect's message classes. This module adds what a many-peer service needs around it:

- :class:`FrameParser` keeps one pymavlink parser per byte source (a TCP connection, or one UDP
  peer address), so every source has its own partial-frame buffer and sequence counters and a
  spoofed address cannot corrupt another source's stream. It is fed ``(bytes, now)`` and returns
  decoded messages; everything it drops is counted in :class:`LinkCounters`.
- :class:`PeerTable` is the bounded per-peer map (LRU limit plus idle eviction), so spoofed
  addresses cannot grow memory without bound.
- :class:`Packer` turns message objects into bytes for one (sysid, compid) with its own sequence
  number, MAVLink 2 by default, MAVLink 1 on request.

Nothing here does I/O or reads a clock: time is an argument.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields
from typing import Generic, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .signing import Channel, SignedMAVLink, Verdict

MAVLinkMessage = mavlink2.MAVLink_message

#: Start-of-frame markers.
MARKER_V1 = mavlink2.PROTOCOL_MARKER_V1
MARKER_V2 = mavlink2.PROTOCOL_MARKER_V2

# pymavlink's parser state right after a frame (what it resets ``expected_length`` to).
_IDLE_EXPECTED_LENGTH = mavlink2.HEADER_LEN_V1 + 2
# A datagram full of fake start markers costs one decode attempt (about 4 us) per byte. Past this
# many rejected candidates in one feed the rest of the input is discarded and counted as garbage:
# that bounds the work per feed at about 10 ms, sparing any real frame in an MTU-sized datagram.
_MAX_REJECTS_PER_FEED = 2048
# pymavlink's reason for a frame its signing policy refuses.
_SIGNATURE_REFUSED = "Invalid signature"
# Sequence jumps of this size or more are treated as reordering/duplication, not loss.
_SEQ_REORDER_THRESHOLD = 128


@dataclass(slots=True)
class LinkCounters:
    """What a parser accepted and dropped. Counts are cumulative; add them with :meth:`add`.

    A corrupted frame may be counted more than once (``bad_crc``/``truncated``) because the parser
    resynchronises byte by byte and re-examines any start marker inside the rejected bytes: that is
    what lets a valid frame that follows a damaged one through.
    """

    bytes_in: int = 0
    frames_ok: int = 0
    #: Candidate frames rejected by the checksum (or a malformed header/payload).
    bad_crc: int = 0
    #: Bytes skipped while looking for a start-of-frame marker.
    garbage_bytes: int = 0
    #: Frames cut short: a datagram ended mid-frame, or a stream went idle mid-frame.
    truncated: int = 0
    #: Well-framed messages whose id the dialect does not know (their CRC cannot be checked).
    unknown_msgid: int = 0
    #: Packets missing according to each source's sequence numbers.
    seq_lost: int = 0
    #: Sequence jumps too large to be loss: duplicated, reordered, or two senders sharing an id.
    seq_out_of_order: int = 0
    #: Well-formed frames refused for their signature: unsigned, wrongly signed, or replayed.
    signature_rejected: int = 0

    def add(self, other: LinkCounters) -> None:
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def dropped(self) -> int:
        """Everything rejected at the framing level (frames, not bytes)."""
        return self.bad_crc + self.truncated + self.unknown_msgid


@dataclass(slots=True)
class SourceStats:
    """Per (sysid, compid) statistics inside one parser."""

    frames: int = 0
    last_seq: int = -1
    seq_lost: int = 0
    seq_out_of_order: int = 0
    last_seen: float = 0.0
    mavlink1: bool = False


class FrameParser:
    """One pymavlink parser for one byte source.

    ``datagram=True`` treats every :meth:`feed` as a self-contained datagram: a partial frame left
    at its end is counted as truncated and discarded (after re-scanning it for a real frame start).
    ``datagram=False`` is for byte streams: a partial frame waits for more bytes, and
    :meth:`flush_stale` gives it up once the stream has been idle for ``stale_after_s``.
    ``signing``: the link's signing channel (:mod:`.signing`); once it has a key, frames its
    policy refuses are counted in ``signature_rejected`` and every verdict goes to its monitor.
    """

    def __init__(
        self,
        *,
        datagram: bool,
        stale_after_s: float = 1.0,
        counters: LinkCounters | None = None,
        signing: Channel | None = None,
    ) -> None:
        self._signed = None if signing is None else SignedMAVLink(signing.state)
        self._mav = mavlink2.MAVLink(None) if self._signed is None else self._signed
        self._monitor = signing.monitor if signing is not None else None
        # Robust parsing returns MAVLink_bad_data instead of raising, so nothing escapes feed().
        self._mav.robust_parsing = True
        self.datagram = datagram
        self.stale_after_s = stale_after_s
        self.counters = counters if counters is not None else LinkCounters()
        self.sources: dict[tuple[int, int], SourceStats] = {}
        self.last_rx = 0.0
        self._rejects = 0

    def feed(self, data: bytes, now: float) -> list[MAVLinkMessage]:
        """Parse ``data`` received at ``now``; return the valid messages in arrival order."""
        self.counters.bytes_in += len(data)
        self.last_rx = now
        self._rejects = 0
        out: list[MAVLinkMessage] = []
        self._parse(data, now, out)
        if self.datagram:
            self._drain_tail(now, out)
        return out

    def flush_stale(self, now: float) -> list[MAVLinkMessage]:
        """Give up a partial frame that has waited longer than ``stale_after_s`` (streams)."""
        if self._mav.buf_len() == 0 or now - self.last_rx < self.stale_after_s:
            return []
        self._rejects = 0
        out: list[MAVLinkMessage] = []
        self._drain_tail(now, out)
        return out

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete frame waiting for the rest of it."""
        return self._mav.buf_len()

    def _parse(self, data: bytes | bytearray, now: float, out: list[MAVLinkMessage]) -> None:
        mav = self._mav
        msg = mav.parse_char(data)
        while msg is not None:
            self._classify(msg, now, out)
            if self._rejects > _MAX_REJECTS_PER_FEED:
                self.counters.garbage_bytes += mav.buf_len()
                self._reset(b"")
                return
            msg = mav.parse_char(b"")

    def _classify(self, msg: MAVLinkMessage, now: float, out: list[MAVLinkMessage]) -> None:
        if isinstance(msg, mavlink2.MAVLink_bad_data):
            if msg.reason == "Bad prefix":
                self.counters.garbage_bytes += len(msg.data)
                return
            if msg.reason == _SIGNATURE_REFUSED:
                # A whole, CRC-valid frame: nothing inside it to re-scan.
                self.counters.signature_rejected += 1
                self._verdict(msg.data, False, now)
                return
            # A rejected candidate frame: count it and look again from the byte after its start
            # marker, so that a real frame hidden behind a damaged one is not thrown away.
            self.counters.bad_crc += 1
            self._rejects += 1
            self._rewind(bytes(msg.data[1:]))
            return
        if isinstance(msg, mavlink2.MAVLink_unknown):
            # Unchecked (no CRC extra for an unknown id), so it may be a fake frame start inside
            # garbage: count it and re-scan its bytes like a rejected frame.
            self.counters.unknown_msgid += 1
            self._rejects += 1
            self._rewind(bytes(msg.data[1:]))
            return
        self.counters.frames_ok += 1
        self._track_sequence(msg, now)
        signed, monitor = self._signed, self._monitor
        if monitor is not None and signed is not None and signed.signing.secret_key is not None:
            monitor.record(msg.get_srcSystem(), signed.verdict, True, now)
        out.append(msg)

    def _verdict(self, frame: bytes | bytearray, accepted: bool, now: float) -> None:
        if self._monitor is not None and self._signed is not None:
            sysid = frame[5] if frame[0] == MARKER_V2 else frame[3]
            self._monitor.record(sysid, self._signed.verdict, accepted, now)

    @property
    def verdict(self) -> Verdict | None:
        """The signature verdict of the last frame (None without a signing channel)."""
        return None if self._signed is None else self._signed.verdict

    def _track_sequence(self, msg: MAVLinkMessage, now: float) -> None:
        header = msg.get_header()
        key = (header.srcSystem, header.srcComponent)
        stats = self.sources.get(key)
        if stats is None:
            stats = self.sources[key] = SourceStats()
        if stats.last_seq >= 0:
            gap = (header.seq - stats.last_seq - 1) & 0xFF
            if gap >= _SEQ_REORDER_THRESHOLD:
                stats.seq_out_of_order += 1
                self.counters.seq_out_of_order += 1
            elif gap:
                stats.seq_lost += gap
                self.counters.seq_lost += gap
        stats.last_seq = header.seq
        stats.frames += 1
        stats.last_seen = now
        stats.mavlink1 = msg.get_msgbuf()[0] == MARKER_V1

    def _drain_tail(self, now: float, out: list[MAVLinkMessage]) -> None:
        # Whatever is left starts with a start marker but is incomplete: it was truncated. Re-scan
        # from the next byte in case a complete frame starts inside it.
        mav = self._mav
        while mav.buf_len() > 0:
            self.counters.truncated += 1
            self._rejects += 1
            tail = bytes(mav.buf[mav.buf_index + 1 :])
            self._reset(b"")
            if self._rejects > _MAX_REJECTS_PER_FEED:
                self.counters.garbage_bytes += len(tail)
                return
            self._parse(tail, now, out)

    def _rewind(self, prefix: bytes) -> None:
        mav = self._mav
        self._reset(prefix + bytes(mav.buf[mav.buf_index :]))

    def _reset(self, pending: bytes) -> None:
        mav = self._mav
        mav.buf = bytearray(pending)
        mav.buf_index = 0
        mav.expected_length = _IDLE_EXPECTED_LENGTH


K = TypeVar("K")
V = TypeVar("V")


@dataclass(slots=True)
class _PeerEntry(Generic[V]):
    value: V
    last_seen: float


class PeerTable(Generic[K, V]):
    """Bounded map of per-peer state: least-recently-seen eviction at ``max_peers``, idle expiry.

    ``factory(key)`` creates the state of a new peer; ``on_evict(key, value)`` (optional) is told
    about every peer that leaves, whether pushed out by the limit or expired.
    """

    def __init__(
        self,
        factory: Callable[[K], V],
        *,
        max_peers: int = 256,
        idle_timeout_s: float = 60.0,
        on_evict: Callable[[K, V], None] | None = None,
    ) -> None:
        if max_peers < 1:
            raise ValueError("max_peers must be at least 1")
        self._factory = factory
        self._entries: OrderedDict[K, _PeerEntry[V]] = OrderedDict()
        self.max_peers = max_peers
        self.idle_timeout_s = idle_timeout_s
        self._on_evict = on_evict
        self.evicted = 0

    def touch(self, key: K, now: float) -> V:
        """The state of ``key`` (created if new), marked as seen at ``now``."""
        entry = self._entries.get(key)
        if entry is None:
            while len(self._entries) >= self.max_peers:
                old_key, old = self._entries.popitem(last=False)
                self._evict(old_key, old.value)
            entry = self._entries[key] = _PeerEntry(self._factory(key), now)
        else:
            entry.last_seen = now
            self._entries.move_to_end(key)
        return entry.value

    def get(self, key: K) -> V | None:
        entry = self._entries.get(key)
        return None if entry is None else entry.value

    def expire(self, now: float) -> list[K]:
        """Drop peers idle for longer than ``idle_timeout_s``; return their keys."""
        gone: list[K] = []
        while self._entries:
            key, entry = next(iter(self._entries.items()))
            if now - entry.last_seen <= self.idle_timeout_s:
                break
            del self._entries[key]
            self._evict(key, entry.value)
            gone.append(key)
        return gone

    def last_seen(self, key: K) -> float | None:
        entry = self._entries.get(key)
        return None if entry is None else entry.last_seen

    def _evict(self, key: K, value: V) -> None:
        self.evicted += 1
        if self._on_evict is not None:
            self._on_evict(key, value)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def items(self) -> Iterator[tuple[K, V]]:
        return ((k, e.value) for k, e in self._entries.items())


@dataclass(slots=True)
class Packer:
    """Packs messages from one (sysid, compid) with its own sequence counter.

    ``mavlink_version=1`` sends MAVLink 1 frames; messages with ids above 255 cannot be expressed
    in MAVLink 1 and :meth:`pack` returns ``None`` for them (counted in ``unsendable``).
    """

    sysid: int
    compid: int
    mavlink_version: int = 2
    #: The link's signing channel: frames are signed once it has a key (MAVLink 2 only).
    signing: Channel | None = None
    unsendable: int = 0
    _mav: mavlink2.MAVLink = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.mavlink_version not in (1, 2):
            raise ValueError(f"mavlink_version must be 1 or 2, not {self.mavlink_version!r}")
        if not (1 <= self.sysid <= 255 and 0 <= self.compid <= 255):
            raise ValueError(f"invalid MAVLink address ({self.sysid}, {self.compid})")
        self._mav = mavlink2.MAVLink(None, self.sysid, self.compid)
        if self.signing is not None:
            self._mav.signing = self.signing.state

    def pack(self, msg: MAVLinkMessage) -> bytes | None:
        v1 = self.mavlink_version == 1
        # get_msgId(), not .id: messages with an ``id`` field (STATUSTEXT, BATTERY_STATUS, ...)
        # shadow the class attribute with that field's value.
        if v1 and msg.get_msgId() > 255:
            self.unsendable += 1
            return None
        data = msg.pack(self._mav, force_mavlink1=v1)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        return data

    @property
    def seq(self) -> int:
        """Sequence number of the next packed frame."""
        return self._mav.seq


def target_of(msg: MAVLinkMessage) -> tuple[int, int] | None:
    """``(target_system, target_component)`` of an addressed message, ``None`` for broadcasts.

    A message with only ``target_system`` gets component 0 (any component).
    """
    system = getattr(msg, "target_system", None)
    if system is None:
        return None
    return system, getattr(msg, "target_component", 0)


def addressed_to(msg: MAVLinkMessage, sysid: int, compid: int) -> bool:
    """True if ``msg`` is for (sysid, compid): no target, or matching/zero (broadcast) ids."""
    target = target_of(msg)
    if target is None:
        return True
    system, component = target
    return system in (0, sysid) and component in (0, compid)
