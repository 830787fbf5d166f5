"""Starting a console from the command line: its address, its token, and the printed URL."""

from __future__ import annotations

import sys

from groundstation.config.web import WebConfig, parse_listen
from groundstation.console.access import Access
from groundstation.console.server import ConsoleServer, Source
from protocols.tables import ConfigError


def web_config(listen: str | None, configured: WebConfig | None) -> WebConfig | None:
    """``--web [HOST:]PORT`` over [mission.web] (whose token_file it keeps); None: no console."""
    if listen is None:
        return configured
    host, port = parse_listen(listen, "--web")
    token_file = configured.token_file if configured is not None else None
    return WebConfig(host, port, token_file)


async def start_console(source: Source, web: WebConfig) -> ConsoleServer:
    """Listen, then print the URL (with the token) on stdout."""
    access = Access.from_file(web.token_file) if web.token_file else Access.generated()
    server = ConsoleServer(source, access, web.host, web.port)
    try:
        url = await server.start()
    except OSError as err:
        await server.close()
        raise ConfigError(
            "--web", f"cannot listen on {web.host}:{web.port} ({err.strerror or err})"
        ) from None
    print(f"console: {url}", flush=True)
    if not web.loopback:
        print(
            f"console: listening beyond loopback on {web.host}; the token in the URL grants "
            "command of the swarm",
            file=sys.stderr,
        )
    return server
