"""Sans-I/O MAVLink framing: chunking, MAVLink 1/2, damage of every kind, sequences, peer table."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import FrameParser, Packer, PeerTable, addressed_to, target_of

MAV = mavlink2
SEED = 20240601


def heartbeat(k: int = 0) -> mavlink2.MAVLink_message:
    return MAV.MAVLink_heartbeat_message(2, 3, 81, k, 3, 3)


def position(k: int) -> mavlink2.MAVLink_message:
    return MAV.MAVLink_global_position_int_message(k, 10 * k, -10 * k, 500 + k, k, 1, 2, 3, 0)


def frames(n: int, sysid: int = 1, version: int = 2) -> list[bytes]:
    packer = Packer(sysid, 1, mavlink_version=version)
    out = []
    for k in range(n):
        data = packer.pack(position(k) if k % 2 else heartbeat(k))
        assert data is not None
        out.append(data)
    return out


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(min_value=1, max_value=23), min_size=1, max_size=40))
def test_any_chunking_of_a_stream_decodes_every_frame_in_order(cuts: list[int]) -> None:
    data = b"".join(frames(12))
    parser = FrameParser(datagram=False)
    got = []
    i = 0
    for n in cuts * (len(data) // sum(cuts) + 1):
        got += parser.feed(data[i : i + n], 0.0)
        i += n
        if i >= len(data):
            break
    assert [m.get_seq() for m in got] == list(range(12))
    assert parser.counters.frames_ok == 12
    assert parser.counters.dropped == 0
    assert parser.counters.garbage_bytes == 0
    assert parser.pending_bytes == 0


def test_mavlink1_frames_are_accepted_and_marked() -> None:
    parser = FrameParser(datagram=True)
    (msg,) = parser.feed(frames(1, sysid=7, version=1)[0], 0.0)
    assert msg.get_type() == "HEARTBEAT"
    assert msg.get_srcSystem() == 7
    assert parser.sources[(7, 1)].mavlink1
    (msg,) = parser.feed(frames(1, sysid=8)[0], 0.0)
    assert not parser.sources[(8, 1)].mavlink1


def test_a_bad_crc_frame_is_counted_and_its_neighbours_survive() -> None:
    good = frames(3)
    bad = bytearray(good[1])
    bad[-1] ^= 0xFF
    parser = FrameParser(datagram=False)
    got = parser.feed(good[0] + bytes(bad) + good[2], 0.0)
    assert [m.get_seq() for m in got] == [0, 2]
    assert parser.counters.bad_crc >= 1
    assert parser.counters.seq_lost == 1  # the damaged frame's sequence number is missing


def test_a_truncated_frame_in_a_stream_does_not_swallow_the_frames_after_it() -> None:
    good = frames(4)
    parser = FrameParser(datagram=False)
    got = parser.feed(good[0][:9] + good[1] + good[2] + good[3], 0.0)
    assert [m.get_seq() for m in got] == [1, 2, 3]
    assert parser.counters.dropped >= 1


def test_a_datagram_that_ends_mid_frame_counts_a_truncated_frame_and_keeps_nothing() -> None:
    good = frames(2)
    parser = FrameParser(datagram=True)
    got = parser.feed(good[0] + good[1][:10], 0.0)
    assert [m.get_seq() for m in got] == [0]
    assert parser.counters.truncated == 1
    assert parser.pending_bytes == 0
    # The next datagram is parsed from scratch.
    assert [m.get_seq() for m in parser.feed(frames(1)[0], 0.0)] == [0]


def test_a_stale_partial_frame_in_a_stream_is_given_up() -> None:
    parser = FrameParser(datagram=False, stale_after_s=1.0)
    assert parser.feed(frames(1)[0][:12], 10.0) == []
    assert parser.pending_bytes == 12
    assert parser.flush_stale(10.5) == []
    assert parser.pending_bytes == 12  # not stale yet
    parser.flush_stale(11.5)
    assert parser.pending_bytes == 0
    assert parser.counters.truncated == 1


def test_garbage_before_and_between_frames_is_skipped_and_counted() -> None:
    rng = random.Random(SEED)
    good = frames(3)
    noise = [bytes(rng.randrange(256) for _ in range(300)) for _ in range(3)]
    parser = FrameParser(datagram=True)
    got = parser.feed(noise[0] + good[0] + noise[1] + good[1] + noise[2] + good[2], 0.0)
    assert [m.get_seq() for m in got] == [0, 1, 2]
    assert parser.counters.garbage_bytes > 0


def test_a_flood_of_fake_start_markers_is_bounded_and_a_frame_behind_a_few_survives() -> None:
    good = frames(1)[0]
    parser = FrameParser(datagram=True)
    assert len(parser.feed(b"\xfd" * 1000 + good, 0.0)) == 1
    flood = FrameParser(datagram=True)
    assert flood.feed(b"\xfd" * 50_000, 0.0) == []
    assert flood.counters.garbage_bytes > 0
    assert flood.pending_bytes == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_arbitrary_bytes_never_raise_and_never_leak_into_output(data: bytes) -> None:
    parser = FrameParser(datagram=True)
    for msg in parser.feed(data, 0.0):
        # Anything that comes out passed a CRC check with a known message id.
        assert msg.get_type() not in ("BAD_DATA",)
        assert not msg.get_type().startswith("UNKNOWN")
    assert parser.counters.bytes_in == len(data)
    assert parser.pending_bytes == 0


def test_sequence_gaps_and_reordering_are_counted_per_source() -> None:
    a = frames(10, sysid=1)
    b = frames(4, sysid=2)
    parser = FrameParser(datagram=True)
    for k, data in enumerate(a):
        if k not in (3, 4, 7):
            parser.feed(data, float(k))
    for data in (b[0], b[2], b[1]):
        parser.feed(data, 0.0)
    assert parser.sources[(1, 1)].seq_lost == 3
    assert parser.sources[(2, 1)].seq_lost == 1
    assert parser.sources[(2, 1)].seq_out_of_order == 1
    assert parser.counters.seq_lost == 4
    assert parser.sources[(1, 1)].last_seen == 9.0


def test_packer_sequence_wraps_and_mavlink1_cannot_carry_large_ids() -> None:
    packer = Packer(3, 1)
    for _ in range(256):
        packer.pack(heartbeat())
    assert packer.seq == 0
    v1 = Packer(3, 1, mavlink_version=1)
    big = MAV.MAVLink_device_op_write_reply_message(request_id=1, result=0)
    assert big.get_msgId() > 255
    assert v1.pack(big) is None
    assert v1.unsendable == 1
    with pytest.raises(ValueError, match="mavlink_version"):
        Packer(1, 1, mavlink_version=3)


@pytest.mark.parametrize("version", [1, 2])
def test_a_message_with_an_id_field_is_packed_by_its_message_id(version: int) -> None:
    # STATUSTEXT's ``id`` field (uint16) shadows the message id 253 on the instance.
    text = MAV.MAVLink_statustext_message(MAV.MAV_SEVERITY_INFO, b"chunked", id=300, chunk_seq=2)
    assert text.id == 300
    packer = Packer(4, 1, mavlink_version=version)
    data = packer.pack(text)
    assert data is not None
    assert packer.unsendable == 0
    (got,) = FrameParser(datagram=True).feed(data, 0.0)
    assert (got.get_msgId(), got.get_srcSystem()) == (MAV.MAVLINK_MSG_ID_STATUSTEXT, 4)
    assert (got.text, got.id, got.chunk_seq) == ("chunked", 300, 2)
    # And the converse: an id above 255 with a small ``id`` field still cannot go as MAVLink 1.
    airspeed = MAV.MAVLink_airspeed_message(id=0, airspeed=12.0, temperature=2000,
                                            raw_press=1.0, flags=0)  # fmt: skip
    assert airspeed.get_msgId() > 255
    assert (packer.pack(airspeed) is None) == (version == 1)


def test_peer_table_evicts_least_recently_seen_and_expires_idle_peers() -> None:
    evicted = []
    table: PeerTable[str, list[str]] = PeerTable(
        lambda key: [key], max_peers=2, idle_timeout_s=5.0, on_evict=lambda k, _v: evicted.append(k)
    )
    table.touch("a", 0.0)
    table.touch("b", 1.0)
    table.touch("a", 2.0)  # "b" is now the least recently seen
    table.touch("c", 3.0)
    assert "b" not in table
    assert "a" in table
    assert evicted == ["b"]
    assert table.expire(7.5) == ["a"]  # last seen at 2.0
    assert [k for k, _ in table.items()] == ["c"]
    assert table.evicted == 2


def test_targets_and_broadcasts() -> None:
    cmd = MAV.MAVLink_command_long_message(5, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert target_of(cmd) == (5, 1)
    assert addressed_to(cmd, 5, 1)
    assert not addressed_to(cmd, 6, 1)
    assert not addressed_to(cmd, 5, 2)
    everyone = MAV.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert addressed_to(everyone, 9, 1)
    assert target_of(heartbeat()) is None
    assert addressed_to(heartbeat(), 9, 1)
