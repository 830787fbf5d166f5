"""One agent's controller, sans-I/O: Remark 1 exactness against the central tick, ghosts held off.

Scenario: scenarios/paper-live.toml (its coverage problem, [safety] and tracking margin).
"""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.agent.controller import AgentController
from groundstation.agent.neighbours import NeighbourView
from groundstation.config.agent import AgentConfig
from groundstation.config.live import load_live
from groundstation.live.loop import ControlLoop
from groundstation.safety import FilterStatus
from groundstation.vehicles.control import STAGE_GAIN, Mode
from groundstation.vehicles.fleet import FleetSnapshot
from groundstation.vehicles.frames import MissionFrame
from protocols.bus.payload import Phase

PERIOD = 0.1


@pytest.fixture(scope="module")
def live():
    scenario, mission, safety = load_live(
        __import__("pathlib").Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
    )
    return scenario, mission, safety, MissionFrame(*mission.origin, mission.scale)


def controller(live, **agent) -> AgentController:
    scenario, mission, safety, frame = live
    return AgentController(
        scenario.problem, safety, frame, AgentConfig(**agent), period_s=PERIOD,
        stale_after_s=mission.stale_after_s, margin_m=mission.tracking_margin_m,
        max_error_m=mission.max_position_error_m,
    )  # fmt: skip


def view(frame, pos_domain, *, age=None, phase=Phase.COVERING, vel_enu=None, first_id=2,
         clearance_m=None):  # fmt: skip
    pos = np.asarray(pos_domain, dtype=float).reshape(-1, 3)
    n = len(pos)
    return NeighbourView(
        sysids=np.arange(first_id, first_id + n),
        pos_enu_m=frame.enu_from_domain(pos),
        vel_enu_mps=np.zeros((n, 3)) if vel_enu is None else np.asarray(vel_enu, dtype=float),
        age_s=np.zeros(n) if age is None else np.broadcast_to(np.asarray(age, float), (n,)).copy(),
        phase=np.full(n, int(phase)),
        flags=np.zeros(n, dtype=int),
        clearance_m=None if clearance_m is None else np.asarray(clearance_m, dtype=float),
    )


def random_swarm(rng, n, problem):
    d = problem.domain
    while True:
        pos = np.column_stack([
            rng.uniform(d.x_min + 0.1, d.x_max - 0.1, n),
            rng.uniform(d.y_min + 0.1, d.y_max - 0.1, n),
            rng.uniform(0.3, 1.5, n),
        ])  # fmt: skip
        gaps = np.linalg.norm(pos[:, None] - pos[None], axis=2)[np.triu_indices(n, 1)]
        if gaps.min() > 0.3:
            return pos


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_each_agent_computes_the_central_ticks_row(live, seed):
    """Remark 1 and eq. 13: with its neighbours' states only, each vehicle's setpoint is the row
    of the central control tick (same filter, same margin, the same clearances from the
    uncertainties they report), to solver precision."""
    scenario, mission, safety, frame = live
    rng = np.random.default_rng(seed)
    pos = random_swarm(rng, 8, scenario.problem)
    loop = ControlLoop(scenario.problem, safety, frame, period_s=PERIOD,
                       margin_m=mission.tracking_margin_m,
                       error_floor_m=mission.position_error_floor_m,
                       max_error_m=mission.max_position_error_m)  # fmt: skip
    sigma = rng.uniform(0.0, 1.2, 8)
    snap = FleetSnapshot(0.0, np.arange(1, 9), pos, np.zeros(8), np.zeros(8), sigma_m=sigma)
    central = loop.tick(snap, Mode.COVER)
    clearance = loop.clearance(snap) * frame.scale_m  # what each publishes
    for i in range(8):
        agent = controller(live)
        others = np.delete(pos, i, axis=0)
        nb = view(frame, others, clearance_m=np.delete(clearance, i))
        certain = sigma[i] <= mission.max_position_error_m  # else held, as the runtime does
        step = agent.step(pos[i], certain, nb, Mode.COVER, clearance_m=clearance[i])
        np.testing.assert_allclose(step.u_domain, central.u_domain[i], atol=2e-6)
        np.testing.assert_allclose(step.vel_ned, central.vel_ned[i], atol=2e-5)
        # Only overlapping disks enter the coverage (the rest cannot change u_i).
        r = scenario.problem.radius(others[:, 2])
        own_r = scenario.problem.radius(pos[i, 2])
        overlap = np.linalg.norm(others[:, :2] - pos[i, :2], axis=1) < own_r + r
        assert step.coverage == tuple(int(s) for s in nb.sysids[overlap])


def test_far_vehicles_change_nothing(live):
    frame = live[3]
    pos = np.array([[-1.0, 0.0, 0.4], [-0.7, 0.1, 0.5], [1.3, 0.7, 0.3], [1.2, -0.7, 0.3]])
    near = controller(live).step(pos[0], True, view(frame, pos[1:2]), Mode.COVER)
    every = controller(live).step(pos[0], True, view(frame, pos[1:]), Mode.COVER)
    np.testing.assert_allclose(every.u_domain, near.u_domain, atol=1e-12)
    assert every.coverage == near.coverage == (2,)


def test_dead_reckoning_puts_a_late_state_where_the_neighbour_is_now(live):
    _, _, _, frame = live
    own = np.array([0.0, 0.0, 0.5])
    then = np.array([[0.4, 0.0, 0.5]])
    vel_enu = np.array([[-1.0, 0.5, 0.0]])  # m/s
    late = controller(live).step(own, True, view(frame, then, age=0.4, vel_enu=vel_enu),
                                 Mode.COVER)  # fmt: skip
    now = then + frame.domain_from_enu(vel_enu * 0.4)
    exact = controller(live).step(own, True, view(frame, now), Mode.COVER)
    np.testing.assert_allclose(late.u_domain, exact.u_domain, atol=1e-9)


def test_a_silent_neighbour_leaves_the_coverage_but_stays_an_obstacle(live):
    _, mission, _, frame = live
    own = np.array([0.0, 0.0, 0.6])
    nb = np.array([[0.3, 0.0, 0.6]])
    silent = controller(live).step(own, True, view(frame, nb, age=mission.stale_after_s + 0.5),
                                   Mode.COVER)  # fmt: skip
    alone = controller(live).step(own, True, view(frame, np.zeros((0, 3))), Mode.COVER)
    assert silent.coverage == ()
    assert silent.obstacles == silent.ghosts == (2,)
    assert alone.coverage == ()
    # Inside the ghost's margin: the filter acts, and never toward where the ghost was.
    assert silent.status is not FilterStatus.INACTIVE
    away = (own - nb[0]) / np.linalg.norm(own - nb[0])
    assert silent.u_domain @ away >= 0.0


def closed_loop(agent, own, nbs, *, seconds, mode=Mode.STAGE, target=None, silent_s=None):
    """Integrate ẋ = u at the control period (the filter's sampling assumption). The neighbours
    are fresh, or silent since ``silent_s`` before the start (their states age)."""
    frame = agent.frame
    nb_view = view(frame, nbs, age=0.0 if silent_s is None else silent_s)
    x = np.asarray(own, dtype=float).copy()
    path = [x.copy()]
    for k in range(round(seconds / PERIOD)):
        age = nb_view.age_s + (0.0 if silent_s is None else k * PERIOD)
        aged = NeighbourView(nb_view.sysids, nb_view.pos_enu_m, nb_view.vel_enu_mps, age,
                             nb_view.phase, nb_view.flags)  # fmt: skip
        x = x + PERIOD * agent.step(x, True, aged, mode, target).u_domain
        path.append(x.copy())
    return np.array(path)


def test_a_ghost_is_held_off_by_its_margin_even_when_flown_at(live):
    """Staging straight through a silent neighbour: the vehicle stops short of d_safe plus the
    tracking margin plus the ghost's travel margin v·ghost_travel_s, and never gets closer."""
    _, mission, safety, frame = live
    agent = controller(live, ghost_travel_s=1.0)
    ghost = np.array([[0.0, 0.0, 0.8]])
    path = closed_loop(agent, [-1.0, 0.0, 0.8], ghost, seconds=30.0, target=[0.6, 0.0, 0.8],
                       silent_s=mission.stale_after_s + 0.1)  # fmt: skip
    keep = safety.d_safe + mission.tracking_margin_m / frame.scale_m + agent.v * 1.0
    closest = np.linalg.norm(path - ghost[0], axis=1).min()
    assert closest >= keep - 1e-3
    assert closest <= keep + 0.05  # it does go as close as allowed: a hold, not a retreat


def test_a_fresh_neighbour_is_only_kept_at_d_safe(live):
    _, mission, safety, frame = live
    agent = controller(live)
    other = np.array([[0.0, 0.0, 0.8]])
    path = closed_loop(agent, [-1.0, 0.0, 0.8], other, seconds=30.0, target=[0.6, 0.0, 0.8])
    keep = safety.d_safe + mission.tracking_margin_m / frame.scale_m
    closest = np.linalg.norm(path - other[0], axis=1).min()
    assert keep - 1e-3 <= closest <= keep + 0.05


def test_inside_a_ghosts_margin_the_vehicle_moves_out(live):
    _, mission, _, frame = live
    own = np.array([0.0, 0.0, 0.8])
    ghost = np.array([[0.3, 0.0, 0.8]])  # beyond d_safe, inside d_safe + margin
    step = controller(live).step(own, True, view(frame, ghost, age=mission.stale_after_s + 1.0),
                                 Mode.HOLD)  # fmt: skip
    # The ghost's row demands leaving at α(|h|)-proportional speed (the slack fallback if that
    # is beyond the limits): straight away from it.
    assert step.status in (FilterStatus.ACTIVE, FilterStatus.INFEASIBLE)
    assert step.u_domain[0] < -0.05


def test_a_ghost_overhead_may_be_landing_so_the_vehicle_below_moves_aside(live):
    _, mission, _, frame = live
    own = np.array([0.0, 0.0, 0.4])
    ghost = np.array([[0.1, 0.0, 1.6]])  # 1.2 above: far in 3-D, but it may come down
    step = controller(live).step(own, True, view(frame, ghost, age=mission.stale_after_s + 1.0),
                                 Mode.HOLD)  # fmt: skip
    fresh = controller(live).step(own, True, view(frame, ghost), Mode.HOLD)
    assert step.u_domain[0] < -0.05  # out from under its column
    np.testing.assert_allclose(fresh.u_domain, 0.0, atol=1e-9)  # a fresh one above is no threat


def test_vehicles_on_the_ground_are_not_obstacles(live):
    _, _, _, frame = live
    own = np.array([0.0, 0.0, 0.3])
    below = np.array([[0.0, 0.05, 0.0]])
    for phase in (Phase.IDLE, Phase.PREPARING, Phase.LANDED):
        step = controller(live).step(own, True, view(frame, below, phase=phase), Mode.HOLD)
        assert step.obstacles == ()
    step = controller(live).step(own, True, view(frame, below, phase=Phase.TAKING_OFF), Mode.HOLD)
    assert step.obstacles == (2,)


def test_stage_descend_hold_and_a_stale_own_position(live):
    _, _, _, frame = live
    own = np.array([0.0, 0.0, 1.0])
    none = view(frame, np.zeros((0, 3)))
    stage = controller(live).step(own, True, none, Mode.STAGE, target=np.array([0.1, 0.05, 1.0]))
    np.testing.assert_allclose(stage.u_domain, STAGE_GAIN * np.array([0.1, 0.05, 0.0]), atol=1e-9)
    down = controller(live).step(own, True, none, Mode.HOLD, descend=True, z_land=0.25)
    np.testing.assert_allclose(down.u_domain[:2], 0.0, atol=1e-12)
    assert down.u_domain[2] < 0
    held = controller(live).step(own, False, none, Mode.COVER)
    np.testing.assert_allclose(held.vel_ned, 0.0)
    assert held.H_local > 0


def test_agents_with_mixed_cameras_use_each_others(live):
    """Eight robots, each with a camera of its own (three makes): every agent, told its robot and
    given its neighbours' robots as their states carry them, computes the central tick's row, the
    central tick using each vehicle's robot id. With the neighbours' robots unknown, it does not."""
    import dataclasses

    from groundstation.coverage.engine import Camera
    from groundstation.coverage.sensing import exponential, inverse_square

    scenario, mission, safety, frame = live
    makes = (Camera(0.7, scenario.problem.sensing), Camera(1.0, inverse_square(1.0)),
             Camera(0.45, exponential(1.2)))  # fmt: skip
    problem = dataclasses.replace(scenario.problem, cameras=tuple(makes[k % 3] for k in range(8)))
    rng = np.random.default_rng(5)
    pos = random_swarm(rng, 8, problem)
    robots = rng.permutation(8)  # vehicle i flies robot robots[i]
    loop = ControlLoop(problem, safety, frame, period_s=PERIOD, margin_m=mission.tracking_margin_m,
                       error_floor_m=mission.position_error_floor_m,
                       max_error_m=mission.max_position_error_m)  # fmt: skip
    snap = FleetSnapshot(0.0, np.arange(1, 9), pos, np.zeros(8), np.zeros(8))
    central = loop.tick(snap, Mode.COVER, robots=robots)
    clearance = loop.clearance(snap) * frame.scale_m
    wrong = 0
    for i in range(8):
        agent = AgentController(problem, safety, frame, AgentConfig(), period_s=PERIOD,
                                stale_after_s=mission.stale_after_s,
                                margin_m=mission.tracking_margin_m,
                                max_error_m=mission.max_position_error_m,
                                robot=int(robots[i]))  # fmt: skip
        nb = view(frame, np.delete(pos, i, axis=0), clearance_m=np.delete(clearance, i))
        told = dataclasses.replace(nb, robots=np.delete(robots, i))
        step = agent.step(pos[i], True, told, Mode.COVER, clearance_m=clearance[i])
        np.testing.assert_allclose(step.u_domain, central.u_domain[i], atol=2e-6)
        blind = agent.step(pos[i], True, nb, Mode.COVER, clearance_m=clearance[i])
        wrong += not np.allclose(blind.u_domain, central.u_domain[i], atol=1e-4)
    assert wrong > 0
