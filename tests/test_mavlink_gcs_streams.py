"""Stream set-up (sans-I/O): SET_MESSAGE_INTERVAL, re-requests, REQUEST_DATA_STREAM fallback."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.commands import CommandSender
from protocols.mavlink.stats import LinkStats, RateMeter
from protocols.mavlink.streams import StreamRequester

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
