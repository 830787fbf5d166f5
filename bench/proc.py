"""Other processes the benchmarks start: a bus router, and their CPU time from /proc (Linux)."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds process ``pid`` has used so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # the name in parentheses may hold spaces
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime + stime


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def bus_router() -> Iterator[tuple[str, subprocess.Popen]]:
    """A `groundstation bus-router` on a free loopback port: (its endpoint, its process)."""
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent)) or "groundstation"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen([exe, "bus-router", "--listen", endpoint], stdout=subprocess.PIPE,
                              text=True)  # fmt: skip
    try:
        assert "listening" in router.stdout.readline()
        yield endpoint, router
    finally:
        router.terminate()
        router.wait(timeout=20)
