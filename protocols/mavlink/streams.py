"""Telemetry set-up for one vehicle: the rates it needs, and less of what it does not use.

Default rates are never assumed, in either direction:
- every message the ground station needs is requested with MAV_CMD_SET_MESSAGE_INTERVAL once at
  the start, whether it arrives or not (PX4's onboard link sends GLOBAL_POSITION_INT at 50 Hz
  unasked), requested again while it does not arrive, and again (ATTEMPTS times) while it
  arrives at more than TOO_FAST times its rate;
- a message it does not use that arrives faster than UNUSED_HZ is asked to stop (interval −1):
  PX4's onboard defaults are about 400 messages/s per vehicle (ATTITUDE 100 Hz, HIGHRES_IMU 50 Hz),
  100 000 messages/s into the service at 250 vehicles. The link's own messages (KEEP) never are.
A message whose SET_MESSAGE_INTERVAL is refused or never answered falls back to
REQUEST_DATA_STREAM for the stream group that carries it (older ArduPilot, some companions).
Messages sent on change only (``once``: PX4's GPS_GLOBAL_ORIGIN stream sends only when the
origin moves, ArduPilot sends HOME_POSITION when home is set) are asked for with
MAV_CMD_REQUEST_MESSAGE until they have arrived once; after that the vehicle sends their
changes itself.
Rates are measured from the per-message counts the caller keeps. Sans-I/O: commands go through
a :class:`~protocols.mavlink.commands.CommandSender`, time is an argument.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .codec import MAVLinkMessage
from .commands import Command, CommandSender, Outcome, Target

MAV = mavlink2
#: A message counts as arriving if heard within this many of its periods (and at least 2 s).
ARRIVING_PERIODS = 5.0
#: Rates are measured over windows this long (s).
RATE_WINDOW_S = 2.0
#: A wanted message arriving faster than this many times its rate (plus 1 Hz) is asked again.
TOO_FAST = 2.0
#: A message nobody asked for, arriving faster than this (Hz), is asked to stop.
UNUSED_HZ = 2.0
#: Asking one message to stop, or a wanted one to slow down, is tried this often, then left
#: alone (a vehicle may acknowledge and not comply).
ATTEMPTS = 3
#: Never asked to stop: the link's heartbeat and the replies of the protocols in use.
KEEP = frozenset({
    MAV.MAVLINK_MSG_ID_HEARTBEAT, MAV.MAVLINK_MSG_ID_STATUSTEXT, MAV.MAVLINK_MSG_ID_COMMAND_ACK,
    MAV.MAVLINK_MSG_ID_PARAM_VALUE, MAV.MAVLINK_MSG_ID_MESSAGE_INTERVAL,
    MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
})  # fmt: skip
#: SET_MESSAGE_INTERVAL's interval that stops a stream.
STOP_US = -1.0


@dataclass
class _Wanted:
    rate_hz: float
    stream_id: int | None
    fallback: bool = False
    requested_at: float = -1e18
    command: Command | None = None
    slowdowns: int = 0  # requests sent because it arrived too fast


@dataclass
class _Unused:
    attempts: int = 0
    requested_at: float = -1e18


class StreamRequester:
    """Asks one vehicle for a set of messages at given rates, and to stop the rest."""

    def __init__(
        self,
        target: Target,
        rates_hz: Mapping[int, float],
        stream_of: Mapping[int, int],
        *,
        once: tuple[int, ...] = (),
        retry_s: float = 3.0,
    ) -> None:
        """``rates_hz``: message id -> rate; ``stream_of``: message id -> MAV_DATA_STREAM id;
        ``once``: message ids requested until they arrive (MAV_CMD_REQUEST_MESSAGE)."""
        self.target = target
        self.retry_s = retry_s
        self._once = dict.fromkeys(once, -1e18)  # message id -> last requested
        self._wanted = {
            msg_id: _Wanted(rate, stream_of.get(msg_id)) for msg_id, rate in rates_hz.items()
        }
        self._unused: dict[int, _Unused] = {}
        self._window_at: float | None = None
        self._window_counts: dict[int, int] = {}
        #: Measured rates (Hz) over the last full window, by message id.
        self.rates: dict[int, float] = {}

    def poll(
        self,
        now: float,
        last_seen: Callable[[int], float],
        sender: CommandSender,
        counts: Mapping[int, int] | None = None,
    ) -> list[MAVLinkMessage]:
        """Request what is missing or too fast, stop what is unused; returns REQUEST_DATA_STREAM
        messages to send (fallbacks). ``counts``: messages heard so far per id (None: rates
        are not measured)."""
        if counts is not None:
            self._measure(now, counts)
        out: list[MAVLinkMessage] = []
        streams_sent: set[int] = set()
        for msg_id, wanted in self._wanted.items():
            if self._requested(wanted) and self._settled(msg_id, wanted, last_seen(msg_id), now):
                continue
            cmd = wanted.command
            if cmd is not None and cmd.outcome in (Outcome.REJECTED, Outcome.TIMEOUT):
                wanted.fallback = wanted.stream_id is not None
                wanted.command = None
            if now - wanted.requested_at < self.retry_s:
                continue
            if self._requested(wanted) and self._arriving(wanted, last_seen(msg_id), now):
                wanted.slowdowns += 1  # asked again because it arrives too fast
            wanted.requested_at = now
            if wanted.fallback:
                assert wanted.stream_id is not None
                if wanted.stream_id not in streams_sent:
                    streams_sent.add(wanted.stream_id)
                    out.append(self._data_stream(wanted.stream_id, self._group_rate(wanted)))
            else:
                wanted.command = self._interval(msg_id, 1e6 / wanted.rate_hz, now, sender)
        self._request_once(now, last_seen, sender)
        self._stop_unused(now, sender)
        return out

    def _request_once(
        self, now: float, last_seen: Callable[[int], float], sender: CommandSender
    ) -> None:
        for msg_id, requested_at in self._once.items():
            if last_seen(msg_id) > -1e18 or now - requested_at < self.retry_s:
                continue
            self._once[msg_id] = now
            sender.submit(self.target, MAV.MAV_CMD_REQUEST_MESSAGE, (msg_id,), now, supersede=False)

    def missing(self, now: float, last_seen: Callable[[int], float]) -> list[int]:
        """Ids of the messages not arriving yet (streams) or never arrived (once)."""
        streams = [m for m, w in self._wanted.items() if not self._arriving(w, last_seen(m), now)]
        return streams + [m for m in self._once if last_seen(m) <= -1e18]

    def complete(self, now: float, last_seen: Callable[[int], float]) -> bool:
        return not self.missing(now, last_seen)

    def using_fallback(self, msg_id: int) -> bool:
        return self._wanted[msg_id].fallback

    @property
    def stopped(self) -> list[int]:
        """Ids of the unused messages asked to stop, in the order they were."""
        return list(self._unused)

    def _measure(self, now: float, counts: Mapping[int, int]) -> None:
        if self._window_at is None:
            self._window_at, self._window_counts = now, dict(counts)
            return
        span = now - self._window_at
        if span < RATE_WINDOW_S:
            return
        before = self._window_counts
        self.rates = {m: (n - before.get(m, 0)) / span for m, n in counts.items()}
        self._window_at, self._window_counts = now, dict(counts)

    def _stop_unused(self, now: float, sender: CommandSender) -> None:
        for msg_id, rate in self.rates.items():
            if (
                rate <= UNUSED_HZ
                or msg_id in self._wanted
                or msg_id in self._once
                or msg_id in KEEP
            ):
                continue
            unused = self._unused.setdefault(msg_id, _Unused())
            if unused.attempts >= ATTEMPTS or now - unused.requested_at < self.retry_s:
                continue
            unused.attempts += 1
            unused.requested_at = now
            self._interval(msg_id, STOP_US, now, sender)

    def _interval(
        self, msg_id: int, interval_us: float, now: float, sender: CommandSender
    ) -> Command:
        return sender.submit(
            self.target, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), now,
            supersede=False,
        )  # fmt: skip

    def _group_rate(self, wanted: _Wanted) -> int:
        # One rate per stream group: the highest any member needs.
        rate = max(w.rate_hz for w in self._wanted.values() if w.stream_id == wanted.stream_id)
        return max(1, round(rate))

    def _data_stream(self, stream_id: int, rate_hz: int) -> MAVLinkMessage:
        return MAV.MAVLink_request_data_stream_message(
            self.target[0], self.target[1], stream_id, rate_hz, 1
        )

    @staticmethod
    def _requested(wanted: _Wanted) -> bool:
        return wanted.requested_at > -1e18

    def _settled(self, msg_id: int, wanted: _Wanted, seen_at: float, now: float) -> bool:
        """Arriving, and not much faster than asked (a data-stream group's rate is coarse), or
        asked ATTEMPTS times to slow down."""
        if not self._arriving(wanted, seen_at, now):
            return False
        rate = self.rates.get(msg_id)
        fast = rate is not None and rate > TOO_FAST * wanted.rate_hz + 1.0
        return wanted.fallback or not fast or wanted.slowdowns >= ATTEMPTS

    @staticmethod
    def _arriving(wanted: _Wanted, seen_at: float, now: float) -> bool:
        return now - seen_at <= max(2.0, ARRIVING_PERIODS / wanted.rate_hz)
