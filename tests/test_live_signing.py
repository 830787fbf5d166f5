"""Signed missions, flown against the emulator: every link signed and required, and a vehicle
whose key is wrong reported and left out while the others fly (`on_failure = "continue"`).

The emulator trusts no link here (``trusted_link = "none"``), so a frame of ours that were not
signed with the vehicle's key would be dropped by the vehicle: the flights fly only because the
service signs everything it sends.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from flights import fly

from groundstation.config.signing import SigningConfig
from groundstation.live.supervisor import SwarmPhase
from protocols.mavlink.signing import timestamp_path, write_key

KEY = bytes(range(7, 39))
OTHER = bytes(range(40, 72))
pytestmark = [pytest.mark.timeout(180), pytest.mark.xdist_group("flights")]


def signing(tmp_path: Path, require: bool = True) -> SigningConfig:
    key_file = tmp_path / "swarm.key"
    write_key(key_file, KEY)
    return SigningConfig(key_file, None, require, timestamp_path(key_file), "key_file")


def events(service) -> list[str]:
    return [text for _, text in service.events]


@pytest.mark.asyncio
async def test_a_mission_flies_end_to_end_with_signing_required(tmp_path: Path) -> None:
    config = signing(tmp_path)
    flight = await fly(
        tmp_path,
        mission_changes={"signing": config},
        swarm_changes={"signing_key": KEY, "trusted_link": "none"},
    )
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale, [
        f"{t:.1f} {e}" for t, e in service.events
    ]
    assert all(not flight.swarm.truth(i).armed for i in range(5))  # landed and disarmed
    for i in range(5):
        counts = flight.swarm.counters(i)
        assert counts["link"]["signature_rejected"] == 0
        assert counts["vehicle"]["setpoints_applied"] > 0
    assert service.counters().signature_rejected == 0
    assert {service.network.signing_state(s) for s in range(1, 6)} == {"signed"}
    lines = events(service)
    assert any(line.startswith("signing: every link signed with key") for line in lines)
    assert sum("signs its frames: accepted" in line for line in lines) == 5
    with (tmp_path / "run" / "states.csv").open() as f:
        assert {row["signing"] for row in csv.DictReader(f)} == {"signed"}
    # The timestamp was kept beside the key, at least as new as every frame we signed.
    assert int(config.timestamp_file.read_text()) >= service.signer.timestamp - 1


@pytest.mark.asyncio
async def test_a_vehicle_with_another_key_is_reported_and_the_mission_goes_on(
    tmp_path: Path,
) -> None:
    config = signing(tmp_path)
    flight = await fly(
        tmp_path,
        mission_changes={"signing": config, "healthy_timeout_s": 20.0},
        swarm_changes={"signing_key": KEY, "trusted_link": "none"},
        setup=lambda swarm: swarm.set_signing_key(4, OTHER),
    )
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE
    lines = events(service)
    wrong = "signing: system 5 sends frames with a bad signature (another key?): dropped"
    assert wrong in lines
    assert "1 vehicle(s) never appeared: flying without them" in lines
    assert not flight.swarm.truth(4).armed
    assert flight.swarm.truth(4).pos_ned[2] == pytest.approx(0.0, abs=0.01)
    assert sum(flight.swarm.counters(i)["vehicle"]["setpoints_applied"] > 0
               for i in range(4)) == 4  # fmt: skip
    assert 5 not in service.fleet.vehicles
    assert flight.swarm.counters(4)["link"]["signature_rejected"] > 0  # ours, refused by it
