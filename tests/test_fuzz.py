"""The short, seeded version of `bench.fuzz`: bad input never raises past the receive paths and
never changes a setpoint (the full campaign and its figures: docs/benchmarks.md)."""

from __future__ import annotations

import pytest

from bench.fuzz import fuzz_bus, fuzz_loader, fuzz_receive


@pytest.mark.parametrize("seed", [11, 12])
def test_the_receive_path_drops_bad_input_and_no_setpoint_moves(seed: int) -> None:
    r = fuzz_receive(6000, seed)
    assert r["uncaught"] == 0
    assert r["moved"] == 0
    assert r["ticks_compared"] >= 3  # the setpoints were compared with the reference's
    drops = r["drops"]
    for counter in ("fleet_rejected", "router_duplicates", "bad_crc", "truncated", "garbage_bytes"):
        assert drops[counter] > 0, counter  # every kind of bad input was produced and dropped


def test_the_bus_decoder_and_command_payloads() -> None:
    r = fuzz_bus(30_000, 5)
    assert r["uncaught"] == 0
    assert r["dropped"] > 0.5 * r["inputs"]


def test_mutated_scenario_files_are_refused_or_loaded_never_crash() -> None:
    r = fuzz_loader(1500, 7)
    assert r["uncaught"] == 0
    assert r["refused"] > 0
    assert r["accepted"] > 0
