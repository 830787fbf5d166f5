"""Telemetry set-up for one vehicle: SET_MESSAGE_INTERVAL per message, REQUEST_DATA_STREAM fallback.

Default rates are never assumed: every message the ground station needs is requested, and
requested again while it does not arrive. A message whose MAV_CMD_SET_MESSAGE_INTERVAL is refused
or never answered falls back to REQUEST_DATA_STREAM for the stream group that carries it (older
ArduPilot, some companions). Sans-I/O: commands go through a
:class:`~protocols.mavlink.commands.CommandSender`, time is an argument.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .codec import MAVLinkMessage
from .commands import Command, CommandSender, Outcome, Target

#: A message counts as arriving if heard within this many of its periods (and at least 2 s).
ARRIVING_PERIODS = 5.0


@dataclass
class _Wanted:
    rate_hz: float
    stream_id: int | None
    fallback: bool = False
    requested_at: float = -1e18
    command: Command | None = None


class StreamRequester:
    """Asks one vehicle for a set of messages at given rates until they all arrive."""

    def __init__(
        self,
        target: Target,
        rates_hz: Mapping[int, float],
        stream_of: Mapping[int, int],
        *,
        retry_s: float = 3.0,
    ) -> None:
        """``rates_hz``: message id -> rate; ``stream_of``: message id -> MAV_DATA_STREAM id."""
        self.target = target
        self.retry_s = retry_s
        self._wanted = {
            msg_id: _Wanted(rate, stream_of.get(msg_id)) for msg_id, rate in rates_hz.items()
        }

    def poll(
        self, now: float, last_seen: Callable[[int], float], sender: CommandSender
    ) -> list[MAVLinkMessage]:
        """Request what is missing; returns REQUEST_DATA_STREAM messages to send (fallbacks)."""
        out: list[MAVLinkMessage] = []
        streams_sent: set[int] = set()
        for msg_id, wanted in self._wanted.items():
            if self._arriving(wanted, last_seen(msg_id), now):
                continue
            cmd = wanted.command
            if cmd is not None and cmd.outcome in (Outcome.REJECTED, Outcome.TIMEOUT):
                wanted.fallback = wanted.stream_id is not None
                wanted.command = None
            if now - wanted.requested_at < self.retry_s:
                continue
            wanted.requested_at = now
            if wanted.fallback:
                assert wanted.stream_id is not None
                if wanted.stream_id not in streams_sent:
                    streams_sent.add(wanted.stream_id)
                    out.append(self._data_stream(wanted.stream_id, self._group_rate(wanted)))
            else:
                interval_us = 1e6 / wanted.rate_hz
                wanted.command = sender.submit(
                    self.target,
                    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    (msg_id, interval_us),
                    now,
                    supersede=False,
                )
        return out

    def missing(self, now: float, last_seen: Callable[[int], float]) -> list[int]:
        """Ids of the messages not arriving yet."""
        return [m for m, w in self._wanted.items() if not self._arriving(w, last_seen(m), now)]

    def complete(self, now: float, last_seen: Callable[[int], float]) -> bool:
        return not self.missing(now, last_seen)

    def using_fallback(self, msg_id: int) -> bool:
        return self._wanted[msg_id].fallback

    def _group_rate(self, wanted: _Wanted) -> int:
        # One rate per stream group: the highest any member needs.
        rate = max(w.rate_hz for w in self._wanted.values() if w.stream_id == wanted.stream_id)
        return max(1, round(rate))

    def _data_stream(self, stream_id: int, rate_hz: int) -> MAVLinkMessage:
        return mavlink2.MAVLink_request_data_stream_message(
            self.target[0], self.target[1], stream_id, rate_hz, 1
        )

    @staticmethod
    def _arriving(wanted: _Wanted, seen_at: float, now: float) -> bool:
        return now - seen_at <= max(2.0, ARRIVING_PERIODS / wanted.rate_hz)
