"""The guarded bus: mutual TLS and the ACL of `[mission.bus]`, with real Zenoh sessions on
loopback (free ports, a fresh mission name per test), and the `bus-certs` helper that makes the
certificates they use."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import os
import re
import shutil
import socket
import stat
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from groundstation.agent.neighbours import NeighbourTable
from groundstation.cli import main
from groundstation.config.live import load_live
from protocols.bus import keys
from protocols.bus.cells import CellSubscriptions
from protocols.bus.certs import Identity, make_certificates
from protocols.bus.config import AclConfig, BusConfig, TlsConfig, parse_bus, with_identity
from protocols.bus.payload import Phase, StampClock, VehicleState
from protocols.bus.query import collect
from protocols.bus.session import open_session, zenoh_config
from protocols.tables import ConfigError, Table

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]
NAMES = ("gs", "agent-1", "agent-2", "intruder")
PUBLISHERS = ("gs", "agent-1", "agent-2")  # "intruder" holds a certificate of the CA, but is not
DEADLINE_S = 10.0
SILENCE_S = 1.5  # how long a denied sender keeps trying while an allowed one is heard

# TLS handshakes and router processes: run in the flights' worker, one after another with
# them, not in parallel with their timing checks (an agent's death is seen within 2.5 s).
pytestmark = pytest.mark.xdist_group("flights")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA with a certificate per name in NAMES, and in other/ a second CA with agent-2's."""
    out = tmp_path_factory.mktemp("certs")
    make_certificates(out, [Identity(n) for n in NAMES])
    make_certificates(out / "other", [Identity("agent-2")])
    return out


def tls_of(certs: Path, name: str) -> TlsConfig:
    return TlsConfig(certs / "ca.pem", certs / f"{name}.pem", certs / f"{name}.key")


def guarded(certs: Path, name: str, mission: str, *, acl: bool = True, **bus) -> BusConfig:
    """The mission's bus as process ``name`` opens it: its certificate, the mission's ACL."""
    return BusConfig(multicast=False, name=mission, tls=tls_of(certs, name),
                     acl=AclConfig(PUBLISHERS) if acl else None, **bus)  # fmt: skip


def state(sysid: int, seq: int, pos=(10.0, 20.0, 8.0)) -> VehicleState:
    return VehicleState(sysid=sysid, boot_id=0x1234, seq=seq, stamp_ns=time.time_ns(),
                        phase=Phase.COVERING, pos_enu_m=pos, vel_enu_mps=(0.0, 0.0, 0.0),
                        flags=0, clearance_m=0.1)  # fmt: skip


def linked(a: zenoh.Session, b: zenoh.Session) -> bool:
    return str(b.info.zid()) in {str(z) for z in a.info.peers_zid()}


def wait_for(predicate, what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        time.sleep(0.02)


# -- the certificates ---------------------------------------------------------------------------


def test_bus_certs_makes_a_ca_and_a_certificate_per_name(tmp_path: Path, capsys) -> None:
    out = tmp_path / "certs"
    assert main(["bus-certs", str(out), "--names", "gs", "agent-1=10.0.0.11,a1.local"]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(Path(p).name for p in printed) == sorted(
        ["ca.pem", "ca.key", "gs.pem", "gs.key", "agent-1.pem", "agent-1.key"]
    )
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for key in out.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    agent = x509.load_pem_x509_certificate((out / "agent-1.pem").read_bytes())
    agent.verify_directly_issued_by(ca)
    assert agent.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "agent-1"
    sans = agent.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(n.value) for n in sans] == ["agent-1", "10.0.0.11", "a1.local", "localhost",
                                            "127.0.0.1", "::1"]  # fmt: skip
    # A later name is signed by the same CA; a name that has files is never overwritten.
    assert main(["bus-certs", str(out), "--names", "agent-2"]) == 0
    x509.load_pem_x509_certificate((out / "agent-2.pem").read_bytes()).verify_directly_issued_by(ca)
    before = (out / "gs.key").read_bytes()
    assert main(["bus-certs", str(out), "--names", "gs"]) == 2
    assert "gs.pem exists" in capsys.readouterr().err
    assert (out / "gs.key").read_bytes() == before


@pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl")
def test_the_documented_openssl_commands_make_certificates_zenoh_accepts(tmp_path: Path) -> None:
    """The openssl recipe of docs/decentralised.md, run as it is written, then used for a link."""
    text = (ROOT / "docs" / "decentralised.md").read_text()
    recipe = re.search(r"```sh\n(# with openssl.*?)```", text, flags=re.S)
    assert recipe is not None, "no openssl recipe in docs/decentralised.md"
    subprocess.run(["bash", "-euo", "pipefail", "-c", recipe.group(1)], cwd=tmp_path, check=True,
                   capture_output=True)  # fmt: skip
    certs = tmp_path / "certs"
    assert stat.S_IMODE((certs / "agent-1.key").stat().st_mode) == 0o600
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    a = open_session(BusConfig(multicast=False, tls=tls_of(certs, "agent-1"), listen=(endpoint,)))
    b = open_session(BusConfig(multicast=False, tls=tls_of(certs, "gs"), connect=(endpoint,)))
    try:
        wait_for(lambda: linked(a, b), "a link with the openssl certificates")
    finally:
        b.close()
        a.close()


# -- the configuration --------------------------------------------------------------------------


def test_tls_files_are_relative_to_the_mission_file(tmp_path: Path, certs: Path) -> None:
    shutil.copytree(certs, tmp_path / "certs", ignore=shutil.ignore_patterns("other"))
    mission = tmp_path / "mission.toml"
    mission.write_text(
        (ROOT / "scenarios" / "paper-live.toml").read_text()
        + '\n[mission.bus]\nname = "m"\nlisten = ["tls/127.0.0.1:7447"]\n'
        + '[mission.bus.tls]\nca = "certs/ca.pem"\ncertificate = "certs/gs.pem"\n'
        + 'key = "certs/gs.key"\n[mission.bus.acl]\npublishers = ["gs", "agent-1"]\n'
    )
    bus = load_live(mission)[1].bus
    assert bus.tls == TlsConfig(tmp_path / "certs" / "ca.pem", tmp_path / "certs" / "gs.pem",
                                tmp_path / "certs" / "gs.key", verify_name=True)  # fmt: skip
    assert bus.acl == AclConfig(("gs", "agent-1"))
    acl = bus.access_control()
    assert {r["key_exprs"][0] for r in acl["rules"]} == {"swarm/m/**"}
    assert acl["default_permission"] == "allow"  # reading stays open to every certificate
    # A process's own identity on the command line, relative to the working directory.
    os.chdir(tmp_path)
    mine = with_identity(bus, Path("certs/agent-1.pem"), Path("certs/agent-1.key"))
    assert mine.tls.certificate == tmp_path / "certs" / "agent-1.pem"
    assert mine.tls.ca == bus.tls.ca


def _table(**changes) -> dict:
    table = {
        "name": "m",
        "listen": ["tls/127.0.0.1:7447"],
        "tls": {"ca": "ca.pem", "certificate": "gs.pem", "key": "gs.key"},
        "acl": {"publishers": ["gs"]},
    }
    for key, value in changes.items():
        head, _, sub = key.partition("__")
        if sub:
            table[head] = {**table[head], sub: value}
            if value is None:
                del table[head][sub]
        elif value is None:
            del table[head]
        else:
            table[head] = value
    return table


@pytest.mark.parametrize(
    ("changes", "field", "reason"),
    [
        ({"listen": ["tcp/127.0.0.1:7447"]}, "bus.listen", "every endpoint must be tls/"),
        ({"connect": ["quic/127.0.0.1:7447"]}, "bus.connect", "every endpoint must be tls/"),
        ({"tls__ca": "nowhere.pem"}, "bus.tls.ca", "cannot read"),
        ({"tls__certificate": None}, "bus.tls.certificate", "is required"),
        ({"tls__certificate": "gs.key"}, "bus.tls.certificate", "not a PEM certificate"),
        ({"tls__key": "gs.pem"}, "bus.tls.key", "not an unencrypted PEM private key"),
        ({"tls__key": 3}, "bus.tls.key", "file name"),
        ({"tls__verify_name": "yes"}, "bus.tls.verify_name", "true or false"),
        ({"tls__crl": "x.pem"}, "bus.tls.crl", "unknown key"),
        ({"tls": None}, "bus.acl", "needs [mission.bus.tls]"),
        ({"name": None}, "bus.name", "required with [mission.bus.acl]"),
        ({"acl__publishers": []}, "bus.acl.publishers", "non-empty array"),
        ({"acl__publishers": ["gs", ""]}, "bus.acl.publishers", "non-empty array"),
        ({"acl__readers": ["x"]}, "bus.acl.readers", "unknown key"),
    ],
)
def test_guarded_bus_errors_name_the_field(certs: Path, changes, field, reason) -> None:
    table = _table(**changes)
    if changes.get("tls") is None and "tls" in changes:
        table["listen"] = ["tcp/127.0.0.1:7447"]
    with pytest.raises(ConfigError) as err:
        parse_bus(Table(table, "bus"), certs)
    assert err.value.field == field
    assert reason in err.value.reason


def test_a_process_identity_needs_both_files_and_a_tls_table(certs: Path) -> None:
    bus = parse_bus(Table(_table(), "bus"), certs)
    with pytest.raises(ConfigError, match="go together") as err:
        with_identity(bus, certs / "agent-1.pem", None)
    assert err.value.field == "--tls-key"
    with pytest.raises(ConfigError, match="cannot read") as err:
        with_identity(bus, certs / "agent-9.pem", certs / "agent-9.key")
    assert err.value.field == "--tls-certificate"
    with pytest.raises(ConfigError, match=re.escape("no [mission.bus.tls]")):
        with_identity(BusConfig(), certs / "agent-1.pem", certs / "agent-1.key")


def test_an_agent_refuses_a_plain_endpoint_on_a_guarded_bus(tmp_path: Path, certs: Path,
                                                             capsys) -> None:  # fmt: skip
    mission = tmp_path / "mission.toml"
    mission.write_text(
        (ROOT / "scenarios" / "paper-live.toml").read_text()
        + f'\n[mission.bus]\nname = "m"\n[mission.bus.tls]\nca = "{certs}/ca.pem"\n'
        + f'certificate = "{certs}/gs.pem"\nkey = "{certs}/gs.key"\n'
    )
    argv = ["agent", str(mission), "--vehicle", "tcp:127.0.0.1:5760", "--listen"]
    assert main([*argv, "tcp/127.0.0.1:17447"]) == 2
    assert "error: --listen: 'tcp/127.0.0.1:17447': with [mission.bus.tls] every endpoint must " \
           "be tls/HOST:PORT" in capsys.readouterr().err  # fmt: skip
    assert main([*argv, "tls/127.0.0.1:17447", "--tls-certificate", str(certs / "gs.pem")]) == 2
    assert "--tls-key: --tls-certificate and --tls-key go together" in capsys.readouterr().err


# -- (a) without the mission's certificate, no link ---------------------------------------------


def test_a_session_without_the_missions_certificate_cannot_join(certs: Path) -> None:
    """A guarded listener publishes states. A session with a certificate of the mission's CA
    hears them. A client without TLS, with the CA but no certificate of its own, with another
    CA's certificate, or on plain tcp to the tls port cannot open; a peer opens, but gets no
    link and hears nothing."""
    mission = f"t{uuid.uuid4().hex[:8]}"
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    listener = open_session(guarded(certs, "agent-1", mission, listen=(endpoint,)))
    stop = threading.Event()

    def publish() -> None:
        pub = listener.declare_publisher(keys.state_key(mission, 1, (0, 0)))
        seq = 0
        while not stop.wait(0.02):
            pub.put(state(1, seq).encode())
            seq += 1

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    plain = BusConfig(connect=(endpoint,), multicast=False)
    other_ca = dataclasses.replace(plain, tls=tls_of(certs / "other", "agent-2"))
    ca_only = {"root_ca_certificate": str(certs / "ca.pem")}
    tcp = BusConfig(connect=(f"tcp/127.0.0.1:{port}",), multicast=False)
    outsiders = {
        "no TLS": outsider(plain),
        "the CA only": outsider(plain, ca_only),
        "another CA's certificate": outsider(other_ca),
        "plain tcp": outsider(tcp),
    }
    peers: list[zenoh.Session] = []
    try:
        got: list[bytes] = []
        member = open_session(guarded(certs, "gs", mission, connect=(endpoint,)))
        member.declare_subscriber(
            keys.all_states(mission), lambda sample: got.append(sample.payload.to_bytes())
        )
        wait_for(lambda: got, "a state at the certificate holder")
        member.close()
        for what, config in outsiders.items():
            config.insert_json5("mode", '"client"')
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(config).close()
            log.info("a client with %s: refused", what)
        heard: list[bytes] = []
        for config in (outsider(plain), outsider(plain, ca_only), outsider(other_ca)):
            peers.append(zenoh.open(config))
            peers[-1].declare_subscriber(
                keys.all_states(mission), lambda sample: heard.append(sample.payload.to_bytes())
            )
        time.sleep(SILENCE_S)  # the listener publishes at 50 Hz all along
        assert not heard
        assert not any(list(p.info.peers_zid()) for p in peers)
        assert not list(listener.info.peers_zid())
    finally:
        for peer in peers:
            peer.close()
        stop.set()
        publisher.join()
        listener.close()


def outsider(bus: BusConfig, tls: dict | None = None) -> zenoh.Config:
    """The Zenoh configuration of ``bus`` plus some TLS settings of its own (not the mission's)."""
    z = zenoh_config(bus)
    for key, value in (tls or {}).items():
        z.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return z


# -- (b) with a certificate but not in the ACL, nothing it writes is accepted -------------------


def test_states_of_a_certificate_holder_outside_the_acl_never_reach_the_neighbour_table(
    certs: Path,
) -> None:
    """The agent's receive path (cell rings drained into its NeighbourTable) on a session with
    the mission's ACL. agent-2 (a publisher) and the intruder (the mission's CA signed its
    certificate, but it is not a publisher) both publish plausible states in the agent's cell,
    the intruder as sysid 3 and also posing as sysid 2 with newer sequence numbers. The table
    holds agent-2's states only; a session on the same bus without the ACL does hear the
    intruder, so the link is up and the ACL is what stops it."""
    mission = f"t{uuid.uuid4().hex[:8]}"
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    bare_endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    agent = open_session(guarded(certs, "agent-1", mission, listen=(endpoint,)))
    bare = open_session(guarded(certs, "gs", mission, acl=False, listen=(bare_endpoint,)))
    sessions = [agent, bare]
    try:
        both = (endpoint, bare_endpoint)
        allowed = open_session(guarded(certs, "agent-2", mission, connect=both))
        intruder = open_session(guarded(certs, "intruder", mission, connect=both))
        sessions += [allowed, intruder]
        wait_for(lambda: all(linked(r, s) for r in (agent, bare) for s in (allowed, intruder)),
                 "every link up")  # fmt: skip
        table = NeighbourTable(1, StampClock(time.time_ns(), 0.0), forget_after_s=30.0)
        rings = CellSubscriptions(agent, mission)
        heard_bare: set[int] = set()
        bare.declare_subscriber(
            keys.all_states(mission),
            lambda s: heard_bare.add(VehicleState.decode(s.payload.to_bytes()).sysid),
        )
        t0 = time.monotonic()
        rings.follow((0, 0), lambda data: table.ingest(data, time.monotonic() - t0))
        genuine = allowed.declare_publisher(keys.state_key(mission, 2, (0, 0)))
        own = intruder.declare_publisher(keys.state_key(mission, 3, (0, 0)))
        posing = intruder.declare_publisher(keys.state_key(mission, 2, (1, 0)))
        seq = 0
        heard_since: float | None = None
        while heard_since is None or time.monotonic() < heard_since + SILENCE_S:
            assert time.monotonic() < t0 + DEADLINE_S, "agent-2's state not accepted in time"
            genuine.put(state(2, seq).encode())
            own.put(state(3, seq, pos=(15.0, 25.0, 8.0)).encode())
            posing.put(state(2, seq + 1000, pos=(60.0, 5.0, 8.0)).encode())
            seq += 1
            time.sleep(0.02)
            rings.drain(lambda data: table.ingest(data, time.monotonic() - t0))
            if heard_since is None and 2 in table.entries:
                heard_since = time.monotonic()
        rings.drain(lambda data: table.ingest(data, time.monotonic() - t0))
        rings.close()
        assert sorted(table.entries) == [2]
        assert table.entries[2].state.pos_enu_m == (10.0, 20.0, 8.0)  # never the impostor's
        assert table.entries[2].state.seq < 1000
        c = table.counters
        assert c.accepted >= 10
        assert (c.malformed, c.duplicate, c.restarts, c.old_boot) == (0, 0, 0, 0)
        assert heard_bare == {2, 3}  # without the ACL, the intruder's states do arrive
    finally:
        for s in reversed(sessions):
            s.close()


def test_commands_and_answers_of_a_certificate_holder_outside_the_acl_are_dropped(
    certs: Path,
) -> None:
    """An agent answers the command queryable. The intruder's `land` reaches no agent; its own
    queryable, answering as the central service would, is never asked by the operator."""
    mission = f"t{uuid.uuid4().hex[:8]}"
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    agent = open_session(guarded(certs, "agent-1", mission, listen=(endpoint,)))
    sessions = [agent]
    try:
        gs = open_session(guarded(certs, "gs", mission, connect=(endpoint,)))
        intruder = open_session(guarded(certs, "intruder", mission, connect=(endpoint,)))
        sessions += [gs, intruder]
        asked: list[str] = []

        def answer(query) -> None:
            with query:
                asked.append(keys.verb_of_command_key(str(query.key_expr)))
                query.reply(query.key_expr, '{"sysid": 1, "robot": 0, "answer": "ok"}')

        agent.declare_queryable(keys.all_commands(mission), answer)
        wait_for(lambda: linked(agent, gs) and linked(agent, intruder), "both links up")
        assert collect(intruder, mission, "land", None, SILENCE_S, expect=1) == []
        assert asked == []
        intruder.declare_queryable(
            keys.all_commands(mission),
            lambda q: q.reply(q.key_expr, '{"service": true, "answer": "ok: landing"}'),
        )
        answers = collect(gs, mission, "status", None, SILENCE_S, expect=2)
        assert answers == [{"sysid": 1, "robot": 0, "answer": "ok"}], answers
        assert "status" in asked
    finally:
        for s in reversed(sessions):
            s.close()


def guarded_mission(tmp_path: Path, certs: Path) -> tuple[str, Path, str, str]:
    """A new mission name, paper-live.toml with the guarded bus (gs's identity, the ACL), a free
    tls endpoint, and the `groundstation` executable."""
    mission = f"t{uuid.uuid4().hex[:8]}"
    path = tmp_path / "mission.toml"
    path.write_text(
        (ROOT / "scenarios" / "paper-live.toml").read_text()
        + f'\n[mission.bus]\nname = "{mission}"\nmulticast = false\n[mission.bus.tls]\n'
        + f'ca = "{certs}/ca.pem"\ncertificate = "{certs}/gs.pem"\nkey = "{certs}/gs.key"\n'
        + f"[mission.bus.acl]\npublishers = {list(PUBLISHERS)!r}\n".replace("'", '"')
    )
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    assert exe is not None
    return mission, path, f"tls/127.0.0.1:{free_tcp_port()}", exe


def test_bus_router_with_the_missions_acl_drops_the_intruders_states(
    tmp_path: Path, certs: Path
) -> None:
    """`groundstation bus-router --mission`: a router relays, so the agents see every state
    under the router's name; it has to apply the ACL itself, before it forwards."""
    mission, path, endpoint, exe = guarded_mission(tmp_path, certs)

    async def scenario() -> None:
        router = await asyncio.create_subprocess_exec(
            exe, "bus-router", "--mission", str(path), "--listen", endpoint,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        try:
            line = (await asyncio.wait_for(router.stdout.readline(), 20.0)).decode()
            assert f"listening on {endpoint} (mutual TLS, ACL on swarm/{mission}/" in line, line
            await asyncio.to_thread(through_the_router)
        finally:
            router.terminate()
            assert await asyncio.wait_for(router.wait(), 20.0) == 0

    def through_the_router() -> None:
        client = {"mode": "client", "connect": (endpoint,)}
        # The listener of the agent's side has no ACL: whatever arrives passed the router's.
        sub = open_session(guarded(certs, "agent-1", mission, acl=False, **client))
        allowed = open_session(guarded(certs, "agent-2", mission, **client))
        intruder = open_session(guarded(certs, "intruder", mission, **client))
        try:
            heard: set[int] = set()
            sub.declare_subscriber(
                keys.all_states(mission),
                lambda s: heard.add(VehicleState.decode(s.payload.to_bytes()).sysid),
            )
            pubs = {2: allowed, 3: intruder}
            seq, since = 0, None
            deadline = time.monotonic() + DEADLINE_S
            while since is None or time.monotonic() < since + SILENCE_S:
                assert time.monotonic() < deadline, "agent-2's state not relayed in time"
                for sysid, session in pubs.items():
                    session.put(keys.state_key(mission, sysid, (0, 0)), state(sysid, seq).encode())
                seq += 1
                time.sleep(0.02)
                if since is None and 2 in heard:
                    since = time.monotonic()
            assert heard == {2}
        finally:
            for s in (intruder, allowed, sub):
                s.close()

    asyncio.run(scenario())


def test_agent_and_bus_command_with_their_own_certificates(tmp_path: Path, certs: Path,
                                                           capsys) -> None:  # fmt: skip
    """`groundstation agent --tls-certificate/--tls-key` (its vehicle not there yet: it answers
    for itself) and `bus-command` with the file's identity (gs, a publisher) and an intruder's."""
    _mission, path, endpoint, exe = guarded_mission(tmp_path, certs)
    agent = subprocess.Popen(
        [exe, "agent", str(path), "--vehicle", f"tcp:127.0.0.1:{free_tcp_port()}", "--robot", "0",
         "--listen", endpoint, "--tls-certificate", str(certs / "agent-1.pem"),
         "--tls-key", str(certs / "agent-1.key")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        ask = ["bus-command", str(path), "status", "--connect", endpoint, "--expect", "1"]
        assert main([*ask, "--timeout", "20"]) == 0
        answers = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        assert [a["robot"] for a in answers] == [0]
        intruder = ["--tls-certificate", str(certs / "intruder.pem"),
                    "--tls-key", str(certs / "intruder.key")]  # fmt: skip
        assert main([*ask, "--timeout", str(SILENCE_S), *intruder]) == 1
        assert capsys.readouterr().out == ""
    finally:
        agent.kill()  # without a vehicle, a first SIGTERM would wait for it to land
        agent.wait(timeout=20)
