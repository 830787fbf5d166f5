"""Control tick (sans-I/O) with the real coverage engine and OSQP filter; supervisor and config."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.scenario import parse_scenario
from groundstation.coverage.engine import evaluate
from groundstation.live.loop import ControlLoop, TickResult, vehicle_step
from groundstation.live.supervisor import Supervisor, SwarmPhase
from groundstation.vehicles.control import Health, Mode, limit_velocity
from groundstation.vehicles.fleet import FleetSnapshot
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.lifecycle import Phase
from protocols.mavlink.commands import CommandSender
from protocols.tables import ConfigError

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"


def scenario(changes: dict | None = None, drop: str | None = None):
    data = tomllib.loads(SCENARIO.read_text())
    data["mission"].update(changes or {})
    if drop:
        del data["mission"][drop]
    return parse_scenario(data, SCENARIO)


@pytest.fixture(scope="module")
def live():
    sc = scenario()
    frame = MissionFrame(*sc.mission.origin, sc.mission.scale)
    loop = ControlLoop(sc.problem, sc.safety, frame, period_s=0.1, margin_m=0.2)
    return sc, frame, loop


BLANK_TICK = TickResult(
    t=0.0, sysids=np.arange(1, 6), vel_ned=np.zeros((5, 3)), u_domain=np.zeros((5, 3)),
    health=np.zeros(5, dtype=int), pos_domain=np.zeros((5, 3)), H=0.0, speed_max=0.0,
    min_barrier=np.inf, active=5, obstacles=0, newest_rx=0.0, nonfinite=0,
)  # fmt: skip


def snap(pos: np.ndarray, ages: list[float]) -> FleetSnapshot:
    n = len(pos)
    return FleetSnapshot(10.0, np.arange(1, n + 1), pos, np.array(ages), np.array(ages))


def test_stale_is_held_lost_is_excluded_and_the_rest_cover(live) -> None:
    sc, _frame, loop = live
    pos = sc.positions.copy()
    tick = loop.tick(snap(pos, [0.05, 0.05, 1.5, 0.05, 3.5]), Mode.COVER)
    assert tick.health.tolist() == [Health.FRESH, Health.FRESH, Health.STALE, Health.FRESH,
                                    Health.LOST]  # fmt: skip
    assert tick.active == 4
    np.testing.assert_array_equal(tick.vel_ned[[2, 4]], 0.0)  # never from stale data
    assert np.all(np.isnan(tick.pos_domain[4]))
    assert tick.H == pytest.approx(evaluate(sc.problem, pos[:4]).H, rel=1e-12)
    assert np.all(np.linalg.norm(tick.vel_ned[[0, 1, 3]], axis=1) > 0.0)


def test_fresh_positions_are_dead_reckoned_by_their_age(live) -> None:
    """A fresh position measured `age` ago with velocity v counts at x + v·age; a stale one
    stays where it was last seen."""
    sc, _frame, loop = live
    pos = sc.positions.copy()
    vel = np.tile([0.1, -0.05, 0.02], (5, 1))
    ages = np.array([0.0, 0.3, 1.5, 0.8, 0.1])
    late = FleetSnapshot(10.0, np.arange(1, 6), pos, ages, ages, vel)
    now = pos + np.where((ages <= loop.stale_after_s)[:, None], vel * ages[:, None], 0.0)
    assert not np.allclose(now, pos)
    zero = np.zeros(5)
    # The same states, measured now: a stale one (index 2) must still be seen as stale.
    fresh_now = FleetSnapshot(10.0, np.arange(1, 6), now, np.where(ages > 1.0, ages, 0.0), zero,
                              vel)  # fmt: skip
    a, b = loop.tick(late, Mode.COVER), loop.tick(fresh_now, Mode.COVER)
    assert a.health.tolist() == b.health.tolist()
    assert a.H == pytest.approx(b.H, rel=1e-12)
    np.testing.assert_allclose(a.u_domain, b.u_domain, atol=1e-6)


def test_setpoints_respect_the_limits_in_metres(live) -> None:
    sc, frame, loop = live
    rng = np.random.default_rng(5)
    for _ in range(20):
        pos = np.column_stack([rng.uniform(-1.4, 1.4, 5), rng.uniform(-0.9, 0.9, 5),
                               rng.uniform(0.3, 2.5, 5)])  # fmt: skip
        tick = loop.tick(snap(pos, [0.0] * 5), Mode.COVER)
        horizontal = np.linalg.norm(tick.vel_ned[:, :2], axis=1)
        assert np.all(horizontal <= sc.safety.max_speed * frame.scale_m + 1e-9)
        assert np.all(np.abs(tick.vel_ned[:, 2]) <= sc.safety.max_climb * frame.scale_m + 1e-9)
        np.testing.assert_allclose(frame.domain_from_vel_ned(tick.vel_ned), tick.u_domain)


def test_hold_stage_and_managed_descent(live) -> None:
    sc, _frame, loop = live
    pos = sc.positions + np.array([0.2, 0.1, 0.3])
    hold = loop.tick(snap(pos, [0.0] * 5), Mode.HOLD)
    np.testing.assert_allclose(hold.vel_ned, 0.0, atol=1e-9)  # all apart: nothing to correct
    stage = loop.tick(snap(pos, [0.0] * 5), Mode.STAGE, targets=sc.positions)
    toward = np.einsum("ij,ij->i", stage.u_domain, sc.positions - pos)
    assert np.all(toward > 0)
    descend = np.array([True, False, False, False, False])
    down = loop.tick(snap(pos, [0.0] * 5), Mode.HOLD, descend=descend, z_land=0.25)
    assert down.vel_ned[0, 2] > 0  # NED: positive is down
    np.testing.assert_allclose(down.vel_ned[1:], 0.0, atol=1e-9)


def test_vehicles_inside_d_safe_never_close_in_even_when_holding(live) -> None:
    """Holding goes through the filter too: a pair inside d_safe separates (or, on the filter's
    fallback, hovers), it never closes in."""
    sc, _frame, loop = live
    pos = sc.positions.copy()
    pos[1] = pos[0] + np.array([0.1, 0.0, 0.0])  # 1 m apart, d_safe is 2.5 m
    tick = loop.tick(snap(pos, [0.0] * 5), Mode.HOLD)
    assert tick.min_barrier < 0
    gap = pos[1] - pos[0]
    assert np.dot(tick.u_domain[1] - tick.u_domain[0], gap) >= 0


def separated_starts(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Random flight states of 5 robots, every pair farther apart than the filter's d_safe."""
    out = []
    while len(out) < count:
        pos = np.column_stack([rng.uniform(-1.4, 1.4, 5), rng.uniform(-0.9, 0.9, 5),
                               rng.uniform(0.4, 1.5, 5)])  # fmt: skip
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        if d[np.triu_indices(5, 1)].min() > 0.35:
            out.append(pos)
    return out


def test_vehicle_step_equals_the_fleet_tick_for_that_vehicle(live) -> None:
    """What a per-vehicle agent computes from its neighbours is what the service sends it."""
    sc, _frame, loop = live
    rng = np.random.default_rng(8)
    for pos in separated_starts(rng, 5):
        tick = loop.tick(snap(pos, [0.0] * 5), Mode.COVER)
        for i in range(5):
            others = np.delete(pos, i, axis=0)
            u = vehicle_step(sc.problem, loop.filter, pos[i], others)
            np.testing.assert_allclose(u, tick.u_domain[i], atol=1e-6)


def test_supervisor_operator_commands_and_managed_landing() -> None:
    sc = scenario({"autostart": False})
    sender = CommandSender(own_sysid=255)
    sup = Supervisor(sc.mission, sc.positions, 0.0, sc.safety)
    assert not sup.started
    assert sup.command("start", 0.0, sender) == "ok: starting"
    assert sup.command("pause", 0.0, sender).startswith("ok")
    assert sup.mode() is Mode.HOLD
    assert sup.command("resume", 0.0, sender) == "ok: resumed"
    assert sup.command("land 9", 0.0, sender).startswith("error: no vehicle")
    assert sup.command("fly", 0.0, sender).startswith("error: commands are")
    assert sup.command("pause now", 0.0, sender) == "error: pause takes no argument"
    from groundstation.vehicles.autopilots import ArduPilot
    from groundstation.vehicles.fleet import VehicleState

    v = VehicleState(4, autopilot=3)
    sup.discovered(v, 0, 0.0)
    assert sup.robot_of == {4: 0}
    life = sup.lifecycles[4]
    assert isinstance(life.autopilot, ArduPilot)
    life.phase = Phase.AIRBORNE
    assert sup.command("land 4", 1.0, sender) == "ok: landing 4"
    assert 4 in sup.descending
    assert sup.descend_mask(np.array([4, 5])).tolist() == [True, False]
    assert sup.phase is SwarmPhase.WAITING
    assert "waiting" in sup.status()


def test_mission_section_validation() -> None:
    sc = scenario()
    assert sc.mission.takeoff_alt_m == (3.0, 3.0, 8.0, 3.0, 3.0)  # [[robots]] z × scale
    assert sc.mission.count == 5
    assert sc.mission.period_s == pytest.approx(0.1)
    discover = scenario({"discover": "udpin:0.0.0.0:14550", "count": 3}, drop="vehicles")
    assert discover.mission.vehicles == ()
    assert discover.mission.count == 3
    cases = [
        ({"vehicles": ["serial:/dev/ttyUSB0:57600"]}, "mission.vehicles[0]", "must be udpin"),
        ({"vehicles": ["tcp:127.0.0.1:port"]}, "mission.vehicles[0]", "not a port number"),
        ({"discover": "udpin:0.0.0.0:14550"}, "mission.vehicles", "either vehicles"),
        ({"lost_after_s": 0.5}, "mission.lost_after_s", "must be > stale_after_s"),
        ({"vehicles": ["tcp:a:1"] * 6}, "mission.vehicles", "6 vehicles but the scenario has 5"),
        ({"takeoff_alt_m": [1.0, 2.0]}, "mission.takeoff_alt_m", "must have 5 elements"),
        ({"takeoff_alt_m": -1.0}, "mission.takeoff_alt_m", "must be > 0"),
        ({"on_failure": "panic"}, "mission.on_failure", "must be one of"),
        ({"min_vehicles": 6}, "mission.min_vehicles", "must be ≤ the 5 vehicles"),
        ({"scale": 0}, "mission.scale", "must be > 0"),
        ({"colour": "red"}, "mission.colour", "unknown key"),
    ]
    for changes, field, reason in cases:
        with pytest.raises(ConfigError) as err:
            scenario(changes)
        assert err.value.field == field, changes
        assert reason in err.value.reason, (changes, err.value.reason)
    with pytest.raises(ConfigError, match="origin"):
        scenario(drop="origin")
    assert dataclasses.replace(sc.mission, end="hover").end == "hover"


def test_lost_airborne_and_uncontrolled_vehicles_are_obstacles(live) -> None:
    """A lost vehicle last seen airborne leaves the coverage computation but stays an obstacle
    (with its measured velocity and age) until forgotten; one on the ground never is; vehicles
    we do not control (``others``) are obstacles when airborne. The others hold off: the robot
    next to the obstacle is pushed away from it, on the obstacle's whole barrier row."""
    sc, _frame, _loop = live
    loop = ControlLoop(sc.problem, sc.safety, _frame, period_s=0.1, margin_m=0.2,
                       obstacle_timeout_s=20.0)  # fmt: skip
    pos = sc.positions.copy()
    pos[4] = pos[3] + np.array([0.32, 0.0, 0.0])  # 3.2 m from vehicle 4 (d_safe 2.5 m)
    ages = [0.0, 0.0, 0.0, 0.0, 3.5]
    vel = np.zeros((5, 3))
    vel[4] = [-0.05, 0.0, 0.0]  # coming at vehicle 4 at 0.5 m/s
    lost = FleetSnapshot(10.0, np.arange(1, 6), pos, np.array(ages), np.array(ages), vel)
    tick = loop.tick(lost, Mode.HOLD)
    assert tick.health[4] == Health.LOST
    assert tick.active == 4
    assert tick.obstacles == int(3.5 <= loop.forget_after_s)
    assert loop.forget_after_s == pytest.approx(
        min(20.0, np.sqrt(2 * np.sqrt(3.2**2 + 2.0**2 + 3.0**2) / sc.safety.obstacle_accel))
    )
    slow = dataclasses.replace(sc.safety, obstacle_accel=0.01)  # margin ½·0.01·3.5² = 0.06
    careful = ControlLoop(sc.problem, slow, _frame, period_s=0.1, margin_m=0.2)
    tick = careful.tick(lost, Mode.HOLD)
    assert tick.obstacles == 1
    assert tick.u_domain[3, 0] < 0  # vehicle 4 backs away from the lost one
    np.testing.assert_array_equal(tick.u_domain[4], 0.0)
    grounded = dataclasses.replace(lost, airborne=np.array([True] * 4 + [False]))
    assert careful.tick(grounded, Mode.HOLD).obstacles == 0
    old = np.array([0.0] * 4 + [careful.forget_after_s + 0.1])
    assert careful.tick(dataclasses.replace(lost, position_age_s=old), Mode.HOLD).obstacles == 0
    # The same vehicle landing under its own control (not ours): fresh, airborne, an obstacle.
    mine = FleetSnapshot(10.0, np.arange(1, 5), pos[:4], np.zeros(4), np.zeros(4))
    theirs = FleetSnapshot(10.0, np.array([5]), pos[4:], np.zeros(1), np.zeros(1), vel[4:])
    tick = careful.tick(mine, Mode.HOLD, others=theirs)
    assert tick.obstacles == 1
    assert tick.active == 4
    assert tick.u_domain[3, 0] < 0
    landed = dataclasses.replace(theirs, airborne=np.array([False]))
    tick = careful.tick(mine, Mode.HOLD, others=landed)
    assert tick.obstacles == 0
    np.testing.assert_allclose(tick.u_domain[3], 0.0, atol=1e-9)


def test_live_missions_refuse_the_filter_off(tmp_path: Path) -> None:
    from groundstation.config.live import load_live

    text = SCENARIO.read_text().replace('mode = "decentralized"', 'mode = "off"')
    path = tmp_path / "off.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"^safety\.mode: .*offline analysis only"):
        load_live(path)


def test_obstacle_timeout_is_read_and_checked() -> None:
    assert scenario().mission.obstacle_timeout_s == 30.0
    assert scenario({"obstacle_timeout_s": 12.0}).mission.obstacle_timeout_s == 12.0
    with pytest.raises(ConfigError, match=r"mission\.obstacle_timeout_s: must be > 0"):
        scenario({"obstacle_timeout_s": 0.0})


def test_each_vehicle_s_reported_uncertainty_is_its_clearance_and_too_much_holds_it(live) -> None:
    sc, frame, _loop = live
    loop = ControlLoop(sc.problem, sc.safety, frame, period_s=0.1, margin_m=0.2,
                       error_floor_m=0.1, max_error_m=1.0)  # fmt: skip
    pos = sc.positions.copy()
    sigma = np.array([0.05, 0.5, np.nan, 2.0, 0.3])
    n = len(pos)
    state = FleetSnapshot(10.0, np.arange(1, n + 1), pos, np.zeros(n), np.zeros(n),
                          sigma_m=sigma)  # fmt: skip
    # floor 0.1; reported; none reported: the maximum; above the maximum: capped (and held)
    np.testing.assert_allclose(loop.clearance(state) * frame.scale_m, [0.1, 0.5, 1.0, 1.0, 0.3])
    tick = loop.tick(state, Mode.COVER)
    assert tick.health.tolist() == [Health.FRESH, Health.FRESH, Health.FRESH,
                                    Health.UNCERTAIN, Health.FRESH]  # fmt: skip
    np.testing.assert_array_equal(tick.vel_ned[3], 0.0)  # when in doubt, it hovers
    assert tick.active == 5  # still in the computation: the others keep clear of it
    # The reported barrier is about d_safe itself, whatever the clearances the filter keeps.
    gaps = np.linalg.norm(pos[:, None] - pos[None], axis=2)[np.triu_indices(n, 1)]
    assert tick.min_barrier == pytest.approx(gaps.min() ** 2 - sc.safety.d_safe**2)
    unaware = ControlLoop(sc.problem, sc.safety, frame, period_s=0.1, margin_m=0.2)
    assert unaware.clearance(state) is None
    assert unaware.classify(state).tolist() == [Health.FRESH] * 5


def test_coverage_converges_on_a_plateau_of_h_when_speeds_stay_up() -> None:
    """Estimates that wander (PX4 SITL's moved metres in 20 s) keep the filtered speeds above
    converge_speed at the optimum; H stops improving, and that ends the coverage too."""
    from groundstation.live.supervisor import HPlateau

    sc = scenario()
    sup = Supervisor(sc.mission, sc.positions, 0.0, sc.safety)  # fmt: skip
    sup.phase = SwarmPhase.COVERING
    rng = np.random.default_rng(2)
    sender = CommandSender(own_sysid=255)
    converged = None
    for k in range(1200):  # 120 s at 10 Hz
        t = 0.1 * k
        H = 0.5 * (1.0 - np.exp(-t / 8.0)) + rng.normal(0.0, 0.001)  # rises, then noise
        tick = dataclasses.replace(BLANK_TICK, t=t, H=H, speed_max=0.03)  # 30 cm/s: moving
        sup.observe(tick, t, sender)
        if sup.converged_at is not None:
            converged = t
            break
    assert converged is not None
    # The relative rise over 30 s, with the means taken 2.5 s before each end, is about
    # e^(−(t − 32.5)/8)·(1 − e^(−30/8)): below 0.1 % once t > 32.5 + 8·ln(977) = 87.5 s.
    assert 87.5 < converged < 92.0, converged
    assert "H improved" in next(e.text for e in sup.events if e.text.startswith("converged"))
    plateau = HPlateau(30.0)
    assert plateau.gain(0.0, 1.0) is None  # needs a full window


def test_drift_is_reckoned_with_and_taken_off_what_is_sent(live) -> None:
    """A vehicle whose positions move 0.3 m/s east more than its velocity reports say (PX4 SITL:
    the autopilot flies its velocity estimate to the setpoint) is reckoned where that puts it,
    and is sent the filtered velocity less the drift, so that it moves by the filtered u."""
    sc, frame, loop = live
    pos = sc.positions.copy()
    ages = np.full(5, 0.1)
    drift = np.zeros((5, 3))
    drift[1] = frame.domain_from_vel_ned(np.array([[0.0, 0.3, 0.0]]))[0]  # 0.3 m/s east
    plain = FleetSnapshot(10.0, np.arange(1, 6), pos, ages, ages)
    drifting = dataclasses.replace(plain, drift_domain=drift)
    a, b = loop.tick(plain, Mode.COVER), loop.tick(drifting, Mode.COVER)
    moved = dataclasses.replace(plain, pos_domain=pos + drift * ages[:, None],
                                position_age_s=np.zeros(5))  # fmt: skip
    c = loop.tick(moved, Mode.COVER)  # the same vehicle, seen where the drift has taken it
    np.testing.assert_allclose(b.u_domain, c.u_domain, atol=1e-9)
    sent = frame.domain_from_vel_ned(b.vel_ned)
    limits = (sc.safety.max_speed, sc.safety.max_climb)
    np.testing.assert_allclose(sent, limit_velocity(b.u_domain - drift, *limits), atol=1e-9)
    assert not np.allclose(a.vel_ned[1], b.vel_ned[1])
