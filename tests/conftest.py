"""Shared fixtures: free local ports for peers that cannot bind port 0 themselves, and one
recorded emulated flight."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import pytest


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def free_udp_port() -> int:
    """A UDP port that was free a moment ago (for clients that must be given a port number)."""
    return _free_port(socket.SOCK_DGRAM)


@pytest.fixture
def free_tcp_port() -> int:
    """A TCP port that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run folder of one emulated flight of scenarios/paper-live.toml (`flights.fly`); its
    users belong to the xdist group "flights", so one worker flies it once."""
    from flights import fly

    tmp = tmp_path_factory.mktemp("flight")
    asyncio.run(fly(tmp))
    return tmp / "run"
