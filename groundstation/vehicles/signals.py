"""Stop signals of a live process: SIGINT (Ctrl-C) and SIGTERM (systemd, docker, a supervisor).

The first asks for a managed landing; any later one stops at once. Both say so, on stderr and
in the adapter's event log.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_signals(land: Callable[[str], None], stop: Callable[[str], None]) -> Iterator[None]:
    """While inside: the first stop signal calls ``land(name)``, every later one ``stop(name)``.

    Where the loop cannot take signal handlers (not the main thread), nothing is installed.
    """
    loop = asyncio.get_running_loop()
    count = 0

    def received(name: str) -> None:
        nonlocal count
        count += 1
        if count == 1:
            print(f"{name}: landing ({name} again stops at once)", file=sys.stderr, flush=True)
            land(name)
        else:
            print(f"{name} again: stopping now; the vehicles follow their own failsafes",
                  file=sys.stderr, flush=True)  # fmt: skip
            stop(name)

    installed = []
    for sig in STOP_SIGNALS:
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, received, sig.name)
            installed.append(sig)
    try:
        yield
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
