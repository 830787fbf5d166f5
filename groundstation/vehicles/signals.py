"""Stop signals of a live process: SIGINT (Ctrl-C) and SIGTERM (systemd, docker, a supervisor).

The first asks for a managed landing; any later one stops at once. Both say so, on stderr and
in the adapter's event log.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_signals(land: Callable[[str], None], stop: Callable[[str], None]) -> Iterator[None]:
    """While inside: the first stop signal calls ``land(name)``, every later one ``stop(name)``.

    asyncio takes signal handlers on POSIX in the main thread only; elsewhere (a test running
    the service in a thread) nothing is installed.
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

    can = os.name == "posix" and threading.current_thread() is threading.main_thread()
    installed = STOP_SIGNALS if can else ()
    for sig in installed:
        loop.add_signal_handler(sig, received, sig.name)
    try:
        yield
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
