"""Estimator-glitch detection: the bound a·T²/4 is tight, and nothing physical trips it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.vehicles.position_track import (
    ACCEL_BOUND_M_S2,
    DRIFT_MAX_M_S,
    DRIFT_TAU_S,
    MAX_GAP_S,
    PositionTrack,
)

A = ACCEL_BOUND_M_S2


def bang_bang(T: float) -> float:
    """From rest to rest over T at ±A (accelerate T/2, decelerate T/2): the distance covered,
    the trapezoid prediction's largest error (it predicts no motion)."""
    half = 0.5 * T
    return 2 * (0.5 * A * half * half)


def test_the_bound_is_the_largest_error_of_the_trapezoid_prediction() -> None:
    T = 0.8
    distance = bang_bang(T)
    assert distance == 0.25 * A * T * T  # a·T²/4
    at_bound = PositionTrack("x", floor_m=0.0)
    at_bound.check(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert at_bound.check(T, (distance, 0.0, 0.0), (0.0, 0.0, 0.0))
    beyond = PositionTrack("x", floor_m=0.0)
    beyond.check(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not beyond.check(T, (distance + 0.01, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert beyond.glitches == 1


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rate_hz=st.sampled_from([5.0, 10.0, 30.0, 50.0]),
)
def test_no_flight_within_the_acceleration_bound_is_ever_a_glitch(seed: int, rate_hz: float):
    """Random 3-D accelerations |a| ≤ A held for random spells, integrated exactly, sampled at
    the source's rate with random late or lost samples: every sample is accepted (floor 0)."""
    rng = np.random.default_rng(seed)
    track = PositionTrack("x", floor_m=0.0)
    t, pos, vel = 0.0, np.zeros(3), rng.uniform(-3, 3, 3)
    next_sample = 0.0
    for _ in range(400):
        accel = rng.normal(size=3)
        accel *= rng.uniform(0, A) / np.linalg.norm(accel)
        spell = rng.uniform(0.01, 0.5)
        end = t + spell
        while next_sample <= end:
            dt = next_sample - t
            p = pos + vel * dt + 0.5 * accel * dt * dt
            v = vel + accel * dt
            assert track.check(next_sample, tuple(p), tuple(v)), (seed, next_sample)
            next_sample += (1.0 / rate_hz) * (3.0 if rng.random() < 0.1 else 1.0)
        pos, vel, t = pos + vel * spell + 0.5 * accel * spell**2, vel + accel * spell, end
    assert track.glitches == 0


def test_a_toggling_level_keeps_being_filtered_and_ends_in_one_report_each_way() -> None:
    """PX4 SIH's global altitude: two levels 1.3 m apart, each held 0.1-0.5 s, at 10 Hz."""
    rng = np.random.default_rng(4)
    track = PositionTrack("GLOBAL_POSITION_INT")
    high, switch_at, accepted_high = False, 0.3, 0
    for k in range(300):
        t = 0.1 * k
        if t >= switch_at:
            high, switch_at = not high, t + rng.uniform(0.1, 0.5)
        z = -10.0 - (1.3 if high else 0.0)
        accepted_high += track.check(t, (0.0, 0.0, z), (0.0, 0.0, 0.0)) and high
    assert accepted_high == 0  # the other level never reached the fleet
    assert track.glitches > 50
    assert track.glitching
    assert len(track.events) == 1
    for k in range(300, 360):  # then smooth for 6 s: the episode ends
        track.check(0.1 * k, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    assert not track.glitching
    assert list(track.events)[-1].text.startswith("GLOBAL_POSITION_INT consistent again")


def test_a_reboot_or_a_long_silence_restarts_the_track_on_two_samples_that_agree() -> None:
    track = PositionTrack("x")
    track.check(100.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not track.check(1.0, (50.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # time went back: a reboot
    assert track.check(1.1, (50.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # ... confirmed
    assert not track.check(1.1 + MAX_GAP_S + 0.1, (0.0, 90.0, 0.0), (0.0, 0.0, 0.0))  # silence
    assert track.check(1.3 + MAX_GAP_S, (0.0, 90.0, 0.0), (0.0, 0.0, 0.0))
    assert track.glitches == 0


def test_drift_is_the_motion_the_velocity_reports_do_not_explain() -> None:
    """PX4 SITL with SIH: the velocity estimate was off by 0.25 m/s while positions were right.
    A vehicle reporting zero velocity that moves 0.3 m/s east: drift (0, 0.3, 0), no spread; a
    drift that changes every second adds spread."""
    track = PositionTrack("x")
    for k in range(50):  # 10 Hz, 5 s
        assert track.check(0.1 * k, (0.0, 0.03 * k, -5.0), (0.0, 0.0, 0.0))
    assert track.drift == pytest.approx((0.0, 0.3, 0.0), abs=1e-4)  # averaged over 0.5 s
    assert track.drift_spread < 0.02  # the start-up transient, decaying
    changing = PositionTrack("y")
    rng = np.random.default_rng(1)
    east = 0.0
    for k in range(600):
        speed = [0.3, -0.3][(k // 10) % 2] + rng.normal(0.0, 0.05)
        east += 0.1 * speed
        changing.check(0.1 * k, (0.0, east, -5.0), (0.0, 0.0, 0.0))
    assert 0.1 < changing.drift_spread < 0.4
    assert track.glitches == changing.glitches == 0


def test_a_step_under_the_floor_is_a_jump_not_a_drift() -> None:
    """An estimator reset of 0.45 m in one sample is accepted (under STEP_FLOOR_M) but must not
    become a drift the loop steers against: 4.5 m/s for a tenth of a second."""
    track = PositionTrack("x")
    for k in range(20):
        track.check(0.1 * k, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    assert track.check(2.0, (0.45, 0.0, -5.0), (0.0, 0.0, 0.0))
    assert math.hypot(*track.drift) <= DRIFT_MAX_M_S * 0.1 / DRIFT_TAU_S + 1e-9


def test_a_lie_after_a_long_silence_does_not_outvote_the_samples_after_it() -> None:
    """`python -m bench.fuzz` (seed 1) once moved a vehicle's position by 10 km: its telemetry
    was silent for more than MAX_GAP_S, the next sample lied and was taken as is, and the true
    ones after it were then glitches against the lie for another MAX_GAP_S."""
    track = PositionTrack("x")
    assert track.check(0.0, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    lie = track.check(MAX_GAP_S + 1.0, (10_000.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    first = track.check(MAX_GAP_S + 1.1, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    second = track.check(MAX_GAP_S + 1.2, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    assert (lie, first, second) == (False, False, True)
    assert track.glitches == 0  # an unconfirmed sample is not a glitch of the old track
