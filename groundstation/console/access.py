"""Who may command: the access token, and the WebSocket's Origin check.

Every console has a token: read from a file, or generated at start and printed with the URL.
A connection that presents it (``?token=`` on the page and the WebSocket) may send commands;
any other is read-only. Browsers send an Origin with every WebSocket handshake, so one from
another site (a page that tries to drive the console from the operator's own browser) is
refused; clients that are not browsers send none.
"""

from __future__ import annotations

import hmac
import secrets
from pathlib import Path
from urllib.parse import urlsplit

from protocols.tables import ConfigError

MIN_TOKEN_CHARS = 16


class Access:
    def __init__(self, token: str) -> None:
        if len(token) < MIN_TOKEN_CHARS:
            raise ValueError(f"an access token has at least {MIN_TOKEN_CHARS} characters")
        self.token = token

    @classmethod
    def generated(cls) -> Access:
        return cls(secrets.token_urlsafe(18))

    @classmethod
    def from_file(cls, path: Path) -> Access:
        """The first line of ``path``; ConfigError naming the file when it is unusable."""
        try:
            token = path.read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ConfigError(str(path), f"cannot be read ({err.strerror or err})") from None
        except UnicodeDecodeError:
            raise ConfigError(str(path), "is not text") from None
        if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
            raise ConfigError(
                str(path), f"must hold one token of at least {MIN_TOKEN_CHARS} characters"
            )
        return cls(token)

    def allows(self, presented: str | None) -> bool:
        return presented is not None and hmac.compare_digest(presented, self.token)


def same_origin(origin: str | None, host: str | None) -> bool:
    """Whether a handshake's Origin header names the host it was sent to (or is absent)."""
    if origin is None:
        return True
    if host is None:
        return False
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()
