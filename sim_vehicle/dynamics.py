"""Fixed-step point-mass multicopter dynamics, vectorised over every vehicle of a swarm.

Each body tracks a desired velocity with a first-order lag (time constant ``tau``) under horizontal
and vertical acceleration limits and speed limits. The desired velocity is either commanded
directly or produced by a position controller (ArduPilot's square-root controller: linear near the
target, constant deceleration further out), chosen separately for the horizontal plane and the
vertical axis. Bodies without thrust fall under gravity with linear drag. The ground is the plane
``z_ned = 0`` of each body's own local frame.

Calibration against ArduCopter SITL: 1 m/s north commanded for 3 s moved it 2.3 m. With a
first-order lag the displacement at ``t`` of a unit step is ``t - tau (1 - exp(-t / tau))``,
2.30 m at 3 s for a horizontal ``tau = 0.7 s`` (the acceleration limit does not bind at 1 m/s).
The vertical axis is stiffer (``tau = 0.3 s``), like ArduCopter's altitude controller.

Positions and velocities are NED (x north, y east, z down), metres and m/s; yaw in radians.
Non-finite commands are a programming error here: they are rejected at the MAVLink boundary.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.80665
_FALL_DRAG_1_S = 0.3
_YAW_GAIN_1_S = 2.0
_MAX_YAW_RATE_RAD_S = math.radians(90.0)
# Below this commanded climb rate a body on the ground stays put (no sliding along the ground).
_LIFTOFF_CLIMB_M_S = 0.05


class AxisMode(enum.IntEnum):
    VELOCITY = 0
    POSITION = 1


@dataclass(frozen=True)
class Limits:
    """Response of one body."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    accel_xy_m_s2: float
    accel_z_m_s2: float
    #: Time constants of the horizontal and vertical velocity response.
    velocity_tau_xy_s: float = 0.7
    velocity_tau_z_s: float = 0.3
    #: Gains of the position controller near its target (1/s). With a lag ``tau`` the response
    #: stays free of overshoot while ``gain * tau`` is below about 0.35.
    position_gain_xy_1_s: float = 0.5
    position_gain_z_1_s: float = 1.0


def _sqrt_controller(err: np.ndarray, gain: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Speed towards a target ``err`` away (err >= 0): ``gain * err`` near, ``sqrt(2 a d)`` far."""
    linear = accel / (gain * gain)
    far = np.sqrt(2.0 * accel * np.maximum(err - 0.5 * linear, 0.0))
    return np.where(err > linear, far, err * gain)


class Dynamics:
    """State and commands of N bodies as arrays; :meth:`step` advances all of them by ``dt``."""

    def __init__(self, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError("dt_s must be positive")
        self.dt_s = dt_s
        self.n = 0
        self.time_s = 0.0
        z3 = np.zeros((0, 3))
        z1 = np.zeros(0)
        self.pos_ned, self.vel_ned, self.accel_ned = z3.copy(), z3.copy(), z3.copy()
        self.vel_sp, self.pos_sp = z3.copy(), z3.copy()
        self.yaw, self.yaw_rate = z1.copy(), z1.copy()
        self.yaw_sp, self.yaw_rate_sp = z1.copy(), z1.copy()
        self.thrust = np.zeros(0, dtype=bool)
        #: True: turn to ``yaw_sp``; False: turn at ``yaw_rate_sp`` (0 holds the heading).
        self.yaw_track = np.zeros(0, dtype=bool)
        self.on_ground = np.zeros(0, dtype=bool)
        self.h_mode = np.zeros(0, dtype=np.int8)
        self.v_mode = np.zeros(0, dtype=np.int8)
        self.speed_xy, self.speed_up, self.speed_down = z1.copy(), z1.copy(), z1.copy()
        self.accel_xy, self.accel_z = z1.copy(), z1.copy()
        self.tau_xy, self.tau_z = z1.copy(), z1.copy()
        self.gain_xy, self.gain_z = z1.copy(), z1.copy()
        #: What the vehicle's velocity estimate is off by: an axis following a velocity command
        #: flies command + bias, believing it flies the command (`sensors.VelocityBias`).
        self.vel_bias = z3.copy()
        #: The bias each axis flew with in the last step (0 where it followed a position).
        self.applied_bias = z3.copy()

    _VECTORS = ("pos_ned", "vel_ned", "accel_ned", "vel_sp", "pos_sp", "vel_bias", "applied_bias")
    _SCALARS = (
        "yaw", "yaw_rate", "yaw_sp", "yaw_rate_sp", "yaw_track", "thrust", "on_ground", "h_mode",
        "v_mode",
        "speed_xy", "speed_up", "speed_down", "accel_xy", "accel_z",
        "tau_xy", "tau_z", "gain_xy", "gain_z",
    )  # fmt: skip

    def add_body(
        self, limits: Limits, pos_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> int:
        """Append a body at rest (on the ground if ``z = 0``), without thrust; return its index."""
        for name in self._VECTORS:
            arr = getattr(self, name)
            setattr(self, name, np.vstack([arr, np.zeros((1, 3))]))
        for name in self._SCALARS:
            arr = getattr(self, name)
            setattr(self, name, np.append(arr, np.zeros(1, dtype=arr.dtype)))
        i = self.n
        self.n += 1
        self.pos_ned[i] = pos_ned
        self.pos_sp[i] = pos_ned
        self.on_ground[i] = pos_ned[2] >= 0.0
        self.set_limits(i, limits)
        return i

    def set_limits(self, i: int, limits: Limits) -> None:
        self.speed_xy[i] = limits.speed_xy_m_s
        self.speed_up[i] = limits.speed_up_m_s
        self.speed_down[i] = limits.speed_down_m_s
        self.accel_xy[i] = limits.accel_xy_m_s2
        self.accel_z[i] = limits.accel_z_m_s2
        self.tau_xy[i] = limits.velocity_tau_xy_s
        self.tau_z[i] = limits.velocity_tau_z_s
        self.gain_xy[i] = limits.position_gain_xy_1_s
        self.gain_z[i] = limits.position_gain_z_1_s

    def command(
        self,
        i: int,
        *,
        h_mode: AxisMode,
        v_mode: AxisMode,
        vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None:
        """Set what body ``i`` tracks; axes in POSITION mode use ``pos_ned`` (default: stay)."""
        target = self.pos_ned[i] if pos_ned is None else pos_ned
        if not (np.all(np.isfinite(vel_ned)) and np.all(np.isfinite(target))):
            raise ValueError(f"non-finite command for body {i}")
        self.thrust[i] = True
        self.h_mode[i] = h_mode
        self.v_mode[i] = v_mode
        self.vel_sp[i] = vel_ned
        self.pos_sp[i] = target

    def command_yaw(
        self, i: int, yaw_rad: float | None = None, yaw_rate_rad_s: float = 0.0
    ) -> None:
        """Turn to ``yaw_rad`` (None: keep turning at ``yaw_rate_rad_s``, 0 holds the heading)."""
        if not (math.isfinite(yaw_rate_rad_s) and (yaw_rad is None or math.isfinite(yaw_rad))):
            raise ValueError(f"non-finite yaw command for body {i}")
        self.yaw_track[i] = yaw_rad is not None
        self.yaw_sp[i] = 0.0 if yaw_rad is None else yaw_rad
        self.yaw_rate_sp[i] = yaw_rate_rad_s

    def cut_thrust(self, i: int) -> None:
        """Motors off: the body stays on the ground, or falls if in the air."""
        self.thrust[i] = False
        self.vel_sp[i] = 0.0

    def step(self) -> None:
        dt = self.dt_s
        pos, vel = self.pos_ned, self.vel_ned
        des = self.vel_sp.copy()

        h_pos = self.h_mode == AxisMode.POSITION
        if h_pos.any():
            err = self.pos_sp[:, :2] - pos[:, :2]
            dist = np.hypot(err[:, 0], err[:, 1])
            speed = _sqrt_controller(dist, self.gain_xy, 0.5 * self.accel_xy)
            unit = err / np.maximum(dist, 1e-9)[:, None]
            des[h_pos, :2] = (unit * speed[:, None])[h_pos]
        v_pos = self.v_mode == AxisMode.POSITION
        if v_pos.any():
            err_z = self.pos_sp[:, 2] - pos[:, 2]
            speed_z = _sqrt_controller(np.abs(err_z), self.gain_z, 0.5 * self.accel_z)
            des[v_pos, 2] = (np.sign(err_z) * speed_z)[v_pos]

        # A velocity-following axis flies its estimate to the command: off by the bias. A
        # position-holding one closes the loop on the (good) position and is not.
        bias = self.vel_bias.copy()
        bias[h_pos, :2] = 0.0
        bias[v_pos, 2] = 0.0
        bias[self.on_ground] = 0.0
        self.applied_bias = bias
        des += bias
        h_speed = np.hypot(des[:, 0], des[:, 1])
        des[:, :2] *= np.minimum(1.0, self.speed_xy / np.maximum(h_speed, 1e-9))[:, None]
        des[:, 2] = np.clip(des[:, 2], -self.speed_up, self.speed_down)

        acc = np.empty_like(vel)
        acc[:, :2] = (des[:, :2] - vel[:, :2]) / self.tau_xy[:, None]
        acc[:, 2] = (des[:, 2] - vel[:, 2]) / self.tau_z
        h_acc = np.hypot(acc[:, 0], acc[:, 1])
        acc[:, :2] *= np.minimum(1.0, self.accel_xy / np.maximum(h_acc, 1e-9))[:, None]
        acc[:, 2] = np.clip(acc[:, 2], -self.accel_z, self.accel_z)

        off = ~self.thrust
        if off.any():
            acc[off] = -_FALL_DRAG_1_S * vel[off]
            acc[off, 2] += GRAVITY_M_S2

        # A body resting on the ground stays there unless commanded to climb (no sliding).
        stuck = self.on_ground & (off | (des[:, 2] > -_LIFTOFF_CLIMB_M_S))
        acc[stuck] = 0.0
        vel[stuck] = 0.0
        vel += acc * dt
        pos += vel * dt

        ground = pos[:, 2] >= 0.0
        pos[ground, 2] = 0.0
        touchdown = ground & (vel[:, 2] > 0.0)
        vel[touchdown] = 0.0
        self.on_ground = ground
        self.accel_ned = acc

        yaw_err = np.angle(np.exp(1j * (self.yaw_sp - self.yaw)))
        rate = np.where(self.yaw_track, _YAW_GAIN_1_S * yaw_err, self.yaw_rate_sp)
        rate = np.where(off | ground, 0.0, np.clip(rate, -_MAX_YAW_RATE_RAD_S, _MAX_YAW_RATE_RAD_S))
        self.yaw_rate = rate
        self.yaw = np.angle(np.exp(1j * (self.yaw + rate * dt)))
        self.time_s += dt
