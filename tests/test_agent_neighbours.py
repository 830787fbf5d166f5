"""The agent's neighbour table, sans-I/O: boot ids, sequence numbers, ages, limits."""

from __future__ import annotations

import pytest

from groundstation.agent.neighbours import NeighbourTable
from protocols.bus.payload import Flag, Phase, StampClock, VehicleState

UNIX0 = 1_765_000_000_000_000_000


def state(sysid=2, boot=7, seq=1, stamp_s=0.0, pos=(1.0, 2.0, 3.0), vel=(0.0, 0.0, 0.0), **kw):
    return VehicleState(sysid, boot, seq, UNIX0 + round(stamp_s * 1e9), kw.get("phase",
                        Phase.COVERING), pos, vel, kw.get("flags", Flag.NONE))  # fmt: skip


def table(speedup: float = 1.0, **kw) -> NeighbourTable:
    return NeighbourTable(1, StampClock(UNIX0, 0.0, speedup), kw.pop("forget", 30.0), **kw)


def test_stamp_clock_maps_unix_time_to_mission_time_both_ways():
    clock = StampClock(UNIX0, 10.0, speedup=5.0)
    assert clock.mission_of(UNIX0 + 1_000_000_000) == pytest.approx(15.0)
    assert clock.unix_of(15.0) == UNIX0 + 1_000_000_000
    assert clock.mission_of(clock.unix_of(123.456)) == pytest.approx(123.456)


def test_only_newer_sequence_numbers_are_news_and_gaps_count_as_lost():
    t = table()
    assert t.ingest(state(seq=1).encode(), 0.1) is not None
    assert t.ingest(state(seq=1).encode(), 0.2) is None  # duplicate
    assert t.ingest(state(seq=5, stamp_s=0.4).encode(), 0.45) is not None
    assert t.ingest(state(seq=4, stamp_s=0.3).encode(), 0.5) is None  # reordered, late
    c = t.counters
    assert (c.accepted, c.duplicate, c.lost) == (2, 2, 3)
    assert t.entries[2].state.seq == 5


def test_a_restarted_sender_is_accepted_and_its_old_boot_cannot_undo_it():
    t = table()
    t.ingest(state(boot=7, seq=900, stamp_s=1.0).encode(), 1.0)
    restarted = state(boot=8, seq=0, stamp_s=5.0)
    assert t.ingest(restarted.encode(), 5.0) == restarted  # seq restarts at 0: still news
    assert t.ingest(state(boot=7, seq=901, stamp_s=1.1).encode(), 5.1) is None  # late, old boot
    assert t.entries[2].state.boot_id == 8
    assert (t.counters.restarts, t.counters.old_boot) == (1, 1)
    assert any("restarted" in e.text for e in t.events)


def test_age_counts_from_the_older_of_receipt_and_stamp():
    t = table()
    # The sender keeps publishing a position measured at t = 1 (its own link is stale).
    t.ingest(state(seq=1, stamp_s=1.0).encode(), 3.0)
    assert t.view(4.0).age_s[0] == pytest.approx(3.0)
    # A sender whose clock is 0.5 s ahead of ours: the receipt bounds the age.
    t.ingest(state(sysid=3, seq=1, stamp_s=4.5).encode(), 4.0)
    # One 0.5 s behind: its state looks 0.5 s older than it is (the safe side).
    t.ingest(state(sysid=4, seq=1, stamp_s=3.5).encode(), 4.0)
    view = t.view(4.0)
    assert list(view.sysids) == [2, 3, 4]
    assert list(view.age_s[1:]) == pytest.approx([0.0, 0.5])


def test_ages_are_mission_seconds_under_a_speedup():
    t = table(speedup=4.0)
    t.ingest(state(stamp_s=0.25).encode(), 1.0)  # 0.25 s of wall time is 1 mission second
    assert t.view(3.0).age_s[0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("payload", "counter"),
    [
        (state(sysid=1).encode(), "own_sysid"),
        (state(stamp_s=60.0).encode(), "future"),
        (state(pos=(2e5, 0.0, 0.0)).encode(), "implausible"),
        (state(vel=(0.0, 150.0, 0.0)).encode(), "implausible"),
        (state().encode()[:-3], "malformed"),
        (b"garbage", "malformed"),
    ],
)
def test_bad_states_are_counted_and_dropped(payload, counter):
    t = table()
    assert t.ingest(payload, 1.0) is None
    assert getattr(t.counters, counter) == 1
    assert not t.entries


def test_silent_senders_are_forgotten_and_the_table_is_bounded():
    t = table(forget=10.0, max_entries=3)
    for sysid in (2, 3, 4):
        t.ingest(state(sysid=sysid, stamp_s=float(sysid)).encode(), float(sysid))
    t.ingest(state(sysid=5, stamp_s=5.0).encode(), 5.0)  # full: the oldest (2) goes
    assert sorted(t.entries) == [3, 4, 5]
    assert t.counters.evicted == 1
    t.expire(13.5)  # 3 was last heard at 3: silent for 10.5 s; 4 for 9.5 s
    assert sorted(t.entries) == [4, 5]
    assert t.counters.forgotten == 1
    assert len(t.view(13.5)) == 2


def test_view_carries_phase_flags_and_velocity():
    t = table()
    t.ingest(state(phase=Phase.LANDING, flags=Flag.ENDING | Flag.RTL, vel=(1.0, -2.0, 0.5))
             .encode(), 0.0)  # fmt: skip
    view = t.view(0.5)
    assert view.phase[0] == Phase.LANDING
    assert view.flags[0] == Flag.ENDING | Flag.RTL
    assert tuple(view.vel_enu_mps[0]) == (1.0, -2.0, 0.5)
