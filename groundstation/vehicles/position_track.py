"""Estimator-glitch detection for one position source of one vehicle, sans-I/O.

A vehicle reports where it is (LOCAL_POSITION_NED, GLOBAL_POSITION_INT) and how fast it moves, in
the same message. Between two samples T apart (the vehicle's own time_boot_ms), with velocities
v₀ and v₁ measured at both ends and an acceleration bounded by a, it cannot be farther than a·T²/4
from the trapezoid prediction x₀ + ½(v₀ + v₁)·T. (The error is ∫(v − v̄) over the interval; with
|v̇| ≤ a it is largest when the vehicle accelerates for T/2 and decelerates for T/2: a·T²/4.) A
sample beyond that, plus the noise the source is allowed, is an estimator glitch: it is dropped
(it never reaches the fleet's position, so it never moves a barrier), counted and reported. PX4
SITL with SIH showed why: its global altitude jumped between two levels 1.1-1.4 m apart every few
tenths of a second while its local solution moved by millimetres.

Drift. The same comparison on consecutive accepted samples, divided by their interval, is the
apparent velocity the velocity report does not explain: w = (x₁ − x₀)/T − ½(v₀ + v₁). PX4 SITL
with SIH showed why it matters: its velocity estimate was off the true velocity by 0.25 m/s
(median of 1 s means; 0.6 m/s at the 95th percentile) while its position estimate stayed within
0.45 m of the truth, and PX4 flies its velocity estimate to the setpoint, so the vehicles moved
by that much more than commanded. `drift` is an exponential average of w (time constant
DRIFT_TAU_S), which the control loop subtracts from what it sends, and `drift_spread` is how far
w strays from it (an exponential average of |w − drift| over SPREAD_TAU_S): what compensation
leaves, which the safety filter turns into clearance.

Samples are checked against the last accepted one, so the bound widens the longer none is
accepted. A source that keeps jumping back and forth keeps being filtered: its good samples stay
within the bound. A glitch that lasts leaves the vehicle without accepted positions, so the
control loop's staleness rules hold it at zero velocity (after stale_after_s), then take it out of
the computation (lost_after_s); once the widened bound takes the new level in (an estimator reset
that stays, ≈ √(4·(jump − floor)/a) later) or after MAX_GAP_S, it is accepted and reported.
After a reboot or a silence longer than MAX_GAP_S a sample is accepted only once the next one
agrees with it, so a single lying sample never becomes the level the true ones are judged by.
"""

from __future__ import annotations

import math

from groundstation.vehicles.events import EventQueue

#: Noise a source may show on top of the kinematic bound (m): an EKF's output moves by
#: millimetres between samples, a GPS fix by decimetres.
STEP_FLOOR_M = 0.5
#: Bound on a multicopter's acceleration (m/s²): ArduCopter's WPNAV_ACCEL and PX4's
#: MPC_ACC_HOR are 2.5 and 3 m/s² by default; a step is metres in a tenth of a second.
ACCEL_BOUND_M_S2 = 5.0
#: After this long without an accepted sample (vehicle time) the next one is accepted as is.
MAX_GAP_S = 5.0
#: An episode of glitches ends at the first accepted sample this long after the last glitch.
EPISODE_GAP_S = 5.0
#: Time constants of the drift average and of its spread (vehicle time, s). On PX4 SITL's
#: recorded flight, subtracting the 0.5 s average halved the velocity error at the 95th
#: percentile (0.6 -> 0.35 m/s); longer averages left more (1 s: 0.41, 2 s: 0.48).
DRIFT_TAU_S = 0.5
SPREAD_TAU_S = 10.0
#: Samples further apart than this (s) say nothing about drift.
DRIFT_MAX_GAP_S = 1.0
#: An apparent velocity beyond this (m/s) is clipped to it before it is averaged: SIH's drift
#: stayed under 0.6 m/s at the 95th percentile, and an accepted step under STEP_FLOOR_M (an
#: estimator reset, 0.45 m in 0.1 s is 4.5 m/s) is a jump, not a drift the loop should steer out.
DRIFT_MAX_M_S = 1.0

Vec3 = tuple[float, float, float]


class PositionTrack:
    """Accepts the samples of one source that agree with its last accepted sample.

    Positions are in a Cartesian frame of the source's own (metres, any axes; velocities in the
    same axes, m/s); times are the vehicle's, in seconds. ``name`` labels its events.
    """

    def __init__(self, name: str, *, floor_m: float = STEP_FLOOR_M) -> None:
        self.name = name
        self.floor_m = floor_m
        self.glitches = 0
        #: What an operator should read: when an episode of glitches starts and ends.
        self.events = EventQueue()
        self._pos: Vec3 | None = None
        self._vel: Vec3 = (0.0, 0.0, 0.0)
        self._t = -math.inf
        self._episode_start: float | None = None
        self._episode_count = 0
        self._last_glitch_t = -math.inf
        self._candidate: tuple[float, Vec3, Vec3] | None = None  # after a restart, unconfirmed
        #: Apparent velocity the velocity reports do not explain (exponential average, m/s).
        self.drift: Vec3 = (0.0, 0.0, 0.0)
        #: How far that apparent velocity strays from `drift` (exponential average, m/s).
        self.drift_spread = 0.0

    @property
    def glitching(self) -> bool:
        """An episode of glitches is under way."""
        return self._episode_start is not None

    def check(self, t_s: float, pos: Vec3, vel: Vec3) -> bool:
        """Feed one sample; True if it is accepted (the caller stores it), False: a glitch, or
        a first sample after a reboot or a long silence that no second one has confirmed."""
        gap = t_s - self._t
        if self._pos is None:  # the first sample: nothing to check against
            self._accept(t_s, pos, vel, gap)
            return True
        if not 0.0 <= gap <= MAX_GAP_S:
            return self._restart(t_s, pos, vel, gap)
        dev = _deviation(self._pos, self._vel, pos, vel, gap)
        step, allowed = _norm(dev), self._allowed(gap)
        if step > allowed:
            return self._glitch(t_s, step, allowed)
        if 0.0 < gap <= DRIFT_MAX_GAP_S:
            self._average_drift(dev, gap)
        self._accept(t_s, pos, vel, gap)
        return True

    def _allowed(self, gap: float) -> float:
        return self.floor_m + 0.25 * ACCEL_BOUND_M_S2 * gap * gap

    def _restart(self, t_s: float, pos: Vec3, vel: Vec3, gap: float) -> bool:
        """A reboot (time went back) or a long silence: the old track says nothing, and one
        sample alone is not believed: it may lie, and would then reject the true ones for
        MAX_GAP_S (a fuzzed sample 10 km off did). It is accepted once the next one agrees."""
        candidate, self._candidate = self._candidate, (t_s, pos, vel)
        if candidate is None:
            return False
        t0, p0, v0 = candidate
        dt = t_s - t0
        if not 0.0 <= dt <= MAX_GAP_S or _norm(_deviation(p0, v0, pos, vel, dt)) > self._allowed(
            dt
        ):
            return False
        self.drift, self.drift_spread = (0.0, 0.0, 0.0), 0.0
        self._accept(t_s, pos, vel, gap)
        return True

    def _glitch(self, t_s: float, step: float, allowed: float) -> bool:
        self.glitches += 1
        self._episode_count += 1
        self._last_glitch_t = t_s
        if self._episode_start is None:
            self._episode_start = t_s
            self.events.notice(
                f"{self.name} jumped {step:.2f} m where {allowed:.2f} m was possible "
                "(estimator glitch): ignored"
            )
        return False

    def _average_drift(self, dev: Vec3, gap: float) -> None:
        size = math.sqrt(dev[0] * dev[0] + dev[1] * dev[1] + dev[2] * dev[2]) / gap
        k = min(1.0, DRIFT_MAX_M_S / size) / gap if size > 0.0 else 0.0
        w = (dev[0] * k, dev[1] * k, dev[2] * k)
        d = self.drift
        off = math.sqrt((w[0] - d[0]) ** 2 + (w[1] - d[1]) ** 2 + (w[2] - d[2]) ** 2)
        self.drift_spread += min(1.0, gap / SPREAD_TAU_S) * (off - self.drift_spread)
        g = min(1.0, gap / DRIFT_TAU_S)
        self.drift = (d[0] + g * (w[0] - d[0]), d[1] + g * (w[1] - d[1]), d[2] + g * (w[2] - d[2]))

    def _accept(self, t_s: float, pos: Vec3, vel: Vec3, gap: float) -> None:
        self._pos, self._vel, self._t = pos, vel, t_s
        self._candidate = None
        start = self._episode_start
        if start is None:
            return
        if gap > MAX_GAP_S:
            why = f"accepted after {gap:.1f} s without a consistent sample"
        elif t_s - self._last_glitch_t >= EPISODE_GAP_S:
            why = "consistent again"
        else:
            return
        span = self._last_glitch_t - start
        self.events.notice(f"{self.name} {why}: {self._episode_count} glitch(es) in {span:.1f} s")
        self._episode_start, self._episode_count = None, 0


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _deviation(p0: Vec3, v0: Vec3, p1: Vec3, v1: Vec3, dt: float) -> Vec3:
    """p1 less the trapezoid prediction from p0 over dt."""
    h = 0.5 * dt
    return (p1[0] - p0[0] - h * (v0[0] + v1[0]), p1[1] - p0[1] - h * (v0[1] + v1[1]),
            p1[2] - p0[2] - h * (v0[2] + v1[2]))  # fmt: skip
