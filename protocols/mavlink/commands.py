"""Sans-I/O command sender: COMMAND_LONG out, COMMAND_ACK matched back, retries and timeouts.

The MAVLink command protocol allows one outstanding command per (target, command id), since an
ACK names only the command id: a new one for the same pair either supersedes the old (which ends
CANCELLED; right for a mode change) or waits behind it (``supersede=False``; right for several
SET_MESSAGE_INTERVAL requests). A command is resent with an
incremented ``confirmation`` after ``timeout_s`` without an answer, up to ``retries`` times (MAVSDK
uses 0.5 s and 3). ``MAV_RESULT_IN_PROGRESS`` stops the retries and extends the wait to
``in_progress_timeout_s`` from the last progress report. Time is an argument everywhere.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .codec import MAVLinkMessage

Target = tuple[int, int]


class Outcome(enum.Enum):
    PENDING = "pending"
    ACCEPTED = "accepted"
    #: Answered with a result other than ACCEPTED or IN_PROGRESS (see ``Command.result``).
    REJECTED = "rejected"
    TIMEOUT = "timeout"
    CANCELLED = "cancelled"


RESULT_NAMES = {
    value: entry.name.removeprefix("MAV_RESULT_")
    for value, entry in mavlink2.enums["MAV_RESULT"].items()
    if not entry.name.endswith("ENUM_END")
}


@dataclass(eq=False)
class Command:
    """One command in flight or finished; ``on_done(command)`` is called once when it ends."""

    target: Target
    command: int
    params: tuple[float, ...]
    submitted_at: float
    attempts: int = 0
    deadline: float = 0.0
    outcome: Outcome = Outcome.PENDING
    result: int | None = None
    progress: int | None = None
    finished_at: float | None = None
    on_done: Callable[[Command], None] | None = field(default=None, repr=False)

    @property
    def done(self) -> bool:
        return self.outcome is not Outcome.PENDING

    @property
    def name(self) -> str:
        entry = mavlink2.enums["MAV_CMD"].get(self.command)
        return entry.name if entry is not None else str(self.command)

    def describe(self) -> str:
        """e.g. 'MAV_CMD_NAV_TAKEOFF -> FAILED after 1 attempt(s)'."""
        if self.outcome is Outcome.REJECTED:
            what = RESULT_NAMES.get(self.result, str(self.result))
        else:
            what = self.outcome.value.upper()
        return f"{self.name} -> {what} after {self.attempts} attempt(s)"


class CommandSender:
    """Tracks outstanding commands of one ground station; ``poll`` says what to (re)send."""

    def __init__(
        self,
        *,
        own_sysid: int,
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 5.0,
    ) -> None:
        self.own_sysid = own_sysid
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self._pending: dict[tuple[Target, int], Command] = {}
        self._due: list[Command] = []
        self._queued: dict[tuple[Target, int], deque[Command]] = {}
        self.unmatched_acks = 0

    def submit(
        self,
        target: Target,
        command: int,
        params: Sequence[float] = (),
        now: float = 0.0,
        on_done: Callable[[Command], None] | None = None,
        *,
        supersede: bool = True,
    ) -> Command:
        """Queue a COMMAND_LONG (params padded to 7 with zeros); sent by the next ``poll``."""
        if len(params) > 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        padded = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        cmd = Command(target, command, padded, now, on_done=on_done)
        key = (target, command)
        if key in self._pending and not supersede:
            self._queued.setdefault(key, deque()).append(cmd)
            return cmd
        old = self._pending.pop(key, None)
        if old is not None:
            self._finish(old, Outcome.CANCELLED, now)
        self._pending[key] = cmd
        self._due.append(cmd)
        return cmd

    def on_ack(self, msg: MAVLinkMessage, source: Target, now: float) -> Command | None:
        """Match a COMMAND_ACK from ``source``; returns the command it answers, if any."""
        target_system = getattr(msg, "target_system", 0)
        if target_system not in (0, self.own_sysid):
            return None  # an answer to another ground station
        cmd = self._pending.get((source, msg.command))
        if cmd is None:
            cmd = self._pending.get(((source[0], 0), msg.command))
        if cmd is None:
            self.unmatched_acks += 1
            return None
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            cmd.progress = msg.progress
            cmd.deadline = now + self.in_progress_timeout_s
            cmd.attempts = max(cmd.attempts, self.retries + 1)  # an answer came: no resends
            return cmd
        cmd.result = msg.result
        accepted = msg.result == mavlink2.MAV_RESULT_ACCEPTED
        self._end(
            (cmd.target, cmd.command), Outcome.ACCEPTED if accepted else Outcome.REJECTED, now
        )
        return cmd

    def poll(self, now: float) -> list[tuple[Target, MAVLinkMessage]]:
        """Messages to send now: new commands and retries; expires commands past their deadline."""
        out: list[tuple[Target, MAVLinkMessage]] = []
        for cmd in self._due:
            if not cmd.done:
                out.append(self._transmit(cmd, now))
        self._due.clear()
        for key, cmd in list(self._pending.items()):
            if now < cmd.deadline:
                continue
            if cmd.attempts <= self.retries:
                out.append(self._transmit(cmd, now))
            else:
                self._end(key, Outcome.TIMEOUT, now)
                nxt = self._pending.get(key)
                if nxt is not None:
                    out.append(self._transmit(nxt, now))
                    self._due.remove(nxt)
        return out

    def cancel_target(self, sysid: int, now: float) -> None:
        """End every command to ``sysid`` (its link is gone)."""
        for key in [k for k in self._pending if k[0][0] == sysid]:
            for queued in self._queued.pop(key, ()):
                self._finish(queued, Outcome.CANCELLED, now)
            self._end(key, Outcome.CANCELLED, now)

    @property
    def outstanding(self) -> int:
        return len(self._pending)

    def _end(self, key: tuple[Target, int], outcome: Outcome, now: float) -> None:
        """Finish the outstanding command of ``key`` and release the next one queued behind it."""
        self._finish(self._pending.pop(key), outcome, now)
        queue = self._queued.get(key)
        if queue:
            nxt = queue.popleft()
            self._pending[key] = nxt
            self._due.append(nxt)
        if not queue:
            self._queued.pop(key, None)

    def _transmit(self, cmd: Command, now: float) -> tuple[Target, MAVLinkMessage]:
        confirmation = min(cmd.attempts, 255)
        cmd.attempts += 1
        cmd.deadline = now + self.timeout_s
        msg = mavlink2.MAVLink_command_long_message(
            cmd.target[0], cmd.target[1], cmd.command, confirmation, *cmd.params
        )
        return cmd.target, msg

    @staticmethod
    def _finish(cmd: Command, outcome: Outcome, now: float) -> None:
        cmd.outcome = outcome
        cmd.finished_at = now
        if cmd.on_done is not None:
            cmd.on_done(cmd)
