"""The Zenoh bus: key expressions, binary payloads, and real sessions on loopback."""

from __future__ import annotations

import math
import socket
import struct
import threading
import uuid

import pytest

from protocols.bus import keys
from protocols.bus.payload import STATE_SIZE, PayloadError, Phase, VehicleState
from protocols.bus.session import BusConfig, open_session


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
    }
    fields.update(changes)
    return VehicleState(**fields)


def test_state_round_trips_exactly():
    state = sample_state()
    data = state.encode()
    assert len(data) == STATE_SIZE == 58
    assert VehicleState.decode(data) == state


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "bytes"),
        (sample_state().encode()[:-1], "bytes"),
        (b"XX" + sample_state().encode()[2:], "version"),
        (sample_state().encode()[:2] + b"\x02" + sample_state().encode()[3:], "version"),
        (sample_state().encode()[:3] + b"\x63" + sample_state().encode()[4:], "phase"),
        (sample_state(sysid=0).encode(), "system id"),
    ],
)
def test_malformed_states_are_refused(data, reason):
    with pytest.raises(PayloadError, match=reason):
        VehicleState.decode(data)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_states_are_refused(bad):
    data = bytearray(sample_state().encode())
    struct.pack_into("<d", data, 22, bad)
    with pytest.raises(PayloadError, match="non-finite"):
        VehicleState.decode(bytes(data))


def test_keys_parse_back():
    assert keys.state_key("m1", 12) == "swarm/m1/vehicle/12/state"
    assert keys.sysid_of_state_key(keys.state_key("m1", 12)) == 12
    assert keys.sysid_of_state_key("swarm/m1/vehicle/x/state") is None
    assert keys.verb_of_command_key(keys.command_key("m1", "land")) == "land"
    assert keys.verb_of_command_key("swarm/m1/command/selfdestruct") is None
    with pytest.raises(ValueError, match="mission name"):
        keys.state_key("a/b", 1)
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
        pub = sessions[-2].declare_publisher(keys.state_key(mission, 3))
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
