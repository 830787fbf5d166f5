"""K console clients (WebSocket, as a browser's page reads them) in their own process.

    python -m bench.console_clients URL K SECONDS

Prints one JSON line: frames and bytes received per client over SECONDS after the first frame.
`bench.live_loop --web-clients K` runs it next to the service.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

import aiohttp


async def client(url: str, seconds: float) -> tuple[int, int]:
    ws_url = url.replace("http://", "ws://").replace("/?token=", "/ws?token=")
    frames = size = 0
    async with aiohttp.ClientSession() as http, http.ws_connect(ws_url, max_msg_size=0) as ws:
        start = None
        async for msg in ws:
            data = json.loads(msg.data)
            if data["type"] != "frame":
                continue
            start = start or time.monotonic()
            frames += 1
            size += len(msg.data)
            if time.monotonic() - start > seconds:
                break
    return frames, size


async def main(url: str, k: int, seconds: float) -> None:
    results = await asyncio.gather(*(client(url, seconds) for _ in range(k)))
    print(json.dumps({"frames_per_s": [f / seconds for f, _ in results],
                      "bytes_per_s": [b / seconds for _, b in results]}), flush=True)  # fmt: skip


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3])))
