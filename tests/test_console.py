"""The operator console's server over real loopback sockets: pages, access, the stream's
policies, replay of a flown run folder, and the agents' bus on a real Zenoh session.

The replay tests read the run folder that `recorded_run` (conftest) flies on the emulator. The
stream's policies (a client that never reads, floods or sends garbage; commands without the
token) are checked with a source that counts the commands it is given and makes large frames
quickly, so that a socket fills in seconds; the server and its sockets are the real ones.
"""

from __future__ import annotations

import asyncio
import csv
import json
import shutil
import socket
import time
from pathlib import Path

import aiohttp
import numpy as np
import pytest
from flights import SCENARIO

from groundstation.cli import main
from groundstation.config.live import load_live
from groundstation.config.scenario import load_scenario
from groundstation.config.web import WebConfig
from groundstation.console.access import Access
from groundstation.console.bus import BusSource
from groundstation.console.replay import ReplaySource
from groundstation.console.scene import scene
from groundstation.console.server import READ_ONLY, ConsoleServer
from groundstation.console.start import start_console, web_config
from protocols.bus import keys
from protocols.bus.config import BusConfig
from protocols.bus.payload import Phase, VehicleState
from protocols.bus.session import open_session
from protocols.tables import ConfigError, Table

pytestmark = pytest.mark.xdist_group("flights")  # the recorded run is an emulated flight


class CountingSource:
    """A live-like source: frames of `size` bytes as fast as asked, commands counted."""

    kind = "live"

    def __init__(self, size: int = 20_000) -> None:
        self.events: list[tuple[float, str]] = [(0.0, "up")]
        self.commands: list[str] = []
        self.size = size
        self.k = 0

    def scene(self) -> dict:
        return {"type": "scene", "kind": "live"}

    def history(self) -> dict:
        return {"type": "history", "series": [], "events": list(self.events)}

    def frame(self, _t: float | None = None) -> dict:
        self.k += 1
        return {"type": "frame", "t": self.k, "pad": "x" * self.size}

    def command(self, text: str) -> str:
        self.commands.append(text)
        return f"ok: {text}"

    async def changed(self) -> None:
        await asyncio.sleep(0.005)


async def serving(source, **kwargs) -> ConsoleServer:
    server = ConsoleServer(source, Access("a-token-of-sixteen+"), "127.0.0.1", 0, **kwargs)
    await server.start()
    return server


def base(server: ConsoleServer) -> str:
    return f"http://127.0.0.1:{server.port}"


async def receive(ws, kind: str, timeout: float = 5.0, seen: list | None = None) -> dict:
    """The next message of type ``kind``; those skipped on the way go to ``seen``."""
    async with asyncio.timeout(timeout):
        while True:
            msg = json.loads((await ws.receive()).data)
            if msg["type"] == kind:
                return msg
            if seen is not None:
                seen.append(msg)


@pytest.mark.asyncio
async def test_pages_and_bad_requests() -> None:
    server = await serving(CountingSource())
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(base(server) + "/") as r:
                assert r.status == 200
                assert "/static/console.js" in await r.text()
                assert "default-src 'self'" in r.headers["Content-Security-Policy"]
            for name in ("console.js", "console.css"):
                async with http.get(f"{base(server)}/static/{name}") as r:
                    assert r.status == 200
            for path, status, reason in [
                ("/nope", 404, "no such page: /nope"),
                ("/static/server.py", 404, "no such asset: server.py"),
            ]:
                async with http.get(base(server) + path) as r:
                    assert (r.status, await r.json()) == (status, {"error": reason})
            async with http.post(base(server) + "/") as r:
                assert (r.status, await r.json()) == (405, {"error": "POST is not allowed on /"})
            async with http.get(
                base(server) + "/ws", headers={"Origin": "http://evil.example"}
            ) as r:
                assert r.status == 403
                assert "not allowed" in (await r.json())["error"]
    finally:
        await server.close()


@pytest.mark.asyncio
async def test_commands_need_the_token() -> None:
    source = CountingSource(size=10)
    server = await serving(source)
    try:
        async with aiohttp.ClientSession() as http:
            for query, operator in (("", False), ("?token=wrong-token-16chars", False),
                                    ("?token=a-token-of-sixteen%2B", True)):  # fmt: skip
                async with http.ws_connect(base(server) + "/ws" + query) as ws:
                    scene = await receive(ws, "scene")
                    assert scene["operator"] is operator
                    assert scene["token_refused"] is (query == "?token=wrong-token-16chars")
                    await ws.send_str(json.dumps({"type": "command", "command": "pause"}))
                    answer = await receive(ws, "answer")
                    assert answer["answer"] == ("ok: pause" if operator else READ_ONLY)
        assert source.commands == ["pause"]  # only the operator's reached the source
    finally:
        await server.close()


@pytest.mark.asyncio
async def test_a_client_that_never_reads_is_dropped_and_the_others_keep_their_rate() -> None:
    server = await serving(CountingSource(size=60_000), frame_interval_s=0.01)
    try:
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect(("127.0.0.1", server.port))
        stuck.sendall(
            b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )  # and never reads
        async with aiohttp.ClientSession() as http, http.ws_connect(base(server) + "/ws") as ws:
            frames, start = 0, time.monotonic()
            while not server.disconnected.get("not reading") and time.monotonic() - start < 30:
                msg = json.loads((await asyncio.wait_for(ws.receive(), 5)).data)
                frames += msg["type"] == "frame"
            elapsed = time.monotonic() - start
        assert server.disconnected.get("not reading") == 1
        assert frames / elapsed > 20  # the reading client was served all along
        stuck.close()
    finally:
        await server.close()


@pytest.mark.asyncio
@pytest.mark.parametrize(
    ("messages", "reason"),
    [
        (["not json"], "not JSON"),
        (['{"type": "command", "command": "rm -rf"}'], "is not one of"),
        (['{"type": "teleport"}'], "unknown message type"),
        (['{"type": "command", "command": "status"}'] * 60, "flooding"),
    ],
)
async def test_garbage_and_floods_disconnect(messages: list[str], reason: str) -> None:
    source = CountingSource(size=10)
    server = await serving(source)
    try:
        async with aiohttp.ClientSession() as http:
            ws = await http.ws_connect(base(server) + "/ws?token=a-token-of-sixteen%2B")
            for text in messages:
                if ws.closed:
                    break
                await ws.send_str(text)
            error = await receive(ws, "error")
            assert reason in error["error"]
            async with asyncio.timeout(5):
                while not ws.closed:
                    await ws.receive()
            assert ws.close_code == 1008
        assert sum(server.disconnected.values()) == 1
        assert len(source.commands) <= 20  # the burst allowance, then nothing more
    finally:
        await server.close()


@pytest.mark.asyncio
async def test_replay_frames_are_the_run_folder_at_the_playhead(recorded_run: Path) -> None:
    rows = list(csv.DictReader((recorded_run / "states.csv").open()))
    source = ReplaySource(recorded_run)
    server = await serving(source)
    try:
        async with aiohttp.ClientSession() as http, http.ws_connect(base(server) + "/ws") as ws:
            history = await receive(ws, "history")
            t0, t1 = history["span"]
            assert history["series"]
            assert history["events"]
            await ws.send_str(json.dumps({"type": "replay", "action": "pause"}))
            for target in (t0 + 0.4 * (t1 - t0), t0 + 0.7 * (t1 - t0)):
                await ws.send_str(json.dumps({"type": "replay", "action": "seek", "value": target}))
                while (frame := await receive(ws, "frame"))["t"] != round(target, 2):
                    pass
                for v in frame["vehicles"]:
                    mine = [
                        r for r in rows if int(r["sysid"]) == v["id"] and float(r["t"]) <= target
                    ]
                    assert v["x"] == pytest.approx(float(mine[-1]["x"]), abs=1e-4)
                    assert v["y"] == pytest.approx(float(mine[-1]["y"]), abs=1e-4)
                assert len(frame["vehicles"]) == 5
            await ws.send_str(json.dumps({"type": "command", "command": "pause"}))
            assert (await receive(ws, "answer"))["answer"].startswith("error: a replay")
    finally:
        await server.close()


def test_broken_run_folders_are_refused_naming_the_file(
    recorded_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def broken(name: str, change) -> Path:
        folder = tmp_path / name
        shutil.copytree(recorded_run, folder)
        change(folder)
        return folder

    cases = [
        (broken("no-metrics", lambda f: (f / "metrics.csv").unlink()), "metrics.csv: missing"),
        (broken("old-states", lambda f: (f / "states.csv").write_text("t,sysid,x,y\n0,1,0,0\n")),
         "states.csv: has no column 'robot'"),
        (broken("bad-events", lambda f: (f / "events.log").write_text("hello\n")),
         "events.log: line 1 is not"),
        (broken("no-scenario", lambda f: (f / "scenario.toml").unlink()), "scenario.toml: missing"),
    ]  # fmt: skip
    for folder, reason in cases:
        assert main(["view", str(folder), "--web", "0"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert reason in err
        assert str(folder) in err


@pytest.mark.asyncio
@pytest.mark.parametrize("layout", ["peers", "router"])
async def test_the_bus_view_shows_the_agents_states(free_tcp_port: int, layout: str) -> None:
    """An agent's state reaches the view: peers on explicit endpoints, or both as clients of a
    Zenoh router."""
    scenario, mission, safety = load_live(SCENARIO)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    if layout == "peers":
        router = None
        agent = open_session(BusConfig(listen=(endpoint,), multicast=False))
        view = BusConfig(connect=(endpoint,), multicast=False)
    else:
        router = open_session(BusConfig(mode="router", listen=(endpoint,), multicast=False))
        agent = open_session(BusConfig(mode="client", connect=(endpoint,), multicast=False))
        view = BusConfig(mode="client", connect=(endpoint,), multicast=False)
    source = BusSource(scenario, mission, safety, view)
    await source.open()
    server = await serving(source)
    name = source.name
    try:
        pub = agent.declare_publisher(keys.state_key(name, 7, (0, 0)))
        async with aiohttp.ClientSession() as http, http.ws_connect(base(server) + "/ws") as ws:
            deadline = time.monotonic() + 10
            seq, skipped = 0, []
            while True:
                seq += 1
                pub.put(VehicleState(7, 1, seq, time.time_ns(), Phase.COVERING,
                                     (12.0, -4.0, 6.0), (0.0, 0.0, 0.0)).encode())  # fmt: skip
                pub.put(b"garbage")
                frame = await receive(ws, "frame", seen=skipped)
                if frame["vehicles"] or time.monotonic() > deadline:
                    break
            (v,) = frame["vehicles"]
            scale = mission.scale
            assert (v["id"], v["x"], v["y"], v["z"]) == (7, 12.0 / scale, -4.0 / scale, 6.0 / scale)
            assert (v["state"], v["role"], frame["active"]) == ("covering", "controlled", 1)
            assert frame["H"] > 0
            events = [e for m in skipped if m["type"] == "events" for e in m["events"]]
            if not events:
                events = (await receive(ws, "events"))["events"]
            assert events[0][1] == "vehicle 7: covering"
        assert source.dropped > 0
    finally:
        await server.close()
        await source.close()
        agent.close()
        if router is not None:
            router.close()


def test_web_settings(tmp_path: Path) -> None:
    table = Table({"listen": "0.0.0.0:0", "token_file": "t.token"}, "mission.web")
    from groundstation.config.web import parse_web

    web = parse_web(table, tmp_path)
    assert (web.host, web.port, web.token_file, web.loopback) == (
        "0.0.0.0",
        0,
        tmp_path / "t.token",
        False,
    )
    assert web_config("9000", web) == WebConfig("127.0.0.1", 9000, tmp_path / "t.token")
    assert web_config(None, None) is None
    for bad in ("host:", "127.0.0.1:99999", "x:y"):
        with pytest.raises(ConfigError, match="--web"):
            web_config(bad, None)
    with pytest.raises(ConfigError, match=r"mission\.web\.colour: unknown key"):
        parse_web(Table({"colour": "red"}, "mission.web"), tmp_path)
    (tmp_path / "t.token").write_text("short\n")
    with pytest.raises(ConfigError, match=r"t\.token: must hold one token"):
        Access.from_file(tmp_path / "t.token")
    (tmp_path / "t.token").write_text("0123456789abcdef-long-enough\n")
    assert Access.from_file(tmp_path / "t.token").allows("0123456789abcdef-long-enough")
    path = tmp_path / "m.toml"
    path.write_text(SCENARIO.read_text() + '\n[mission.web]\nlisten = "127.0.0.1:0"\n')
    assert load_scenario(path).mission.web == WebConfig("127.0.0.1", 0, None)


@pytest.mark.asyncio
async def test_beyond_loopback_the_url_carries_a_token(capsys: pytest.CaptureFixture[str]) -> None:
    server = await start_console(CountingSource(size=10), WebConfig("0.0.0.0", 0))
    try:
        out, err = capsys.readouterr()
        assert out.startswith("console: http://0.0.0.0:")
        assert "beyond loopback" in err
        token = out.strip().split("?token=")[1]
        assert len(token) >= 16
        assert server.access.allows(token)
    finally:
        await server.close()
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    with pytest.raises(ConfigError, match=r"cannot listen on 127\.0\.0\.1"):
        await start_console(CountingSource(), WebConfig("127.0.0.1", busy.getsockname()[1]))
    busy.close()


def test_the_outbox_drops_the_oldest_and_the_rate_limit_refills() -> None:
    """The per-client policies without sockets (time passed in)."""
    from groundstation.console.stream import Outbox, RateLimit

    box = Outbox(size=8)
    for k in range(10):
        box.put(str(k))
    assert (box.take(), box.dropped) == ([str(k) for k in range(2, 10)], 2)
    assert box.take() == []
    limit = RateLimit(rate_per_s=5.0, burst=20)
    assert all(limit.allow(0.0) for _ in range(20))
    assert not limit.allow(0.0)
    assert [limit.allow(1.0) for _ in range(6)] == [True] * 5 + [False]  # 5 back after 1 s


def test_a_polygon_scene_carries_its_rings_and_blanks_the_map_outside_the_area() -> None:
    """The hillside search: the outline and the pond as rings, the heat map −1 exactly at the
    grid points outside the area or in the pond, the density scaled to [0, 1] inside."""
    path = Path(__file__).resolve().parents[1] / "scenarios" / "hillside-search.toml"
    scenario, mission, safety = load_live(path)
    domain = scenario.problem.domain
    msg = scene(scenario, mission.scale, safety, "live")
    assert len(msg["rings"]) == 1 + len(domain.holes)
    for ring, want in zip(msg["rings"], domain.rings, strict=True):
        np.testing.assert_allclose(ring, want, atol=1e-6)
    rows, cols = msg["grid"]["rows"], msg["grid"]["cols"]
    values = np.array(msg["grid"]["values"]).reshape(rows, cols)
    x0, x1, y0, y1 = msg["domain"]
    gx, gy = np.meshgrid(np.linspace(x0, x1, cols), np.linspace(y0, y1, rows))
    inside = domain.contains(np.column_stack([gx.ravel(), gy.ravel()])).reshape(rows, cols)
    assert 0.3 < inside.mean() < 0.95  # a real cut-out, not the bounding box
    assert np.all(values[~inside] == -1.0)
    assert values[inside].min() >= 0.0
    assert values[inside].max() == 1.0
    assert msg["density_version"] == 0
    json.dumps(msg)  # what the server sends
