"""[mission.web]: the operator console's address and access token (`groundstation.console`).

    [mission.web]
    listen = "127.0.0.1:8080"   # [HOST:]PORT; port 0 picks a free one
    token_file = "console.token"  # optional: the access token (else one is generated)

`--web [HOST:]PORT` on the command line gives the same address (and turns the console on).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path

from protocols.tables import ConfigError, Table

DEFAULT_HOST = "127.0.0.1"


@dataclass(frozen=True)
class WebConfig:
    host: str = DEFAULT_HOST
    port: int = 8080
    token_file: Path | None = None

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_listen(text: str, field: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(field, f"must be [HOST:]PORT with a port 0-65535, got {text!r}")
    return host, int(port)


def parse_web(table: Table, base_dir: Path) -> WebConfig:
    """Read [mission.web]; a relative token_file is relative to the mission file's folder."""
    listen = table.string("listen", f"{DEFAULT_HOST}:8080")
    host, port = parse_listen(listen, table.field("listen"))
    token = table.raw("token_file", None)
    token_file = None
    if token is not None:
        if not isinstance(token, str) or not token:
            raise ConfigError(table.field("token_file"), "must be a file name")
        token_file = Path(token) if Path(token).is_absolute() else base_dir / token
    table.finish()
    return WebConfig(host, port, token_file)
