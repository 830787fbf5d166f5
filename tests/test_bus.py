"""The Zenoh bus: key expressions, binary payloads, and real sessions on loopback."""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import uuid

import numpy as np
import pytest

from protocols.bus import keys
from protocols.bus.config import parse_bus
from protocols.bus.payload import STATE_SIZE, Flag, PayloadError, Phase, VehicleState
from protocols.bus.query import answered, collect, target_sysid
from protocols.bus.session import BusConfig, open_session
from protocols.tables import ConfigError, Table


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample_state(**changes) -> VehicleState:
    fields = {
        "sysid": 7,
        "boot_id": 0xDEADBEEF,
        "seq": 41,
        "stamp_ns": 1_765_000_000_123_456_789,
        "phase": Phase.COVERING,
        "pos_enu_m": (12.5, -3.25, 8.0),
        "vel_enu_mps": (0.5, -0.25, 0.125),
        "flags": Flag.SETTLED | Flag.ENDING,
        "clearance_m": 0.375,
        "robot": 3,
    }
    fields.update(changes)
    return VehicleState(**fields)


def test_state_round_trips_exactly():
    state = sample_state()
    data = state.encode()
    assert len(data) == STATE_SIZE == 65
    assert VehicleState.decode(data) == state


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "bytes"),
        (sample_state().encode()[:-1], "bytes"),
        (b"XX" + sample_state().encode()[2:], "version"),
        (sample_state().encode()[:2] + b"\x01" + sample_state().encode()[3:], "version"),
        (sample_state().encode()[:3] + b"\x63" + sample_state().encode()[4:], "phase"),
        (sample_state().encode()[:4] + b"\x80" + sample_state().encode()[5:], "flags"),
        (sample_state(sysid=0).encode(), "system id"),
        (sample_state(clearance_m=-0.5).encode(), "clearance"),
        (sample_state(clearance_m=5000.0).encode(), "clearance"),
    ],
)
def test_malformed_states_are_refused(data, reason):
    with pytest.raises(PayloadError, match=reason):
        VehicleState.decode(data)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_states_are_refused(bad):
    data = bytearray(sample_state().encode())
    struct.pack_into("<d", data, 23, bad)
    with pytest.raises(PayloadError, match="non-finite"):
        VehicleState.decode(bytes(data))


def test_keys_parse_back():
    assert keys.state_key("m1", 12, (3, -1)) == "swarm/m1/cell/3/-1/vehicle/12/state"
    assert keys.parse_state_key(keys.state_key("m1", 12, (3, -1))) == ((3, -1), 12)
    assert keys.sysid_of_state_key(keys.state_key("m1", 12, (0, 0))) == 12
    assert keys.sysid_of_state_key("swarm/m1/cell/0/0/vehicle/x/state") is None
    assert keys.sysid_of_state_key("swarm/m1/cell/a/0/vehicle/1/state") is None
    assert keys.sysid_of_state_key("swarm/m1/vehicle/1/state") is None
    assert keys.verb_of_command_key(keys.command_key("m1", "land")) == "land"
    assert keys.verb_of_command_key("swarm/m1/command/selfdestruct") is None
    with pytest.raises(ValueError, match="mission name"):
        keys.state_key("a/b", 1, (0, 0))
    with pytest.raises(ValueError, match="unknown command"):
        keys.command_key("m1", "selfdestruct")


def _exchange(publisher_cfg: BusConfig, subscriber_cfg: BusConfig, extra=()) -> list[VehicleState]:
    """Publish states from one session until the other receives three; return what it got."""
    mission = f"t{uuid.uuid4().hex[:8]}"
    sessions = [open_session(c) for c in (*extra, publisher_cfg, subscriber_cfg)]
    try:
        got: list[VehicleState] = []
        done = threading.Event()

        def on_sample(sample) -> None:
            got.append(VehicleState.decode(sample.payload.to_bytes()))
            if len(got) >= 3:
                done.set()

        sub = sessions[-1].declare_subscriber(keys.all_states(mission), on_sample)
        pub = sessions[-2].declare_publisher(keys.state_key(mission, 3, (0, 0)))
        seq = 0
        while not done.wait(0.05):
            assert seq < 200, "no state delivered within 10 s"
            pub.put(sample_state(sysid=3, seq=seq).encode())
            seq += 1
        sub.undeclare()
        return got
    finally:
        for s in sessions:
            s.close()


def test_peers_on_explicit_loopback_endpoints_without_multicast():
    port = free_tcp_port()
    listen = BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False)
    connect = BusConfig(connect=(f"tcp/127.0.0.1:{port}",), multicast=False)
    got = _exchange(listen, connect)
    assert [s.sysid for s in got[:3]] == [3, 3, 3]
    assert [s.seq for s in got] == sorted(s.seq for s in got)


def test_clients_through_a_router():
    port = free_tcp_port()
    router = BusConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",), multicast=False)
    client = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), multicast=False)
    got = _exchange(client, client, extra=(router,))
    assert len(got) >= 3


def test_cells_cover_every_point_within_one_cell_side():
    rng = np.random.default_rng(5)  # seed 5
    cell_m = 40.0
    for _ in range(2000):
        a = rng.uniform(-500, 500, 2)
        b = a + rng.uniform(-cell_m, cell_m, 2) * 0.999
        assert keys.cell_of(*b, cell_m) in keys.cells_around(keys.cell_of(*a, cell_m))
    assert keys.cell_of(-0.1, 0.0, 10.0) == (-1, 0)
    assert len(keys.cells_around((0, 0), 2)) == 25


def test_mission_names_from_file_stems():
    assert keys.mission_name_of("paper-live") == "paper-live"
    assert keys.mission_name_of("my mission.v2") == "my_mission_v2"
    assert keys.check_mission(keys.mission_name_of("a/b*c")) == "a_b_c"


@pytest.mark.parametrize(
    ("table", "field", "reason"),
    [
        ({"mode": "mesh"}, "bus.mode", "must be one of"),
        ({"listen": "tcp/127.0.0.1:1"}, "bus.listen", "array"),
        ({"connect": ["127.0.0.1:7447"]}, "bus.connect", "not an endpoint"),
        ({"mode": "client"}, "bus.connect", "router endpoint"),
        ({"name": "a/b"}, "bus.name", "mission name"),
        ({"cell_m": 0}, "bus.cell_m", "> 0"),
        ({"multicast": "no"}, "bus.multicast", "true or false"),
        ({"colour": "red"}, "bus.colour", "unknown key"),
    ],
)
def test_bus_table_errors_name_the_field(table, field, reason):
    with pytest.raises(ConfigError, match=reason) as err:
        parse_bus(Table(table, "bus"))
    assert err.value.field == field


def test_bus_table_defaults_and_values():
    assert parse_bus(Table({}, "bus")) == BusConfig()
    config = parse_bus(
        Table({"mode": "client", "connect": ["tcp/10.0.0.1:7447"], "cell_m": 25, "name": "m"}, "b")
    )
    assert (config.mode, config.connect, config.cell_m, config.name) == (
        "client", ("tcp/10.0.0.1:7447",), 25.0, "m"
    )  # fmt: skip


@pytest.fixture
def linked():
    """(mission, a, b): a fresh mission name and two sessions, b connected to a on loopback."""
    port = free_tcp_port()
    a = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    b = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), multicast=False))
    yield f"t{uuid.uuid4().hex[:8]}", a, b
    b.close()
    a.close()


def test_a_cell_subscription_hears_only_its_cells(linked):
    """Spatial keys: a subscriber to the 3 × 3 cells around (0, 0) never gets a far state."""
    mission, a, b = linked
    got: list[int] = []
    near = threading.Event()
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append(VehicleState.decode(sample.payload.to_bytes()).sysid)
            if 2 in got:
                near.set()

    subs = [
        b.declare_subscriber(keys.cell_states(mission, c), on_sample)
        for c in keys.cells_around((0, 0))
    ]
    far = a.declare_publisher(keys.state_key(mission, 1, (5, 0)))
    close = a.declare_publisher(keys.state_key(mission, 2, (-1, 1)))
    seq = 0
    while not near.wait(0.02):
        assert seq < 500, "no state delivered within 10 s"
        far.put(sample_state(sysid=1, seq=seq).encode())
        close.put(sample_state(sysid=2, seq=seq).encode())
        seq += 1
    for _ in range(20):  # the far vehicle keeps publishing: still nothing of it arrives
        far.put(sample_state(sysid=1, seq=seq).encode())
        close.put(sample_state(sysid=2, seq=seq).encode())
        seq += 1
    with lock:
        assert 1 not in got
    for sub in subs:
        sub.undeclare()


def test_agents_without_a_vehicle_yet_are_told_apart_by_robot():
    """Agents that have not found their vehicle answer with sysid null: one each, not one."""
    idle = [{"sysid": None, "robot": k, "answer": "ok: idle: no vehicle yet"} for k in range(5)]
    assert answered(idle, 5)
    assert not answered(idle[:4], 5)
    assert answered([{"service": True, "answer": "ok"}], 5)
    assert not answered([{"error": "timeout"}] * 5, 1)


def test_commands_collect_every_answer():
    """Two queryables answer one query on the same key; both answers come back."""
    port = free_tcp_port()
    mission = f"t{uuid.uuid4().hex[:8]}"
    sessions = [open_session(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))]
    sessions += [open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), multicast=False))
                 for _ in range(2)]  # fmt: skip

    def answer(sysid: int):
        def on_query(query) -> None:
            with query:
                verb = keys.verb_of_command_key(str(query.key_expr))
                query.reply(query.key_expr, json.dumps({"sysid": sysid, "answer": f"ok: {verb}"}))

        return on_query

    try:
        qs = [s.declare_queryable(keys.all_commands(mission), answer(k + 1))
              for k, s in enumerate(sessions[:2])]  # fmt: skip
        answers = collect(sessions[2], mission, "pause", None, 10.0, expect=2)
        assert sorted(a["sysid"] for a in answers) == [1, 2]
        assert {a["answer"] for a in answers} == {"ok: pause"}
        assert answered(answers, 2)
        assert not answered(answers, 3)
        for q in qs:
            q.undeclare()
    finally:
        for s in sessions:
            s.close()


def test_cell_subscriptions_follow_the_vehicle_and_keep_what_the_cells_left_hold(linked):
    """The agent's rings (`protocols.bus.cells`): 3 × 3 cells, moved with the vehicle; a state
    that reached a cell's ring before the vehicle left that cell is still delivered."""
    import zenoh

    from protocols.bus.cells import CellSubscriptions

    mission, a, b = linked
    got: list[VehicleState] = []
    cells = CellSubscriptions(b, mission)
    assert cells.follow((0, 0), lambda data: got.append(VehicleState.decode(data)))
    assert len(cells) == 9
    assert not cells.follow((0, 0), got.append)  # same cell: nothing to do
    # b also hears every state through a wildcard, so a sends it every state whatever
    # rings b has declared (no wait for a new subscription to reach a); and a marker put
    # after a state on the same link arrives after it: once the marker's callback has run,
    # the state has been put in every ring of b (one receiving task per link).
    b.declare_subscriber(keys.all_states(mission), lambda _: None)
    marker_key = f"swarm/{mission}/marker"
    marked = threading.Event()
    b.declare_subscriber(marker_key, zenoh.handlers.Callback(lambda _: marked.set(),
                                                             indirect=False))  # fmt: skip
    marker = a.declare_publisher(marker_key)
    pubs = {c: a.declare_publisher(keys.state_key(mission, 10 + c[0], c))
            for c in [(-1, 0), (2, 0), (9, 0)]}  # fmt: skip
    for _ in range(500):  # until a knows b's subscriptions
        marker.put(b"")
        if marked.wait(0.02):
            break
    else:
        raise AssertionError("the sessions did not connect within 10 s")

    def publish(cell, seq: int) -> None:
        """Put a state in ``cell`` and wait (for the marker, no sleep) until b has it."""
        marked.clear()
        pubs[cell].put(sample_state(sysid=10 + cell[0], seq=seq).encode())
        marker.put(b"")
        assert marked.wait(5.0), "marker lost"

    publish((-1, 0), 1)
    publish((9, 0), 1)  # far: never heard
    cells.drain(lambda data: got.append(VehicleState.decode(data)))
    assert [(s.sysid, s.seq) for s in got] == [(9, 1)]
    got.clear()
    publish((-1, 0), 2)  # sits in the ring of a cell about to be left
    assert cells.follow((3, 0), lambda data: got.append(VehicleState.decode(data)))
    assert [(s.sysid, s.seq) for s in got] == [(9, 2)]
    got.clear()
    publish((-1, 0), 3)  # no longer heard
    publish((2, 0), 1)  # now heard
    cells.drain(lambda data: got.append(VehicleState.decode(data)))
    assert [(s.sysid, s.seq) for s in got] == [(12, 1)]
    cells.close()
    assert len(cells) == 0


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


@pytest.mark.parametrize("data", [b"[" * 100_000, b'{"a":' * 50_000, b'{"sysid": ' * 3000])
def test_a_command_payload_nested_too_deep_is_refused_not_raised(data):
    """Found by `bench.fuzz` (e): json's RecursionError escaped target_sysid, and with it the
    queryable's callback: the operator got no answer instead of an error reply."""
    with pytest.raises(ValueError, match="nested too deep"):
        target_sysid(_Payload(data))
    assert target_sysid(_Payload(b'{"sysid": 3}')) == 3
