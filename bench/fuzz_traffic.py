"""MAVLink traffic for target (b) of `bench.fuzz` (`bench.fuzz_emulator`): a ground station's
valid traffic for every vehicle of a rig (`Gcs`), and CRC-valid frames whose content the
emulator must refuse, or that change nothing (`Liar`)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bench.fuzz_inputs import SignedPacker
from protocols.mavlink.codec import MAVLinkMessage, Packer
from sim_vehicle.vehicle import Nav, Vehicle

if TYPE_CHECKING:
    from bench.fuzz_emulator import Rig

MAV = mavlink2
VEHICLES = 3
ORIGIN = (47.397742, 8.545594, 488.0)
GCS_SYSID, GCS_COMPID = 255, 190
AUTOPILOT = MAV.MAV_COMP_ID_AUTOPILOT1

VELOCITY_MASK = 0x0DC7  # position, acceleration, yaw and yaw rate ignored
VELOCITY_YAW_RATE_MASK = 0x05C7
VELOCITY_YAW_MASK = 0x09C7
POSITION_MASK = 0x0DF8  # velocity, acceleration, yaw and yaw rate ignored
POSITION_YAW_MASK = 0x09F8
_BAD = (math.nan, math.inf, -math.inf, 1e9, -1e9)
#: The commands the emulator handles (its docs): everything else is an unknown command.
HANDLED_COMMANDS = frozenset({
    MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_CMD_NAV_LAND,
    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV.MAV_CMD_GET_MESSAGE_INTERVAL, MAV.MAV_CMD_REQUEST_MESSAGE,
    MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV.MAV_CMD_GET_HOME_POSITION,
})  # fmt: skip
_LOCAL_FRAMES = (MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_OFFSET_NED, MAV.MAV_FRAME_BODY_NED,
                 MAV.MAV_FRAME_BODY_OFFSET_NED)  # fmt: skip
_GLOBAL_FRAMES = (MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_INT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)  # fmt: skip
_OTHER_FRAMES = (2, 4, 10, 11, 12, 20, 21, 255)
_BAD_MASKS = (0x0DC6, 0x0DC3, 0x0DF0, 0x0C3F, 0x0FFF, 0x0BFF, 0x07FF, 0x0D87)
#: Messages no vehicle streams or sends on request.
_NOT_STREAMED = (MAV.MAVLINK_MSG_ID_SET_MODE, MAV.MAVLINK_MSG_ID_COMMAND_LONG, 2**23, 300_000)


# ------------------------------------------------------------------------------ valid traffic


def command_long(target: int, command: int, *params: float, compid: int = AUTOPILOT):
    p = [*params, *[0.0] * (7 - len(params))]
    return MAV.MAVLink_command_long_message(target, compid, command, 0, *p)


def command_int(target: int, command: int, *params: float, compid: int = AUTOPILOT):
    """The same command as COMMAND_INT (params 5 and 6 become integers x, y)."""
    p = [*params, *[0.0] * (7 - len(params))]
    x, y = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in p[4:6])
    return MAV.MAVLink_command_int_message(target, compid, 0, command, 0, 0, *p[:4], x, y, p[6])


def local_setpoint(target: int, frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                   yaw: float = 0.0, yaw_rate: float = 0.0, compid: int = AUTOPILOT):  # fmt: skip
    return MAV.MAVLink_set_position_target_local_ned_message(
        0, target, compid, frame, mask, *pos, *vel, 0, 0, 0, yaw, yaw_rate
    )


def global_setpoint(target: int, frame: int, mask: int, lat_e7: int, lon_e7: int, alt: float,
                    vel=(0.0, 0.0, 0.0), compid: int = AUTOPILOT):  # fmt: skip
    return MAV.MAVLink_set_position_target_global_int_message(
        0, target, compid, frame, mask, lat_e7, lon_e7, alt, *vel, 0, 0, 0, 0, 0
    )


def gcs_heartbeat():
    return MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


#: DO_SET_MODE parameters of the modes the ground station uses.
_MODE_PARAMS = {"GUIDED": (1, 4), "LOITER": (1, 5), "AUTO.LOITER": (1, 4, 3), "POSCTL": (1, 3),
                "OFFBOARD": (1, 6)}  # fmt: skip


@dataclass
class Plan:
    """Where the ground station is with one vehicle."""

    next_beat: float
    next_action: float
    next_extra: float
    next_setpoint: float = 0.0
    streams_asked: bool = False
    airborne_since: float | None = None
    flight_s: float = 30.0
    ending: str | None = None
    #: The mode it arms in this cycle (then switches to the setpoint mode once airborne).
    arm_mode: str = ""
    target: MAVLinkMessage | None = None
    kind: str = "velocity"
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_until: float = 0.0
    #: Valid frames sent lately (without a signature block), to be damaged.
    recent: deque = field(default_factory=lambda: deque(maxlen=32))


class Gcs:
    """A ground station's valid traffic for every vehicle of a rig, decided from ``rig``."""

    def __init__(self, rng: np.random.Generator, flavour: str) -> None:
        self.rng = rng
        self.ardupilot = flavour == "ardupilot"
        self.packer = Packer(GCS_SYSID, GCS_COMPID)
        self.v1 = Packer(GCS_SYSID, GCS_COMPID, mavlink_version=1)
        self.signed = SignedPacker(GCS_SYSID, GCS_COMPID)
        self.plans = [Plan(next_beat=0.1 + 0.3 * i, next_action=0.5 + 0.17 * i,
                           next_extra=2.0 + i) for i in range(VEHICLES)]  # fmt: skip

    def encode(self, msg: MAVLinkMessage) -> tuple[bytes, bool]:
        """The frame, and whether all of it is under the CRC (no signature block)."""
        r = self.rng.random()
        if r < 0.03 and msg.get_msgId() <= 255:
            data = self.v1.pack(msg)
        elif r < 0.05:
            return self.signed.pack(msg, self.rng), False
        else:
            data = self.packer.pack(msg)
        assert data is not None
        return data, True

    def step(self, rig: Rig) -> list[tuple[int, bytes]]:
        """(vehicle index, frame) of this physics step."""
        now = rig.now
        out = []
        for v in rig.fleet.vehicles:
            plan = self.plans[v.index]
            for msg in self._messages(v, plan, now):
                data, covered = self.encode(msg)
                if covered:  # damage to a signature block would leave a replay, not bad input
                    plan.recent.append(data)
                out.append((v.index, data))
        return out

    def burst(self, rig: Rig, index: int) -> list[bytes]:
        """This vehicle's traffic at 10× its rate: its setpoint, or heartbeats, ten times."""
        v, plan = rig.fleet.vehicles[index], self.plans[index]
        msg = plan.target if plan.target is not None and self._wants_setpoints(v, plan) else None
        if msg is None:
            msg = (
                gcs_heartbeat()
                if self.rng.random() < 0.5
                else command_long(
                    v.sysid, MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                )
            )
        return [self.encode(msg)[0] for _ in range(10)]

    def _messages(self, v: Vehicle, plan: Plan, now: float) -> list[MAVLinkMessage]:
        msgs = []
        if now >= plan.next_beat:
            plan.next_beat += 1.0
            msgs.append(gcs_heartbeat())
        if not plan.streams_asked:
            plan.streams_asked = True
            msgs += self._ask_streams(v)
        if now >= plan.next_action:
            plan.next_action = now + 0.5
            msgs += self._action(v, plan, now)
        if self._wants_setpoints(v, plan) and now >= plan.next_setpoint:
            plan.next_setpoint = now + 0.1
            msgs.append(self._setpoint(v, plan, now))
        if now >= plan.next_extra:
            plan.next_extra = now + float(self.rng.uniform(2.0, 6.0))
            msgs.append(self._extra(v))
        return msgs

    def _ask_streams(self, v: Vehicle) -> list[MAVLinkMessage]:
        s = v.sysid
        msgs = [command_long(s, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, m, 100_000)
                for m in (MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                          MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]  # fmt: skip
        if self.ardupilot:
            msgs.append(MAV.MAVLink_request_data_stream_message(
                s, AUTOPILOT, MAV.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1))  # fmt: skip
        else:  # a shorter RTL climb than PX4's 60 m
            msgs.append(MAV.MAVLink_param_set_message(s, AUTOPILOT, b"RTL_RETURN_ALT", 20.0,
                                                      MAV.MAV_PARAM_TYPE_REAL32))  # fmt: skip
        return msgs

    def _wants_setpoints(self, v: Vehicle, plan: Plan) -> bool:
        return v.flying and plan.ending is None and v.nav in (Nav.HOLD, Nav.BRAKE, Nav.VELOCITY,
                                                              Nav.POSITION)  # fmt: skip

    def _action(self, v: Vehicle, plan: Plan, now: float) -> list[MAVLinkMessage]:
        s, rng = v.sysid, self.rng
        mode = v.mode.name
        cmd = command_long if rng.random() < 0.8 else command_int
        if not v.home_set:
            return []
        if not v.armed and not v.flying:
            if plan.airborne_since is not None or not plan.arm_mode:
                plan.airborne_since, plan.ending = None, None
                modes = ("GUIDED", "LOITER") if self.ardupilot else ("AUTO.LOITER", "POSCTL")
                plan.arm_mode = modes[int(rng.random() < 0.3)]
            if mode != plan.arm_mode:
                return [cmd(s, MAV.MAV_CMD_DO_SET_MODE, *_MODE_PARAMS[plan.arm_mode])]
            return [cmd(s, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)]
        if v.armed and v.nav is Nav.GROUND:
            if plan.ending is not None:
                return []  # landed: it disarms by itself
            height = float(rng.uniform(3.0, 12.0))
            if self.ardupilot:
                param7 = height
            else:
                param7 = math.nan if rng.random() < 0.3 else v.origin[2] + height
            return [cmd(s, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, param7)]
        if not self._wants_setpoints(v, plan) and plan.ending is None:
            return []
        if plan.airborne_since is None:
            plan.airborne_since, plan.flight_s = now, float(rng.uniform(20.0, 40.0))
        if plan.ending is None and now - plan.airborne_since > plan.flight_s:
            plan.ending = "land" if rng.random() < 0.6 else "rtl"
        if plan.ending is not None:
            if v.mode.name in ("LAND", "RTL", "AUTO.LAND", "AUTO.RTL") or not v.flying:
                return []
            command = MAV.MAV_CMD_NAV_LAND if plan.ending == "land" else (
                MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # fmt: skip
            return [cmd(s, command)]
        guided = "GUIDED" if self.ardupilot else "OFFBOARD"
        if mode != guided:
            return [cmd(s, MAV.MAV_CMD_DO_SET_MODE, *_MODE_PARAMS[guided])]
        return []

    def _setpoint(self, v: Vehicle, plan: Plan, now: float) -> MAVLinkMessage:
        rng, s = self.rng, v.sysid
        pos = v.dyn.pos_ned[v.body]
        if now >= plan.target_until:
            plan.target_until = now + float(rng.uniform(2.0, 5.0))
            plan.kind = str(rng.choice(["velocity", "velocity", "velocity", "body", "yaw_rate",
                                        "position", "position_yaw", "global"]))  # fmt: skip
            vn, ve = rng.uniform(-3.0, 3.0, 2)
            if math.hypot(pos[0], pos[1]) > 60.0:  # back towards home
                vn, ve = -pos[0] / 30.0, -pos[1] / 30.0
            plan.vel = (float(vn), float(ve), float(rng.uniform(-0.5, 0.5)))
            n, e = (float(c) for c in rng.uniform(-40.0, 40.0, 2))
            down = -float(rng.uniform(3.0, 20.0))
            if plan.kind == "position":
                plan.target = local_setpoint(
                    s, MAV.MAV_FRAME_LOCAL_NED, POSITION_MASK, (n, e, down)
                )
            elif plan.kind == "position_yaw":
                plan.target = local_setpoint(
                    s,
                    MAV.MAV_FRAME_LOCAL_NED,
                    POSITION_YAW_MASK,
                    (n, e, down),
                    yaw=float(rng.uniform(-3, 3)),
                )
            elif plan.kind == "global":
                lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, *v.origin)
                plan.target = global_setpoint(
                    s, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_MASK,
                    round(float(lat) * 1e7), round(float(lon) * 1e7), -down)  # fmt: skip
        if plan.kind in ("velocity", "body", "yaw_rate"):
            vn, ve, vd = plan.vel
            alt = -float(pos[2])
            vd = -0.5 if alt < 4.0 else (0.5 if alt > 25.0 else vd)
            if plan.kind == "body":
                plan.target = local_setpoint(s, MAV.MAV_FRAME_BODY_NED, VELOCITY_MASK,
                                             vel=(vn, ve, vd))  # fmt: skip
            elif plan.kind == "yaw_rate":
                plan.target = local_setpoint(s, MAV.MAV_FRAME_LOCAL_NED, VELOCITY_YAW_RATE_MASK,
                                             vel=(vn, ve, vd), yaw_rate=0.3)  # fmt: skip
            else:
                plan.target = local_setpoint(s, MAV.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
                                             vel=(vn, ve, vd))  # fmt: skip
        assert plan.target is not None
        return plan.target

    def _extra(self, v: Vehicle) -> MAVLinkMessage:
        """A parameter, a service or a stream request, now and then."""
        s, rng = v.sysid, self.rng
        k = int(rng.integers(12))
        if k == 0:
            name, lo, hi = (b"WPNAV_SPEED", 500, 1500) if self.ardupilot else (
                b"MPC_XY_VEL_MAX", 5, 12)  # fmt: skip
            return MAV.MAVLink_param_set_message(s, AUTOPILOT, name, float(rng.uniform(lo, hi)),
                                                 MAV.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        if k == 1:
            return MAV.MAVLink_param_request_read_message(s, AUTOPILOT, b"", int(rng.integers(8)))
        if k == 2 and rng.random() < 0.2:
            return MAV.MAVLink_param_request_list_message(s, AUTOPILOT)
        if k == 3:
            msg_id = int(rng.choice([MAV.MAVLINK_MSG_ID_HOME_POSITION,
                                     MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                     MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN]))  # fmt: skip
            return command_long(s, MAV.MAV_CMD_REQUEST_MESSAGE, msg_id)
        if k == 4:
            msg_id = int(rng.choice([MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                     MAV.MAVLINK_MSG_ID_ATTITUDE]))  # fmt: skip
            return command_long(s, MAV.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
        if k == 5:
            interval = float(rng.choice([50_000, 100_000, 200_000, 2_000_000_000, -1, 0]))
            return command_long(s, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                                MAV.MAVLINK_MSG_ID_ATTITUDE, interval)  # fmt: skip
        if k == 6:
            return MAV.MAVLink_timesync_message(0, int(rng.integers(1, 2**62)))
        if k == 7:
            seq = int(rng.integers(2**31))
            return MAV.MAVLink_ping_message(int(rng.integers(2**40)), seq, 0, 0)
        if k == 8:
            return MAV.MAVLink_mission_request_list_message(s, AUTOPILOT, 0)
        if k == 9:
            return MAV.MAVLink_mission_count_message(s, AUTOPILOT, 0, 0)
        if k == 10:
            return command_int(s, MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        return gcs_heartbeat()


# -------------------------------------------------------------------------------- bad input


class Liar:
    """CRC-valid frames whose content the emulator must refuse (or that change nothing)."""

    def __init__(self, rng: np.random.Generator, flavour: str) -> None:
        self.rng = rng
        self.ardupilot = flavour == "ardupilot"
        self.packers = {sysid: Packer(sysid, GCS_COMPID) for sysid in (GCS_SYSID, 245, 1, 200)}
        self.v1 = Packer(GCS_SYSID, GCS_COMPID, mavlink_version=1)
        self.signed = SignedPacker(GCS_SYSID, GCS_COMPID)
        if self.ardupilot:
            self.modes = {0, 1, 2, 3, 4, 5, 6, 9, 16, 17, 21}
        else:
            self.modes = {(main << 16) | (sub << 24) for main, sub in
                          ((1, 0), (2, 0), (3, 0), (4, 2), (4, 3), (4, 4), (4, 5), (4, 6),
                           (5, 0), (6, 0), (7, 0))}  # fmt: skip

    def frame(self, sysid: int, others: list[int]) -> tuple[str, bytes]:
        """(kind, bytes) of one lying frame for the vehicle with system id ``sysid``."""
        kind, msg = self.message(sysid, others)
        rng = self.rng
        r = rng.random()
        if r < 0.15 and msg.get_msgId() <= 255:
            data = self.v1.pack(msg)
        elif r < 0.25:
            data = self.signed.pack(msg, rng)
        else:
            packer = self.packers[GCS_SYSID if r < 0.8 else int(rng.choice([245, 1, 200]))]
            if rng.random() < 0.3:
                packer._mav.seq = int(rng.integers(256))  # a sequence jump
            data = packer.pack(msg)
        assert data is not None
        return kind, data

    def _bad(self) -> float:
        return float(self.rng.choice(_BAD))

    def message(self, s: int, others: list[int]) -> tuple[str, MAVLinkMessage]:
        rng = self.rng
        k = int(rng.integers(14))
        cmd = command_long if rng.random() < 0.7 else command_int
        if k == 0:
            return "setpoint_local", self._local(s)
        if k == 1:
            return "setpoint_global", self._global(s)
        if k == 2:
            p1 = float(rng.choice([math.nan, math.inf, -math.inf, 0.5, 2.0, -1.0, 1e9, 21196.0]))
            return "arm_garbage", cmd(s, MAV.MAV_CMD_COMPONENT_ARM_DISARM, p1,
                                      float(rng.choice([0.0, 21196.0, math.nan])))  # fmt: skip
        if k == 3:
            bad = [math.inf, -math.inf, 1e9, -1e9, 1001.0 if self.ardupilot else ORIGIN[2] + 1001]
            if self.ardupilot:
                bad += [math.nan, 0.0, -5.0]
            p7 = float(rng.choice(bad))
            return "takeoff_garbage", cmd(s, MAV.MAV_CMD_NAV_TAKEOFF, *[self._bad()] * 4, 0, 0, p7)
        if k == 4:
            return "set_mode_garbage", self._set_mode(s, cmd)
        if k == 5:
            command = int(rng.integers(65536))
            while command in HANDLED_COMMANDS:
                command = int(rng.integers(65536))
            params = [self._bad() if rng.random() < 0.5 else float(rng.normal()) for _ in range(7)]
            return "unknown_command", cmd(s, command, *params)
        if k == 6:
            if rng.random() < 0.5:
                msg_id = float(rng.choice([math.nan, math.inf, 33.5, -1.0, 1e9, *_NOT_STREAMED]))
                interval = float(rng.choice([100_000.0, math.nan]))
            else:
                msg_id = float(MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
                interval = float(rng.choice([math.nan, math.inf, -math.inf, -2.0, -1e9, 1e10,
                                             3e38]))  # fmt: skip
            return "interval_garbage", cmd(s, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval)
        if k == 7:
            return "param_set_garbage", self._param_set(s)
        if k == 8:
            return "mission_garbage", self._mission(s)
        if k == 9:
            return "wrong_target", self._wrong_target(s, others)
        if k == 10:
            kind = int(rng.choice([MAV.MAV_TYPE_QUADROTOR, MAV.MAV_TYPE_FIXED_WING, 27, 200]))
            return "heartbeat_not_gcs", MAV.MAVLink_heartbeat_message(
                kind, int(rng.integers(20)), int(rng.integers(256)), int(rng.integers(2**32)),
                int(rng.integers(256)), int(rng.integers(256)))  # fmt: skip
        if k == 11:
            p1 = float(rng.choice([math.nan, math.inf, 2.0**24, 33.5, *_NOT_STREAMED[:2]]))
            command = int(rng.choice([MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAV_CMD_GET_MESSAGE_INTERVAL,
                                      MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES]))  # fmt: skip
            return "request_garbage", cmd(s, command, p1)
        if k == 12:
            return "service_garbage", self._service(s)
        return "set_mode_message_garbage", self._set_mode_message(s)

    def _local(self, s: int) -> MAVLinkMessage:
        rng = self.rng
        sub = int(rng.integers(5))
        frame = int(rng.choice(_LOCAL_FRAMES))
        good_vel = tuple(float(c) for c in rng.uniform(-2, 2, 3))
        good_pos = (float(rng.uniform(-20, 20)), float(rng.uniform(-20, 20)), -5.0)
        if sub == 0:  # non-finite or absurd velocity
            vel = list(good_vel)
            vel[int(rng.integers(3))] = float(rng.choice([*_BAD, 101.0]))
            return local_setpoint(s, frame, VELOCITY_MASK, vel=tuple(vel))
        if sub == 1:  # non-finite or absurd position
            pos = list(good_pos)
            pos[int(rng.integers(3))] = float(rng.choice([*_BAD, 200_000.0]))  # any frame: >100 km
            return local_setpoint(s, frame, POSITION_MASK, pos=tuple(pos))
        if sub == 2:  # a bad yaw or yaw rate next to a good velocity
            if rng.random() < 0.5:
                return local_setpoint(
                    s,
                    frame,
                    VELOCITY_YAW_MASK,
                    vel=good_vel,
                    yaw=float(rng.choice([math.nan, math.inf, 1e9, 13.0])),
                )
            return local_setpoint(
                s,
                frame,
                VELOCITY_YAW_RATE_MASK,
                vel=good_vel,
                yaw_rate=float(rng.choice([math.nan, -math.inf, 1e9, 25.0])),
            )
        if sub == 3:  # a good target in a frame the emulator does not model
            return local_setpoint(s, int(rng.choice(_OTHER_FRAMES + _GLOBAL_FRAMES)),
                                  VELOCITY_MASK, vel=good_vel)  # fmt: skip
        return local_setpoint(s, frame, int(rng.choice(_BAD_MASKS)), good_pos, good_vel)

    def _global(self, s: int) -> MAVLinkMessage:
        rng = self.rng
        sub = int(rng.integers(5))
        frame = int(rng.choice(_GLOBAL_FRAMES))
        lat, lon = int(ORIGIN[0] * 1e7), int(ORIGIN[1] * 1e7)
        if sub == 0:  # latitude or longitude out of range
            if rng.random() < 0.5:
                lat = int(rng.choice([910_000_000, -910_000_000, 2**31 - 1, -(2**31)]))
            else:
                lon = int(rng.choice([1_810_000_000, -1_810_000_000, 2**31 - 1]))
            return global_setpoint(s, frame, POSITION_MASK, lat, lon, 10.0)
        if sub == 1:  # a non-finite or absurd altitude
            return global_setpoint(s, frame, POSITION_MASK, lat, lon, self._bad())
        if sub == 2:  # far away (over 100 km)
            return global_setpoint(s, frame, POSITION_MASK, 0, 0, 10.0)
        if sub == 3:
            return global_setpoint(s, int(rng.choice(_OTHER_FRAMES + _LOCAL_FRAMES)),
                                   POSITION_MASK, lat, lon, 10.0)  # fmt: skip
        vel = [0.5, 0.5, 0.0]
        vel[int(rng.integers(3))] = float(rng.choice([*_BAD, 150.0]))
        return global_setpoint(s, frame, VELOCITY_MASK, lat, lon, 10.0, vel=tuple(vel))

    def _set_mode(self, s: int, cmd) -> MAVLinkMessage:
        rng = self.rng
        sub = int(rng.integers(4))
        if sub == 0:  # unknown mode number
            if self.ardupilot:
                custom = int(rng.choice([7, 8, 10, 11, 12, 13, 14, 15, 18, 19, 20, 22, 99, 2**20]))
                return cmd(s, MAV.MAV_CMD_DO_SET_MODE, 1, custom)
            main, sub_mode = (int(rng.integers(0, 16)), int(rng.integers(0, 16)))
            while (main << 16) | (sub_mode << 24) in self.modes:
                main, sub_mode = int(rng.integers(0, 16)), int(rng.integers(0, 16))
            return cmd(s, MAV.MAV_CMD_DO_SET_MODE, 1, main, sub_mode)
        if sub == 1:  # non-finite or non-integral numbers
            p = [1.0, 4.0, 3.0]
            p[int(rng.integers(3 if not self.ardupilot else 2))] = float(
                rng.choice([math.nan, math.inf, 4.5, -math.inf]))  # fmt: skip
            return cmd(s, MAV.MAV_CMD_DO_SET_MODE, *p)
        if sub == 2:  # a known mode without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return cmd(s, MAV.MAV_CMD_DO_SET_MODE, float(rng.choice([0, 2, 128, 1e9])), 4, 3)
        return cmd(s, MAV.MAV_CMD_DO_SET_MODE, 1, float(rng.choice([-1, 256, 2**31, 1e9])))

    def _set_mode_message(self, s: int) -> MAVLinkMessage:
        rng = self.rng
        custom = int(rng.integers(2**32))
        while custom in self.modes:
            custom = int(rng.integers(2**32))
        if rng.random() < 0.3:  # a known mode, but no custom-mode flag
            known = sorted(self.modes)
            return MAV.MAVLink_set_mode_message(s, int(rng.choice([0, 2, 128])),
                                                int(rng.choice(known)))  # fmt: skip
        return MAV.MAVLink_set_mode_message(s, 1 | int(rng.integers(256)), custom)

    def _param_set(self, s: int) -> MAVLinkMessage:
        rng = self.rng
        known = [
            b"WPNAV_SPEED",
            b"GUID_TIMEOUT",
            b"RTL_ALT",
            b"DISARM_DELAY",
            b"FS_GCS_ENABLE",
            b"MPC_XY_VEL_MAX",
            b"COM_OF_LOSS_T",
            b"NAV_DLL_ACT",
            b"MIS_TAKEOFF_ALT",
        ]
        if rng.random() < 0.4:  # not a parameter (wrong case, a stray byte, empty, random)
            name = bytes(rng.choice([b"FOO", b"wpnav_speed", b"WPNAV_SPEED\x01", b"",
                                     b"MPC_XY_VEL_MAX_", rng.bytes(16)]))  # fmt: skip
            value = float(rng.normal())
        else:
            name = bytes(rng.choice(known))
            value = float(rng.choice([math.nan, math.inf, -math.inf, 1e9, -1e9, 3e38]))
        return MAV.MAVLink_param_set_message(s, AUTOPILOT, name, value,
                                             int(rng.integers(1, 11)))  # fmt: skip

    def _mission(self, s: int) -> MAVLinkMessage:
        """The emulator stores no mission: these are answered (or ignored) and change nothing."""
        rng = self.rng
        sub = int(rng.integers(6))
        mtype = int(rng.integers(256))
        if sub == 0:
            return MAV.MAVLink_mission_count_message(s, AUTOPILOT, int(rng.integers(65536)), mtype)
        if sub == 1:
            params = [self._bad() for _ in range(4)]
            return MAV.MAVLink_mission_item_int_message(
                s, AUTOPILOT, int(rng.integers(65536)), int(rng.integers(256)),
                int(rng.integers(65536)), 0, 1, *params, int(rng.integers(-2**31, 2**31)),
                int(rng.integers(-2**31, 2**31)), self._bad(), mtype)  # fmt: skip
        if sub == 2:
            return MAV.MAVLink_mission_request_int_message(s, AUTOPILOT, int(rng.integers(65536)),
                                                           mtype)  # fmt: skip
        if sub == 3:
            return MAV.MAVLink_mission_clear_all_message(s, AUTOPILOT, mtype)
        if sub == 4:
            return MAV.MAVLink_mission_set_current_message(s, AUTOPILOT, int(rng.integers(65536)))
        return MAV.MAVLink_mission_request_list_message(s, AUTOPILOT, mtype)

    def _wrong_target(self, s: int, others: list[int]) -> MAVLinkMessage:
        """A valid command for someone else: another system, or another component."""
        rng = self.rng
        if rng.random() < 0.7:
            target, compid = int(rng.choice([*others, int(rng.integers(1, 256))])), AUTOPILOT
            if target == s:
                target = s % 250 + 1
        else:
            target, compid = s, int(rng.integers(2, 256))
        choices = [
            lambda: command_long(target, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, compid=compid),
            lambda: command_long(target, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196,
                                 compid=compid),
            lambda: command_long(target, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0,
                                 compid=compid),
            lambda: command_long(target, MAV.MAV_CMD_DO_SET_MODE, 1, 9 if self.ardupilot else 4,
                                 0 if self.ardupilot else 6, compid=compid),
            lambda: command_int(target, MAV.MAV_CMD_NAV_LAND, compid=compid),
            lambda: command_long(target, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, compid=compid),
            lambda: local_setpoint(target, MAV.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
                                   vel=(3.0, -2.0, -1.0), compid=compid),
            lambda: local_setpoint(target, MAV.MAV_FRAME_LOCAL_NED, POSITION_MASK,
                                   pos=(30.0, 30.0, -15.0), compid=compid),
            lambda: MAV.MAVLink_param_set_message(target, compid, b"WPNAV_SPEED" if self.ardupilot
                                                  else b"MPC_XY_VEL_MAX", 300.0 if self.ardupilot
                                                  else 3.0, MAV.MAV_PARAM_TYPE_REAL32),
            lambda: command_long(target, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 MAV.MAVLINK_MSG_ID_ATTITUDE, 20_000, compid=compid),
            lambda: MAV.MAVLink_set_mode_message(target, 1, 6 << 16 if not self.ardupilot else 9),
        ]  # fmt: skip
        k = int(rng.integers(len(choices)))
        if k == len(choices) - 1 and compid != AUTOPILOT:
            k = 0  # SET_MODE has no target component
        return choices[k]()

    def _service(self, s: int) -> MAVLinkMessage:
        rng = self.rng
        sub = int(rng.integers(5))
        if sub == 0:
            return MAV.MAVLink_timesync_message(int(rng.integers(-2**63, 2**63)),
                                                int(rng.integers(-2**63, 2**63)))  # fmt: skip
        if sub == 1:
            return MAV.MAVLink_ping_message(int(rng.integers(2**64, dtype=np.uint64)),
                                            int(rng.integers(2**32)), int(rng.integers(256)),
                                            int(rng.integers(256)))  # fmt: skip
        if sub == 2:
            return MAV.MAVLink_param_request_read_message(
                s, AUTOPILOT, bytes(rng.choice([b"", b"NOPE", rng.bytes(16)])),
                int(rng.choice([-1, 50, 32767, -32768])))  # fmt: skip
        if sub == 3:  # a stream group no vehicle has
            return MAV.MAVLink_request_data_stream_message(
                s, AUTOPILOT, int(rng.choice([7, 8, 9, 13, 200, 255])), int(rng.integers(65536)),
                int(rng.integers(256)))  # fmt: skip
        return command_long(s, MAV.MAV_CMD_GET_HOME_POSITION, *[self._bad()] * 7)
