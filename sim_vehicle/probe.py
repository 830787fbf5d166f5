"""A scripted ground-station peer built on pymavlink's ``mavutil``, for tests and manual checks.

It is deliberately the stock pymavlink client (what MAVProxy and many scripts use), not this
project's codec, so that a flow that passes against the emulator is a flow a third-party client
completes. It blocks: from asyncio code run it in a thread (``asyncio.to_thread``).

    probe = Probe("tcp:127.0.0.1:5760")
    probe.wait("HEARTBEAT")
    probe.set_rate("GLOBAL_POSITION_INT", 10)
    assert probe.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
"""

from __future__ import annotations

import time
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAVLinkMessage = mavlink.MAVLink_message


class ProbeTimeoutError(AssertionError):
    """An expected message did not arrive in time."""


class Probe:
    def __init__(
        self,
        url: str,
        *,
        sysid: int = 255,
        compid: int = 190,
        target: tuple[int, int] = (1, 1),
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=compid, autoreconnect=False
        )
        self.mav = self.conn.mav
        self.target_system, self.target_component = target

    def close(self) -> None:
        self.conn.close()

    def wait(
        self,
        msg_type: str | tuple[str, ...],
        cond: Callable[[MAVLinkMessage], bool] = lambda _m: True,
        timeout: float = 10.0,
    ) -> MAVLinkMessage:
        """The next message of ``msg_type`` from the target system satisfying ``cond``."""
        types = (msg_type,) if isinstance(msg_type, str) else msg_type
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=list(types), blocking=True, timeout=remaining)
            if msg is None:
                break
            if msg.get_srcSystem() == self.target_system and cond(msg):
                return msg
        raise ProbeTimeoutError(f"no {'/'.join(types)} matching the condition within {timeout} s")

    def heartbeat(self) -> None:
        """Send one GCS heartbeat."""
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, command: int, *params: float, timeout: float = 3.0) -> int:
        """Send COMMAND_LONG (params padded with 0) and return the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, timeout)
        return ack.result

    def set_rate(self, msg_name: str, rate_hz: float) -> int:
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{msg_name}")
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def set_mode(self, param1: float, param2: float, param3: float = 0.0) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, param1, param2, param3)

    def param_read(self, name: str, timeout: float = 3.0) -> MAVLinkMessage:
        self.mav.param_request_read_send(
            self.target_system, self.target_component, name.encode(), -1
        )
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout)

    def param_set(
        self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32
    ) -> MAVLinkMessage:
        self.mav.param_set_send(
            self.target_system, self.target_component, name.encode(), value, param_type
        )
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name)

    def send_velocity_ned(self, vn: float, ve: float, vd: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only (type mask 0x0DC7)."""
        self.mav.set_position_target_local_ned_send(
            0, self.target_system, self.target_component, mavlink.MAV_FRAME_LOCAL_NED,
            0x0DC7, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
        )  # fmt: skip
