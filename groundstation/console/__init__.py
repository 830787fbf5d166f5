"""The operator console: the swarm on a map in a browser, live, in replay and on the bus.

An HTTP and WebSocket server (aiohttp) runs on the caller's asyncio loop (`server`). It serves a
page whose assets ship in `static/` (hand-written JS, no network needed) and streams frames from
one source:
- `live.LiveSource`: the central service, a frame after its ticks (at most 10 a second);
- `replay.ReplaySource`: a recorded run folder, with play, pause, seek and speed per client;
- `bus.BusSource`: the agents' states on the Zenoh bus, with no central service.

The page draws the domain and its density (`scene`), every vehicle with its sensing disk, H and
the closest pair against their limits, the vehicle table and the event log, and (with the access
token, `access`) sends the operator's commands down the service's own command path.
"""
