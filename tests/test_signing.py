"""MAVLink 2 signing, sans-I/O: our parser and packer against stock pymavlink, the spec's
timestamp rules, the monitor's verdicts, key files, the stored timestamp and [mission.signing]."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.config.signing import parse_signing
from protocols.mavlink.codec import FrameParser, Packer
from protocols.mavlink.signing import (
    REPLAY_WINDOW_TICKS,
    Channel,
    LinkSigner,
    SigningKeyError,
    SigningMonitor,
    Verdict,
    key_from_passphrase,
    load_timestamp,
    read_key,
    save_timestamp,
    timestamp_at,
    write_key,
)
from protocols.tables import ConfigError, Table

MAV = mavlink2
KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
NOW_TS = timestamp_at(time.time())


def heartbeat() -> mavlink2.MAVLink_message:
    return MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3)


def vehicle_packer(key: bytes | None = KEY, *, timestamp: int = NOW_TS, link_id: int = 1):
    channel = Channel.new(key, link_id=link_id, accept_unsigned=lambda _i: False, streams={},
                          timestamp=timestamp)  # fmt: skip
    return Packer(3, 1, signing=channel)


def gcs(require: bool = True) -> tuple[LinkSigner, FrameParser]:
    signer = LinkSigner(KEY, require=require, timestamp=NOW_TS)
    return signer, FrameParser(datagram=True, signing=signer.channel())


def stock(key: bytes | None, sysid: int = 3) -> mavlink2.MAVLink:
    """pymavlink as MAVProxy and scripts use it (mavutil's setup_signing does the same)."""
    mav = mavlink2.MAVLink(None, sysid, 1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = NOW_TS
    return mav


def test_stock_pymavlink_and_ours_read_each_other() -> None:
    _, parser = gcs()
    frame = heartbeat().pack(stock(KEY))
    assert [m.get_type() for m in parser.feed(frame, 1.0)] == ["HEARTBEAT"]
    assert parser.verdict is Verdict.SIGNED
    # Ours, read by stock pymavlink with the key: a good signature.
    reader = stock(KEY, sysid=255)
    msgs = reader.parse_buffer(vehicle_packer().pack(heartbeat()))
    assert msgs is not None
    assert msgs[0].get_signed()
    assert reader.signing.goodsig_count == 1


def test_replay_another_key_and_unsigned_are_refused_and_named() -> None:
    signer, parser = gcs()
    packer = vehicle_packer()
    first = packer.pack(heartbeat())
    assert len(parser.feed(first, 1.0)) == 1
    assert parser.feed(first, 2.0) == []  # the same frame again: its timestamp is not newer
    assert parser.verdict is Verdict.REPLAY
    assert parser.feed(vehicle_packer(OTHER).pack(heartbeat()), 3.0) == []
    assert parser.verdict is Verdict.BAD_SIGNATURE
    assert parser.feed(Packer(3, 1).pack(heartbeat()), 4.0) == []
    assert parser.verdict is Verdict.UNSIGNED
    assert parser.feed(Packer(3, 1, mavlink_version=1).pack(heartbeat()), 4.5) == []
    assert len(parser.feed(packer.pack(heartbeat()), 5.0)) == 1  # the genuine stream goes on
    assert parser.counters.signature_rejected == 4
    system = signer.monitor.systems[3]
    assert system.state is Verdict.SIGNED
    assert system.counts == {"signed": 2, "replay": 1, "bad signature": 1, "unsigned": 2}
    assert system.dropped == 4


def test_a_forged_far_future_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    # pymavlink records the stream's timestamp before it checks the signature; we undo that.
    _, parser = gcs()
    genuine = vehicle_packer(link_id=1)
    forged = vehicle_packer(OTHER, timestamp=NOW_TS + 10**12, link_id=1)
    assert len(parser.feed(genuine.pack(heartbeat()), 1.0)) == 1
    assert parser.feed(forged.pack(heartbeat()), 1.1) == []
    assert parser.verdict is Verdict.BAD_SIGNATURE
    assert len(parser.feed(genuine.pack(heartbeat()), 1.2)) == 1


def test_a_new_stream_a_minute_old_is_refused_and_a_fresh_one_accepted() -> None:
    _, parser = gcs()
    stale = vehicle_packer(timestamp=NOW_TS - REPLAY_WINDOW_TICKS - 1000)
    assert parser.feed(stale.pack(heartbeat()), 1.0) == []
    assert parser.verdict is Verdict.REPLAY
    recent = vehicle_packer(timestamp=NOW_TS - REPLAY_WINDOW_TICKS // 2, link_id=2)
    assert len(parser.feed(recent.pack(heartbeat()), 1.0)) == 1


def test_replay_through_another_link_of_the_same_process_is_refused() -> None:
    signer = LinkSigner(KEY, require=True, timestamp=NOW_TS)
    a = FrameParser(datagram=True, signing=signer.channel())
    b = FrameParser(datagram=True, signing=signer.channel())  # e.g. a spoofed UDP address
    frame = vehicle_packer().pack(heartbeat())
    assert len(a.feed(frame, 1.0)) == 1
    assert b.feed(frame, 1.5) == []
    assert b.verdict is Verdict.REPLAY


def test_not_required_accepts_and_flags() -> None:
    signer, parser = gcs(require=False)
    assert len(parser.feed(Packer(3, 1).pack(heartbeat()), 1.0)) == 1
    assert len(parser.feed(vehicle_packer(OTHER).pack(heartbeat()), 2.0)) == 1
    assert parser.counters.signature_rejected == 0
    events = signer.monitor.drain_events()
    assert [(e.state, e.accepted) for e in events] == [
        (Verdict.UNSIGNED, True), (Verdict.BAD_SIGNATURE, True)
    ]  # fmt: skip
    assert "accepted, flagged" in events[1].describe()


def test_radio_status_passes_unsigned_as_on_ardupilot() -> None:
    _, parser = gcs()
    radio = MAV.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0)
    assert [m.get_type() for m in parser.feed(Packer(51, 68).pack(radio), 1.0)] == ["RADIO_STATUS"]


def test_our_packer_signs_with_a_rising_timestamp_from_the_link_signer() -> None:
    signer = LinkSigner(KEY, require=True, timestamp=NOW_TS)
    packer = Packer(255, 190, signing=signer.channel())
    stamps = []
    for _ in range(3):
        frame = packer.pack(heartbeat())
        assert frame[2] & MAV.MAVLINK_IFLAG_SIGNED
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert stamps[0] >= NOW_TS
    assert stamps == sorted(set(stamps))
    later = time.time() + 3600
    signer.advance(later)
    assert signer.timestamp == timestamp_at(later)


def test_monitor_holds_a_signing_vehicle_through_an_injector_and_reports_it_once() -> None:
    monitor = SigningMonitor(hold_s=3.0)
    for k in range(20):
        monitor.record(3, Verdict.SIGNED, True, 0.1 * k)
        monitor.record(3, Verdict.UNSIGNED, False, 0.1 * k + 0.05)
    events = monitor.drain_events()
    assert [(e.state, e.intrusion) for e in events] == [
        (Verdict.SIGNED, False), (Verdict.UNSIGNED, True)
    ]  # fmt: skip
    assert "injector" in events[1].describe()
    assert monitor.state_of(3) == "signed"
    monitor.record(3, Verdict.UNSIGNED, False, 10.0)  # 8 s without a good signature
    assert monitor.state_of(3) == "unsigned"


def test_key_files(tmp_path: Path) -> None:
    path = tmp_path / "k"
    write_key(path, KEY)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert read_key(path) == KEY
    with pytest.raises(FileExistsError):
        write_key(path, OTHER)
    raw = tmp_path / "raw"
    raw.write_bytes(OTHER)
    raw.chmod(0o400)
    assert read_key(raw) == OTHER
    raw.chmod(0o644)
    with pytest.raises(SigningKeyError, match="mode 0644: a key must be 0600 or stricter"):
        read_key(raw)
    short = tmp_path / "short"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(SigningKeyError, match="32 raw bytes or 64 hex digits"):
        read_key(short)
    zero = tmp_path / "zero"
    zero.write_text("00" * 32)
    zero.chmod(0o600)
    with pytest.raises(SigningKeyError, match="all-zero"):
        read_key(zero)
    with pytest.raises(SigningKeyError, match="cannot read"):
        read_key(tmp_path / "missing")


def test_passphrase_is_mavproxy_s_sha256() -> None:
    assert key_from_passphrase("swarm") == hashlib.sha256(b"swarm").digest()


def test_stored_timestamp_jumps_a_minute_and_never_behind_the_clock(tmp_path: Path) -> None:
    path = tmp_path / "k.timestamp"
    now = time.time()
    assert load_timestamp(path, now) == timestamp_at(now)  # none stored: the wall clock
    ahead = timestamp_at(now) + 10 * REPLAY_WINDOW_TICKS
    save_timestamp(path, ahead)
    assert load_timestamp(path, now) == ahead + REPLAY_WINDOW_TICKS
    save_timestamp(path, 5)
    assert load_timestamp(path, now) == timestamp_at(now)
    path.write_text("garbage")
    assert load_timestamp(path, now) == timestamp_at(now)


def _signing(data: dict, base: Path):
    return parse_signing(Table(data, "mission.signing"), base)


def test_mission_signing_table(tmp_path: Path) -> None:
    write_key(tmp_path / "swarm.key", KEY)
    config = _signing({"key_file": "swarm.key"}, tmp_path)
    assert config.load_key() == KEY
    assert config.require
    assert config.timestamp_file == tmp_path / "swarm.key.timestamp"
    config = _signing({"passphrase": "swarm", "require": False}, tmp_path)
    assert config.load_key() == key_from_passphrase("swarm")
    assert not config.require
    assert "swarm" not in repr(config)
    for data, message in (
        ({}, "mission.signing.key_file: give either key_file or passphrase"),
        ({"key_file": "a", "passphrase": "b"}, "give either key_file or passphrase"),
        ({"passphrase": ""}, "mission.signing.passphrase: must be a non-empty string"),
        ({"key_file": "k", "require": "yes"}, "mission.signing.require"),
        ({"key_file": "k", "keyfile": "k"}, "mission.signing.keyfile"),
    ):
        with pytest.raises(ConfigError, match=message):
            _signing(data, tmp_path)
    (tmp_path / "open.key").write_text(KEY.hex())
    (tmp_path / "open.key").chmod(0o644)
    with pytest.raises(ConfigError, match=r"mission.signing.key_file: .* mode 0644"):
        _signing({"key_file": "open.key"}, tmp_path).load_key()


def test_short_signed_fuzz_campaign_accepts_only_genuine_frames_once() -> None:
    """`python -m bench.fuzz_signing`, seeded and short: mutated, replayed, forged, stripped
    and random inputs beside a genuine stream. With pymavlink's own check the far-future
    forgeries in it lock the genuine stream out (nearly every genuine frame refused)."""
    from bench.fuzz_signing import campaign

    result = campaign(6000, seed=7)
    assert result.uncaught == 0
    assert result.wrongly_accepted == 0
    assert result.genuine_refused == 0
    assert result.genuine_sent > 1000
    assert result.counters.signature_rejected > 2000
