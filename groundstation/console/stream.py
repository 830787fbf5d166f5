"""What the server does per client, without sockets: a bounded outbox, a rate limit on what the
client sends, and the validation of its messages. Time is passed in."""

from __future__ import annotations

import json
from collections import deque

#: Frames a client may fall behind by; the oldest go first (a stale map is worth nothing).
OUTBOX_FRAMES = 8
#: What a client may send: a burst of this many messages, refilled at RATE per second.
BURST = 20
RATE_PER_S = 5.0
MAX_MESSAGE_BYTES = 2048
VERBS = ("start", "pause", "resume", "land", "rtl", "status", "density")  # density FILE
REPLAY_ACTIONS = ("play", "pause", "seek", "speed")


class MessageError(ValueError):
    """A client message that is not one the console understands (the client is dropped)."""


class Outbox:
    """The frames waiting for one client: at most `size`; adding to a full one drops the oldest."""

    def __init__(self, size: int = OUTBOX_FRAMES) -> None:
        self._items: deque[str] = deque(maxlen=size)
        self.dropped = 0

    def put(self, item: str) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)

    def take(self) -> list[str]:
        items = list(self._items)
        self._items.clear()
        return items


class RateLimit:
    """Token bucket: `allow(now)` is False once a client sends faster than it refills."""

    def __init__(self, rate_per_s: float = RATE_PER_S, burst: int = BURST) -> None:
        self.rate, self.burst = rate_per_s, float(burst)
        self._tokens, self._at = float(burst), None

    def allow(self, now: float) -> bool:
        if self._at is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


def parse_message(text: str) -> dict:
    """A client message as a dict, or MessageError with the reason.

    {"type": "command", "command": "pause" | "land 3" | ...} or
    {"type": "replay", "action": "play" | "pause" | "seek" | "speed", "value": number}.
    """
    if len(text.encode("utf-8", "replace")) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message longer than {MAX_MESSAGE_BYTES} bytes")
    try:
        msg = json.loads(text)
    except ValueError:
        raise MessageError("not JSON") from None
    if not isinstance(msg, dict):
        raise MessageError("not a JSON object")
    kind = msg.get("type")
    if kind == "command":
        command = msg.get("command")
        if not isinstance(command, str) or not command.strip():
            raise MessageError("command: must be a non-empty string")
        words = command.split()
        if words[0].lower() not in VERBS or len(words) > 2:
            raise MessageError(f"command: {command[:40]!r} is not one of {', '.join(VERBS)}")
        return {"type": "command", "command": " ".join(words)}
    if kind == "replay":
        action = msg.get("action")
        if action not in REPLAY_ACTIONS:
            raise MessageError(f"replay: action must be one of {', '.join(REPLAY_ACTIONS)}")
        value = msg.get("value", 0.0)
        if isinstance(value, bool) or not isinstance(value, int | float) or value != value:
            raise MessageError("replay: value must be a number")
        return {"type": "replay", "action": action, "value": float(value)}
    raise MessageError(f"unknown message type {str(kind)[:40]!r}")
