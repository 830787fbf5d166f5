"""Asyncio helpers every layer shares: a clock scaled against the event loop's, and cancelling a
set of background tasks."""

from __future__ import annotations

import asyncio
import logging

log = logging.getLogger(__name__)


async def cancel_all(tasks: list[asyncio.Task]) -> None:
    """Cancel background tasks and wait until all have ended; one that had failed is logged. A
    cancellation of the caller itself still propagates."""
    for task in tasks:
        task.cancel()
    for task, result in zip(tasks, await asyncio.gather(*tasks, return_exceptions=True),
                            strict=True):  # fmt: skip
        if isinstance(result, Exception):
            log.error("background task %s failed: %r", task.get_name(), result)


class MissionClock:
    """Mission (or simulated) seconds: the event loop's clock scaled by ``speedup``."""

    def __init__(self, speedup: float = 1.0) -> None:
        self.speedup = speedup
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()

    def now(self) -> float:
        return (self._loop.time() - self._t0) * self.speedup

    def wall_of(self, mission_s: float) -> float:
        """The event-loop time at which mission time ``mission_s`` is reached."""
        return self._t0 + mission_s / self.speedup

    def delay_to(self, mission_s: float) -> float:
        """Event-loop seconds from now until mission time ``mission_s`` (0 once it has passed)."""
        return max(0.0, self.wall_of(mission_s) - self._loop.time())

    async def sleep_until(self, mission_s: float) -> None:
        await asyncio.sleep(self.delay_to(mission_s))

    async def wait(self, event: asyncio.Event, until: float) -> bool:
        """Wait for ``event`` until mission time ``until``; True if it is set."""
        if event.is_set():
            return True
        try:
            await asyncio.wait_for(event.wait(), self.delay_to(until))
        except TimeoutError:
            return False
        return True
