"""Target (e) of `bench.fuzz`: the operator command queryable, parse and dispatch, sans-I/O.

Both answerers of `swarm/<mission>/command/*` are driven through their `_on_query(query)`, the
function Zenoh's callback hands every query to (on the event loop), with a stand-in for
`zenoh.Query` (key, payload, `reply`, `reply_err`, a context manager) and no session:

- the central service's `live.bus_bridge.ServiceBridge`, over a `MissionService` that has
  discovered five vehicles (their telemetry through its receive path, time passed in);
- an agent's `agent.runtime.Agent` for system id 3.

Each sits beside a reference twin that gets only what a correct parse yields, straight into its
core (`MissionService.operator(text)`, `AgentCoordinator.command`), computed here independently:
a payload is empty, or a JSON object whose only key `sysid` is null or an integer 1..65535
(`density`: exactly {"file": NAME}, NAME a non-empty string); anything else must get exactly
one error reply and change nothing. "moved" counts inputs after
which the two disagree (replies, or the supervisor's or coordinator's state). Operator lines
(the console's and the control socket's text) go through `MissionService.operator` too, where
only a crash counts.

The inputs: valid commands (every verb, with and without a target, known and unknown system
ids); verbs mutated (case, padding, unknown, random text); payloads mutated byte by byte, random
bytes, not UTF-8, JSON of every other shape (lists, strings, floats, booleans, NaN, huge and
negative numbers, extra keys, duplicate keys, nesting thousands deep).
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bench.fuzz_inputs import mutated, random_bytes, rss_mb
from groundstation.agent.runtime import Agent, AgentOptions
from groundstation.config.live import load_live
from groundstation.live.bus_bridge import ServiceBridge
from groundstation.live.service import MissionService, ServiceOptions
from protocols.bus import keys
from protocols.bus.config import BusConfig
from protocols.mavlink.codec import FrameParser, Packer
from protocols.mavlink.link import Endpoint, open_link

MAV = mavlink2
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
SYSIDS = (1, 2, 3, 4, 5)
AGENT_SYSID = 3
MISSION = "fuzz"
#: Resets of the services after this many inputs (a `land` ends a mission for good).
EPISODE = 400
_VERB_NOISE = ("LAND", "Land", " land", "land ", "lan", "landd", "stop", "", "*", "$*", "land/1",
               "st\u00e4rt", "status\x00", "rtl\n", "pause;resume", "0")  # fmt: skip
_BODIES = (b"", b" ", b"\n\t", b"{}", b"null", b"[]", b"[1]", b'"3"', b"3", b"true", b"1e400",
           b'{"sysid": null}', b'{"sysid": 3}', b'{"sysid": 0}', b'{"sysid": -1}',
           b'{"sysid": 65536}', b'{"sysid": 3.0}', b'{"sysid": true}', b'{"sysid": "3"}',
           b'{"sysid": NaN}', b'{"sysid": Infinity}', b'{"sysid": 1e400}', b'{"sysid": [3]}',
           b'{"sysid": 3, "x": 1}', b'{"Sysid": 3}', b'{"sysid": 3, "sysid": 4}',
           b'{"sysid": 99999999999999999999999}', b'{"sysid": ' + b"9" * 5000 + b"}",
           b"[" * 100_000, b'{"a":' * 50_000, b"\xff\xfe{", b'{"sysid": 3}\x00',
           b'\xef\xbb\xbf{"sysid": 3}', b'{"file": ""}', b'{"file": 3}', b'{"file": " "}',
           b'{"file": "a.toml", "sysid": 3}', b'{"file": null}', b'{"file": "a.toml"}',
           b'{"file": "' + b"x" * 5000 + b'"}')  # fmt: skip


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class FakeQuery:
    """What `_on_query` uses of a `zenoh.Query`."""

    def __init__(self, key: str, payload: bytes | None) -> None:
        self.key_expr = key
        self.payload = None if payload is None else _Payload(payload)
        self.replies: list[str] = []
        self.errors: list[str] = []

    def __enter__(self) -> FakeQuery:
        return self

    def __exit__(self, *_exc: object) -> None:
        return None

    def reply(self, _key: object, data: str) -> None:
        self.replies.append(data)

    def reply_err(self, data: str) -> None:
        self.errors.append(data)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


class _Publisher:
    def put(self, _data: object) -> None:
        return None


class FakeSession:
    def declare_publisher(self, _key: str) -> _Publisher:
        return _Publisher()


def expected_file(payload: bytes | None) -> str:
    """What a correct parse makes of a `density` payload: the file name, or "invalid"."""
    try:
        body = json.loads((payload or b"").strip() or b"{}")
    except (ValueError, RecursionError):
        return "invalid"
    if not isinstance(body, dict) or set(body) != {"file"}:
        return "invalid"
    name = body["file"]
    if type(name) is not str or not name.strip() or len(name) > 4096:
        return "invalid"
    return name.strip()


def expected(key: str, payload: bytes | None) -> int | str | None:
    """A correct parse of a query: a system id, None (everyone), "invalid", or for `density`
    ("file", NAME)."""
    if keys.verb_of_command_key(key) == "density":
        name = expected_file(payload)
        return name if name == "invalid" else ("file", name)
    return expected_target(payload)


def expected_target(payload: bytes | None) -> int | str | None:
    """What a correct parse makes of a payload: None (everyone), a system id, or "invalid"."""
    text = (payload or b"").strip()
    if not text:
        return None
    try:
        body = json.loads(text)
    except (ValueError, RecursionError):
        return "invalid"
    if not isinstance(body, dict) or set(body) - {"sysid"}:
        return "invalid"
    sysid = body.get("sysid")
    if sysid is None:
        return None
    if type(sysid) is not int or not 1 <= sysid <= 65535:
        return "invalid"
    return sysid


def _telemetry(sysid: int, t_ms: int, frame_origin: tuple[float, float, float]) -> list:
    """A hovering vehicle's first messages, packed and parsed as a link would."""
    packer, parser = Packer(sysid, 1), FrameParser(datagram=True)
    return [m for msg in _messages(sysid, t_ms, frame_origin)
            for m in parser.feed(packer.pack(msg) or b"", 0.0)]  # fmt: skip


def _messages(sysid: int, t_ms: int, frame_origin: tuple[float, float, float]) -> list:
    lat, lon, alt = (int(frame_origin[0] * 1e7), int(frame_origin[1] * 1e7),
                     int(frame_origin[2] * 1000))  # fmt: skip
    return [
        MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      209, 4, 4, 3),
        MAV.MAVLink_gps_global_origin_message(lat, lon, alt, 0),
        MAV.MAVLink_home_position_message(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
        MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_IN_AIR),
        MAV.MAVLink_local_position_ned_message(t_ms, 5.0 * sysid, -3.0 * sysid, -10.0, 0, 0, 0),
    ]  # fmt: skip


class Twins:
    """The fuzzed service and agent, each with its reference twin, at one mission time."""

    def __init__(self, live: tuple) -> None:
        scenario, mission, safety = live
        self.clock = FakeClock()
        bus = BusConfig(name=MISSION, multicast=False)
        self.services = [self._service(scenario, mission, safety) for _ in range(2)]
        self.lines = self._service(scenario, mission, safety)  # operator lines only
        self.bridge = ServiceBridge(self.services[0], bus)
        self.agents = [self._agent(scenario, mission, safety, bus) for _ in range(2)]

    def _service(self, scenario, mission, safety) -> MissionService:
        service = MissionService(scenario, mission, safety, ServiceOptions(out_dir=Path("unused")))
        service.clock = self.clock
        service._begin(self.clock.now())
        for k, (sysid, endpoint) in enumerate(zip(SYSIDS, service.endpoints, strict=True)):
            link = open_link(endpoint, service._on_messages)  # never started: no I/O
            service._link_index[link.name] = k
            source = (link.name, "tcp")
            service._on_messages(link, source, _telemetry(sysid, 100, mission.origin), 0.0)
        assert sorted(service.supervisor.lifecycles) == list(SYSIDS)
        return service

    def _agent(self, scenario, mission, safety, bus) -> Agent:
        endpoint = Endpoint("udpin", "127.0.0.1", 0)
        agent = Agent(scenario, mission, safety, endpoint, AGENT_SYSID - 1, bus,
                      AgentOptions(sysid=AGENT_SYSID))  # fmt: skip
        agent.session = FakeSession()
        agent._begin(self.clock.now())  # needs the running loop (`run` provides one)
        agent.clock = self.clock
        return agent


def service_state(service: MissionService) -> tuple:
    sup = service.supervisor
    return sup.phase, sup.paused, sorted(sup.descending), sup.status()


def agent_state(agent: Agent) -> tuple:
    c = agent.coordinator
    return c.paused, c.ending, c.started, c.describe(), c.phase


def draw(rng: np.random.Generator) -> tuple[str, bytes | None, str]:
    """(key, payload, kind) of one query."""
    r = rng.random()
    verb = str(rng.choice(keys.COMMANDS))
    if r < 0.15 and verb == "density":  # valid: a file that is not there (refused, answered)
        name = str(rng.choice(["none.toml", "clue.geojson", "x.npy", "a b.kml"]))
        return keys.command_key(MISSION, verb), json.dumps({"file": name}).encode(), "valid"
    if r < 0.15:  # valid
        target = rng.choice([None, *SYSIDS, 77, 65535])
        payload = None if target is None and rng.random() < 0.5 else json.dumps(
            {} if target is None else {"sysid": int(target)}).encode()  # fmt: skip
        return keys.command_key(MISSION, verb), payload, "valid"
    if r < 0.25:  # a verb that is not one
        noise = str(rng.choice(_VERB_NOISE)) if rng.random() < 0.6 else random_bytes(
            rng, 12).decode("latin-1")  # fmt: skip
        return f"swarm/{MISSION}/command/{noise}", b'{"sysid": 3}', "bad_verb"
    key = keys.command_key(MISSION, verb)
    if r < 0.55:
        good = json.dumps({"sysid": int(rng.choice(SYSIDS))}).encode()
        return key, mutated(rng, good) if rng.random() < 0.5 else _flip(rng, good), "mutated"
    if r < 0.75:
        return key, random_bytes(rng, 40), "random"
    return key, _BODIES[int(rng.integers(len(_BODIES)))], "shapes"


def _flip(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    k = int(rng.integers(len(b)))
    b[k] = int(rng.integers(32, 127)) if rng.random() < 0.8 else int(rng.integers(256))
    return bytes(b)


def _operator_line(rng: np.random.Generator) -> str:
    words = [
        str(rng.choice(keys.COMMANDS)),
        str(rng.choice(["", "3", "-1", "x", "3 4", "99", "\u0663", "1e3", "0x3"])),
    ]
    if rng.random() < 0.3:
        return random_bytes(rng, 30).decode("latin-1")
    return " ".join(words) if rng.random() < 0.8 else "\t".join(words).upper()


def _check_service(twins: Twins, key: str, payload: bytes | None) -> str | None:
    """Run one query through the fuzzed bridge and its meaning into the reference."""
    fuzzed, reference = twins.services
    query = FakeQuery(key, payload)
    twins.bridge._on_query(query)
    verb = keys.verb_of_command_key(key)
    target = expected(key, payload)
    if verb is None:
        want_replies, want_errors = 0, 0
    elif target == "invalid" or (isinstance(target, int) and verb != "land"):
        want_replies, want_errors = 0, 1
    else:
        want_replies, want_errors = 1, 0
        if isinstance(target, tuple):
            line = f"density {target[1]}"
        else:
            line = verb if target is None else f"land {target}"
        answer = reference.operator(line)
        got = json.loads(query.replies[0])["answer"] if query.replies else None
        if got != answer:
            return f"service answered {got!r}, the reference {answer!r}"
    if (len(query.replies), len(query.errors)) != (want_replies, want_errors):
        return f"service: {len(query.replies)} replies, {len(query.errors)} errors"
    if service_state(fuzzed) != service_state(reference):
        return f"service state {service_state(fuzzed)} vs {service_state(reference)}"
    return None


def _check_agent(twins: Twins, key: str, payload: bytes | None) -> str | None:
    fuzzed, reference = twins.agents
    query = FakeQuery(key, payload)
    fuzzed._on_query(query)
    verb = keys.verb_of_command_key(key)
    target = expected(key, payload)
    if target == "invalid":
        want = (0, 1)
    elif verb is None or (isinstance(target, int) and target != AGENT_SYSID):
        want = (0, 0)
    else:
        want = (1, 0)
        now = twins.clock.now()
        if isinstance(target, tuple):
            answer = reference._change_density(target[1])
        else:
            answer = reference.coordinator.command(verb, now, reference.sender,
                                                   only_this=target is not None)  # fmt: skip
        reference.flush_commands(now)
        reference.drain_events(now)
        got = json.loads(query.replies[0])["answer"] if query.replies else None
        if got != answer:
            return f"agent answered {got!r}, the reference {answer!r}"
    if (len(query.replies), len(query.errors)) != want:
        return f"agent: {len(query.replies)} replies, {len(query.errors)} errors"
    if agent_state(fuzzed) != agent_state(reference):
        return f"agent state {agent_state(fuzzed)} vs {agent_state(reference)}"
    return None


async def _run(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    stats = {"inputs": 0, "uncaught": 0, "moved": 0, "episodes": 0, "operator_lines": 0}
    outcome: Counter = Counter()
    kinds: Counter = Counter()
    live = load_live(SCENARIO)
    twins = Twins(live)
    while stats["inputs"] < n:
        if stats["inputs"] % EPISODE == 0 and stats["inputs"]:
            twins = Twins(live)
            stats["episodes"] += 1
        stats["inputs"] += 1
        twins.clock.t += 0.01
        key, payload, kind = draw(rng)
        kinds[kind] += 1
        outcome[
            "invalid"
            if expected(key, payload) == "invalid"
            else ("no_verb" if keys.verb_of_command_key(key) is None else "command")
        ] += 1
        for check in (_check_service, _check_agent):
            try:
                problem = check(twins, key, payload)
            except Exception as err:
                stats["uncaught"] += 1
                problem = f"uncaught {type(err).__name__}: {err}"
            if problem is not None:
                if not problem.startswith("uncaught"):
                    stats["moved"] += 1
                if stats["uncaught"] + stats["moved"] <= 5:
                    shown = payload if payload is None or len(payload) < 80 else payload[:80]
                    print(f"  command: {problem} on {key!r} {shown!r}", file=sys.stderr)
                twins = Twins(live)  # start again from agreeing twins
                stats["episodes"] += 1
        if rng.random() < 0.05:  # to a third service: its twins did not get the line
            stats["operator_lines"] += 1
            try:
                if not isinstance(twins.lines.operator(_operator_line(rng)), str):
                    raise TypeError("the answer is not a line")
            except Exception as err:
                stats["uncaught"] += 1
                print(f"  operator line: uncaught {type(err).__name__}: {err}", file=sys.stderr)
    return stats | {"kinds": dict(kinds), "drops": {
        "error_replies": outcome["invalid"], "not_a_verb": outcome["no_verb"],
        "dispatched": outcome["command"]}}  # fmt: skip


def fuzz_command(n: int, seed: int) -> dict:
    """(e) ``n`` queries into the command queryable's parse and dispatch."""
    t0, rss0 = time.perf_counter(), rss_mb()
    stats = asyncio.run(_run(n, seed))
    elapsed = time.perf_counter() - t0
    return stats | {"per_s": n / elapsed, "rss_mb": (rss0, rss_mb())}
