"""Command sender (sans-I/O): ACK matching, retries, timeouts, IN_PROGRESS, supersession."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.commands import CommandSender, Outcome

MAV = mavlink2
TARGET = (3, 1)


def ack(command: int, result: int, target_system: int = 255, progress: int = 0):
    return MAV.MAVLink_command_ack_message(command, result, progress, 0, target_system, 190)


def test_sent_on_first_poll_then_accepted() -> None:
    sender = CommandSender(own_sysid=255)
    done = []
    cmd = sender.submit(TARGET, MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1,), 0.0, on_done=done.append)
    out = sender.poll(0.0)
    assert len(out) == 1
    target, msg = out[0]
    assert target == TARGET
    assert (msg.target_system, msg.target_component, msg.command) == (3, 1, 400)
    assert msg.param1 == 1.0
    assert msg.param7 == 0.0
    assert msg.confirmation == 0
    assert sender.on_ack(ack(400, MAV.MAV_RESULT_ACCEPTED), TARGET, 0.1) is cmd
    assert cmd.outcome is Outcome.ACCEPTED
    assert done == [cmd]
    assert sender.poll(5.0) == []


def test_retries_with_confirmation_then_timeout() -> None:
    sender = CommandSender(own_sysid=255, timeout_s=0.5, retries=3)
    cmd = sender.submit(TARGET, MAV.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 4.0), 0.0)
    confirmations = [m.confirmation for _, m in sender.poll(0.0)]
    t = 0.0
    for _ in range(3):
        assert sender.poll(t + 0.49) == []
        t += 0.5
        confirmations += [m.confirmation for _, m in sender.poll(t)]
    assert confirmations == [0, 1, 2, 3]
    assert not cmd.done
    assert sender.poll(t + 0.5) == []
    assert cmd.outcome is Outcome.TIMEOUT
    assert cmd.attempts == 4
    assert "TIMEOUT" in cmd.describe()


def test_in_progress_stops_retries_and_extends_deadline() -> None:
    sender = CommandSender(own_sysid=255, timeout_s=0.5, in_progress_timeout_s=5.0)
    cmd = sender.submit(TARGET, MAV.MAV_CMD_PREFLIGHT_CALIBRATION, (), 0.0)
    sender.poll(0.0)
    sender.on_ack(ack(cmd.command, MAV.MAV_RESULT_IN_PROGRESS, progress=40), TARGET, 0.2)
    assert cmd.progress == 40
    assert not cmd.done
    assert sender.poll(3.0) == []  # no resend while in progress
    sender.on_ack(ack(cmd.command, MAV.MAV_RESULT_IN_PROGRESS, progress=80), TARGET, 4.0)
    assert sender.poll(8.9) == []
    assert not cmd.done
    assert sender.poll(9.1) == []
    assert cmd.outcome is Outcome.TIMEOUT


def test_rejected_result_is_reported() -> None:
    sender = CommandSender(own_sysid=255)
    cmd = sender.submit(TARGET, MAV.MAV_CMD_NAV_TAKEOFF, (), 0.0)
    sender.poll(0.0)
    sender.on_ack(ack(22, MAV.MAV_RESULT_FAILED), TARGET, 0.1)
    assert cmd.outcome is Outcome.REJECTED
    assert cmd.result == MAV.MAV_RESULT_FAILED
    assert cmd.describe() == "MAV_CMD_NAV_TAKEOFF -> FAILED after 1 attempt(s)"


def test_acks_for_others_are_not_matched() -> None:
    sender = CommandSender(own_sysid=255)
    cmd = sender.submit(TARGET, 400, (1,), 0.0)
    sender.poll(0.0)
    assert sender.on_ack(ack(400, 0, target_system=254), TARGET, 0.1) is None  # another GCS
    assert sender.on_ack(ack(400, 0), (4, 1), 0.1) is None  # another vehicle
    assert sender.on_ack(ack(176, 0), TARGET, 0.1) is None  # another command
    assert sender.unmatched_acks == 2
    assert not cmd.done
    assert sender.on_ack(ack(400, 0, target_system=0), TARGET, 0.1) is cmd  # broadcast ack


def test_new_command_supersedes_the_outstanding_one() -> None:
    sender = CommandSender(own_sysid=255)
    first = sender.submit(TARGET, 176, (1, 4), 0.0)
    second = sender.submit(TARGET, 176, (1, 9), 0.1)
    assert first.outcome is Outcome.CANCELLED
    out = sender.poll(0.1)
    assert [m.param2 for _, m in out] == [9.0]
    sender.on_ack(ack(176, 0), TARGET, 0.2)
    assert second.outcome is Outcome.ACCEPTED
    sender.submit(TARGET, 400, (1,), 0.3)
    sender.cancel_target(3, 0.4)
    assert sender.outstanding == 0
