"""The short, seeded version of `bench.fuzz`: bad input never raises past the receive paths, never
changes a setpoint, a vehicle's state or a command's outcome (the full campaign and its figures:
docs/benchmarks.md); and each check notices the bug it is there for (a canary per target)."""

from __future__ import annotations

import pytest

import groundstation.live.bus_bridge
import sim_vehicle.vehicle
from bench.fuzz import fuzz_bus, fuzz_loader, fuzz_receive
from bench.fuzz_command import fuzz_command
from bench.fuzz_emulator import run_flavour
from protocols.bus.query import target_sysid
from sim_vehicle.setpoints import Setpoint

#: Simulated seconds of valid traffic before the bad input: every vehicle airborne and taking
#: setpoints (GUIDED, OFFBOARD), where a setpoint that got through would move it.
AIRBORNE_S = 14.0


@pytest.mark.parametrize("seed", [11, 12])
def test_the_receive_path_drops_bad_input_and_no_setpoint_moves(seed: int) -> None:
    r = fuzz_receive(6000, seed)
    assert r["uncaught"] == 0
    assert r["moved"] == 0
    assert r["ticks_compared"] >= 3  # the setpoints were compared with the reference's
    drops = r["drops"]
    for counter in ("fleet_rejected", "router_duplicates", "bad_crc", "truncated", "garbage_bytes"):
        assert drops[counter] > 0, counter  # every kind of bad input was produced and dropped


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_the_emulator_drops_bad_input_and_no_vehicle_moves(flavour: str) -> None:
    t = run_flavour(flavour, 4000, 21, warmup_s=AIRBORNE_S)
    assert (t.uncaught, t.moved, t.insane, t.garbage_accepted) == (0, 0, 0, 0)
    assert t.steps_compared == 100  # compared with the reference after every physics step
    for counter in ("wrong_target", "commands_unsupported", "commands_invalid", "params_rejected",
                    "setpoint_non_finite", "setpoint_out_of_range", "setpoint_unsupported_frame",
                    "setpoint_unsupported_mask", "setpoints_applied"):  # fmt: skip
        assert t.vehicle[counter] > 0, counter  # produced, and dropped (the valid: applied)
    for counter in ("bad_crc", "truncated", "garbage_bytes", "unknown_msgid"):
        assert t.parser[counter] > 0, counter


def test_the_emulator_fuzz_notices_a_vehicle_that_obeys_commands_for_others(monkeypatch) -> None:
    monkeypatch.setattr(sim_vehicle.vehicle, "addressed_to", lambda *_: True)
    t = run_flavour("ardupilot", 3000, 21, warmup_s=AIRBORNE_S)
    assert t.moved > 0


def test_the_emulator_fuzz_notices_a_vehicle_that_takes_nan_setpoints(monkeypatch) -> None:
    def unchecked(msg, **_):  # every local setpoint taken as the velocity it carries, NaN and all
        return Setpoint(None, (msg.vx, msg.vy, msg.vz), None, None)

    monkeypatch.setattr(sim_vehicle.vehicle, "decode_local", unchecked)
    t = run_flavour("px4", 3000, 21, warmup_s=AIRBORNE_S)
    assert t.uncaught + t.moved + t.insane > 0


def test_the_bus_decoder_and_command_payloads() -> None:
    r = fuzz_bus(30_000, 5)
    assert r["uncaught"] == 0
    assert r["dropped"] > 0.5 * r["inputs"]


def test_the_command_queryable_answers_each_query_as_its_payload_means() -> None:
    r = fuzz_command(3000, 9)
    assert (r["uncaught"], r["moved"]) == (0, 0)
    assert r["operator_lines"] > 0
    for outcome in ("error_replies", "not_a_verb", "dispatched"):
        assert r["drops"][outcome] > 0, outcome


def test_the_command_fuzz_notices_a_malformed_payload_read_as_everyone(monkeypatch) -> None:
    def lax(payload):  # what `target_sysid` must not do: `land` for one would land the swarm
        try:
            return target_sysid(payload)
        except ValueError:
            return None

    monkeypatch.setattr(groundstation.live.bus_bridge, "target_sysid", lax)
    r = fuzz_command(200, 9)
    assert r["moved"] > 0


def test_mutated_scenario_files_are_refused_or_loaded_never_crash() -> None:
    r = fuzz_loader(1500, 7)
    assert r["uncaught"] == 0
    assert r["refused"] > 0
    assert r["accepted"] > 0
