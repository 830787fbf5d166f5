"""Stream set-up (sans-I/O): SET_MESSAGE_INTERVAL, re-requests, REQUEST_DATA_STREAM fallback."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.commands import CommandSender
from protocols.mavlink.stats import LinkStats, RateMeter
from protocols.mavlink.streams import ATTEMPTS, StreamRequester

MAV = mavlink2
GPI, SYS = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAV.MAVLINK_MSG_ID_SYS_STATUS


def ack(command: int, result: int):
    return MAV.MAVLink_command_ack_message(command, result, 0, 0, 255, 190)


def setup() -> tuple[StreamRequester, CommandSender, dict[int, float]]:
    req = StreamRequester(
        (1, 1),
        {GPI: 10.0, SYS: 2.0},
        {GPI: MAV.MAV_DATA_STREAM_POSITION, SYS: MAV.MAV_DATA_STREAM_EXTENDED_STATUS},
        retry_s=3.0,
    )
    return req, CommandSender(own_sysid=255), {}


def answer_all(req, sender, seen, result: int) -> None:
    req.poll(0.0, lambda m: seen.get(m, -math.inf), sender)
    for step in range(2):
        for _, msg in sender.poll(0.1 * step):
            sender.on_ack(ack(msg.command, result), (1, 1), 0.1 * step)
    assert sender.outstanding == 0


def test_every_message_is_requested_with_its_interval() -> None:
    req, sender, seen = setup()
    assert req.poll(0.0, lambda m: seen.get(m, -math.inf), sender) == []
    # One SET_MESSAGE_INTERVAL in flight at a time (an ACK names only the command id).
    first = sender.poll(0.0)
    assert [(m.param1, m.param2) for _, m in first] == [(GPI, 100_000.0)]
    sender.on_ack(ack(first[0][1].command, MAV.MAV_RESULT_ACCEPTED), (1, 1), 0.05)
    second = sender.poll(0.05)
    assert [(m.param1, m.param2) for _, m in second] == [(SYS, 500_000.0)]
    assert req.missing(0.0, lambda m: seen.get(m, -math.inf)) == [GPI, SYS]


def test_arriving_messages_are_not_requested_again_missing_ones_are() -> None:
    req, sender, seen = setup()
    answer_all(req, sender, seen, MAV.MAV_RESULT_ACCEPTED)
    seen[GPI] = 3.4
    req.poll(3.5, lambda m: seen.get(m, -math.inf), sender)
    again = [m.param1 for _, m in sender.poll(3.5)]
    assert again == [SYS]  # accepted but never arrived: asked again; GPI arrives
    seen[SYS] = 3.9
    assert req.complete(4.0, lambda m: seen.get(m, -math.inf))


def test_refused_interval_falls_back_to_data_streams() -> None:
    req, sender, seen = setup()
    answer_all(req, sender, seen, MAV.MAV_RESULT_UNSUPPORTED)
    out = req.poll(3.1, lambda m: seen.get(m, -math.inf), sender)
    assert sender.poll(3.1) == []
    streams = {m.req_stream_id: (m.req_message_rate, m.start_stop) for m in out}
    assert streams == {MAV.MAV_DATA_STREAM_POSITION: (10, 1),
                       MAV.MAV_DATA_STREAM_EXTENDED_STATUS: (2, 1)}  # fmt: skip
    assert req.using_fallback(GPI)


def test_rate_meter_and_link_report() -> None:
    meter = RateMeter(window_s=5)
    for k in range(100):  # 10 Hz for 10 s
        meter.add(k * 0.1)
    assert meter.rate(10.0) == 10.0
    assert meter.rate(13.0) == 4.0  # seconds 8 and 9 are still in the window
    assert meter.rate(30.0) == 0.0
    stats = LinkStats()
    for k in range(50):
        stats.received(k * 0.1)
        stats.sent(k * 0.1, 2)
    report = stats.report(5.5, frames=90, lost=10)
    assert report.rate_in_hz == 10.0
    assert report.rate_out_hz == 20.0
    assert report.loss_pct == 10.0
    assert abs(report.age_s - 0.6) < 1e-9


ATT, IMU, HB = (
    MAV.MAVLINK_MSG_ID_ATTITUDE,
    MAV.MAVLINK_MSG_ID_HIGHRES_IMU,
    MAV.MAVLINK_MSG_ID_HEARTBEAT,
)


def intervals(sender: CommandSender, now: float) -> list[tuple[int, float]]:
    """(message id, interval µs) of the SET_MESSAGE_INTERVALs sent now, each ACKed at once."""
    out = []
    while True:
        sent = sender.poll(now)
        if not sent:
            return out
        for _, msg in sent:
            out.append((int(msg.param1), msg.param2))
            sender.on_ack(ack(msg.command, MAV.MAV_RESULT_ACCEPTED), (1, 1), now)


def test_what_arrives_unasked_is_still_asked_for_at_its_rate() -> None:
    """PX4's onboard link sends GLOBAL_POSITION_INT at 50 Hz before anyone asks."""
    req, sender, seen = setup()
    seen[GPI] = seen[SYS] = 0.0
    req.poll(0.0, lambda m: seen.get(m, -math.inf), sender, {GPI: 100, SYS: 10})
    assert intervals(sender, 0.0) == [(GPI, 100_000.0), (SYS, 500_000.0)]


def test_a_wanted_message_much_faster_than_asked_is_asked_again() -> None:
    req, sender, seen = setup()
    counts = {GPI: 0, SYS: 0}

    def poll(now: float) -> list[tuple[int, float]]:
        seen[GPI] = seen[SYS] = now
        req.poll(now, lambda m: seen.get(m, -math.inf), sender, counts)
        return intervals(sender, now)

    poll(0.0)
    counts.update({GPI: 100, SYS: 4})  # 50 Hz and 2 Hz over the next 2 s
    assert poll(2.0) == []  # the first window: measured, not yet old enough to retry
    counts.update({GPI: 200, SYS: 8})
    assert poll(4.0) == [(GPI, 100_000.0)]  # still 50 Hz against 10 asked: again
    assert req.rates[GPI] == pytest.approx(50.0)


def test_a_vehicle_that_acknowledges_and_stays_fast_is_asked_only_a_few_times() -> None:
    req, sender, seen = setup()
    counts = {GPI: 0, SYS: 0}
    again = 0
    for k in range(20):
        now = 2.0 * k
        seen[GPI] = seen[SYS] = now
        req.poll(now, lambda m: seen.get(m, -math.inf), sender, counts)
        sent = [m for m, _ in intervals(sender, now)]
        again += sent.count(GPI) if k else 0  # the first is the initial request
        counts[GPI] += 100  # 50 Hz, whatever it is told
        counts[SYS] += 4
    assert again == ATTEMPTS


def test_unused_fast_streams_are_asked_to_stop_a_few_times_the_link_s_own_never() -> None:
    req, sender, seen = setup()
    counts = {GPI: 0, ATT: 0, IMU: 0, HB: 0}
    stops = []
    for k in range(8):
        now = 2.0 * k
        seen[GPI] = seen[SYS] = now
        req.poll(now, lambda m: seen.get(m, -math.inf), sender, counts)
        stops += [m for m, interval in intervals(sender, now) if interval == -1.0]
        # the vehicle ignores the requests: 100 Hz ATTITUDE, 1 Hz HIGHRES_IMU, heartbeats
        counts[ATT] += 200
        counts[IMU] += 2
        counts[HB] += 2
        counts[GPI] += 20
    assert stops == [ATT] * 3  # ATTEMPTS, retry_s apart; 1 Hz is below UNUSED_HZ
    assert req.stopped == [ATT]


def test_what_is_sent_on_change_only_is_requested_until_it_arrives() -> None:
    """PX4's GPS_GLOBAL_ORIGIN stream sends only when the origin moves (SITL: once, at link
    start): MAV_CMD_REQUEST_MESSAGE, again every retry_s, until it has arrived."""
    origin = MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
    req = StreamRequester((1, 1), {}, {}, once=(origin,), retry_s=3.0)
    sender, seen = CommandSender(own_sysid=255), {}

    def requests(now: float) -> list[tuple[int, int]]:
        req.poll(now, lambda m: seen.get(m, -math.inf), sender)
        sent = [(m.command, int(m.param1)) for _, m in sender.poll(now)]
        for command, _ in sent:
            sender.on_ack(ack(command, MAV.MAV_RESULT_ACCEPTED), (1, 1), now)
        return sent

    assert requests(0.0) == [(MAV.MAV_CMD_REQUEST_MESSAGE, origin)]
    assert requests(1.0) == []
    assert requests(3.0) == [(MAV.MAV_CMD_REQUEST_MESSAGE, origin)]
    assert req.missing(3.0, lambda m: seen.get(m, -math.inf)) == [origin]
    seen[origin] = 3.5
    assert requests(6.5) == []
    assert req.complete(7.0, lambda m: seen.get(m, -math.inf))
