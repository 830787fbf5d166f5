"""End to end: five `groundstation agent` processes fly scenarios/paper-live.toml over Zenoh.

Each test runs the real emulator (sim_vehicle.Swarm, TCP on free loopback ports) in the test's
event loop and five agents as separate OS processes through the `groundstation` entry point,
each linked to its own vehicle over MAVLink and to the others over Zenoh on loopback (no
multicast; a unique mission name per test). The test itself joins the bus as a dashboard would:
it sends the start command (a query every agent answers), reads every state, and checks safety
on the emulator's ground truth. Emulator and agents share the mission clock scaling (SPEEDUP).
Fault-injection seeds are logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import logging
import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from swarm_truth import closest_flying_pair

from groundstation.config.keyspace import cell_size_m
from groundstation.config.live import load_live
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.offline.simulate import FilteredVelocity, simulate
from groundstation.safety import SafetyFilter
from groundstation.vehicles.frames import MissionFrame
from protocols.bus import keys
from protocols.bus.certs import Identity, make_certificates
from protocols.bus.config import BusConfig, TlsConfig, for_tool
from protocols.bus.payload import Phase, VehicleState
from protocols.bus.query import collect
from protocols.bus.session import open_session
from sim_vehicle import Swarm, SwarmConfig

# "flights": one at a time (the loadgroup note in pyproject.toml)
pytestmark = [pytest.mark.slow, pytest.mark.solo, pytest.mark.asyncio,
              pytest.mark.xdist_group("flights")]  # fmt: skip
log = logging.getLogger(__name__)
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
SPEEDUP = 5.0
BOOT_S = 2.0
WALL_TIMEOUT_S = 120.0
SCHEDULING_SLACK_WALL_S = 1.0
COUNT = 5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _groundstation() -> list[str]:
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    assert exe is not None, "the groundstation entry point is not installed in this venv"
    return [exe]


def write_mission(path: Path, ports: list[int], mission: str, tls: bool = False) -> Path:
    """paper-live.toml with this swarm's TCP ports, a start command, and a bus table; ``tls``:
    the guarded bus, the certificates in certs/ beside it (`make_certs`), the dashboard's "gs"
    as the file's identity, and an ACL naming gs and the agents."""
    text = SCENARIO.read_text()
    vehicles = ", ".join(f'"tcp:127.0.0.1:{p}"' for p in ports)
    text, n = re.subn(r"vehicles = \[[^\]]*\]", f"vehicles = [{vehicles}]", text)
    assert n == 1
    text += f'autostart = false\n\n[mission.bus]\nname = "{mission}"\nmulticast = false\n'
    if tls:
        publishers = ", ".join(f'"{n}"' for n in PUBLISHERS)
        text += '[mission.bus.tls]\nca = "certs/ca.pem"\ncertificate = "certs/gs.pem"\n'
        text += f'key = "certs/gs.key"\n\n[mission.bus.acl]\npublishers = [{publishers}]\n'
    path.write_text(text)
    return path


#: The guarded bus's identities: the dashboard, one per agent, and one the ACL does not name.
PUBLISHERS = ("gs", *(f"agent-{i}" for i in range(COUNT)))
INTRUDER = "intruder"


def make_certs(out: Path) -> None:
    make_certificates(out, [Identity(n) for n in (*PUBLISHERS, INTRUDER)])


@dataclass
class Dashboard:
    """The test's own bus session: every state and status of the mission."""

    session: object
    mission: str
    latest: dict[int, VehicleState] = field(default_factory=dict)
    last_covering: dict[int, VehicleState] = field(default_factory=dict)
    boots: dict[int, set[int]] = field(default_factory=dict)
    statuses: dict[int, dict] = field(default_factory=dict)
    #: Every sysid in any agent's neighbour table, in any status.
    heard: set[int] = field(default_factory=set)
    received: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> None:
        self._subs = [
            self.session.declare_subscriber(keys.all_states(self.mission), self._state),
            self.session.declare_subscriber(keys.all_statuses(self.mission), self._status),
        ]

    def _state(self, sample) -> None:
        state = VehicleState.decode(sample.payload.to_bytes())
        with self.lock:
            self.received += 1
            self.latest[state.sysid] = state
            self.boots.setdefault(state.sysid, set()).add(state.boot_id)
            if state.phase is Phase.COVERING:
                self.last_covering[state.sysid] = state

    def _status(self, sample) -> None:
        body = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.statuses[body["sysid"]] = body
            self.heard.update(body.get("heard", ()))

    def phases(self) -> dict[int, Phase]:
        with self.lock:
            return {s: st.phase for s, st in self.latest.items()}


@dataclass
class Team:
    swarm: Swarm
    frame: MissionFrame
    mission_path: Path
    mission: str
    bus_ports: list[int]  # peers: one listening port per agent; router: the router's, once
    router: bool
    dash: Dashboard
    tls: bool
    workdir: Path
    procs: dict[int, asyncio.subprocess.Process] = field(default_factory=dict)
    logs: dict[int, list[Path]] = field(default_factory=dict)
    distances: list[float] = field(default_factory=list)
    faults: dict[str, float] = field(default_factory=dict)

    def sysid(self, index: int) -> int:
        return self.swarm.endpoints(index).sysid

    def bus_args(self, index: int) -> list[str]:
        """Peers: listen on its own port, connect to every other; router: a client of it."""
        proto = "tls" if self.tls else "tcp"
        if self.router:
            return ["--mode", "client", "--connect", f"{proto}/127.0.0.1:{self.bus_ports[0]}"]
        args = ["--listen", f"{proto}/127.0.0.1:{self.bus_ports[index]}"]
        for k, p in enumerate(self.bus_ports):
            if k != index:
                args += ["--connect", f"{proto}/127.0.0.1:{p}"]
        if self.tls:
            certs = self.workdir / "certs"
            args += ["--tls-certificate", str(certs / f"agent-{index}.pem"),
                     "--tls-key", str(certs / f"agent-{index}.key")]  # fmt: skip
        return args

    async def spawn(self, index: int) -> None:
        """Start the agent of vehicle ``index`` (again, after a kill: it reuses its port)."""
        port = self.swarm.endpoints(index).tcp[1]
        run = len(self.logs.get(index, []))
        args = [*_groundstation(), "agent", str(self.mission_path),
                "--vehicle", f"tcp:127.0.0.1:{port}", "--speedup", str(SPEEDUP),
                "--out", str(self.workdir / f"agent{index}-{run}"), "-v",
                *self.bus_args(index)]  # fmt: skip
        if self.faults:
            seed = 1000 + index
            log.info("agent %d: bus faults %s, seed %d", index, self.faults, seed)
            args += ["--bus-loss", str(self.faults["loss"]), "--bus-delay",
                     str(self.faults["delay"]), "--bus-jitter", str(self.faults["jitter"]),
                     "--fault-seed", str(seed)]  # fmt: skip
        err = self.workdir / f"agent{index}-{run}.log"
        self.logs.setdefault(index, []).append(err)
        with err.open("wb") as stderr:
            self.procs[index] = await asyncio.create_subprocess_exec(
                *args, stdout=stderr, stderr=stderr, env={**os.environ, "PYTHONUNBUFFERED": "1"}
            )

    def kill(self, index: int) -> None:
        self.procs[index].send_signal(signal.SIGKILL)

    def tail(self, index: int, lines: int = 25) -> str:
        text = self.logs[index][-1].read_text(errors="replace").splitlines()
        return f"--- agent {index} ---\n" + "\n".join(text[-lines:])

    def tails(self) -> str:
        return "\n".join(self.tail(i) for i in sorted(self.logs))

    async def until(self, predicate, what: str, timeout_s: float = WALL_TIMEOUT_S) -> None:
        """Wait (polled every physics tick of the emulator) until ``predicate()``."""
        try:
            await self.swarm.wait_until(predicate, timeout_s)
        except TimeoutError:
            raise AssertionError(f"{what} not reached in {timeout_s} s\n{self.tails()}") from None

    async def wait_exit(self, indices, timeout_s: float = WALL_TIMEOUT_S) -> dict[int, int]:
        async def one(i):
            return i, await self.procs[i].wait()

        try:
            done = await asyncio.wait_for(asyncio.gather(*(one(i) for i in indices)), timeout_s)
        except TimeoutError:
            raise AssertionError(f"agents did not finish\n{self.tails()}") from None
        return dict(done)


async def _watch_distances(swarm: Swarm, frame: MissionFrame, out: list[float]) -> None:
    """Closest pair of flying vehicles, on the emulator's truth, after every physics tick."""
    closest = np.inf
    while True:
        pair = closest_flying_pair(swarm, frame)
        if pair is not None:
            out.append(pair.distance_m)
            if pair.distance_m < closest:
                closest = pair.distance_m
                log.debug("t=%.2f closest pair so far: vehicles %d and %d, %.3f m at %s and %s",
                          swarm.fleet.time_s, *pair.sysids, closest,
                          *np.round(pair.positions, 2))  # fmt: skip
        with contextlib.suppress(TimeoutError):
            await swarm.wait_until(lambda: False, 0.01)


@contextlib.asynccontextmanager
async def team(
    tmp_path: Path,
    *,
    seed: int = 3,
    faults: dict | None = None,
    router: bool = False,
    swarm_changes: dict | None = None,
    tls: bool = False,
):
    """The emulator, five agents and the test's dashboard session; everything stopped after.

    ``router``: every session is a client of a `groundstation bus-router` process; otherwise the
    agents are peers on explicit loopback endpoints (each listens, and connects to the others).
    ``tls``: the guarded bus (peers only): mutual TLS, a certificate per agent made as
    `groundstation bus-certs` makes them (`make_certs`), and the ACL of `write_mission`.
    """
    assert not (tls and router)
    log.info("emulator seed %d", seed)
    mission = load_live(SCENARIO)[1]
    # GUID_TIMEOUT ≤ [mission.agent] ghost_travel_s: a vehicle whose agent died stops in time.
    swarm_config = {"count": COUNT, "tcp_base": 0, "speedup": SPEEDUP, "boot_time_s": BOOT_S,
                    "seed": seed, "origin": mission.origin,
                    "params": {"GUID_TIMEOUT": 1.0}}  # fmt: skip
    swarm_config.update(swarm_changes or {})
    swarm = Swarm(SwarmConfig(**swarm_config))
    await swarm.start()
    name = f"t{uuid.uuid4().hex[:10]}"
    ports = [swarm.endpoints(i).tcp[1] for i in range(COUNT)]
    if tls:
        make_certs(tmp_path / "certs")
    path = write_mission(tmp_path / "mission.toml", ports, name, tls)
    procs: list[asyncio.subprocess.Process] = []
    if router:
        bus_ports = [_free_port()]
        endpoint = f"tcp/127.0.0.1:{bus_ports[0]}"
        router_proc = await asyncio.create_subprocess_exec(
            *_groundstation(), "bus-router", "--listen", endpoint,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        procs.append(router_proc)
        line = await asyncio.wait_for(router_proc.stdout.readline(), 20.0)
        assert b"listening on" in line, line
        dash_bus = BusConfig(mode="client", connect=(endpoint,), multicast=False)
    else:
        bus_ports = [_free_port() for _ in range(COUNT)]
        proto = "tls" if tls else "tcp"
        peers = tuple(f"{proto}/127.0.0.1:{p}" for p in bus_ports)
        dash_bus = BusConfig(connect=peers, multicast=False)
        if tls:  # the file's identity is the dashboard's
            dash_bus = for_tool(load_live(path)[1].bus, connect=peers, multicast=False)
    frame = MissionFrame(*mission.origin, mission.scale)
    dash = Dashboard(None, name)
    t = Team(swarm, frame, path, name, bus_ports, router, dash, tls, tmp_path, faults=faults or {})
    watcher = asyncio.create_task(_watch_distances(swarm, frame, t.distances))
    try:
        for i in range(COUNT):
            await t.spawn(i)
        dash.session = await asyncio.to_thread(open_session, dash_bus)
        dash.start()
        yield t
    finally:
        watcher.cancel()
        for proc in [*t.procs.values(), *procs]:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        if dash.session is not None:
            dash.session.close()
        await swarm.stop()


async def start_mission(t: Team) -> list[dict]:
    """Wait until every agent is on the bus, then send `start`; returns the answers."""
    await t.until(lambda: len(t.dash.statuses) == COUNT, "every agent's status on the bus")
    return await asyncio.to_thread(collect, t.dash.session, t.mission, "start", None, 10.0, COUNT)


def offline_reference(robots: list[int] | None = None) -> tuple[float, np.ndarray]:
    """H and final positions of `simulate` on the same scenario, with the same safety filter."""
    scenario = load_scenario(SCENARIO)
    start = scenario.positions if robots is None else scenario.positions[robots]
    dt = 0.05
    flt = SafetyFilter(scenario.safety, scenario.problem.domain, period_s=dt)

    def velocity(x: np.ndarray, u: np.ndarray) -> FilteredVelocity:
        return FilteredVelocity(flt.filter(x, u, scenario.problem.radius(x[:, 2])).u_safe)

    result = simulate(scenario.problem, start, duration=60.0, dt=dt, velocity_filter=velocity)
    return float(result.H[-1]), result.positions[-1]


@pytest.fixture(scope="module")
def reference() -> tuple[float, np.ndarray]:
    return offline_reference()


def _ends(t: Team) -> list[str]:
    """Each agent's convergence and ending lines from its events.log (for a failure's message)."""
    lines = []
    for i in range(COUNT):
        path = t.workdir / f"agent{i}-0" / "events.log"
        text = path.read_text() if path.exists() else ""
        lines += [f"agent {i}: {line}" for line in text.splitlines()
                  if any(w in line for w in ("converged", "ending", "lost", "ghost"))]  # fmt: skip
    return lines


def _positions(t: Team, states: dict[int, VehicleState], indices) -> np.ndarray:
    return np.array([t.frame.domain_from_enu(np.array(states[t.sysid(i)].pos_enu_m))
                     for i in indices])  # fmt: skip


@contextlib.asynccontextmanager
async def intruder(t: Team, at_domain: np.ndarray):
    """A session with a certificate of the mission's CA that the ACL does not name, linked to
    every agent, publishing at 10 Hz a covering vehicle 99 at ``at_domain`` and vehicle 1 with
    sequence numbers far ahead of the real one's. Yields the session."""
    certs = t.workdir / "certs"
    tls = TlsConfig(certs / "ca.pem", certs / f"{INTRUDER}.pem", certs / f"{INTRUDER}.key")
    peers = tuple(f"tls/127.0.0.1:{p}" for p in t.bus_ports)
    session = await asyncio.to_thread(
        open_session, BusConfig(connect=peers, multicast=False, tls=tls)
    )
    scenario, mission, safety = load_live(t.mission_path)
    cell_m = cell_size_m(scenario, mission, safety)
    enu = t.frame.enu_from_domain(at_domain)
    cell = keys.cell_of(enu[0], enu[1], cell_m)
    stop = threading.Event()

    def publish() -> None:
        seq = 0
        while not stop.wait(0.1):
            for sysid, first in ((99, 0), (t.sysid(1), 10**6)):
                body = VehicleState(sysid=sysid, boot_id=0xBAD, seq=first + seq,
                                    stamp_ns=time.time_ns(), phase=Phase.COVERING,
                                    pos_enu_m=tuple(enu), vel_enu_mps=(0.0, 0.0, 0.0),
                                    flags=0, clearance_m=0.1)  # fmt: skip
                session.put(keys.state_key(t.mission, sysid, cell), body.encode())
            seq += 1

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        yield session
    finally:
        stop.set()
        thread.join()
        await asyncio.to_thread(session.close)


async def test_five_agents_reproduce_the_central_result(tmp_path: Path, reference) -> None:
    """Over the guarded bus: mutual TLS, one certificate per agent, and the ACL, with an
    intruder (a certificate of the CA, not in the ACL) publishing states all along that no
    agent may take in. (The other flights use plain tcp.)"""
    H_ref, x_ref = reference
    async with team(tmp_path, tls=True) as t:
        async with intruder(t, x_ref[2]) as bad:
            await t.until(lambda: len(list(bad.info.peers_zid())) >= COUNT,
                          "the intruder linked to every agent")  # fmt: skip
            answers = await start_mission(t)
            codes = await t.wait_exit(range(COUNT))
        assert sorted(a["sysid"] for a in answers) == [t.sysid(i) for i in range(COUNT)]
        assert all(a["answer"] == "ok: starting" for a in answers), answers
        assert codes == dict.fromkeys(range(COUNT), 0), t.tails()
        for sysid, status in sorted(t.dash.statuses.items()):
            log.info("agent %d: overruns %d, neighbours %s", sysid, status["overruns"],
                     status["neighbours"])  # fmt: skip
        assert 99 not in t.dash.heard, t.dash.heard  # in no agent's neighbour table, ever
        assert 99 not in t.dash.latest
        # The intruder's vehicle-1 states have their own boot id: one taken would be a restart.
        assert all(s["neighbours"]["restarts"] == 0 for s in t.dash.statuses.values())
        final = _positions(t, t.dash.last_covering, range(COUNT))
        problem = load_scenario(SCENARIO).problem
        H = evaluate(problem, final).H
        size = problem.domain.size
        error = np.linalg.norm(final - x_ref, axis=1)
        log.info("agents: H = %.6f (offline %.6f); position errors %s (5%% of size = %.3f); "
                 "closest pair %.3f m", H, H_ref, np.round(error, 4), 0.05 * size,
                 min(t.distances))  # fmt: skip
        assert abs(H - H_ref) <= 0.02 * H_ref, (H, H_ref, _ends(t))
        assert np.all(error <= 0.05 * size), (error, final, x_ref)
        d_safe_m = load_scenario(SCENARIO).safety.d_safe * 10.0
        assert min(t.distances) >= d_safe_m
        for i in range(COUNT):
            truth = t.swarm.truth(i)
            assert not truth.armed
            assert not truth.flying
        for sysid, status in t.dash.statuses.items():
            assert status["neighbours"]["malformed"] == 0, (sysid, status)
        for i in range(COUNT):
            _check_run_folder(t.workdir / f"agent{i}-0", t.sysid(i))


def _check_run_folder(run: Path, sysid: int) -> None:
    """An agent that exited cleanly left its whole flight in its run folder: every frame in the
    tlog, its vehicle's state per tick from launch to landed, its setpoints and metrics."""
    tlog = mavutil.mavlink_connection(str(run / "telemetry.tlog"))
    kinds: dict[str, int] = {}
    while (msg := tlog.recv_match()) is not None:
        if msg.get_srcSystem() == sysid or msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
    tlog.close()
    assert kinds.get("LOCAL_POSITION_NED", 0) > 100, (run, kinds)
    assert kinds.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 100, (run, kinds)
    assert "COMMAND_ACK" in kinds, (run, kinds)
    with (run / "states.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100, run
    assert {int(r["sysid"]) for r in rows} == {sysid}
    phases = [r["phase"] for r in rows]
    assert "airborne" in phases, sorted(set(phases))
    assert phases[-1] == "landed", phases[-5:]
    for name in ("setpoints.csv", "metrics.csv"):
        with (run / name).open() as f:
            assert sum(1 for _ in f) > 100, (run, name)


def _coverage_of(t: Team, indices: list[int]) -> float:
    """H of these vehicles at their latest states on the bus."""
    with t.dash.lock:
        states = dict(t.dash.latest)
    return evaluate(load_scenario(SCENARIO).problem, _positions(t, states, indices)).H


def _mission_time(t: Team) -> float:
    return t.swarm.fleet.time_s


async def _kill_first_agent_during_coverage(t: Team, after_s: float = 8.0) -> float:
    """Kill agent 0 ``after_s`` into the coverage (about half way to convergence); wait until
    every other agent has dropped it from its coverage (it is a ghost to them); returns the
    kill's mission time."""
    dash = t.dash
    dead = t.sysid(0)
    rest = range(1, COUNT)
    await t.until(lambda: list(dash.phases().values()).count(Phase.COVERING) == COUNT,
                  "everyone covering")  # fmt: skip
    began = _mission_time(t)
    await t.until(lambda: _mission_time(t) > began + after_s, f"{after_s:g} s of coverage")
    t.kill(0)
    killed_at = _mission_time(t)
    assert await t.procs[0].wait() == -signal.SIGKILL

    def dropped() -> bool:
        with dash.lock:
            st = [dash.statuses[t.sysid(i)] for i in rest]
        return all(dead in s["ghosts"] and dead not in s["coverage"] for s in st)

    await t.until(dropped, "the killed agent dropped from the others' coverage")
    detected = _mission_time(t) - killed_at
    log.info("killed agent %d: a ghost to every other agent after %.2f s", dead, detected)
    # stale_after_s, then at most one status period (1 s) until it shows, plus the processes'
    # scheduling: on the 2-core CI machine, at SPEEDUP with six processes, that took up to 0.84 s
    # of wall time (4.2 s of mission time, 2026-12-20), so it is allowed 1 s of wall time.
    assert detected <= 1.0 + 1.0 + SCHEDULING_SLACK_WALL_S * SPEEDUP, detected
    for i in rest:
        assert t.procs[i].returncode is None  # the others go on
    return killed_at


async def test_killed_agent_is_held_clear_of_then_restarted_and_rejoins(
    tmp_path: Path, reference
) -> None:
    """Its vehicle hovers where its setpoint timeout stopped it: the others keep clear of that
    ghost; the agent restarted (new process, new boot id) is accepted and the team converges."""
    H_ref, _ = reference
    async with team(tmp_path, seed=4) as t:
        await start_mission(t)
        dash = t.dash
        rest = [1, 2, 3, 4]
        dead = t.sysid(0)
        killed_at = await _kill_first_agent_during_coverage(t)
        await t.until(lambda: _mission_time(t) > killed_at + 3.0, "3 s without it")
        assert t.swarm.truth(0).flying  # its vehicle is still up there, silent

        await t.spawn(0)

        def rejoined() -> bool:
            with dash.lock:
                boots = len(dash.boots.get(dead, ()))
                state = dash.latest.get(dead)
                st = [dash.statuses[t.sysid(i)] for i in rest]
            covering = state is not None and state.phase is Phase.COVERING
            return boots == 2 and covering and all(dead in s["fresh"] for s in st)

        await t.until(rejoined, "the restarted agent covering, heard by everyone")
        codes = await t.wait_exit(range(COUNT))
        assert codes == dict.fromkeys(range(COUNT), 0), t.tails()
        final = _positions(t, dash.last_covering, range(COUNT))
        H = evaluate(load_scenario(SCENARIO).problem, final).H
        restarts = [dash.statuses[t.sysid(i)]["neighbours"]["restarts"] for i in rest]
        log.info("after the rejoin: H = %.6f (offline %.6f), restarts seen %s, closest %.3f m",
                 H, H_ref, restarts, min(t.distances))  # fmt: skip
        assert all(r >= 1 for r in restarts)
        assert H >= 0.95 * H_ref
        assert min(t.distances) >= load_scenario(SCENARIO).safety.d_safe * 10.0


async def test_killed_agent_whose_vehicle_lands_is_re_covered_by_the_rest(tmp_path: Path) -> None:
    """With the vehicles' GCS-loss failsafe set to LAND (as a deployment should), the orphan
    lands by itself; the others hold clear of its ghost, forget it, re-cover its area."""
    faults = {"gcs_failsafe": "land", "params": {"GUID_TIMEOUT": 1.0, "FS_GCS_TIMEOUT": 2.0}}
    four, _ = offline_reference([1, 2, 3, 4])
    async with team(tmp_path, seed=6, swarm_changes=faults) as t:
        await start_mission(t)
        rest = [1, 2, 3, 4]
        killed_at = await _kill_first_agent_during_coverage(t)
        H_at_kill = _coverage_of(t, rest)
        codes = await t.wait_exit(rest)
        assert codes == dict.fromkeys(rest, 0), t.tails()
        assert not t.swarm.truth(0).flying  # the orphan came down by its own failsafe
        final = _positions(t, t.dash.last_covering, rest)
        H = evaluate(load_scenario(SCENARIO).problem, final).H
        log.info("killed at t=%.1f s: the four's H %.6f at the kill -> %.6f (offline optimum of "
                 "four %.6f), closest pair %.3f m", killed_at, H_at_kill, H, four,
                 min(t.distances))  # fmt: skip
        # They re-covered its area: the five's optimum without robot 0 has 0.94 of the four's H.
        assert H > H_at_kill + 0.01
        assert H >= 0.98 * four
        assert min(t.distances) >= load_scenario(SCENARIO).safety.d_safe * 10.0


async def test_dropped_and_delayed_states_through_a_router_keep_everyone_apart(
    tmp_path: Path,
) -> None:
    faults = {"loss": 0.3, "delay": 0.1, "jitter": 0.1}
    async with team(tmp_path, seed=5, faults=faults, router=True) as t:
        await start_mission(t)
        codes = await t.wait_exit(range(COUNT))
        assert codes == dict.fromkeys(range(COUNT), 0), t.tails()
        d_safe_m = load_scenario(SCENARIO).safety.d_safe * 10.0
        statuses = [t.dash.statuses[t.sysid(i)] for i in range(COUNT)]
        drops = [s["injected_drops"] for s in statuses]
        delays = [s["injected_delays"] for s in statuses]
        lost = [s["neighbours"]["lost"] for s in statuses]
        final = _positions(t, t.dash.last_covering, range(COUNT))
        H = evaluate(load_scenario(SCENARIO).problem, final).H
        log.info("bus faults %s: drops %s, delayed %s, sequence gaps %s, closest pair %.3f m "
                 "(d_safe %.2f), H = %.6f", faults, drops, delays, lost, min(t.distances),
                 d_safe_m, H)  # fmt: skip
        assert all(d > 100 for d in drops)  # the faults really happened
        assert all(d > 2 * n for d, n in zip(delays, drops, strict=True))  # 70 % are delayed
        assert all(n > 100 for n in lost)  # and the agents saw them as gaps
        assert min(t.distances) >= d_safe_m


async def test_central_service_on_the_same_key_space(tmp_path: Path) -> None:
    """`groundstation run` with [mission.bus]: a dashboard reads its fleet on the agents' keys,
    its metrics, and drives it with the same command queries (and `groundstation bus-command`)."""
    mission = load_live(SCENARIO)[1]
    swarm = Swarm(SwarmConfig(count=COUNT, tcp_base=0, speedup=SPEEDUP, boot_time_s=BOOT_S,
                              seed=7, origin=mission.origin))  # fmt: skip
    await swarm.start()
    name = f"t{uuid.uuid4().hex[:10]}"
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    path = write_mission(tmp_path / "mission.toml", [swarm.endpoints(i).tcp[1] for i in range(5)],
                         name)  # fmt: skip
    path.write_text(path.read_text() + f'listen = ["{endpoint}"]\n')
    log_path = tmp_path / "run.log"
    with log_path.open("wb") as out:
        proc = await asyncio.create_subprocess_exec(
            *_groundstation(), "run", str(path), "--speedup", str(SPEEDUP), "--no-table",
            "--out", str(tmp_path / "run"), stdout=out, stderr=out,
        )  # fmt: skip
    dash = Dashboard(None, name)
    metrics: list[dict] = []
    frame = MissionFrame(*mission.origin, mission.scale)
    distances: list[float] = []
    watcher = asyncio.create_task(_watch_distances(swarm, frame, distances))
    try:
        dash.session = await asyncio.to_thread(
            open_session, BusConfig(connect=(endpoint,), multicast=False)
        )
        dash.start()
        sub = dash.session.declare_subscriber(
            keys.metrics_key(name), lambda s: metrics.append(json.loads(s.payload.to_bytes()))
        )

        async def until(predicate, what: str) -> None:
            try:
                await swarm.wait_until(predicate, WALL_TIMEOUT_S)
            except TimeoutError:
                raise AssertionError(f"{what}\n{log_path.read_text()}") from None

        async def ask(verb: str, body: dict | None = None) -> list[dict]:
            return await asyncio.to_thread(collect, dash.session, name, verb, body, 10.0, 1)

        await until(lambda: len(dash.phases()) == COUNT, "every vehicle's state on the bus")
        assert set(dash.phases().values()) == {Phase.IDLE}  # autostart = false
        assert await ask("start") == [{"service": True, "answer": "ok: starting"}]
        await until(lambda: set(dash.phases().values()) == {Phase.COVERING}, "covering")
        assert (await ask("pause"))[0]["answer"] == "ok: paused, hovering"
        await until(lambda: metrics and metrics[-1]["paused"], "paused in the metrics")
        await until(lambda: set(dash.phases().values()) == {Phase.HOLDING}, "holding")
        cli = await asyncio.create_subprocess_exec(
            *_groundstation(), "bus-command", str(path), "resume", "--connect", endpoint,
            "--no-multicast", stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        printed, _ = await cli.communicate()
        assert cli.returncode == 0, printed
        assert json.loads(printed.splitlines()[-1]) == {"service": True, "answer": "ok: resumed"}
        assert (await ask("land", {"sysid": 3}))[0]["answer"] == "ok: landing 3"
        refused = await ask("pause", {"sysid": "three"})
        assert "error" in refused[0]
        assert await asyncio.wait_for(proc.wait(), WALL_TIMEOUT_S) == 0, log_path.read_text()
        sub.undeclare()
    finally:
        watcher.cancel()
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        if dash.session is not None:
            dash.session.close()
        await swarm.stop()
    assert sorted(dash.latest) == [1, 2, 3, 4, 5]
    assert all(s.phase is Phase.LANDED for s in dash.latest.values())
    assert {m["phase"] for m in metrics} >= {"waiting", "staging", "covering", "ending", "done"}
    assert max(m["active"] for m in metrics) == 5
    assert any(m["H"] is not None and m["H"] > 0.4 for m in metrics)
    assert min(distances) >= load_scenario(SCENARIO).safety.d_safe * 10.0


async def test_sigterm_lands_the_agents_vehicle_and_the_rest_go_on(tmp_path: Path) -> None:
    """SIGTERM to one agent mid-coverage, as systemd or docker stops a service: it lands its own
    vehicle (logged), then exits 0; the others finish the mission."""
    async with team(tmp_path, seed=7) as t:
        await start_mission(t)
        dash = t.dash
        await t.until(lambda: list(dash.phases().values()).count(Phase.COVERING) == COUNT,
                      "everyone covering")  # fmt: skip
        began = _mission_time(t)
        await t.until(lambda: _mission_time(t) > began + 4.0, "4 s of coverage")
        t.procs[0].send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(t.procs[0].wait(), WALL_TIMEOUT_S) == 0, t.tail(0)
        truth = t.swarm.truth(0)
        assert not truth.flying  # its vehicle came down under the agent, not by a failsafe
        assert not truth.armed
        text = t.logs[0][-1].read_text()
        assert "SIGTERM: landing (SIGTERM again stops at once)" in text
        assert "SIGTERM: landing" in (t.workdir / "agent0-0" / "events.log").read_text()
        codes = await t.wait_exit(range(1, COUNT))
        assert codes == dict.fromkeys(range(1, COUNT), 0), t.tails()
        assert min(t.distances) >= load_scenario(SCENARIO).safety.d_safe * 10.0
